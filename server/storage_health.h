// Which writes are failing for lack of space right now, for /readyz and the log: each writer
// (a run's worker, or the API) reports its failure and clears it once a retry succeeds.
#pragma once

#include <chrono>
#include <map>
#include <mutex>
#include <optional>
#include <string>

namespace shearcell::server {

class StorageHealth {
 public:
  struct Failure {
    std::string path, os_error;
    std::chrono::steady_clock::time_point since;
  };
  /// `who` names the writer ("run r-...", "api"); a newer failure of the same writer replaces
  /// the older one but keeps its `since`.
  void report(const std::string& who, const std::string& path, const std::string& os_error);
  void clear(const std::string& who);
  std::optional<Failure> failure(const std::string& who) const;
  /// Empty while every write succeeds; else what fails, for people: "no space left: cannot
  /// write <path> (<os error>) for run r-... [and N more]".
  std::optional<std::string> problem() const;
  bool any() const;

 private:
  mutable std::mutex mutex_;
  std::map<std::string, Failure> failures_;
};

}  // namespace shearcell::server
