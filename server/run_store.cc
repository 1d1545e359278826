// The run store: files first, index second. Every change writes the run's files durably
// (write_file_durably) and only then its row, so the index never points at a file that may
// not exist; the reverse gap (a file without its row, a row older than its file) is closed by
// rebuild_index_locked() when the store is opened. The index holds a copy of each run.json so
// that get() and list() never touch the run directories.
//
// Index schema (version 2, meta.schema_version; a version-1 index gains the tables of the
// typed series, run_store_samples.cc, when opened):
//
//   CREATE TABLE meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
//   CREATE TABLE runs(
//     seq         INTEGER PRIMARY KEY AUTOINCREMENT,  -- creation order, the page token
//     id          TEXT UNIQUE NOT NULL,
//     request_id  TEXT UNIQUE,                        -- NULL when the client gave none
//     state       TEXT NOT NULL,                      -- "PENDING", "RUNNING", ...
//     create_time TEXT NOT NULL,                      -- RFC 3339
//     labels      TEXT NOT NULL,                      -- JSON object of strings
//     document    TEXT NOT NULL);                     -- the run JSON, as in run.json
//   CREATE INDEX runs_by_state ON runs(state, seq);
//
// list() filters in SQL: state with the index, labels with one json_each() EXISTS clause per
// pair. The SQL text only varies by how many such clauses there are; every value is bound.
//
// remove() renames the run directory into trash/ first: from then on the removal is decided
// (open() drops a row whose directory is gone, and restarts the deletion of what trash/
// holds), then deletes the row, and leaves the deletion of the directory's files to a
// background thread (TrashRemover). The rename needs no free space, so a full disk can still
// be cleared by deleting runs. Older builds wrote a tombstone .removing into the directory
// first; open() still finishes those.
//
// A rebuild from the directories alone (index.sqlite lost) orders the runs by create_time,
// then id: the original seq is not kept in the files.
#include "run_store.h"

#include "index_sql.h"

#include <dirent.h>
#include <fcntl.h>
#include <sqlite3.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <random>
#include <set>
#include <string_view>
#include <system_error>
#include <tuple>

namespace shearcell::server {
namespace fs = std::filesystem;

namespace {

using sql::exec;
using sql::IndexError;
using sql::row_document;
using sql::Statement;
using sql::throw_index;
using sql::Transaction;

// 2 added the typed series (samples, series_runs); a version-1 index is upgraded in place.
constexpr int kSchemaVersion = 2;
constexpr int kBusyTimeoutMs = 5000;
constexpr const char* kRunFile = "run.json";
constexpr const char* kControlFile = "control.log";
constexpr const char* kLogFile = "log.jsonl";
constexpr const char* kTombstone = ".removing";

// ---------------------------------------------------------------------------------------------
// POSIX helpers

bool is_no_space(int error) { return error == ENOSPC || error == EDQUOT; }

/// StorageFullError for lack of space (the write may succeed later), StoreError otherwise.
[[noreturn]] void throw_errno(const std::string& what, const fs::path& path, int error = errno) {
  const std::string message = what + " " + path.string() + ": " + std::strerror(error);
  if (is_no_space(error)) throw StorageFullError(message, path.string(), std::strerror(error));
  throw StoreError(message);
}

std::mt19937_64& thread_rng() {
  thread_local std::mt19937_64 rng = [] {
    std::random_device device;
    std::seed_seq seed{device(), device(), device(), device(), device(), device()};
    return std::mt19937_64(seed);
  }();
  return rng;
}

std::string random_hex(int digits) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::uint64_t bits = thread_rng()();
  std::string out(static_cast<std::size_t>(digits), '0');
  for (int i = digits - 1; i >= 0; --i) {
    out[static_cast<std::size_t>(i)] = kHex[bits & 0xf];
    bits >>= 4;
  }
  return out;
}

void fsync_directory(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) throw_errno("cannot open directory", dir);
  if (::fsync(fd) != 0) {
    const int error = errno;
    ::close(fd);
    throw_errno("cannot fsync directory", dir, error);
  }
  ::close(fd);
}

void write_all(int fd, std::string_view data, const fs::path& path) {
  std::size_t written = 0;
  while (written < data.size()) {
    const ssize_t n = ::write(fd, data.data() + written, data.size() - written);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw_errno("cannot write", path, n < 0 ? errno : EIO);
    written += static_cast<std::size_t>(n);
  }
}

