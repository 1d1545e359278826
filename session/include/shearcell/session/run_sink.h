// Where a run session keeps its files: a directory for `shearcell simulate` (DirectorySink),
// the daemon's run store (server/run_engine.cc), next a worker process. Files are replaced
// whole (a reader never sees half a file); the control history is appended a record at a
// time, so that a crash keeps every change that took effect.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace shearcell::session {

/// A sink could not read or write: the message names the file and why.
class SinkError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A write failed for lack of space (ENOSPC, EDQUOT, SQLITE_FULL): nothing is wrong with the
/// run, and the same write may succeed once space returns (the daemon retries it).
class SinkFullError : public SinkError {
 public:
  SinkFullError(const std::string& message, std::string path, std::string os_error)
      : SinkError(message), path_(std::move(path)), os_error_(std::move(os_error)) {}
  const std::string& path() const { return path_; }          ///< the file that could not be written
  const std::string& os_error() const { return os_error_; }  ///< strerror's text, or SQLite's
 private:
  std::string path_, os_error_;
};

class RunSink {
 public:
  virtual ~RunSink() = default;
  /// The file `name` (checkpoint.bin, timeseries.csv, summary.json, ...), or nullopt.
  virtual std::optional<std::string> read(const std::string& name) const = 0;
  /// Replaces `name` with `content` atomically. Throws SinkError.
  virtual void write(const std::string& name, const std::string& content) = 0;
  /// Appends one record (a JSON object) to the control history and makes it durable.
  virtual void append_control(const nlohmann::json& record) = 0;
  /// The control history's records, oldest first (empty for a new run).
  virtual std::vector<nlohmann::json> control_records() const = 0;
  /// Forgets the control history (a run that starts again from its first step).
  virtual void clear_control() = 0;
};

/// Files in one directory (created if missing); the control history is control.log there,
/// one JSON object per line (a torn last line, left by a crash, is ignored).
class DirectorySink : public RunSink {
 public:
  explicit DirectorySink(std::filesystem::path directory);  ///< throws SinkError
  std::optional<std::string> read(const std::string& name) const override;
  void write(const std::string& name, const std::string& content) override;
  void append_control(const nlohmann::json& record) override;
  std::vector<nlohmann::json> control_records() const override;
  void clear_control() override;
  const std::filesystem::path& directory() const { return directory_; }

 private:
  std::filesystem::path directory_;
};

/// Writes `content` to `path` atomically: a temporary file beside it, fsync, rename. Throws
/// SinkError naming the path.
void write_file_atomically(const std::filesystem::path& path, const std::string& content);

}  // namespace shearcell::session
