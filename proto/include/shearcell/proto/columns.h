// One column table per record: each column's name, unit and value, in file order. The CSV
// files (timeseries.csv, profiles.csv, angular.csv), the daemon's observables pages and the
// profile/v1 message are all made from these tables, so a column is named, and its unit
// spelled, in one place. Units: d (mean diameter), m (mean mass), T (the time unit): OUTPUTS.md.
#pragma once

#include <cstdint>
#include <limits>
#include <stdexcept>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "shearcell/core/observables.h"
#include "shearcell/core/shear_run.h"

namespace shearcell::proto {

/// How a column's values are written: whole numbers, %.10g or %.8g (non-finite: "nan"), or a
/// word (an enumeration's name).
enum class CellFormat : std::uint8_t { count, digits10, digits8, word };

/// One value of a column: `number` for count and digit columns, `word` for words.
struct Cell {
  double number = 0;
  std::string word;
};

template <typename Row>
struct Column {
  const char* name;
  const char* unit;  ///< "" when dimensionless
  CellFormat format;
  Cell (*get)(const Row&);
  void (*set)(Row&, const Cell&);  ///< reads a row back (resume); nullptr where never read
};

template <typename Row>
using ColumnTable = std::vector<Column<Row>>;

/// One row of timeseries.csv: a sample as the file holds it.
struct SeriesRow {
  std::uint64_t step = 0;
  double time = 0;
  bool shearing = false;  ///< phase: shear (else compression)
  double strain = 0, height = 0, wall_pressure = 0, wall_shear_stress = 0, wall_velocity = 0;
  double kinetic_energy = 0;
  double solid_fraction = 0;
  std::uint64_t contacts = 0;
  double bulk_solid_fraction = 0, bulk_friction = 0, bulk_inertial_number = 0,
         coordination = 0;  ///< NaN before shear
  SteadyVerdict verdict = SteadyVerdict::unknown;
  // (Issue 18's flow threshold; last, so that older files read through their header.)
  double stress_ratio = 0;          ///< applied S/P under stress control, NaN otherwise
  double wall_inertial_number = 0;  ///< the Flowing/Jammed criterion's I_w, NaN while unknown
  FlowState flow = FlowState::unknown;
};
SeriesRow series_row(const RunSample& s);

/// One bin of angular.csv.
struct AngularRow {
  double phi = 0, rho = 0, zeta_n = 0, zeta_t = 0, xi_n = 0, xi_t = 0;
};
std::vector<AngularRow> angular_rows(const AngularDistribution& a);

const ColumnTable<SeriesRow>& series_columns();
const ColumnTable<ProfileRow>& profile_columns();
const ColumnTable<AngularRow>& angular_columns();

/// The columns of the daemon's observables page (GET /v1/runs/{id}/observables,
/// observables_reply/v1): step and time, then the keys of obs/v1, each a column of
/// series_columns() under its page name (strain: shear_strain, friction: bulk_friction, ...).
const ColumnTable<SeriesRow>& observable_columns();
/// The obs/v1 body of a shear sample: every observable column but step and time (which the
/// envelope carries), numbers null where not finite.
nlohmann::json obs_json(const SeriesRow& row);

/// "name[unit]" or "name".
template <typename Row>
std::string column_header(const Column<Row>& c) {
  return *c.unit ? std::string(c.name) + "[" + c.unit + "]" : std::string(c.name);
}
std::string cell_text(const Cell& cell, CellFormat format);
/// A number column's value as JSON (null where not finite), a word as a string.
nlohmann::json cell_json(const Cell& cell, CellFormat format);
/// The cell of `text` (a CSV field), or nullopt where it is not one of `format`.
std::optional<Cell> parse_cell(std::string_view text, CellFormat format);

template <typename Row>
std::string csv_header(const ColumnTable<Row>& table) {
  std::string out;
  for (const Column<Row>& c : table) {
    if (!out.empty()) out += ',';
    out += column_header(c);
  }
  return out + '\n';
}

template <typename Row>
std::string csv_line(const ColumnTable<Row>& table, const Row& row) {
  std::string out;
  for (const Column<Row>& c : table) {
    if (!out.empty()) out += ',';
    out += cell_text(c.get(row), c.format);
  }
  return out + '\n';
}

/// A whole file: the header, then a line per row.
template <typename Row, typename Rows>
std::string csv_text(const ColumnTable<Row>& table, const Rows& rows) {
  std::string out = csv_header(table);
  for (const Row& row : rows) out += csv_line(table, row);
  return out;
}

/// A row read back from a CSV line written by csv_line (without its newline); nullopt when
/// the line does not have the table's shape.
template <typename Row>
std::optional<Row> parse_csv_line(const ColumnTable<Row>& table, std::string_view line) {
  Row row;
  std::size_t start = 0;
  for (const Column<Row>& c : table) {
    if (start > line.size()) return std::nullopt;  // fewer fields than columns
    const std::size_t comma = line.find(',', start);
    const std::size_t end = comma == std::string_view::npos ? line.size() : comma;
    const auto cell = parse_cell(line.substr(start, end - start), c.format);
    if (!cell) return std::nullopt;
    if (c.set) c.set(row, *cell);
    start = comma == std::string_view::npos ? line.size() + 1 : comma + 1;
  }
  if (start != line.size() + 1) return std::nullopt;  // more fields than columns
  return row;
}

/// `rows` as JSON for a message between processes: {"columns": [names], "rows": [[cells]]},
/// a row's cells in the table's order as cell_json writes them (null where not finite).
template <typename Row, typename Rows>
nlohmann::json rows_json(const ColumnTable<Row>& table, const Rows& rows) {
  nlohmann::json names = nlohmann::json::array(), values = nlohmann::json::array();
  for (const Column<Row>& c : table) names.push_back(c.name);
  for (const Row& row : rows) {
    nlohmann::json cells = nlohmann::json::array();
    for (const Column<Row>& c : table) cells.push_back(cell_json(c.get(row), c.format));
    values.push_back(std::move(cells));
  }
  return {{"columns", std::move(names)}, {"rows", std::move(values)}};
}

/// The rows of rows_json's document, read by column name (a column the sender lacks keeps
/// the Row's default). Throws nlohmann::json::exception or std::invalid_argument, naming the
/// column, for a document of another shape.
template <typename Row>
std::vector<Row> rows_from_json(const ColumnTable<Row>& table, const nlohmann::json& document) {
  const nlohmann::json& names = document.at("columns");
  std::vector<const Column<Row>*> columns;
  for (const nlohmann::json& name : names) {
    const Column<Row>* found = nullptr;
    for (const Column<Row>& c : table)
      if (name.get<std::string>() == c.name) found = &c;
    columns.push_back(found);  // nullptr: a column this build does not know
  }
  std::vector<Row> out;
  for (const nlohmann::json& cells : document.at("rows")) {
    if (!cells.is_array() || cells.size() != columns.size())
      throw std::invalid_argument("a row of " + std::to_string(cells.size()) + " cells for " +
                                  std::to_string(columns.size()) + " columns");
    Row row;
    for (std::size_t i = 0; i < columns.size(); ++i) {
      const Column<Row>* c = columns[i];
      if (!c || !c->set) continue;
      Cell cell;
      if (c->format == CellFormat::word)
        cell.word = cells[i].get<std::string>();
      else if (cells[i].is_null())
        cell.number = std::numeric_limits<double>::quiet_NaN();
      else if (cells[i].is_number())
        cell.number = cells[i].get<double>();
      else
        throw std::invalid_argument(std::string("column ") + c->name + ": not a number");
      c->set(row, cell);
    }
    out.push_back(std::move(row));
  }
  return out;
}

/// The named columns of `rows` as JSON arrays ({name: [values]}), in the table's order.
template <typename Row>
nlohmann::json columns_json(const ColumnTable<Row>& table, const std::vector<Row>& rows) {
  nlohmann::json out = nlohmann::json::object();
  for (const Column<Row>& c : table) {
    nlohmann::json values = nlohmann::json::array();
    for (const Row& row : rows) values.push_back(cell_json(c.get(row), c.format));
    out[c.name] = std::move(values);
  }
  return out;
}

}  // namespace shearcell::proto