/// All of open file `fd` (closed here); `path` names it in errors.
std::string read_and_close(int fd, const fs::path& path) {
  std::string content;
  char buffer[1 << 16];
  for (;;) {
    const ssize_t n = ::read(fd, buffer, sizeof buffer);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      const int error = errno;
      ::close(fd);
      throw_errno("cannot read", path, error);
    }
    if (n == 0) break;
    content.append(buffer, static_cast<std::size_t>(n));
  }
  ::close(fd);
  return content;
}

/// The file's bytes, nullopt when it does not exist.
std::optional<std::string> read_if_exists(const fs::path& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    if (errno == ENOENT) return std::nullopt;
    throw_errno("cannot open", path);
  }
  return read_and_close(fd, path);
}

/// mkdir, then fsync of the parent so that the new entry survives a crash.
void make_directory_durably(const fs::path& dir) {
  if (::mkdir(dir.c_str(), 0755) != 0) throw_errno("cannot create directory", dir);
  fsync_directory(dir.parent_path());
}

void ensure_directory(const fs::path& dir) {
  std::error_code ec;
  if (fs::is_directory(dir, ec)) return;
  fs::create_directories(dir, ec);
  if (ec) throw StoreError("cannot create directory " + dir.string() + ": " + ec.message());
  fsync_directory(dir.parent_path());
}

bool is_temporary_name(std::string_view name) {
  return name.size() > 4 && name.substr(name.size() - 4) == ".tmp";
}

/// A plain file name inside a run directory.
bool is_plain_name(const std::string& name) {
  return !name.empty() && name.size() <= 255 && name != "." && name != ".." &&
         name.find('/') == std::string::npos && name.find('\0') == std::string::npos;
}

using proto::utc_now_rfc3339;

std::string labels_json(const proto::Run& run) {
  return nlohmann::json(run.metadata.labels).dump();
}

/// The run as stored: the index document and the run.json text.
struct Encoded {
  nlohmann::json document;
  std::string row;
  std::string file;
};

Encoded encode(const proto::Run& run) {
  Encoded e;
  e.document = proto::run_to_json(run);
  try {
    e.row = e.document.dump();
    e.file = e.document.dump(2) + "\n";
  } catch (const nlohmann::json::exception& error) {
    throw StoreArgumentError("run " + run.metadata.id + ": cannot encode: " + error.what());
  }
  return e;
}

proto::Run decode(const std::string& text, const std::string& where) {
  try {
    return proto::run_from_json(nlohmann::json::parse(text));
  } catch (const std::exception& error) {
    throw StoreError(where + ": malformed run document: " + error.what());
  }
}

void insert_row(sqlite3* db, const proto::Run& run, const std::string& document,
                bool with_request_id) {
  Statement insert(db,
                   "INSERT INTO runs(id, request_id, state, create_time, labels, document) "
                   "VALUES(?1, ?2, ?3, ?4, ?5, ?6)");
  insert.bind(1, run.metadata.id);
  if (with_request_id && !run.metadata.request_id.empty())
    insert.bind(2, run.metadata.request_id);
  else
    insert.bind_null(2);
  insert.bind(3, proto::state_name(run.status.state))
      .bind(4, run.metadata.create_time)
      .bind(5, labels_json(run))
      .bind(6, document);
  insert.run();
}

void update_row(sqlite3* db, const proto::Run& run, const std::string& document) {
  Statement update(db, "UPDATE runs SET state = ?1, labels = ?2, document = ?3 WHERE id = ?4");
  update.bind(1, proto::state_name(run.status.state))
      .bind(2, labels_json(run))
      .bind(3, document)
      .bind(4, run.metadata.id);
  update.run();
}

/// The run's row and its typed series (run_store_samples.cc).
void delete_row(sqlite3* db, const std::string& id) {
  for (const char* sql : {"DELETE FROM samples WHERE run = ?1",
                          "DELETE FROM series_runs WHERE run = ?1", "DELETE FROM runs WHERE id = ?1"}) {
    Statement erase(db, sql);
    erase.bind(1, id).run();
  }
}

