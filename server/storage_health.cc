#include "storage_health.h"

namespace shearcell::server {

void StorageHealth::report(const std::string& who, const std::string& path,
                           const std::string& os_error) {
  std::lock_guard lock(mutex_);
  const auto now = std::chrono::steady_clock::now();
  auto [it, inserted] = failures_.try_emplace(who, Failure{path, os_error, now});
  if (!inserted) {
    it->second.path = path;
    it->second.os_error = os_error;
  }
}

void StorageHealth::clear(const std::string& who) {
  std::lock_guard lock(mutex_);
  failures_.erase(who);
}

std::optional<StorageHealth::Failure> StorageHealth::failure(const std::string& who) const {
  std::lock_guard lock(mutex_);
  const auto it = failures_.find(who);
  if (it == failures_.end()) return std::nullopt;
  return it->second;
}

std::optional<std::string> StorageHealth::problem() const {
  std::lock_guard lock(mutex_);
  if (failures_.empty()) return std::nullopt;
  const auto& [who, f] = *failures_.begin();
  std::string text = "no space left: cannot write " + f.path + " (" + f.os_error + ") for " + who;
  if (failures_.size() > 1) text += " and " + std::to_string(failures_.size() - 1) + " more";
  return text;
}

bool StorageHealth::any() const {
  std::lock_guard lock(mutex_);
  return !failures_.empty();
}

}  // namespace shearcell::server
