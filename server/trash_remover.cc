#include "trash_remover.h"

#include <chrono>
#include <exception>
#include <system_error>

namespace shearcell::server {

namespace {
// A file still being written into a directory as it was moved can make one pass fail
// (directory not empty); a few passes a little apart catch it.
constexpr int kAttempts = 5;
constexpr std::chrono::milliseconds kRetryDelay(500);
}  // namespace

void TrashRemover::remove_tree(const std::filesystem::path& directory) {
  std::filesystem::remove_all(directory);  // throws filesystem_error
}

TrashRemover::TrashRemover(RemoveTree remove)
    : remove_(remove ? std::move(remove) : RemoveTree(remove_tree)), thread_([this] { loop(); }) {}

TrashRemover::~TrashRemover() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

void TrashRemover::enqueue(std::filesystem::path directory) {
  {
    std::lock_guard lock(mutex_);
    queue_.push_back({std::move(directory), 0});
  }
  wake_.notify_all();
}

std::size_t TrashRemover::pending() const {
  std::lock_guard lock(mutex_);
  return queue_.size() + busy_;
}

std::vector<std::string> TrashRemover::failures() const {
  std::lock_guard lock(mutex_);
  return failures_;
}

void TrashRemover::loop() {
  std::unique_lock lock(mutex_);
  for (;;) {
    wake_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
    if (stopping_) return;
    Entry entry = std::move(queue_.front());
    queue_.pop_front();
    ++busy_;
    lock.unlock();
    std::string error;
    try {
      remove_(entry.directory);
    } catch (const std::exception& e) {
      error = e.what();
    }
    lock.lock();
    --busy_;
    if (error.empty()) continue;
    if (++entry.attempts >= kAttempts) {
      failures_.push_back("cannot delete " + entry.directory.string() + ": " + error);
      continue;
    }
    // Retried after the others, a little later (or at the next open() if stopping first).
    wake_.wait_for(lock, kRetryDelay, [&] { return stopping_; });
    if (stopping_) return;
    queue_.push_back(std::move(entry));
  }
}

}  // namespace shearcell::server