/// seq after which the page starts; throws StoreArgumentError for anything but the base-10
/// digits of a positive seq this store could have written.
std::int64_t parse_page_token(const std::string& token) {
  if (token.empty()) return 0;
  const bool digits =
      std::all_of(token.begin(), token.end(), [](char c) { return c >= '0' && c <= '9'; });
  if (!digits || token.size() > 18 || token[0] == '0')
    throw StoreArgumentError("malformed page token \"" + token.substr(0, 40) + "\"");
  return std::stoll(token);
}

}  // namespace

// -----------------------------------------------------------------------------------------------

bool is_valid_run_id(const std::string& id) {
  if (id.empty() || id.size() > 64) return false;
  auto alnum = [](char c) { return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9'); };
  if (!alnum(id[0])) return false;
  return std::all_of(id.begin(), id.end(),
                     [&](char c) { return alnum(c) || c == '-' || c == '_'; });
}

void write_file_durably(const fs::path& path, const std::string& content) {
  const fs::path dir = path.has_parent_path() ? path.parent_path() : fs::path(".");
  fs::path temporary;
  int fd = -1;
  for (int attempt = 0; fd < 0; ++attempt) {
    std::string name = path.string();  // "<path>.<8 hex>.tmp"
    name += '.';
    name += random_hex(8);
    name += ".tmp";
    temporary = name;
    fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
    if (fd < 0 && (errno != EEXIST || attempt > 100)) throw_errno("cannot create", temporary);
  }
  try {
    write_all(fd, content, temporary);
    if (::fsync(fd) != 0) throw_errno("cannot fsync", temporary);
    const int rc = ::close(fd);
    fd = -1;
    if (rc != 0) throw_errno("cannot close", temporary);
    if (::rename(temporary.c_str(), path.c_str()) != 0) throw_errno("cannot rename to", path);
  } catch (...) {
    if (fd >= 0) ::close(fd);
    ::unlink(temporary.c_str());
    throw;
  }
  fsync_directory(dir);
}

RunStore::RunStore(const fs::path& root, StoreOptions options)
    : options_(options), remover_(std::move(options.remove_tree)) {
  std::error_code ec;
  root_ = fs::absolute(root, ec);
  if (ec) throw StoreError("bad data root " + root.string() + ": " + ec.message());
  try {
    ensure_directory(root_);
    const fs::path lock_path = root_ / "LOCK";
    lock_fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (lock_fd_ < 0) throw_errno("cannot open", lock_path);
    if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
      if (errno == EWOULDBLOCK)
        throw StoreError("data root " + root_.string() + " is in use by another store");
      throw_errno("cannot lock", lock_path);
    }
    ensure_directory(root_ / "runs");
    ensure_directory(root_ / "trash");
    open_index();
    std::lock_guard lock(mutex_);
    rebuild_index_locked();
  } catch (...) {
    if (db_) sqlite3_close(db_);
    if (lock_fd_ >= 0) ::close(lock_fd_);
    throw;
  }
}

