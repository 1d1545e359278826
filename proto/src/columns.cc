#include "shearcell/proto/columns.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <string_view>
#include <utility>

#include "shearcell/proto/run_outputs.h"

namespace shearcell::proto {

namespace {

Cell number(double v) { return {v, {}}; }
Cell word(std::string w) { return {0, std::move(w)}; }

FlowState flow_of(const std::string& name) {
  return name == "flowing" ? FlowState::flowing
         : name == "jammed" ? FlowState::jammed
                            : FlowState::unknown;
}

SteadyVerdict verdict_of(const std::string& name) {
  return name == "steady" ? SteadyVerdict::steady
         : name == "transient" ? SteadyVerdict::transient
                               : SteadyVerdict::unknown;
}

// A column reading and writing one double member.
#define SHEARCELL_NUMBER(Row, member)                                   \
  [](const Row& r) { return number(static_cast<double>(r.member)); }, \
      [](Row& r, const Cell& c) { r.member = static_cast<decltype(r.member)>(c.number); }

}  // namespace

SeriesRow series_row(const RunSample& s) {
  SeriesRow r;
  r.step = s.step;
  r.time = s.time;
  r.shearing = s.phase == Phase::shear;
  r.strain = s.strain;
  r.height = s.height;
  r.wall_pressure = s.wall_pressure;
  r.wall_shear_stress = s.wall_shear_stress;
  r.wall_velocity = s.wall_velocity;
  r.kinetic_energy = s.kinetic_energy;
  r.solid_fraction = s.solid_fraction;
  r.contacts = s.contacts;
  const double nan = std::nan("");
  const bool bulk = r.shearing && s.instant;
  r.bulk_solid_fraction = bulk ? s.instant->solid_fraction : nan;
  r.bulk_friction = bulk ? s.instant->friction : nan;
  r.bulk_inertial_number = bulk ? s.instant->inertial_number : nan;
  r.coordination = bulk ? s.instant->coordination : nan;
  r.verdict = r.shearing ? s.verdict : SteadyVerdict::unknown;
  r.stress_ratio = r.shearing ? s.stress_ratio : nan;
  r.wall_inertial_number = r.shearing ? s.wall_inertial_number : nan;
  r.flow = r.shearing ? s.flow : FlowState::unknown;
  return r;
}

std::vector<AngularRow> angular_rows(const AngularDistribution& a) {
  std::vector<AngularRow> rows(a.phi.size());
  for (std::size_t k = 0; k < rows.size(); ++k)
    rows[k] = {a.phi[k], a.rho[k], a.zeta_n[k], a.zeta_t[k], a.xi_n[k], a.xi_t[k]};
  return rows;
}

const ColumnTable<SeriesRow>& series_columns() {
  using F = CellFormat;
  static const ColumnTable<SeriesRow> table = {
      {"step", "", F::count, SHEARCELL_NUMBER(SeriesRow, step)},
      {"time", "T", F::digits10, SHEARCELL_NUMBER(SeriesRow, time)},
      {"phase", "", F::word,
       [](const SeriesRow& r) { return word(r.shearing ? "shear" : "compression"); },
       [](SeriesRow& r, const Cell& c) { r.shearing = c.word == "shear"; }},
      {"shear_strain", "", F::digits10, SHEARCELL_NUMBER(SeriesRow, strain)},
      {"height", "d", F::digits10, SHEARCELL_NUMBER(SeriesRow, height)},
      {"wall_pressure", "m/T^2", F::digits10, SHEARCELL_NUMBER(SeriesRow, wall_pressure)},
      {"wall_shear_stress", "m/T^2", F::digits10, SHEARCELL_NUMBER(SeriesRow, wall_shear_stress)},
      {"wall_velocity", "d/T", F::digits10, SHEARCELL_NUMBER(SeriesRow, wall_velocity)},
      {"kinetic_energy", "m*d^2/T^2", F::digits10, SHEARCELL_NUMBER(SeriesRow, kinetic_energy)},
      {"solid_fraction", "", F::digits10, SHEARCELL_NUMBER(SeriesRow, solid_fraction)},
      {"contacts", "", F::count, SHEARCELL_NUMBER(SeriesRow, contacts)},
      {"bulk_solid_fraction", "", F::digits8, SHEARCELL_NUMBER(SeriesRow, bulk_solid_fraction)},
      {"bulk_friction", "", F::digits8, SHEARCELL_NUMBER(SeriesRow, bulk_friction)},
      {"bulk_inertial_number", "", F::digits8, SHEARCELL_NUMBER(SeriesRow, bulk_inertial_number)},
      {"coordination", "", F::digits8, SHEARCELL_NUMBER(SeriesRow, coordination)},
      {"steady", "", F::word, [](const SeriesRow& r) { return word(verdict_name(r.verdict)); },
       [](SeriesRow& r, const Cell& c) { r.verdict = verdict_of(c.word); }},
      {"stress_ratio", "", F::digits10, SHEARCELL_NUMBER(SeriesRow, stress_ratio)},
      {"wall_inertial_number", "", F::digits8, SHEARCELL_NUMBER(SeriesRow, wall_inertial_number)},
      {"flow", "", F::word, [](const SeriesRow& r) { return word(flow_state_name(r.flow)); },
       [](SeriesRow& r, const Cell& c) { r.flow = flow_of(c.word); }},
  };
  return table;
}

const ColumnTable<ProfileRow>& profile_columns() {
  using F = CellFormat;
  static const ColumnTable<ProfileRow> table = {
      {"y", "d", F::digits8, SHEARCELL_NUMBER(ProfileRow, y)},
      {"solid_fraction", "", F::digits8, SHEARCELL_NUMBER(ProfileRow, solid_fraction)},
      {"velocity_x", "d/T", F::digits8, SHEARCELL_NUMBER(ProfileRow, velocity_x)},
      {"velocity_y", "d/T", F::digits8, SHEARCELL_NUMBER(ProfileRow, velocity_y)},
      {"shear_rate", "1/T", F::digits8, SHEARCELL_NUMBER(ProfileRow, shear_rate)},
      {"rotation", "1/T", F::digits8, SHEARCELL_NUMBER(ProfileRow, rotation)},
      {"velocity_fluctuation", "d/T", F::digits8,
       SHEARCELL_NUMBER(ProfileRow, velocity_fluctuation)},
      {"rotation_fluctuation", "1/T", F::digits8,
       SHEARCELL_NUMBER(ProfileRow, rotation_fluctuation)},
      {"contact_xx", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, contact_xx)},
      {"contact_xy", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, contact_xy)},
      {"contact_yx", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, contact_yx)},
      {"contact_yy", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, contact_yy)},
      {"kinetic_xx", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, kinetic_xx)},
      {"kinetic_xy", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, kinetic_xy)},
      {"kinetic_yy", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, kinetic_yy)},
      {"sigma_xx", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, sigma_xx)},
      {"sigma_yy", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, sigma_yy)},
      {"sigma_xy", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, sigma_xy)},
      {"pressure", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, pressure)},
      {"shear_stress", "m/T^2", F::digits8, SHEARCELL_NUMBER(ProfileRow, shear_stress)},
      {"inertial_number", "", F::digits8, SHEARCELL_NUMBER(ProfileRow, inertial_number)},
      {"friction", "", F::digits8, SHEARCELL_NUMBER(ProfileRow, friction)},
  };
  return table;
}

