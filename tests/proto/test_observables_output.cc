// The observables as other tools read them (proto/OUTPUTS.md): every bulk value is
// {value, dispersion, error} with null for undefined numbers, parts not measured are null,
// and each CSV row has as many cells as its header names.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <sstream>
#include <string>

#include "shearcell/proto/observables_output.h"

namespace shearcell::proto {
namespace {

std::size_t cells(const std::string& line) {
  return static_cast<std::size_t>(std::count(line.begin(), line.end(), ',')) + 1;
}

Observables measured() {
  Observables o;
  o.samples = 10, o.blocks = 2;
  o.has_bulk = true;
  o.friction = {0.35, 0.01, NAN};
  o.profile.resize(3);
  o.profile[1].friction = NAN;
  o.has_network = true;
  o.angular.phi = {0.5, 1.5};
  o.angular.rho = o.angular.zeta_n = o.angular.zeta_t = o.angular.xi_n = o.angular.xi_t = {1, 2};
  return o;
}

TEST(ObservablesJson, BulkValuesCarryDispersionAndErrorWithNullForUndefined) {
  const nlohmann::json j = observables_to_json(measured());
  EXPECT_EQ(j["format"], "shearcell/observables/v1");
  EXPECT_EQ(j["bulk"]["friction"]["value"], 0.35);
  EXPECT_EQ(j["bulk"]["friction"]["dispersion"], 0.01);
  EXPECT_TRUE(j["bulk"]["friction"]["error"].is_null());
  EXPECT_TRUE(j["gravity"].is_null());  // g = 0: no shear-layer width
  for (const char* key : {"inertial_number", "friction", "solid_fraction", "pressure",
                          "shear_stress", "normal_stress_ratio", "rotation_ratio",
                          "velocity_fluctuation_ratio", "rotation_fluctuation_ratio"})
    EXPECT_TRUE(j["bulk"].contains(key)) << key;
  for (const char* key : {"coordination", "sliding_coordination", "mobilization",
                          "fabric_friction", "fabric_friction_normal",
                          "fabric_friction_tangential", "tangential_anisotropy"})
    EXPECT_TRUE(j["network"].contains(key)) << key;
}

TEST(ObservablesJson, PartsNotMeasuredAreNull) {
  Observables o;
  const nlohmann::json j = observables_to_json(o);
  EXPECT_TRUE(j["bulk"].is_null());
  EXPECT_TRUE(j["network"].is_null());
  EXPECT_TRUE(j["wall"]["friction"].is_object());
}

TEST(ObservablesCsv, RowsHaveAsManyCellsAsTheHeaderAndNanForUndefined) {
  for (const std::string& csv : {profiles_csv(measured()), angular_csv(measured())}) {
    std::istringstream in(csv);
    std::string header, row;
    std::getline(in, header);
    int rows = 0;
    while (std::getline(in, row)) {
      EXPECT_EQ(cells(row), cells(header)) << row;
      ++rows;
    }
    EXPECT_GE(rows, 2);
  }
  EXPECT_NE(profiles_csv(measured()).find(",nan\n"), std::string::npos);
}

TEST(ObservablesCsv, ColumnsAreTheDocumentedOnes) {
  // proto/OUTPUTS.md lists every column; a column renamed here must be renamed there.
  std::ifstream doc(std::string(SHEARCELL_PROTO_DIR) + "/OUTPUTS.md");
  std::stringstream text;
  text << doc.rdbuf();
  for (const std::string& csv : {profiles_csv(measured()), angular_csv(measured())}) {
    std::istringstream header(csv.substr(0, csv.find('\n')));
    std::string column;
    while (std::getline(header, column, ','))
      EXPECT_NE(text.str().find("`" + column + "`"), std::string::npos) << column;
  }
}

}  // namespace
}  // namespace shearcell::proto
