// The run store's SQLite helpers (run_store.cc, run_store_samples.cc): errors that name the
// index and tell a full disk from corruption, prepared statements whose values are only ever
// bound, and BEGIN IMMEDIATE transactions that roll back unless committed.
#pragma once

#include <sqlite3.h>

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "run_store.h"

namespace shearcell::server::sql {

/// An SQLite failure; code() tells corruption (the index is rebuilt) from other errors.
class IndexError : public StoreError {
 public:
  IndexError(int code, const std::string& message) : StoreError(message), code_(code) {}
  int code() const noexcept { return code_; }

 private:
  int code_;
};

/// StorageFullError for SQLITE_FULL or an I/O error caused by ENOSPC/EDQUOT (a WAL or journal
/// that cannot grow), IndexError otherwise; the message names the index file and `what`.
[[noreturn]] void throw_index(sqlite3* db, const std::string& what);

/// A prepared statement; values are only ever bound, never spliced into the SQL text.
class Statement {
 public:
  Statement(sqlite3* db, const std::string& sql);
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  Statement& bind(int index, std::string_view text);
  Statement& bind(int index, std::int64_t value);
  /// A double; SQLite stores NaN as NULL, which real() reads back as NaN.
  Statement& bind(int index, double value);
  Statement& bind_null(int index);
  /// True while there is a row.
  bool step();
  void run() {
    while (step()) {
    }
  }
  /// Makes the statement ready to be bound and run again (bindings cleared).
  void reset();
  std::string text(int column) const;
  std::int64_t integer(int column) const { return sqlite3_column_int64(stmt_, column); }
  /// The column as a double, NaN where it is NULL.
  double real(int column) const;
  bool is_null(int column) const { return sqlite3_column_type(stmt_, column) == SQLITE_NULL; }

 private:
  void check(int rc);
  sqlite3* db_;
  sqlite3_stmt* stmt_ = nullptr;
};

void exec(sqlite3* db, const char* sql);

/// The first column of the first row `sql` selects with ?1 = `key`, nullopt when none.
std::optional<std::string> row_document(sqlite3* db, const char* sql, const std::string& key);

/// BEGIN IMMEDIATE ... COMMIT; rolls back when left without commit().
class Transaction {
 public:
  explicit Transaction(sqlite3* db) : db_(db) { exec(db_, "BEGIN IMMEDIATE"); }
  ~Transaction() {
    if (!done_) sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
  }
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  void commit() {
    exec(db_, "COMMIT");
    done_ = true;
  }

 private:
  sqlite3* db_;
  bool done_ = false;
};

}  // namespace shearcell::server::sql
