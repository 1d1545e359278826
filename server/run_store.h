// Durable runs: a data root with one directory per run, indexed by an embedded SQLite
// database. Nothing is lost when the daemon stops or is killed: every document is written
// to a temporary file, fsync'ed and renamed (then the directory is fsync'ed), and the index
// is updated in a transaction after the files it points to exist. The files are the truth
// and the index a cache of them: opening a store reconciles the two (rebuild_index_locked),
// so a crash between a file and its row, or a lost or corrupt index.sqlite, loses nothing.
//
//   <root>/LOCK                         flock'ed while a store is open (one daemon per root)
//   <root>/index.sqlite                 tables runs and meta (see run_store.cc), WAL mode
//   <root>/runs/<id>/run.json           the resource (proto/run.h, format shearcell/run/v1)
//   <root>/runs/<id>/control.log        one JSON object per line, appended and fsync'ed:
//                                       {"generation", "step", "time", "control", "wall_time"}
//   <root>/runs/<id>/log.jsonl          the same for the run's log messages:
//                                       {"wall_time", "generation", "step", "sim_time",
//                                        "level", "source", "message"}
//   <root>/runs/<id>/<name>             checkpoint.bin, timeseries.csv, summary.json, ...
//   <root>/runs/<id>/.removing          tombstone of older builds' remove(); open() finishes it
//   <root>/trash/                       directories of removed runs, deleted in the background
//                                       (trash_remover.h); open() restarts what is left
//
// Names in a run directory that start with '.' or end with ".tmp" belong to the store
// (temporaries are "<name>.<random>.tmp" and are deleted by open()).
//
// Thread-safe: one mutex serialises the index and the store's own files (run.json,
// control.log, directories). write_file and read_file take no lock: every write is a rename,
// so a reader sees the old or the new file, and a worker writing a large checkpoint does not
// hold up the API.
#pragma once

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "shearcell/proto/columns.h"
#include "shearcell/proto/run.h"
#include "trash_remover.h"

struct sqlite3;

namespace shearcell::server {

/// Any failure of the store; what() names the path or the run id. I/O and index errors are
/// the server's fault (HTTP 500).
class StoreError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A write failed for lack of space: ENOSPC or EDQUOT from the OS, SQLITE_FULL from the index.
/// Nothing is wrong with the run and the same write may succeed once space returns; the file
/// it was writing is left as it was (a temporary is deleted, an appended record cut off).
class StorageFullError : public StoreError {
 public:
  StorageFullError(const std::string& message, std::string path, std::string os_error)
      : StoreError(message), path_(std::move(path)), os_error_(std::move(os_error)) {}
  const std::string& path() const { return path_; }          ///< what could not be written
  const std::string& os_error() const { return os_error_; }  ///< strerror's text, or SQLite's

 private:
  std::string path_, os_error_;
};

/// A request the store refuses (malformed page token, limit out of range, malformed run id
/// or file name): the client's fault, HTTP 400.
class StoreArgumentError : public StoreError {
 public:
  using StoreError::StoreError;
};

struct ListQuery {
  std::optional<proto::RunState> state;
  std::map<std::string, std::string> labels;  ///< all must match (filtered in SQL)
  std::size_t limit = 100;                    ///< 1..kMaxListLimit
  std::string page_token;                     ///< from the previous page, empty for the first
};
inline constexpr std::size_t kMaxListLimit = 1000;

struct ListPage {
  std::vector<proto::Run> runs;  ///< in creation order
  std::string next_page_token;   ///< empty on the last page
};

/// What opening the store found and repaired, for the daemon's log.
struct RecoveryReport {
  bool index_recreated = false;         ///< index.sqlite was missing or unreadable
  std::size_t rows_inserted = 0;        ///< run directories the index lacked
  std::size_t rows_refreshed = 0;       ///< rows older than their run.json
  std::size_t rows_dropped = 0;         ///< rows whose directory was gone
  /// Removals a stop or crash interrupted, finished by this open: directories left in trash/
  /// (their deletion restarted in the background) and tombstoned run directories.
  std::size_t removals_completed = 0;
  std::size_t incomplete_removed = 0;   ///< empty directories of a create() cut short
  std::size_t temporaries_removed = 0;  ///< *.tmp files of interrupted writes
  std::vector<std::string> problems;    ///< left alone (unreadable run.json ...), naming paths
};

struct StoreOptions {
  /// Deletes a removed run's directory (in the background); tests inject a slow one.
  TrashRemover::RemoveTree remove_tree = TrashRemover::remove_tree;
  /// Test hook: called before each write of a run's files, run.json and records and of the
  /// space probe with the path; a non-zero errno (ENOSPC) fails that write as the OS would.
  std::function<int(const std::filesystem::path&)> inject_write_error;
};

class RunStore {
 public:
  /// Opens (creating if needed) the store at `root`, then reconciles the index with the run
  /// directories. Throws StoreError naming the path, also when another process has it open.
  explicit RunStore(const std::filesystem::path& root, StoreOptions options = {});
  ~RunStore();
  RunStore(const RunStore&) = delete;
  RunStore& operator=(const RunStore&) = delete;

