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

}  // namespace
