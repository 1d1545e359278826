#include "access.h"

#include <sys/stat.h>

#include <fstream>
#include <set>
#include <sstream>
#include <stdexcept>

namespace shearcell::server {

namespace {

constexpr std::size_t kMinTokenLength = 16;  // shorter ones can be guessed
constexpr auto kCheckEvery = std::chrono::seconds(1);

}  // namespace

std::string_view scope_name(Scope scope) {
  switch (scope) {
    case Scope::read:
      return "read";
    case Scope::control:
      return "control";
    case Scope::admin:
      return "admin";
  }
  return "?";
}

std::optional<Scope> parse_scope(std::string_view name) {
  for (const Scope s : {Scope::read, Scope::control, Scope::admin})
    if (scope_name(s) == name) return s;
  return std::nullopt;
}

bool constant_time_equal(std::string_view a, std::string_view b) {
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  const std::size_t n = std::max(a.size(), b.size());
  for (std::size_t i = 0; i < n; ++i) {
    const unsigned char x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0;
    const unsigned char y = i < b.size() ? static_cast<unsigned char>(b[i]) : 0;
    diff |= static_cast<unsigned char>(x ^ y);
  }
  return diff == 0;
}

AccessList::AccessList(std::string admin_token, std::filesystem::path tokens_file)
    : admin_token_(std::move(admin_token)), tokens_file_(std::move(tokens_file)) {
  if (!tokens_file_.empty()) {
    std::error_code ec;
    file_time_ = std::filesystem::last_write_time(tokens_file_, ec);
    entries_ = read_file(tokens_file_);
    next_check_ = std::chrono::steady_clock::now() + kCheckEvery;
  }
}

std::vector<AccessList::Entry> AccessList::read_file(const std::filesystem::path& path) {
  const std::string where = "tokens file " + path.string();
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) throw std::runtime_error(where + ": cannot be read");
  if (st.st_mode & S_IROTH) {
    std::ostringstream mode;
    mode << std::oct << (st.st_mode & 0777);
    throw std::runtime_error(where + ": readable by every user (mode " + mode.str() +
                             "): it holds secrets; chmod o-r it");
  }
  std::ifstream in(path);
  if (!in) throw std::runtime_error(where + ": cannot be opened");
  std::vector<Entry> entries;
  std::set<std::string> seen;
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    if (const auto hash = line.find('#'); hash != std::string::npos) line.erase(hash);
    std::istringstream fields(line);
    std::string scope, token, name;
    if (!(fields >> scope)) continue;  // blank or comment
    const std::string at = where + ":" + std::to_string(number) + ": ";
    const auto parsed = parse_scope(scope);
    if (!parsed)
      throw std::runtime_error(at + "unknown scope \"" + scope +
                               "\"; expected read, control or admin");
    if (!(fields >> token)) throw std::runtime_error(at + "a token must follow the scope");
    if (token.size() < kMinTokenLength)
      throw std::runtime_error(at + "the token is " + std::to_string(token.size()) +
                               " characters long; at least " + std::to_string(kMinTokenLength) +
                               " (for example: openssl rand -hex 24)");
    std::getline(fields >> std::ws, name);
    if (!seen.insert(token).second) throw std::runtime_error(at + "this token is listed twice");
    entries.push_back({token, {*parsed, name}});
  }
  if (in.bad()) throw std::runtime_error(where + ": read error");
  return entries;
}

void AccessList::on_problem(std::function<void(const std::string&)> report) {
  report_ = std::move(report);
}

void AccessList::reload_if_changed() const {
  if (tokens_file_.empty()) return;
  const auto now = std::chrono::steady_clock::now();
  {
    std::shared_lock lock(mutex_);
    if (now < next_check_) return;
  }
  std::unique_lock lock(mutex_);
  if (now < next_check_) return;
  next_check_ = now + kCheckEvery;
  std::error_code ec;
  const auto time = std::filesystem::last_write_time(tokens_file_, ec);
  if (!ec && time == file_time_) return;
  try {
    entries_ = read_file(tokens_file_);
    file_time_ = time;
    if (report_) report_("tokens file " + tokens_file_.string() + " reloaded: " +
                         std::to_string(entries_.size()) + " tokens");
  } catch (const std::exception& e) {
    file_time_ = time;  // reported once per change, not every second
    if (report_) report_(std::string(e.what()) + "; keeping the tokens read before");
  }
}

bool AccessList::open() const { return admin_token_.empty() && tokens_file_.empty(); }

std::optional<Principal> AccessList::anonymous() const {
  if (open()) return Principal{Scope::admin, ""};
  return std::nullopt;
}

std::optional<Principal> AccessList::find(std::string_view token) const {
  if (open()) return Principal{Scope::admin, ""};
  reload_if_changed();
  std::optional<Principal> found;
  // Every entry is compared, whatever matched first.
  if (!admin_token_.empty() && constant_time_equal(token, admin_token_))
    found = Principal{Scope::admin, "--token"};
  std::shared_lock lock(mutex_);
  for (const Entry& e : entries_)
    if (constant_time_equal(token, e.token) && !found) found = e.principal;
  return found;
}

}  // namespace shearcell::server