  /// Stores a new run (its metadata.id must be unique and well formed; an empty create_time
  /// is set to now). When metadata.request_id is not empty and a run with that request id
  /// exists, returns that run and false instead. Returns the stored run and true otherwise.
  std::pair<proto::Run, bool> create(const proto::Run& run);
  std::optional<proto::Run> get(const std::string& id) const;
  /// Throws StoreArgumentError for a malformed page token or a limit out of range.
  ListPage list(const ListQuery& query) const;
  /// Replaces the stored resource (run.json and its index row: state, labels, document; the
  /// row keeps its request id). Throws StoreError if unknown.
  void update(const proto::Run& run);
  /// Removes the run at once (false when unknown): its directory is renamed into trash/ (the
  /// decision: from then on the run is gone, also for the next open), its row deleted, and
  /// the directory deleted in the background. Needs no free space: a row that cannot be
  /// deleted (SQLITE_FULL) is hidden until a later write deletes it, or the next open drops it.
  bool remove(const std::string& id);
  /// Removed directories not yet deleted (queued or being deleted).
  std::size_t pending_removals() const { return remover_.pending(); }
  /// Writes and deletes a small file in the data root: throws StorageFullError while the disk
  /// has no room for it. Also retries the row deletions that SQLITE_FULL refused.
  void probe_space();
  /// Every stored run in creation order, for recovery at start-up.
  std::vector<proto::Run> all() const;

  /// <root>/runs/<id>; throws StoreArgumentError for a malformed id.
  std::filesystem::path directory(const std::string& id) const;
  /// Appends one line (a JSON object) to control.log and fsyncs it. A torn last line left by
  /// a crash is cut off first. Throws StoreError when the run's directory does not exist.
  void append_control(const std::string& id, const nlohmann::json& record);
  /// The records of control.log in order; a torn last line is ignored. Empty when there is
  /// no log. Throws StoreError naming the file and line for a corrupt line before the last.
  std::vector<nlohmann::json> control_log(const std::string& id) const;
  /// Removes control.log (a run that starts again from step 0); nothing when there is none.
  void clear_control(const std::string& id);
  /// The same for log.jsonl, the run's log messages (what log/v1 streamed), so that they can
  /// be read after the fact.
  void append_log(const std::string& id, const nlohmann::json& record);
  std::vector<nlohmann::json> log(const std::string& id) const;
  /// Atomic write of <run dir>/<name>: a plain file name, not run.json, control.log or
  /// log.jsonl, not starting with '.' nor ending with ".tmp". The run's directory must exist.
  void write_file(const std::string& id, const std::string& name, const std::string& content);
  /// nullopt when the file does not exist.
  std::optional<std::string> read_file(const std::string& id, const std::string& name) const;

  /// Stores the run's time series as typed rows (the index's samples table, one SQL column
  /// per column of timeseries.csv), replacing any stored before, in one transaction. The
  /// engine stores a run's series when its worker lets it go, so that a run at rest is served
  /// from here and the daemon never parses its own CSV. With `replace` false a series stored
  /// already is kept (returns false): a series recovered from a run's file never overwrites
  /// the one its worker stored meanwhile. Throws StoreError for an unknown run.
  bool put_series(const std::string& id, const std::vector<proto::SeriesRow>& rows,
                  bool replace = true);
  /// The stored rows from `since_step` on, oldest first; nullopt when the index holds no
  /// series of the run (never stored, cleared, a run of an older build, an index rebuilt).
  std::optional<std::vector<proto::SeriesRow>> series(const std::string& id,
                                                      std::uint64_t since_step = 0) const;
  /// Forgets the stored series (a run a worker takes up again: its series changes).
  void clear_series(const std::string& id);

  /// A fresh, unused run id: "r-" + 12 lowercase hex digits.
  std::string new_id() const;

  const std::filesystem::path& root() const { return root_; }
  const RecoveryReport& recovery() const { return recovery_; }

 private:
  void open_index();
  void create_samples_tables();  // run_store_samples.cc
  void delete_series_locked(const std::string& id);
  void rebuild_index_locked();
  bool id_in_use_locked(const std::string& id) const;
  std::optional<proto::Run> get_locked(const std::string& id) const;
  void finish_removal_locked(const std::string& id);
  /// Deletes the rows of removed runs that a full index refused (removed_rows_).
  void delete_removed_rows_locked();
  /// Throws as the OS would when options_.inject_write_error says so.
  void injected_failure(const std::filesystem::path& path) const;
  /// One JSON line appended to <run dir>/<file> and fsync'ed; `what` names it in errors.
  void append_record(const std::string& id, const char* file, const char* what,
                     const nlohmann::json& record);
  std::vector<nlohmann::json> records(const std::string& id, const char* file,
                                      const char* what) const;

  std::filesystem::path root_;
  StoreOptions options_;
  int lock_fd_ = -1;
  sqlite3* db_ = nullptr;
  RecoveryReport recovery_;
  mutable std::mutex mutex_;
  std::set<std::string> removed_rows_;  // removed runs whose row could not be deleted yet
  TrashRemover remover_;                // last: stops first, before the index closes
};

/// Writes `content` to `path` durably: temporary file in the same directory, fsync, rename,
/// fsync of the directory. Throws StoreError naming the path.
void write_file_durably(const std::filesystem::path& path, const std::string& content);

/// True for the ids the store accepts: 1 to 64 of [a-z0-9_-], starting with a letter or digit
/// (new_id() gives "r-" + 12 hex digits); no id can name a path outside its directory.
bool is_valid_run_id(const std::string& id);

}  // namespace shearcell::server