RunStore::~RunStore() {
  // The last connection to close checkpoints the WAL into index.sqlite and deletes it.
  if (db_) sqlite3_close(db_);
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

void RunStore::open_index() {
  const fs::path path = root_ / "index.sqlite";
  const fs::path sidecars[] = {fs::path(path.string() + "-wal"), fs::path(path.string() + "-shm")};
  std::error_code ec;
  if (!fs::exists(path, ec)) {
    // A WAL without its database would be replayed into the new, empty one.
    for (const auto& sidecar : sidecars) fs::remove(sidecar, ec);
    recovery_.index_recreated = true;
  }

  auto open_and_prepare = [&] {
    if (sqlite3_open_v2(path.c_str(), &db_,
                        SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                        nullptr) != SQLITE_OK) {
      if (!db_) throw StoreError("cannot open index " + path.string() + ": out of memory");
      throw_index(db_, "cannot open");
    }
    sqlite3_extended_result_codes(db_, 1);
    sqlite3_busy_timeout(db_, kBusyTimeoutMs);
    {
      Statement wal(db_, "PRAGMA journal_mode=WAL");
      if (!wal.step() || wal.text(0) != "wal")
        throw StoreError("index " + path.string() + ": cannot switch to WAL journal mode");
    }
    exec(db_, "PRAGMA synchronous=FULL");
    {
      Statement check(db_, "PRAGMA quick_check");
      if (!check.step() || check.text(0) != "ok")
        throw IndexError(SQLITE_CORRUPT, "index " + path.string() + ": quick_check failed");
    }
    Transaction transaction(db_);
    exec(db_, "CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL)");
    exec(db_,
         "CREATE TABLE IF NOT EXISTS runs("
         "seq INTEGER PRIMARY KEY AUTOINCREMENT, "
         "id TEXT UNIQUE NOT NULL, "
         "request_id TEXT UNIQUE, "
         "state TEXT NOT NULL, "
         "create_time TEXT NOT NULL, "
         "labels TEXT NOT NULL, "
         "document TEXT NOT NULL)");
    exec(db_, "CREATE INDEX IF NOT EXISTS runs_by_state ON runs(state, seq)");
    create_samples_tables();
    const auto version =
        row_document(db_, "SELECT value FROM meta WHERE key = ?1", "schema_version");
    if (version == "1") {
      Statement upgrade(db_, "UPDATE meta SET value = ?1 WHERE key = 'schema_version'");
      upgrade.bind(1, std::to_string(kSchemaVersion)).run();
    } else if (!version) {
      Statement insert(db_, "INSERT INTO meta(key, value) VALUES(?1, ?2)");
      insert.bind(1, std::string_view("schema_version"))
          .bind(2, std::to_string(kSchemaVersion))
          .run();
    } else if (*version != std::to_string(kSchemaVersion)) {
      throw StoreError("index " + path.string() + " has schema version " + *version +
                       ", this build reads version " + std::to_string(kSchemaVersion));
    }
    transaction.commit();
  };

  try {
    open_and_prepare();
  } catch (const IndexError& error) {
    const int primary = error.code() & 0xff;
    if (primary != SQLITE_CORRUPT && primary != SQLITE_NOTADB) throw;
    // The index is only a cache of the run directories: set the bad one aside, start anew.
    sqlite3_close(db_);
    db_ = nullptr;
    const std::string aside = path.string() + ".corrupt-" + random_hex(6);
    if (::rename(path.c_str(), aside.c_str()) != 0) throw_errno("cannot move aside", path);
    for (const auto& sidecar : sidecars) fs::remove(sidecar, ec);
    recovery_.index_recreated = true;
    recovery_.problems.push_back(std::string(error.what()) + "; moved to " + aside +
                                 " and rebuilt from the run directories");
    open_and_prepare();
  }
}

void RunStore::rebuild_index_locked() {
  const fs::path runs_dir = root_ / "runs";
  const fs::path trash_dir = root_ / "trash";
  std::error_code ec;

  fs::remove(root_ / ".space-probe", ec);  // left by a crash in probe_space()
  ec.clear();
  // Deletions that a stop or crash interrupted after the move to trash/: restarted in the
  // background, so that a large one does not hold up the start.
  for (const auto& entry : fs::directory_iterator(trash_dir, ec)) {
    remover_.enqueue(entry.path());
    ++recovery_.removals_completed;
  }
  if (ec) throw StoreError("cannot list " + trash_dir.string() + ": " + ec.message());

  std::map<std::string, std::string> rows;  // id -> document
  {
    Statement select(db_, "SELECT id, document FROM runs");
    while (select.step()) rows.emplace(select.text(0), select.text(1));
  }

  std::vector<fs::path> directories;
  for (const auto& entry : fs::directory_iterator(runs_dir, ec))
    directories.push_back(entry.path());
  if (ec) throw StoreError("cannot list " + runs_dir.string() + ": " + ec.message());

  Transaction transaction(db_);
  std::set<std::string> present;  // run directories that stay, readable or not
  std::vector<proto::Run> missing;
  std::map<std::string, std::string> missing_rows;
  for (const fs::path& dir : directories) {
    const std::string id = dir.filename().string();
    std::error_code status_ec;
    if (!fs::is_directory(fs::symlink_status(dir, status_ec)) || !is_valid_run_id(id)) {
      recovery_.problems.push_back(dir.string() + " is not a run directory; left alone");
      continue;
    }
    if (fs::exists(dir / kTombstone, status_ec)) {
      delete_row(db_, id);
      finish_removal_locked(id);
      ++recovery_.removals_completed;
      continue;
    }
    present.insert(id);
    for (const auto& file : fs::directory_iterator(dir, status_ec)) {
      const std::string name = file.path().filename().string();
      std::error_code file_ec;
      if (is_temporary_name(name) && fs::is_regular_file(file.symlink_status(file_ec))) {
        if (fs::remove(file.path(), file_ec)) ++recovery_.temporaries_removed;
      }
    }

    const fs::path run_file = dir / kRunFile;
    const auto row = rows.find(id);
    const std::optional<std::string> text = read_if_exists(run_file);
    if (!text) {
      if (row != rows.end()) {
        // Only a hand edit gets here (run.json is written before its row exists).
        try {
          write_file_durably(run_file, nlohmann::json::parse(row->second).dump(2) + "\n");
          recovery_.problems.push_back(run_file.string() + " was missing; restored from the index");
        } catch (const std::exception& error) {
          recovery_.problems.push_back(run_file.string() + " is missing: " + error.what());
        }
      } else if (fs::is_empty(dir, status_ec)) {
        // A create() cut short between mkdir and run.json.
        fs::remove(dir, status_ec);
        present.erase(id);
        ++recovery_.incomplete_removed;
      } else {
        recovery_.problems.push_back(dir.string() + " has no run.json; left alone");
      }
      continue;
    }
    proto::Run run;
    nlohmann::json document;
    try {
      document = nlohmann::json::parse(*text);
      run = proto::run_from_json(document);
    } catch (const std::exception& error) {
      recovery_.problems.push_back(run_file.string() + ": unreadable, left alone: " + error.what());
      continue;
    }
    if (run.metadata.id != id) {
      recovery_.problems.push_back(run_file.string() + ": metadata.id is \"" + run.metadata.id +
                                   "\", not the directory's name; left alone");
      continue;
    }
    if (row == rows.end()) {
      missing.push_back(std::move(run));
      missing_rows.emplace(id, document.dump());
      continue;
    }
    bool same = false;
    try {
      same = nlohmann::json::parse(row->second) == document;
    } catch (const nlohmann::json::exception&) {
    }
    if (!same) {
      // The file is written first: a crash in update() leaves the row one version behind.
      update_row(db_, run, document.dump());
      ++recovery_.rows_refreshed;
    }
  }

  std::sort(missing.begin(), missing.end(), [](const proto::Run& a, const proto::Run& b) {
    return std::tie(a.metadata.create_time, a.metadata.id) <
           std::tie(b.metadata.create_time, b.metadata.id);
  });
  for (const proto::Run& run : missing) {
    bool request_id_free = true;
    if (!run.metadata.request_id.empty()) {
      request_id_free =
          !row_document(db_, "SELECT id FROM runs WHERE request_id = ?1", run.metadata.request_id);
      if (!request_id_free)
        recovery_.problems.push_back("run " + run.metadata.id + ": request id \"" +
                                     run.metadata.request_id +
                                     "\" belongs to another run; indexed without it");
    }
    insert_row(db_, run, missing_rows.at(run.metadata.id), request_id_free);
    ++recovery_.rows_inserted;
  }

  for (const auto& [id, document] : rows) {
    if (present.count(id) || fs::exists(runs_dir / id, ec)) continue;
    delete_row(db_, id);
    ++recovery_.rows_dropped;
  }
  transaction.commit();
  if (recovery_.incomplete_removed > 0) fsync_directory(runs_dir);
}

void RunStore::finish_removal_locked(const std::string& id) {
  const fs::path dir = root_ / "runs" / id;
  const fs::path trash = root_ / "trash" / (id + "." + random_hex(8));
  if (::rename(dir.c_str(), trash.c_str()) != 0) {
    if (errno == ENOENT) return;
    throw_errno("cannot move to trash", dir);
  }
  // The removal is decided and the directory out of runs/: what is left is garbage in
  // trash/, deleted in the background (and by the next open() if that is cut short).
  remover_.enqueue(trash);
  try {
    fsync_directory(root_ / "runs");
    fsync_directory(root_ / "trash");
  } catch (const StoreError&) {
    // The rename is done and visible; only its survival of a power cut is less sure.
  }
}

void RunStore::delete_removed_rows_locked() {
  for (auto it = removed_rows_.begin(); it != removed_rows_.end();) {
    try {
      delete_row(db_, *it);
    } catch (const StoreError&) {
      return;  // still full: the next write tries again
    }
    it = removed_rows_.erase(it);
  }
}

void RunStore::injected_failure(const fs::path& path) const {
  if (!options_.inject_write_error) return;
  if (const int error = options_.inject_write_error(path)) throw_errno("cannot write", path, error);
}

bool RunStore::id_in_use_locked(const std::string& id) const {
  if (removed_rows_.count(id)) return true;
  if (row_document(db_, "SELECT id FROM runs WHERE id = ?1", id)) return true;
  std::error_code ec;
  return fs::exists(root_ / "runs" / id, ec) || ec;
}

std::optional<proto::Run> RunStore::get_locked(const std::string& id) const {
  if (!is_valid_run_id(id) || removed_rows_.count(id)) return std::nullopt;
  const auto document = row_document(db_, "SELECT document FROM runs WHERE id = ?1", id);
  if (!document) return std::nullopt;
  return decode(*document, "run " + id);
}

std::pair<proto::Run, bool> RunStore::create(const proto::Run& run) {
  const std::string& id = run.metadata.id;
  if (!is_valid_run_id(id)) throw StoreArgumentError("malformed run id \"" + id + "\"");
  proto::Run stored = run;
  if (stored.metadata.create_time.empty()) stored.metadata.create_time = utc_now_rfc3339();
  const Encoded encoded = encode(stored);

  std::lock_guard lock(mutex_);
  delete_removed_rows_locked();
  if (!run.metadata.request_id.empty()) {
    const auto existing = row_document(db_, "SELECT document FROM runs WHERE request_id = ?1",
                                       run.metadata.request_id);
    if (existing) return {decode(*existing, "run of request " + run.metadata.request_id), false};
  }
  if (id_in_use_locked(id)) throw StoreError("run " + id + " already exists");

  const fs::path dir = directory(id);
  injected_failure(dir / kRunFile);
  make_directory_durably(dir);
  try {
    write_file_durably(dir / kRunFile, encoded.file);
    insert_row(db_, stored, encoded.row, true);  // one statement: its own transaction
  } catch (...) {
    std::error_code ec;
    fs::remove_all(dir, ec);
    throw;
  }
  return {std::move(stored), true};
}

std::optional<proto::Run> RunStore::get(const std::string& id) const {
  std::lock_guard lock(mutex_);
  return get_locked(id);
}

ListPage RunStore::list(const ListQuery& query) const {
  if (query.limit < 1 || query.limit > kMaxListLimit)
    throw StoreArgumentError("list limit must be in 1.." + std::to_string(kMaxListLimit) +
                             ", got " + std::to_string(query.limit));
  const std::int64_t after = parse_page_token(query.page_token);

  std::string sql = "SELECT seq, document FROM runs WHERE seq > ?";
  if (query.state) sql += " AND state = ?";
  for (std::size_t i = 0; i < query.labels.size(); ++i)
    sql +=
        " AND EXISTS (SELECT 1 FROM json_each(runs.labels) AS label"
        " WHERE label.key = ? AND label.type = 'text' AND label.value = ?)";
  sql += " ORDER BY seq LIMIT ?";

  std::lock_guard lock(mutex_);
  Statement select(db_, sql);
  int parameter = 1;
  select.bind(parameter++, after);
  if (query.state) select.bind(parameter++, proto::state_name(*query.state));
  for (const auto& [key, value] : query.labels) {
    select.bind(parameter++, key);
    select.bind(parameter++, value);
  }
  select.bind(parameter++, static_cast<std::int64_t>(query.limit) + 1);  // one more: last page?

  ListPage page;
  std::int64_t last_seq = 0;
  while (select.step()) {
    if (page.runs.size() == query.limit) {
      page.next_page_token = std::to_string(last_seq);
      break;
    }
    last_seq = select.integer(0);
    proto::Run run = decode(select.text(1), "index row " + std::to_string(last_seq));
    if (removed_rows_.count(run.metadata.id)) continue;  // removed; its row not yet deleted
    page.runs.push_back(std::move(run));
  }
  return page;
}

void RunStore::update(const proto::Run& run) {
  const std::string& id = run.metadata.id;
  const Encoded encoded = encode(run);
  std::lock_guard lock(mutex_);
  delete_removed_rows_locked();
  if (!is_valid_run_id(id) || removed_rows_.count(id) ||
      !row_document(db_, "SELECT id FROM runs WHERE id = ?1", id))
    throw StoreError("unknown run " + id);
  injected_failure(directory(id) / kRunFile);
  write_file_durably(directory(id) / kRunFile, encoded.file);
  update_row(db_, run, encoded.row);
}

bool RunStore::remove(const std::string& id) {
  std::lock_guard lock(mutex_);
  if (!is_valid_run_id(id) || removed_rows_.count(id) ||
      !row_document(db_, "SELECT id FROM runs WHERE id = ?1", id))
    return false;
  // The rename decides the removal: a crash after it leaves a row without its directory,
  // which the next open() drops, and the directory in trash/, which it deletes.
  finish_removal_locked(id);
  removed_rows_.insert(id);
  delete_removed_rows_locked();
  return true;
}

void RunStore::probe_space() {
  {
    std::lock_guard lock(mutex_);
    delete_removed_rows_locked();
  }
  const fs::path probe = root_ / ".space-probe";
  injected_failure(probe);
  write_file_durably(probe, std::string(4096, '\0'));
  ::unlink(probe.c_str());
}

std::vector<proto::Run> RunStore::all() const {
  std::lock_guard lock(mutex_);
  std::vector<proto::Run> runs;
  Statement select(db_, "SELECT id, document FROM runs ORDER BY seq");
  while (select.step()) {
    if (removed_rows_.count(select.text(0))) continue;
    runs.push_back(decode(select.text(1), "run " + select.text(0)));
  }
  return runs;
}

fs::path RunStore::directory(const std::string& id) const {
  if (!is_valid_run_id(id)) throw StoreArgumentError("malformed run id \"" + id + "\"");
  return root_ / "runs" / id;
}

void RunStore::append_control(const std::string& id, const nlohmann::json& record) {
  append_record(id, kControlFile, "control", record);
}

void RunStore::clear_control(const std::string& id) {
  const std::filesystem::path path = directory(id) / kControlFile;
  std::error_code ec;
  std::filesystem::remove(path, ec);
  if (ec) throw StoreError("cannot remove " + path.string() + ": " + ec.message());
}

void RunStore::append_log(const std::string& id, const nlohmann::json& record) {
  append_record(id, kLogFile, "log", record);
}

std::vector<nlohmann::json> RunStore::control_log(const std::string& id) const {
  return records(id, kControlFile, "control");
}

std::vector<nlohmann::json> RunStore::log(const std::string& id) const {
  return records(id, kLogFile, "log");
}

void RunStore::append_record(const std::string& id, const char* file, const char* what,
                             const nlohmann::json& record) {
  if (!record.is_object())
    throw StoreArgumentError("run " + id + ": a " + what + " record must be a JSON object");
  std::string line;
  try {
    line = record.dump() + "\n";
  } catch (const nlohmann::json::exception& error) {
    throw StoreArgumentError("run " + id + ": cannot encode " + what + " record: " + error.what());
  }
  const fs::path dir = directory(id);
  const fs::path path = dir / file;

  std::lock_guard lock(mutex_);
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw StoreError("unknown run " + id + ": no " + dir.string());
  injected_failure(path);
  const bool existed = fs::exists(path, ec);
  const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) throw_errno("cannot open", path);
  try {
    struct stat info {};
    if (::fstat(fd, &info) != 0) throw_errno("cannot stat", path);
    // A torn last line (no newline: a crash mid-write) was never acknowledged: cut it off,
    // or the next record would be glued to it.
    if (info.st_size > 0) {
      char last = '\n';
      if (::pread(fd, &last, 1, info.st_size - 1) != 1) throw_errno("cannot read", path);
      if (last != '\n') {
        off_t keep = 0;  // just after the last newline
        char buffer[4096];
        for (off_t end = info.st_size - 1; end > 0;) {
          const off_t start = std::max<off_t>(0, end - static_cast<off_t>(sizeof buffer));
          const ssize_t n = ::pread(fd, buffer, static_cast<std::size_t>(end - start), start);
          if (n != end - start) throw_errno("cannot read", path, n < 0 ? errno : EIO);
          const void* newline = ::memrchr(buffer, '\n', static_cast<std::size_t>(n));
          if (newline) {
            keep = start + (static_cast<const char*>(newline) - buffer) + 1;
            break;
          }
          end = start;
        }
        if (::ftruncate(fd, keep) != 0) throw_errno("cannot truncate", path);
      }
    }
    // A write or fsync that fails (a full disk) may leave part of the line, or all of it
    // unacknowledged: cut the file back to its last good record, so that a retry neither
    // glues to a torn line nor repeats a record.
    struct stat before {};
    if (::fstat(fd, &before) != 0) throw_errno("cannot stat", path);
    try {
      write_all(fd, line, path);
      if (::fsync(fd) != 0) throw_errno("cannot fsync", path);
    } catch (...) {
      if (::ftruncate(fd, before.st_size) == 0) ::fsync(fd);
      throw;
    }
  } catch (...) {
    ::close(fd);
    throw;
  }
  if (::close(fd) != 0) throw_errno("cannot close", path);
  if (!existed) fsync_directory(dir);
}

