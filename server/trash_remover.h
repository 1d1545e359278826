// Deletes directories on a background thread, so that deleting a run answers at once however
// large its directory is (a 5e6-grain run's files took over 50 s to delete). The store first
// renames a run's directory into <root>/trash/ (atomic, needs no space): from then on the run
// is gone, and what is left is only this deletion, which the next open() restarts for whatever
// a stop or crash left in trash/.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <deque>
#include <filesystem>
#include <functional>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace shearcell::server {

class TrashRemover {
 public:
  /// Deletes one directory and everything in it; throws (std::filesystem_error or any
  /// std::exception) when it cannot. Tests inject a slow one.
  using RemoveTree = std::function<void(const std::filesystem::path&)>;
  /// std::filesystem::remove_all, throwing on failure.
  static void remove_tree(const std::filesystem::path& directory);

  explicit TrashRemover(RemoveTree remove = remove_tree);
  /// Stops once the directory being deleted is done; the queued ones stay in trash/ for the
  /// next open().
  ~TrashRemover();
  TrashRemover(const TrashRemover&) = delete;
  TrashRemover& operator=(const TrashRemover&) = delete;

  void enqueue(std::filesystem::path directory);
  /// Directories queued or being deleted.
  std::size_t pending() const;
  /// Deletions that failed after every retry, naming the path and why (the next open()
  /// tries again).
  std::vector<std::string> failures() const;

 private:
  void loop();

  const RemoveTree remove_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  struct Entry {
    std::filesystem::path directory;
    int attempts = 0;
  };
  std::deque<Entry> queue_;
  std::size_t busy_ = 0;
  bool stopping_ = false;
  std::vector<std::string> failures_;
  std::thread thread_;  // last: started once the rest exists
};

}  // namespace shearcell::server
