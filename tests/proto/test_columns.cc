// The column tables (proto/columns.h): one name and one unit spelling per column, and rows
// that read back as they were written (a resume rebuilds the time series from its file).
#include "shearcell/proto/columns.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <regex>
#include <set>

namespace {

using namespace shearcell;
using namespace shearcell::proto;

template <typename Row>
void expect_names_and_units(const ColumnTable<Row>& table) {
  std::set<std::string> names;
  // Units are products and quotients of d, m, T and rad with integer powers: "tau" (the old
  // spelling of T in timeseries.csv) and other spellings are refused.
  const std::regex unit(R"(^((1|d|m|T|rad)(\^[0-9])?)([*/](d|m|T|rad)(\^[0-9])?)*$)");
  for (const auto& c : table) {
    EXPECT_TRUE(names.insert(c.name).second) << "column " << c.name << " twice";
    if (*c.unit) {
      EXPECT_TRUE(std::regex_match(c.unit, unit)) << c.name << "[" << c.unit << "]";
    }
  }
}

TEST(Columns, EveryColumnHasOneNameAndAUnitOfOneSpelling) {
  expect_names_and_units(series_columns());
  expect_names_and_units(profile_columns());
  expect_names_and_units(angular_columns());
  EXPECT_EQ(csv_header(series_columns()).rfind("step,time[T],phase,shear_strain,height[d],", 0),
            0u);
}

// What csv_line writes, parse_csv_line reads back to a row that writes the same text:
// random values (NaN included) through every column of the time series.
TEST(Columns, SeriesRowsReadBackToTheSameText) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> value(-1e6, 1e6);
  for (int trial = 0; trial < 200; ++trial) {
    SeriesRow r;
    r.step = rng() % 1000000000000ULL;
    r.time = std::abs(value(rng));
    r.shearing = trial % 2 == 0;
    r.strain = value(rng);
    r.height = value(rng);
    r.wall_pressure = value(rng) * 1e-9;
    r.wall_shear_stress = value(rng);
    r.kinetic_energy = value(rng) * 1e12;
    r.solid_fraction = trial % 7 == 0 ? std::nan("") : value(rng);
    r.contacts = rng() % 100000;
    r.bulk_solid_fraction = r.shearing ? value(rng) : std::nan("");
    r.bulk_friction = r.shearing ? value(rng) : std::nan("");
    r.bulk_inertial_number = r.shearing ? value(rng) : std::nan("");
    r.coordination = r.shearing ? value(rng) : std::nan("");
    r.verdict = static_cast<SteadyVerdict>(trial % 3);
    const std::string line = csv_line(series_columns(), r);
    const auto back = parse_csv_line(series_columns(), std::string_view(line).substr(0, line.size() - 1));
    ASSERT_TRUE(back) << line;
    EXPECT_EQ(csv_line(series_columns(), *back), line);
    EXPECT_EQ(back->step, r.step);
    EXPECT_EQ(back->shearing, r.shearing);
    EXPECT_EQ(back->verdict, r.verdict);
  }
}

TEST(Columns, LinesOfAnotherShapeAreNotRows) {
  const std::string line = csv_line(angular_columns(), AngularRow{1, 2, 3, 4, 5, 6});
  const std::string_view good(line.data(), line.size() - 1);
  EXPECT_TRUE(parse_csv_line(angular_columns(), good));
  EXPECT_FALSE(parse_csv_line(angular_columns(), std::string(good) + ",7"));
  EXPECT_FALSE(parse_csv_line(angular_columns(), good.substr(0, good.rfind(','))));
  EXPECT_FALSE(parse_csv_line(angular_columns(), "1,2,3,4,5,x"));
  EXPECT_FALSE(parse_csv_line(series_columns(), "-1" + std::string(good)));  // a step < 0
}

// The JSON form (profile/v1, the observables pages) has the CSV's columns under its names,
// null where the CSV says nan.
TEST(Columns, JsonColumnsAreTheCsvColumns) {
  ProfileRow row;
  row.y = 1.5;
  row.friction = std::nan("");
  const nlohmann::json j = columns_json(profile_columns(), std::vector<ProfileRow>{row});
  ASSERT_EQ(j.size(), profile_columns().size());
  for (const auto& c : profile_columns()) EXPECT_TRUE(j.contains(c.name)) << c.name;
  EXPECT_EQ(j["y"][0], 1.5);
  EXPECT_TRUE(j["friction"][0].is_null());
  EXPECT_EQ(cell_text(Cell{std::nan(""), {}}, CellFormat::digits8), "nan");
}

// The worker's rows message (proto::rows_json): a row read back through its JSON text has
// every finite value bit for bit (no rounding as in the CSV), NaN where it was not finite; a
// sender's column this build lacks is skipped, one it lacks keeps the row's default; a row of
// another length is refused.
TEST(Columns, RowsJsonReadBackBitForBitByColumnName) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> value(-1e6, 1e6);
  std::vector<SeriesRow> rows;
  for (int i = 0; i < 50; ++i) {
    SeriesRow r;
    r.step = rng() % 1000000000000ULL;
    r.time = std::abs(value(rng)) / 3;
    r.shearing = i % 2 == 0;
    r.height = value(rng) / 7;
    r.bulk_friction = i % 5 == 0 ? std::nan("") : value(rng) / 11;
    r.verdict = static_cast<SteadyVerdict>(i % 3);
    r.flow = static_cast<FlowState>(i % 3);
    rows.push_back(r);
  }
  const nlohmann::json sent = nlohmann::json::parse(rows_json(series_columns(), rows).dump());
  const std::vector<SeriesRow> back = rows_from_json(series_columns(), sent);
  ASSERT_EQ(back.size(), rows.size());
  for (std::size_t i = 0; i < rows.size(); ++i) {
    EXPECT_EQ(back[i].step, rows[i].step);
    EXPECT_EQ(back[i].time, rows[i].time);
    EXPECT_EQ(back[i].height, rows[i].height);
    EXPECT_EQ(std::isnan(back[i].bulk_friction), std::isnan(rows[i].bulk_friction));
    if (!std::isnan(rows[i].bulk_friction)) {
      EXPECT_EQ(back[i].bulk_friction, rows[i].bulk_friction);
    }
    EXPECT_EQ(back[i].verdict, rows[i].verdict);
    EXPECT_EQ(back[i].flow, rows[i].flow);
    EXPECT_EQ(back[i].shearing, rows[i].shearing);
  }

  nlohmann::json other = sent;  // another build's message: one more column, one fewer
  other["columns"][1] = "a_column_of_the_future";
  const std::vector<SeriesRow> partial = rows_from_json(series_columns(), other);
  EXPECT_EQ(partial[3].time, SeriesRow{}.time) << "time was not sent: the default";
  EXPECT_EQ(partial[3].height, rows[3].height);

  nlohmann::json torn = sent;
  torn["rows"][2].erase(0);
  EXPECT_THROW(rows_from_json(series_columns(), torn), std::invalid_argument);
}

}  // namespace
