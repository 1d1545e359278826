// The run store's typed time series (RunStore::put_series, series, clear_series): every
// sample of a run as one row of the index table `samples`, with one SQL column per column of
// timeseries.csv's table (proto::series_columns(): counts INTEGER, words TEXT, numbers untyped),
// so that the daemon serves a stored run's observables without parsing its own CSV.
// Numbers are stored bit for bit (columns without a declared type; NaN as NULL).
//
//   CREATE TABLE series_runs(run TEXT PRIMARY KEY, rows INTEGER NOT NULL);  -- stored series
//   CREATE TABLE samples(run TEXT NOT NULL, "step" INTEGER, "time", ...,
//                        PRIMARY KEY(run, "step")) WITHOUT ROWID;
//
// The column names come from the column table (code, never input). A column the table gained
// since the index was made is added with ALTER TABLE (NULL, read as NaN, in older rows); one it
// lost stays in the table, unread.
#include <set>

#include "index_sql.h"
#include "run_store.h"
#include "shearcell/proto/columns.h"

namespace shearcell::server {

namespace {

using proto::CellFormat;

const char* sql_type(CellFormat format) {
  switch (format) {
    case CellFormat::count:
      return "INTEGER";
    case CellFormat::word:
      return "TEXT";
    default:
      // No declared type (BLOB affinity): a double keeps its 8 bytes. REAL affinity would
      // store an integral value as an integer and give -0.0 back as 0.0.
      return "";
  }
}

std::string quoted(const char* name) { return std::string("\"") + name + "\""; }

/// The table's columns, quoted, comma-separated, from `first` on (0: all).
std::string column_list(std::size_t first = 0) {
  std::string out;
  const auto& table = proto::series_columns();
  for (std::size_t i = first; i < table.size(); ++i) {
    if (!out.empty()) out += ", ";
    out += quoted(table[i].name);
  }
  return out;
}

}  // namespace

void RunStore::create_samples_tables() {
  sql::exec(db_, "CREATE TABLE IF NOT EXISTS series_runs(run TEXT PRIMARY KEY, rows INTEGER NOT NULL)");
  const auto& table = proto::series_columns();
  std::string create = "CREATE TABLE IF NOT EXISTS samples(run TEXT NOT NULL";
  for (const auto& c : table) create += std::string(", ") + quoted(c.name) + " " + sql_type(c.format);
  create += ", PRIMARY KEY(run, \"step\")) WITHOUT ROWID";
  sql::exec(db_, create.c_str());
  std::set<std::string> present;
  {
    sql::Statement info(db_, "SELECT name FROM pragma_table_info('samples')");
    while (info.step()) present.insert(info.text(0));
  }
  for (const auto& c : table)
    if (!present.count(c.name)) {
      const std::string add =
          "ALTER TABLE samples ADD COLUMN " + quoted(c.name) + " " + sql_type(c.format);
      sql::exec(db_, add.c_str());
    }
}

void RunStore::delete_series_locked(const std::string& id) {
  sql::Statement rows(db_, "DELETE FROM samples WHERE run = ?1");
  rows.bind(1, id).run();
  sql::Statement marker(db_, "DELETE FROM series_runs WHERE run = ?1");
  marker.bind(1, id).run();
}

bool RunStore::put_series(const std::string& id, const std::vector<proto::SeriesRow>& rows,
                          bool replace) {
  const auto& table = proto::series_columns();
  std::string insert = "INSERT OR REPLACE INTO samples(run, " + column_list() + ") VALUES(?1";
  for (std::size_t i = 0; i < table.size(); ++i) insert += ", ?" + std::to_string(i + 2);
  insert += ")";

  std::lock_guard lock(mutex_);
  if (!is_valid_run_id(id) || removed_rows_.count(id) ||
      !sql::row_document(db_, "SELECT id FROM runs WHERE id = ?1", id))
    throw StoreError("unknown run " + id);
  sql::Transaction transaction(db_);
  if (!replace && sql::row_document(db_, "SELECT run FROM series_runs WHERE run = ?1", id))
    return false;
  delete_series_locked(id);
  sql::Statement put(db_, insert);
  for (const proto::SeriesRow& row : rows) {
    put.reset();
    put.bind(1, id);
    for (std::size_t i = 0; i < table.size(); ++i) {
      const int parameter = static_cast<int>(i + 2);
      const proto::Cell cell = table[i].get(row);
      switch (table[i].format) {
        case CellFormat::count:
          put.bind(parameter, static_cast<std::int64_t>(cell.number));
          break;
        case CellFormat::word:
          put.bind(parameter, std::string_view(cell.word));
          break;
        default:
          put.bind(parameter, cell.number);
      }
    }
    put.run();
  }
  sql::Statement marker(db_, "INSERT INTO series_runs(run, rows) VALUES(?1, ?2)");
  marker.bind(1, id).bind(2, static_cast<std::int64_t>(rows.size())).run();
  transaction.commit();
  return true;
}

std::optional<std::vector<proto::SeriesRow>> RunStore::series(const std::string& id,
                                                              std::uint64_t since_step) const {
  const auto& table = proto::series_columns();
  std::lock_guard lock(mutex_);
  if (!is_valid_run_id(id) || removed_rows_.count(id)) return std::nullopt;
  // The store's writes hold mutex_ too: the marker and the rows agree.
  if (!sql::row_document(db_, "SELECT run FROM series_runs WHERE run = ?1", id)) return std::nullopt;
  sql::Statement select(db_, "SELECT " + column_list() +
                                 " FROM samples WHERE run = ?1 AND \"step\" >= ?2 ORDER BY \"step\"");
  select.bind(1, id).bind(2, static_cast<std::int64_t>(since_step));
  std::vector<proto::SeriesRow> rows;
  while (select.step()) {
    proto::SeriesRow row;
    for (std::size_t i = 0; i < table.size(); ++i) {
      if (!table[i].set) continue;
      const int column = static_cast<int>(i);
      proto::Cell cell;
      if (table[i].format == CellFormat::word)
        cell.word = select.text(column);
      else if (table[i].format == CellFormat::count)
        cell.number = static_cast<double>(select.integer(column));
      else
        cell.number = select.real(column);
      table[i].set(row, cell);
    }
    rows.push_back(std::move(row));
  }
  return rows;
}

void RunStore::clear_series(const std::string& id) {
  std::lock_guard lock(mutex_);
  if (!is_valid_run_id(id)) return;
  sql::Transaction transaction(db_);
  delete_series_locked(id);
  transaction.commit();
}

}  // namespace shearcell::server