std::vector<nlohmann::json> RunStore::records(const std::string& id, const char* file,
                                              const char* what) const {
  const fs::path path = directory(id) / file;
  std::optional<std::string> text;
  {
    std::lock_guard lock(mutex_);
    text = read_if_exists(path);
  }
  std::vector<nlohmann::json> records;
  if (!text) return records;
  std::size_t begin = 0, line_number = 0;
  for (;;) {
    const std::size_t newline = text->find('\n', begin);
    if (newline == std::string::npos) break;  // a torn last line, or none
    ++line_number;
    const std::string_view line(text->data() + begin, newline - begin);
    begin = newline + 1;
    if (line.empty()) continue;
    nlohmann::json record = nlohmann::json::parse(line, nullptr, false);
    if (record.is_discarded() || !record.is_object())
      throw StoreError(path.string() + ":" + std::to_string(line_number) + ": corrupt " + what +
                       " record");
    records.push_back(std::move(record));
  }
  return records;
}

void RunStore::write_file(const std::string& id, const std::string& name,
                          const std::string& content) {
  if (!is_plain_name(name) || name[0] == '.' || is_temporary_name(name) || name == kRunFile ||
      name == kControlFile || name == kLogFile)
    throw StoreArgumentError("run " + id + ": \"" + name + "\" is not a file name it may write");
  const fs::path dir = directory(id);
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw StoreError("unknown run " + id + ": no " + dir.string());
  injected_failure(dir / name);
  write_file_durably(dir / name, content);
}