const ColumnTable<AngularRow>& angular_columns() {
  using F = CellFormat;
  static const ColumnTable<AngularRow> table = {
      {"phi", "rad", F::digits8, SHEARCELL_NUMBER(AngularRow, phi)},
      {"rho", "1/rad", F::digits8, SHEARCELL_NUMBER(AngularRow, rho)},
      {"zeta_n", "1/rad", F::digits8, SHEARCELL_NUMBER(AngularRow, zeta_n)},
      {"zeta_t", "1/rad", F::digits8, SHEARCELL_NUMBER(AngularRow, zeta_t)},
      {"xi_n", "", F::digits8, SHEARCELL_NUMBER(AngularRow, xi_n)},
      {"xi_t", "", F::digits8, SHEARCELL_NUMBER(AngularRow, xi_t)},
  };
  return table;
}

#undef SHEARCELL_NUMBER

const ColumnTable<SeriesRow>& observable_columns() {
  // Page name, then the series column it shows: the names obs/v1 has had since before the
  // series grew its bulk_ prefixes, and the stress control's columns under their own names.
  static constexpr std::pair<const char*, const char*> kPageNames[] = {
      {"step", "step"},
      {"time", "time"},
      {"strain", "shear_strain"},
      {"height", "height"},
      {"kinetic_energy", "kinetic_energy"},
      {"solid_fraction", "bulk_solid_fraction"},
      {"friction", "bulk_friction"},
      {"inertial_number", "bulk_inertial_number"},
      {"coordination", "coordination"},
      {"wall_pressure", "wall_pressure"},
      {"wall_shear_stress", "wall_shear_stress"},
      {"steady", "steady"},
      {"wall_velocity", "wall_velocity"},
      {"stress_ratio", "stress_ratio"},
      {"wall_inertial_number", "wall_inertial_number"},
      {"flow", "flow"},
  };
  static const ColumnTable<SeriesRow> table = [] {
    ColumnTable<SeriesRow> out;
    for (const auto& [page_name, series_name] : kPageNames) {
      for (const Column<SeriesRow>& c : series_columns()) {
        if (std::string_view(c.name) != series_name) continue;
        Column<SeriesRow> column = c;
        column.name = page_name;
        out.push_back(column);
      }
    }
    return out;
  }();
  return table;
}

nlohmann::json obs_json(const SeriesRow& row) {
  nlohmann::json body = nlohmann::json::object();
  for (const Column<SeriesRow>& c : observable_columns()) {
    const std::string_view name = c.name;
    if (name == "step" || name == "time") continue;
    body[c.name] = cell_json(c.get(row), c.format);
  }
  return body;
}

std::string cell_text(const Cell& cell, CellFormat format) {
  char text[40];
  switch (format) {
    case CellFormat::word:
      return cell.word;
    case CellFormat::count:
      std::snprintf(text, sizeof text, "%llu", static_cast<unsigned long long>(cell.number));
      return text;
    case CellFormat::digits10:
    case CellFormat::digits8:
      if (!std::isfinite(cell.number)) return "nan";
      std::snprintf(text, sizeof text, format == CellFormat::digits10 ? "%.10g" : "%.8g",
                    cell.number);
      return text;
  }
  return {};
}

nlohmann::json cell_json(const Cell& cell, CellFormat format) {
  if (format == CellFormat::word) return cell.word;
  if (format == CellFormat::count) return static_cast<std::uint64_t>(cell.number);
  return std::isfinite(cell.number) ? nlohmann::json(cell.number) : nlohmann::json();
}

std::optional<Cell> parse_cell(std::string_view text, CellFormat format) {
  if (format == CellFormat::word) return word(std::string(text));
  if (format == CellFormat::count) {
    std::uint64_t v = 0;
    const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
    if (ec != std::errc() || end != text.data() + text.size()) return std::nullopt;
    return number(static_cast<double>(v));
  }
  if (text == "nan" || text == "-nan") return number(std::nan(""));
  double v = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || end != text.data() + text.size()) return std::nullopt;
  return number(v);
}

}  // namespace shearcell::proto
