// Who may do what: bearer tokens with scopes, shared by REST and ZeroMQ.
//
// Scopes nest: read (list, get, stream, fetch, metrics: what a lab dashboard needs) <
// control (submit, change setpoints, pause, resume, cancel) < admin (delete). Tokens come from
// --token (one admin token, as before scopes existed) and from --tokens-file, one token per
// line: "<scope> <token> [<name>]", '#' starts a comment. The file is read again when it
// changes (checked at most once a second), so that a token is added or revoked without a
// restart; a file that no longer reads keeps the tokens it had, and says why in the log.
// Tokens are compared in constant time against every entry, so the time taken tells nothing
// about which token, or how much of one, matched.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <string>
#include <string_view>
#include <vector>

namespace shearcell::server {

enum class Scope : std::uint8_t { read = 1, control = 2, admin = 3 };

std::string_view scope_name(Scope scope);
std::optional<Scope> parse_scope(std::string_view name);

/// A token that matched: its scope, and the name the file gave it (for logs; may be empty).
struct Principal {
  Scope scope = Scope::read;
  std::string name;
  bool may(Scope needed) const { return scope >= needed; }
};

/// Constant-time equality of two strings (the time depends on the lengths only).
bool constant_time_equal(std::string_view a, std::string_view b);

class AccessList {
 public:
  /// No tokens at all: every caller is admin (the daemon then serves loopback only).
  AccessList() = default;
  /// Throws std::runtime_error naming the file and line when the tokens file is unreadable
  /// or malformed (an unknown scope, a token shorter than 16 characters, a token twice), or
  /// readable by others than its owner's group.
  AccessList(std::string admin_token, std::filesystem::path tokens_file);

  /// True when no token is configured: nothing is checked.
  bool open() const;
  /// The principal of `token`, or nullopt when it is no configured token. Reloads the tokens
  /// file first when it changed.
  std::optional<Principal> find(std::string_view token) const;
  /// The principal for a request without a token: admin when open(), else nullopt.
  std::optional<Principal> anonymous() const;

  /// Where reload problems are reported (the daemon logs them); default: nowhere.
  void on_problem(std::function<void(const std::string&)> report);

 private:
  struct Entry {
    std::string token;
    Principal principal;
  };
  static std::vector<Entry> read_file(const std::filesystem::path& path);
  void reload_if_changed() const;

  std::string admin_token_;
  std::filesystem::path tokens_file_;
  mutable std::shared_mutex mutex_;
  mutable std::vector<Entry> entries_;  // from the file
  mutable std::filesystem::file_time_type file_time_{};
  mutable std::chrono::steady_clock::time_point next_check_{};
  std::function<void(const std::string&)> report_;
};

}  // namespace shearcell::server