std::optional<std::string> RunStore::read_file(const std::string& id,
                                               const std::string& name) const {
  if (!is_plain_name(name) || name[0] == '.')
    throw StoreArgumentError("run " + id + ": \"" + name + "\" is not a file name it may read");
  // What is served must be a regular file inside the run's own directory: neither the
  // directory nor the file may be a symbolic link (one planted there could point anywhere).
  const fs::path dir = directory(id);
  const int dir_fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
  if (dir_fd < 0) {
    if (errno == ENOENT) return std::nullopt;
    throw_errno("cannot open (a run directory must not be a symbolic link)", dir);
  }
  const int fd = ::openat(dir_fd, name.c_str(), O_RDONLY | O_NOFOLLOW | O_CLOEXEC | O_NONBLOCK);
  const int open_error = errno;
  ::close(dir_fd);
  if (fd < 0) {
    if (open_error == ENOENT) return std::nullopt;
    if (open_error == ELOOP)
      throw StoreArgumentError("run " + id + ": " + name +
                               " is a symbolic link; only regular files are served");
    throw_errno("cannot open", dir / name, open_error);
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    throw StoreArgumentError("run " + id + ": " + name + " is not a regular file");
  }
  return read_and_close(fd, dir / name);
}

std::string RunStore::new_id() const {
  std::lock_guard lock(mutex_);
  for (;;) {
    std::string id = "r-" + random_hex(12);
    if (!id_in_use_locked(id)) return id;
  }
}

}  // namespace shearcell::server
