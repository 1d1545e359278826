#include "index_sql.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <limits>

namespace shearcell::server::sql {

namespace {
bool is_no_space(int error) { return error == ENOSPC || error == EDQUOT; }
}  // namespace

void throw_index(sqlite3* db, const std::string& what) {
  const char* file = db ? sqlite3_db_filename(db, "main") : nullptr;
  const std::string path = file ? file : "?";
  const std::string reason = db ? sqlite3_errmsg(db) : "out of memory";
  const std::string message = "index " + path + ": " + what + ": " + reason;
  const int code = db ? sqlite3_extended_errcode(db) : SQLITE_ERROR;
  if ((code & 0xff) == SQLITE_FULL ||
      ((code & 0xff) == SQLITE_IOERR && is_no_space(sqlite3_system_errno(db))))
    throw StorageFullError(message, path,
                           (code & 0xff) == SQLITE_FULL ? reason
                                                        : std::strerror(sqlite3_system_errno(db)));
  throw IndexError(code, message);
}

Statement::Statement(sqlite3* db, const std::string& sql) : db_(db) {
  if (sqlite3_prepare_v2(db, sql.c_str(), static_cast<int>(sql.size()), &stmt_, nullptr) !=
      SQLITE_OK)
    throw_index(db, "cannot prepare \"" + sql + "\"");
}

Statement& Statement::bind(int index, std::string_view text) {
  check(sqlite3_bind_text(stmt_, index, text.data(), static_cast<int>(text.size()),
                          SQLITE_TRANSIENT));
  return *this;
}

Statement& Statement::bind(int index, std::int64_t value) {
  check(sqlite3_bind_int64(stmt_, index, value));
  return *this;
}

Statement& Statement::bind(int index, double value) {
  check(std::isnan(value) ? sqlite3_bind_null(stmt_, index)
                          : sqlite3_bind_double(stmt_, index, value));
  return *this;
}

Statement& Statement::bind_null(int index) {
  check(sqlite3_bind_null(stmt_, index));
  return *this;
}

bool Statement::step() {
  const int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  throw_index(db_, "cannot run \"" + std::string(sqlite3_sql(stmt_)) + "\"");
}

void Statement::reset() {
  sqlite3_reset(stmt_);
  sqlite3_clear_bindings(stmt_);
}

std::string Statement::text(int column) const {
  const auto* p = sqlite3_column_text(stmt_, column);
  return p ? std::string(reinterpret_cast<const char*>(p),
                         static_cast<std::size_t>(sqlite3_column_bytes(stmt_, column)))
           : std::string();
}

double Statement::real(int column) const {
  return is_null(column) ? std::numeric_limits<double>::quiet_NaN()
                         : sqlite3_column_double(stmt_, column);
}

void Statement::check(int rc) {
  if (rc != SQLITE_OK) throw_index(db_, "cannot bind a parameter");
}

void exec(sqlite3* db, const char* sql) {
  char* message = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &message) != SQLITE_OK) {
    sqlite3_free(message);
    throw_index(db, std::string("cannot run \"") + sql + "\"");
  }
}

std::optional<std::string> row_document(sqlite3* db, const char* sql, const std::string& key) {
  Statement select(db, sql);
  select.bind(1, key);
  if (!select.step()) return std::nullopt;
  return select.text(0);
}

}  // namespace shearcell::server::sql
