// Tests of the scene format: defaults, examples, error messages, round trips, and agreement
// between proto/scene.schema.json and the C++ reader/writer.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <algorithm>
#include <functional>
#include <iterator>
#include <limits>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "shearcell/proto/scene.h"

namespace shearcell::proto {
// Readable failure output for EXPECT_EQ on scenes.
void PrintTo(const Scene& s, std::ostream* os) { *os << scene_to_json(s).dump(); }
}  // namespace shearcell::proto

namespace {

using nlohmann::json;
using shearcell::IntegratorKind;
using shearcell::PreparationKind;
using shearcell::SimulationDef;
using shearcell::proto::AccuracyPreset;
using shearcell::proto::load_scene_file;
using shearcell::proto::parse_scene;
using shearcell::proto::RunDef;
using shearcell::proto::Scene;
using shearcell::proto::scene_to_json;
using shearcell::proto::SceneError;

const std::string kExamplesDir = SHEARCELL_EXAMPLES_DIR;
const std::string kProtoDir = SHEARCELL_PROTO_DIR;

/// The SceneError parse_scene(j) throws; a test failure if it throws none.
std::optional<SceneError> error_of(const json& j) {
  try {
    parse_scene(j);
  } catch (const SceneError& e) {
    return e;
  }
  ADD_FAILURE() << "parse_scene accepted " << j.dump();
  return std::nullopt;
}

/// parse_scene(j) must throw `message`, about key `key_path`, followed at most by the reason
/// for the bound (physical_limits.h).
void expect_error(const json& j, const std::string& key_path, const std::string& message) {
  SCOPED_TRACE(j.dump());
  const auto e = error_of(j);
  if (!e) return;
  const std::string what = e->what();
  EXPECT_EQ(what.substr(0, message.size()), message);
  EXPECT_EQ(e->key_path(), key_path);
}

/// parse_scene(j) must throw an error about `key_path` whose message begins with the path and
/// contains `fragment`.
void expect_error_containing(const json& j, const std::string& key_path,
                             const std::string& fragment) {
  SCOPED_TRACE(j.dump());
  const auto e = error_of(j);
  if (!e) return;
  const std::string what = e->what();
  EXPECT_EQ(e->key_path(), key_path);
  EXPECT_EQ(what.rfind(key_path + ": ", 0), 0U) << what;
  EXPECT_NE(what.find(fragment), std::string::npos) << what;
}

json read_json_file(const std::string& path) {
  std::ifstream in(path);
  EXPECT_TRUE(in) << "cannot open " << path;
  return json::parse(in);
}

std::string write_temp_file(const std::string& name, const std::string& text) {
  const auto path = std::filesystem::path(testing::TempDir()) / name;
  std::ofstream(path, std::ios::binary) << text;
  return path.string();
}

// ---------------------------------------------------------------------------------------------
// Defaults

TEST(SceneDefaults, EmptyObjectGivesDefinitionDefaults) {
  const Scene s = parse_scene(json::object());
  const SimulationDef core;  // definition.h defaults
  const RunDef run;

  EXPECT_EQ(s.schema, "shearcell/scene/v1");
  EXPECT_EQ(s.name, "unnamed");
  EXPECT_EQ(s.simulation.seed, core.seed);
  EXPECT_EQ(s.simulation.grains.count, core.grains.count);
  EXPECT_EQ(s.simulation.grains.polydispersity, core.grains.polydispersity);
  EXPECT_EQ(s.simulation.cell.length, core.cell.length);
  EXPECT_EQ(s.simulation.material.friction, core.material.friction);
  EXPECT_EQ(s.simulation.material.restitution, core.material.restitution);
  EXPECT_EQ(s.simulation.material.stiffness_ratio, core.material.stiffness_ratio);
  EXPECT_EQ(s.simulation.material.kappa, core.material.kappa);
  EXPECT_EQ(s.simulation.material.clip_attractive_normal_force,
            core.material.clip_attractive_normal_force);
  EXPECT_EQ(s.simulation.control.pressure, core.control.pressure);
  EXPECT_FALSE(s.simulation.control.wall_velocity.has_value());
  ASSERT_TRUE(s.simulation.control.inertial_number.has_value());
  EXPECT_EQ(*s.simulation.control.inertial_number, 0.1);
  EXPECT_EQ(s.simulation.control.gravity, core.control.gravity);
  EXPECT_EQ(s.simulation.preparation.kind, core.preparation.kind);
  EXPECT_EQ(s.simulation.preparation.deposit_solid_fraction,
            core.preparation.deposit_solid_fraction);
  EXPECT_EQ(s.simulation.preparation.shear_inertial_number, core.preparation.shear_inertial_number);
  EXPECT_EQ(s.simulation.preparation.pressure_tolerance, core.preparation.pressure_tolerance);
  EXPECT_EQ(s.simulation.preparation.window, core.preparation.window);
  EXPECT_EQ(s.simulation.preparation.max_time, core.preparation.max_time);
  EXPECT_EQ(s.simulation.numerics.integrator, core.numerics.integrator);
  EXPECT_EQ(s.simulation.numerics.time_step, core.numerics.time_step);
  EXPECT_EQ(s.simulation.numerics.skin, core.numerics.skin);
  EXPECT_EQ(s.simulation.numerics.pressure_damping, core.numerics.pressure_damping);
  EXPECT_EQ(s.simulation.numerics.max_overlap, core.numerics.max_overlap);
  EXPECT_EQ(s.run, run);

  // Spot checks against the literal values documented in README.md and the schema.
  EXPECT_EQ(s.simulation.grains.count, 1000);
  EXPECT_EQ(s.simulation.material.kappa, 1e4);
  EXPECT_EQ(s.run.shear_strain, 10.0);
  EXPECT_EQ(s.run.sample_every_strain, 0.05);
  EXPECT_EQ(s.run.steady_strain, 0.0);
  EXPECT_EQ(s.run.sample_every_time, 0.5);
  EXPECT_EQ(s.run.max_wall_seconds, 0.0);
}

// The keys of the old fixed-window monitor are refused with what replaced them.
TEST(SceneErrors, TheOldMonitorsWindowKeysSayWhatReplacedThem) {
  expect_error_containing({{"steady_state", {{"window_strain", 4}}}}, "steady_state.window_strain",
               "steady_state.window_strain: no longer a key: the monitor has no fixed window");
  expect_error_containing({{"steady_state", {{"z", 3}}}}, "steady_state.z",
               "steady_state.false_alarm_rate");
  expect_error_containing({{"steady_state", {{"false_alarm_rate", 1}}}}, "steady_state.false_alarm_rate",
               "steady_state.false_alarm_rate");
  expect_error_containing({{"steady_state", {{"min_effective_samples", 2}}}},
               "steady_state.min_effective_samples", "steady_state.min_effective_samples");
}

// run.target_error names bulk values of summary.json and wants positive errors.
TEST(SceneErrors, TargetErrorsNameBulkValuesAndArePositive) {
  const Scene s = parse_scene({{"run", {{"target_error", {{"friction", 0.005}, {"solid_fraction", 0.001}}}}}});
  ASSERT_EQ(s.run.target_error.size(), 2u);
  EXPECT_EQ(s.run.target_error[0].observable, "friction");
  EXPECT_EQ(s.run.target_error[0].error, 0.005);
  expect_error_containing({{"run", {{"target_error", {{"mu_star", 0.01}}}}}}, "run.target_error.mu_star",
               "run.target_error.mu_star: not a bulk value of summary.json observables.bulk; known: "
               "inertial_number, friction, solid_fraction");
  expect_error_containing({{"run", {{"target_error", {{"friction", 0}}}}}}, "run.target_error.friction",
               "run.target_error.friction");
  expect_error_containing({{"run", {{"target_error", {{"friction", "small"}}}}}},
               "run.target_error.friction", "run.target_error.friction");
  expect_error_containing({{"run", {{"max_time", -1}}}}, "run.max_time", ">= 0");
  expect_error_containing({{"run", {{"target_error", 0.01}}}}, "run.target_error",
               "run.target_error: expected an object");
}

// run.flow.runaway_inertial_number caps a stress-controlled wall's inertial number: default 1,
// (0, 10], above run.flow.jammed_inertial_number; a bad value is refused naming the key.
TEST(SceneErrors, TheRunawayCapIsAKeyWithARange) {
  EXPECT_EQ(Scene{}.run.flow.runaway_inertial_number, 1.0);
  EXPECT_EQ(parse_scene(json::object()).run.flow.runaway_inertial_number, 1.0);
  const Scene s = parse_scene({{"run", {{"flow", {{"runaway_inertial_number", 0.3}}}}}});
  EXPECT_EQ(s.run.flow.runaway_inertial_number, 0.3);
  EXPECT_EQ(scene_to_json(s)["run"]["flow"]["runaway_inertial_number"], 0.3);
  EXPECT_EQ(parse_scene(scene_to_json(s)), s);
  expect_error_containing({{"run", {{"flow", {{"runaway_inertial_number", 0}}}}}},
                          "run.flow.runaway_inertial_number", "(0, 10]");
  expect_error_containing({{"run", {{"flow", {{"runaway_inertial_number", 11}}}}}},
                          "run.flow.runaway_inertial_number", "dilute collisional gas");
  expect_error_containing({{"run", {{"flow", {{"runaway_inertial_number", "fast"}}}}}},
                          "run.flow.runaway_inertial_number", "expected a number");
  expect_error_containing(
      {{"run", {{"flow", {{"runaway_inertial_number", 1e-3}, {"jammed_inertial_number", 1e-2}}}}}},
      "run.flow.runaway_inertial_number", "must exceed run.flow.jammed_inertial_number (0.01)");
}

// run.protocol prescribes S/P over the shear phase: the control block's drive becomes
// stress_ratio = protocol.from; another drive, another S/P and bad values are refused naming
// the key; the protocol round-trips.
TEST(SceneProtocol, AProtocolDrivesSOverPFromItsFromAndRefusesConflicts) {
  const json ramp = {{"kind", "ramp"}, {"from", 0.1}, {"to", 0.6}, {"rate", 0.001}, {"hold", 30}};
  const Scene s = parse_scene({{"run", {{"protocol", ramp}, {"max_time", 600}}}});
  EXPECT_EQ(s.run.protocol.kind, shearcell::ProtocolKind::ramp);
  EXPECT_EQ(s.run.protocol.rate, 0.001);
  EXPECT_EQ(s.simulation.control.stress_ratio, 0.1);
  EXPECT_FALSE(s.simulation.control.inertial_number.has_value());
  EXPECT_EQ(parse_scene(scene_to_json(s)), s);
  EXPECT_EQ(parse_scene({{"control", {{"stress_ratio", 0.1}}}, {"run", {{"protocol", ramp}, {"max_time", 600}}}}).run,
            s.run) << "the same S/P given in the control block is accepted";
  expect_error_containing({{"control", {{"inertial_number", 0.1}}}, {"run", {{"protocol", ramp}}}},
                          "control.inertial_number", "conflicts with run.protocol");
  expect_error_containing({{"control", {{"stress_ratio", 0.2}}}, {"run", {{"protocol", ramp}}}},
                          "control.stress_ratio", "differs from run.protocol.from");
  json bad = ramp;
  bad["rate"] = 0;
  expect_error_containing({{"run", {{"protocol", bad}}}}, "run.protocol.rate", "(0, 1]");
  json step = ramp;
  step["kind"] = "step";
  step.erase("rate");
  EXPECT_EQ(parse_scene({{"run", {{"protocol", step}}}}).run.protocol.kind, shearcell::ProtocolKind::step);
  bad = ramp;
  bad["to"] = 11;
  expect_error_containing({{"run", {{"protocol", bad}}}}, "run.protocol.to", "10");
  bad = ramp;
  bad["kind"] = "sine";
  expect_error_containing({{"run", {{"protocol", bad}}}}, "run.protocol.kind", "ramp");
}

TEST(SceneDefaults, DefaultConstructedSceneEqualsParsedEmptyObject) {
  EXPECT_EQ(Scene{}, parse_scene(json::object()));
}

TEST(SceneDefaults, WallVelocityReplacesDefaultInertialNumber) {
  const Scene s = parse_scene({{"control", {{"wall_velocity", 2.5}}}});
  ASSERT_TRUE(s.simulation.control.wall_velocity.has_value());
  EXPECT_EQ(*s.simulation.control.wall_velocity, 2.5);
  EXPECT_FALSE(s.simulation.control.inertial_number.has_value());
}

TEST(SceneDefaults, IntegralFloatAcceptedForIntegerKeys) {
  const Scene s = parse_scene({{"seed", 7.0}, {"grains", {{"count", 500.0}}}});
  EXPECT_EQ(s.simulation.seed, 7U);
  EXPECT_EQ(s.simulation.grains.count, 500);
}

TEST(SceneDefaults, FullRangeSeed) {
  const auto big = std::numeric_limits<std::uint64_t>::max();
  EXPECT_EQ(parse_scene({{"seed", big}}).simulation.seed, big);
  EXPECT_EQ(parse_scene({{"seed", 0}}).simulation.seed, 0U);
}

// ---------------------------------------------------------------------------------------------
// Examples

TEST(SceneExamples, StandardIsThePapersStandardCase) {
  const Scene s = load_scene_file(kExamplesDir + "/standard.json");
  const auto& sim = s.simulation;
  EXPECT_EQ(s.name, "standard");
  EXPECT_EQ(sim.seed, 1U);
  EXPECT_EQ(sim.grains.count, 1000);
  EXPECT_EQ(sim.grains.polydispersity, 0.2);
  EXPECT_EQ(sim.cell.length, 40.0);
  EXPECT_EQ(sim.material.friction, 0.4);
  EXPECT_EQ(sim.material.restitution, 0.1);
  EXPECT_EQ(sim.material.kappa, 1e4);
  EXPECT_EQ(sim.control.pressure, 1.0);
  EXPECT_EQ(sim.control.inertial_number, std::optional(0.1));
  EXPECT_FALSE(sim.control.wall_velocity.has_value());
  EXPECT_EQ(sim.preparation.kind, PreparationKind::loose);
  EXPECT_EQ(sim.numerics.integrator, IntegratorKind::gear3);
  EXPECT_EQ(sim.numerics.time_step, 0.01);
  EXPECT_EQ(s.run.shear_strain, 40.0);  // a cap: it stops once mu* is known to +-0.01
  ASSERT_EQ(s.run.target_error.size(), 1u);
  EXPECT_EQ(s.run.target_error[0], (shearcell::TargetError{"friction", 0.01}));
}

TEST(SceneExamples, DenseFrictionless) {
  const Scene s = load_scene_file(kExamplesDir + "/dense_frictionless.json");
  const auto& sim = s.simulation;
  EXPECT_EQ(s.name, "dense_frictionless");
  EXPECT_EQ(sim.grains.count, 1000);
  EXPECT_EQ(sim.preparation.kind, PreparationKind::dense);
  EXPECT_EQ(sim.material.friction, 0.0);
  EXPECT_EQ(sim.control.inertial_number, std::optional(0.05));
  EXPECT_EQ(s.run.shear_strain, 3.0);
}

TEST(SceneExamples, EveryExampleRoundTrips) {
  int seen = 0;
  for (const auto& entry : std::filesystem::directory_iterator(kExamplesDir)) {
    if (entry.path().extension() != ".json") continue;
    SCOPED_TRACE(entry.path().string());
    ++seen;
    const Scene s = load_scene_file(entry.path().string());
    EXPECT_EQ(parse_scene(scene_to_json(s)), s);
    EXPECT_EQ(parse_scene(json::parse(scene_to_json(s).dump(2))), s);  // through text as well
  }
  EXPECT_GE(seen, 2);
}

// ---------------------------------------------------------------------------------------------
// Round trips

Scene every_field_changed() {
  Scene s;
  s.name = "everything";
  s.accuracy = AccuracyPreset::balanced;  // every key it sets is overridden below
  auto& sim = s.simulation;
  sim.seed = (std::uint64_t{1} << 63) + 12345;
  sim.grains = {2345, 0.35};
  sim.cell.length = 61.25;
  sim.material = {0.123456789, 0.875, 0.25, 3.3e5, true};
  sim.control.pressure = 2.5;
  sim.control.inertial_number = 0.0123;
  sim.control.gravity = 0.75;
  sim.preparation = {PreparationKind::dense, 0.45, 0.002, 0.01, 7.5, 1234.5};
  sim.numerics = {IntegratorKind::velocity_verlet, 0.02, 0.4, 1.5, 0.15, 3};
  s.run.shear_strain = 12.5;
  s.run.steady_strain = 3.5;
  s.run.target_error = {{"friction", 0.004}, {"solid_fraction", 0.0015}};
  s.run.sample_every_strain = 0.01;
  s.run.sample_every_time = 0.25;
  s.run.max_wall_seconds = 3600;
  s.run.max_time = 250;
  s.run.flow.runaway_inertial_number = 0.5;
  s.steady_state = {0.25, 0.01, 2.0, 20, 0.002};
  return s;
}

TEST(SceneRoundTrip, DefaultScene) { EXPECT_EQ(parse_scene(scene_to_json(Scene{})), Scene{}); }

TEST(SceneRoundTrip, EveryFieldChanged) {
  const Scene s = every_field_changed();
  EXPECT_NE(s, Scene{});
  EXPECT_EQ(parse_scene(scene_to_json(s)), s);
  EXPECT_EQ(parse_scene(json::parse(scene_to_json(s).dump())), s);
}

TEST(AccuracyPresets, SetTheirKeysAndTheScenesOwnKeysOverrideThem) {
  const Scene fast = parse_scene({{"accuracy", "fast"}});
  EXPECT_EQ(fast.accuracy, AccuracyPreset::fast);
  EXPECT_EQ(fast.simulation.numerics.integrator, IntegratorKind::velocity_verlet);
  EXPECT_EQ(fast.simulation.numerics.time_step, 0.04);
  ASSERT_EQ(fast.run.target_error.size(), 1u);
  EXPECT_EQ(fast.run.target_error[0], (shearcell::TargetError{"friction", 0.02}));
  EXPECT_EQ(fast.run.steady_strain, 0);
  EXPECT_EQ(fast.run.shear_strain, 40);
  EXPECT_TRUE(fast.observables.profiles) << "the bulk values are measured in the bins";
  EXPECT_FALSE(fast.observables.network);
  const Scene paper = parse_scene({{"accuracy", "paper"}});
  EXPECT_EQ(paper.simulation.numerics.integrator, IntegratorKind::gear3);
  EXPECT_EQ(paper.simulation.numerics.time_step, 0.01);  // Sec. II.C: tau_c / 100
  EXPECT_EQ(paper.run.steady_strain, 10);
  EXPECT_TRUE(paper.observables.network);
  EXPECT_TRUE(paper.run.target_error.empty());
  const Scene balanced = parse_scene({{"accuracy", "balanced"}});
  EXPECT_EQ(balanced.run.target_error.at(0), (shearcell::TargetError{"friction", 0.01}));
  EXPECT_LT(paper.simulation.numerics.time_step, balanced.simulation.numerics.time_step);
  EXPECT_LT(balanced.simulation.numerics.time_step, fast.simulation.numerics.time_step);
  // An explicit key wins, whatever the order of the keys in the document.
  const Scene mixed = parse_scene({{"numerics", {{"time_step", 0.003}}}, {"accuracy", "fast"}});
  EXPECT_EQ(mixed.simulation.numerics.time_step, 0.003);
  EXPECT_EQ(mixed.simulation.numerics.integrator, IntegratorKind::velocity_verlet);
  // The scene's own stop criterion replaces the preset's.
  const Scene steady = parse_scene({{"accuracy", "fast"}, {"run", {{"steady_strain", 3}}}});
  EXPECT_TRUE(steady.run.target_error.empty());
  EXPECT_EQ(steady.run.steady_strain, 3);
  const Scene target = parse_scene(
      {{"accuracy", "paper"}, {"run", {{"target_error", {{"solid_fraction", 0.001}}}}}});
  EXPECT_EQ(target.run.steady_strain, 0);
  EXPECT_EQ(target.run.target_error.at(0), (shearcell::TargetError{"solid_fraction", 0.001}));
  // The default is no preset: the defaults of each key.
  EXPECT_EQ(parse_scene(json::object()).accuracy, AccuracyPreset::custom);
  EXPECT_EQ(parse_scene(json::object()), Scene{});
  // And the preset round-trips with the values it set.
  EXPECT_EQ(parse_scene(scene_to_json(fast)), fast);
  expect_error({{"accuracy", "quick"}}, "accuracy",
               "accuracy: expected one of \"custom\", \"fast\", \"balanced\", \"paper\", got "
               "\"quick\"");
}

TEST(SceneRoundTrip, WallVelocity) {
  Scene s = every_field_changed();
  s.simulation.control.inertial_number.reset();
  s.simulation.control.wall_velocity = -0.3;
  const json j = scene_to_json(s);
  EXPECT_FALSE(j.at("control").contains("inertial_number"));
  EXPECT_EQ(j.at("control").at("wall_velocity"), -0.3);
  EXPECT_EQ(parse_scene(j), s);
}

TEST(SceneRoundTrip, EqualityNoticesEachSection) {
  const Scene base;
  std::vector<std::function<void(Scene&)>> changes = {
      [](Scene& s) { s.name = "other"; },
      [](Scene& s) { s.simulation.seed = 2; },
      [](Scene& s) { s.simulation.grains.polydispersity = 0.1; },
      [](Scene& s) { s.simulation.cell.length = 41; },
      [](Scene& s) { s.simulation.material.clip_attractive_normal_force = true; },
      [](Scene& s) { s.simulation.control.inertial_number = 0.2; },
      [](Scene& s) { s.simulation.preparation.max_time = 10; },
      [](Scene& s) { s.simulation.numerics.max_overlap = 0.3; },
      [](Scene& s) { s.simulation.numerics.threads = 2; },
      [](Scene& s) { s.accuracy = AccuracyPreset::fast; },
      [](Scene& s) { s.run.max_wall_seconds = 1; },
  };
  for (std::size_t i = 0; i < changes.size(); ++i) {
    Scene s = base;
    changes[i](s);
    EXPECT_NE(s, base) << "change " << i;
    EXPECT_EQ(parse_scene(scene_to_json(s)), s) << "change " << i;
  }
}

// ---------------------------------------------------------------------------------------------
// Errors

TEST(SceneErrors, UnknownTopLevelKey) {
  expect_error(
      {{"frobnicate", 1}}, "frobnicate",
      "frobnicate: unknown key; known keys: schema, name, accuracy, seed, grains, cell, material, "
      "control, preparation, numerics, run, observables, steady_state");
}

TEST(SceneErrors, UnknownNestedKey) {
  expect_error({{"material", {{"frction", 0.3}}}}, "material.frction",
               "material.frction: unknown key; known keys: friction, restitution, "
               "stiffness_ratio, kappa, clip_attractive_normal_force");
  expect_error_containing({{"run", {{"strain", 1}}}}, "run.strain", "unknown key");
}

TEST(SceneErrors, UnknownKeyReportedBeforeBadValues) {
  expect_error_containing({{"grains", {{"count", -5}}}, {"materail", json::object()}}, "materail",
                          "unknown key");
  expect_error_containing({{"material", {{"restitution", 7}, {"frction", 0.3}}}},
                          "material.frction", "unknown key");
}

TEST(SceneErrors, WrongTypes) {
  expect_error({{"grains", {{"count", "1000"}}}}, "grains.count",
               "grains.count: expected an integer, got string");
  expect_error({{"material", {{"friction", "0.4"}}}}, "material.friction",
               "material.friction: expected a number, got string");
  expect_error({{"material", {{"clip_attractive_normal_force", 1}}}},
               "material.clip_attractive_normal_force",
               "material.clip_attractive_normal_force: expected a boolean, got integer 1");
  expect_error_containing({{"name", 5}}, "name", "expected a string");
  expect_error_containing({{"control", {{"wall_velocity", nullptr}}}}, "control.wall_velocity",
                          "expected a number, got null");
  expect_error({{"grains", 5}}, "grains", "grains: expected an object, got integer 5");
  expect_error_containing({{"run", json::array()}}, "run", "expected an object, got array");
  expect_error_containing({{"numerics", {{"integrator", 3}}}}, "numerics.integrator",
                          "expected one of");

  const auto e = error_of(json::array());
  ASSERT_TRUE(e);
  EXPECT_EQ(e->key_path(), "");
  EXPECT_NE(std::string(e->what()).find("JSON object"), std::string::npos) << e->what();
}

TEST(SceneErrors, NonIntegralIntegers) {
  expect_error({{"grains", {{"count", 3.5}}}}, "grains.count",
               "grains.count: expected an integer, got 3.5");
  expect_error({{"seed", 3.5}}, "seed", "seed: expected an integer, got 3.5");
  expect_error_containing({{"seed", 1e300}}, "seed", "expected an integer");
}

TEST(SceneErrors, RestitutionOutOfRange) {
  expect_error({{"material", {{"restitution", 0}}}}, "material.restitution",
               "material.restitution: must be in [0.001, 1], got 0");
  expect_error({{"material", {{"restitution", 1.5}}}}, "material.restitution",
               "material.restitution: must be in [0.001, 1], got 1.5");
  EXPECT_EQ(parse_scene({{"material", {{"restitution", 1}}}}).simulation.material.restitution, 1.0);
}

TEST(SceneErrors, NegativeFriction) {
  expect_error({{"material", {{"friction", -0.1}}}}, "material.friction",
               "material.friction: must be in [0, 1000], got -0.1");
}

TEST(SceneErrors, NonPositivePressure) {
  expect_error({{"control", {{"pressure", 0}}}}, "control.pressure",
               "control.pressure: must be in [1e-12, 1000000000000], got 0");
  expect_error({{"control", {{"pressure", -1}}}}, "control.pressure",
               "control.pressure: must be in [1e-12, 1000000000000], got -1");
}

TEST(SceneErrors, OtherRanges) {
  expect_error({{"seed", -1}}, "seed", "seed: must be >= 0, got -1");
  expect_error({{"grains", {{"count", 0}}}}, "grains.count",
               "grains.count: must be in [1, 10000000], got 0");
  expect_error({{"grains", {{"count", 10000001}}}}, "grains.count",
               "grains.count: must be in [1, 10000000], got 10000001");
  expect_error({{"cell", {{"length", 9.5}}}}, "cell.length", "cell.length: must be >= 10, got 9.5");
  expect_error({{"numerics", {{"max_overlap", 1}}}}, "numerics.max_overlap",
               "numerics.max_overlap: must be in (0, 1), got 1");
  expect_error({{"numerics", {{"threads", 0}}}}, "numerics.threads",
               "numerics.threads: must be in [1, 256], got 0");
  expect_error({{"material", {{"kappa", 5}}}}, "material.kappa",
               "material.kappa: must be in [10, 100000000], got 5: grains overlap");
}

TEST(SceneErrors, NonFiniteNumbers) {
  // JSON text cannot hold these, but a json value built in C++ can.
  expect_error({{"material", {{"friction", std::nan("")}}}}, "material.friction",
               "material.friction: must be a finite number, got nan");
  expect_error({{"run", {{"shear_strain", std::numeric_limits<double>::infinity()}}}},
               "run.shear_strain", "run.shear_strain: must be a finite number, got inf");
  expect_error_containing({{"seed", std::numeric_limits<double>::infinity()}}, "seed",
                          "expected an integer");
}

TEST(SceneErrors, TooFewGrainsForCellLength) {
  expect_error({{"grains", {{"count", 30}}}, {"cell", {{"length", 40}}}}, "grains.count",
               "grains.count: too few grains (30) for cell.length 40: need at least 40 so the "
               "layer is at least one grain thick");
  expect_error({{"grains", {{"count", 100}}}, {"cell", {{"length", 100.5}}}}, "grains.count",
               "grains.count: too few grains (100) for cell.length 100.5: need at least 100.5 so "
               "the layer is at least one grain thick");
  EXPECT_NO_THROW(parse_scene({{"grains", {{"count", 40}}}, {"cell", {{"length", 40}}}}));
}

TEST(SceneErrors, WallVelocityAndInertialNumberTogether) {
  const auto e = error_of({{"control", {{"wall_velocity", 1.0}, {"inertial_number", 0.1}}}});
  ASSERT_TRUE(e);
  const std::string what = e->what();
  EXPECT_EQ(e->key_path(), "control");
  EXPECT_NE(what.find("control.wall_velocity"), std::string::npos) << what;
  EXPECT_NE(what.find("control.inertial_number"), std::string::npos) << what;
  EXPECT_NE(what.find("mutually exclusive"), std::string::npos) << what;
}

// A scene prescribes one drive of the moving wall: two at once are refused naming both, and
// stress setpoints out of range name their key and the rule.
TEST(SceneErrors, StressControlKeys) {
  const auto e = error_of({{"control", {{"stress_ratio", 0.4}, {"wall_velocity", 1.0}}}});
  ASSERT_TRUE(e);
  const std::string what = e->what();
  EXPECT_EQ(e->key_path(), "control");
  EXPECT_NE(what.find("control.wall_velocity and control.stress_ratio are mutually exclusive"),
            std::string::npos)
      << what;
  expect_error({{"control", {{"shear_stress", 0.5}, {"stress_ratio", 0.4}}}}, "control",
               "control.shear_stress and control.stress_ratio are mutually exclusive");
  expect_error({{"control", {{"stress_ratio", -0.1}}}}, "control.stress_ratio",
               "control.stress_ratio: must be in [0, 10], got -0.1");
  expect_error({{"control", {{"stress_ratio", 12}}}}, "control.stress_ratio",
               "control.stress_ratio: must be in [0, 10], got 12: S/P is an applied friction");
  expect_error({{"control", {{"shear_stress", -1}}}}, "control.shear_stress",
               "control.shear_stress: must be >= 0, got -1");
  // S is bounded by S/P's range through the pressure.
  expect_error_containing({{"control", {{"shear_stress", 25}, {"pressure", 2}}}},
                          "control.shear_stress", "is S/P = 12.5; S/P must be in [0, 10]");
  expect_error({{"numerics", {{"wall_mass", 0}}}}, "numerics.wall_mass",
               "numerics.wall_mass: must be in (0, 10000], got 0");
  expect_error({{"numerics", {{"wall_mass", 2e4}}}}, "numerics.wall_mass",
               "numerics.wall_mass: must be in (0, 10000], got 20000: M in units of the wall's");
}

// A stress-controlled scene reads, echoes its drive (and no inertial number) and reads back.
TEST(Scene, StressControlRoundTrip) {
  const Scene s = parse_scene({{"control", {{"stress_ratio", 0.4}}}, {"numerics", {{"wall_mass", 2}}}});
  EXPECT_EQ(s.simulation.control.stress_ratio, 0.4);
  EXPECT_FALSE(s.simulation.control.inertial_number);
  EXPECT_EQ(drive_of(s.simulation.control), shearcell::WallDrive::stress_ratio);
  EXPECT_EQ(s.simulation.numerics.wall_mass, 2.0);
  const json echoed = scene_to_json(s);
  EXPECT_EQ(echoed["control"], (json{{"pressure", 1.0}, {"gravity", 0.0}, {"stress_ratio", 0.4}}));
  EXPECT_EQ(parse_scene(echoed), s);
  const Scene by_stress = parse_scene({{"control", {{"shear_stress", 0.3}, {"pressure", 2}}}});
  EXPECT_EQ(by_stress.simulation.control.shear_stress, 0.3);
  EXPECT_FALSE(by_stress.simulation.control.inertial_number);
  EXPECT_EQ(parse_scene(scene_to_json(by_stress)), by_stress);
  EXPECT_EQ(parse_scene(json::object()).simulation.numerics.wall_mass, 1.0);
}

TEST(SceneErrors, BadEnumStrings) {
  expect_error({{"preparation", {{"kind", "medium"}}}}, "preparation.kind",
               R"(preparation.kind: expected one of "loose", "dense", got "medium")");
  expect_error({{"numerics", {{"integrator", "rk4"}}}}, "numerics.integrator",
               R"(numerics.integrator: expected one of "gear3", "velocity_verlet", got "rk4")");
  expect_error_containing({{"numerics", {{"integrator", "Gear3"}}}}, "numerics.integrator",
                          "expected one of");  // case matters
}

TEST(SceneErrors, WrongSchemaVersion) {
  for (const char* bad : {"shearcell/scene/v2", "shearcell/scene/v1.1", "shearcell/scene/V1"}) {
    SCOPED_TRACE(bad);
    expect_error_containing({{"schema", bad}}, "schema", "\"shearcell/scene/v1\"");
    expect_error_containing({{"schema", bad}}, "schema", "unsupported scene format version");
    expect_error_containing({{"schema", bad}}, "schema", std::string("\"") + bad + "\"");
  }
  expect_error_containing({{"schema", "something/else"}}, "schema", "\"shearcell/scene/v1\"");
  expect_error_containing({{"schema", 1}}, "schema", "expected a string");
  EXPECT_NO_THROW(parse_scene({{"schema", "shearcell/scene/v1"}}));
}

TEST(SceneErrors, Names) {
  expect_error({{"name", ""}}, "name", "name: must not be empty");
  expect_error({{"name", std::string(129, 'x')}}, "name",
               "name: must be at most 128 characters long, got 129");
  EXPECT_NO_THROW(parse_scene({{"name", std::string(128, 'x')}}));
  std::string accented;
  for (int i = 0; i < 128; ++i) accented += "\xC3\xA9";  // U+00E9, two bytes each
  EXPECT_EQ(parse_scene({{"name", accented}}).name, accented);
}

// ---------------------------------------------------------------------------------------------
// Files

TEST(SceneFiles, MissingFileIsNamed) {
  const std::string path = kExamplesDir + "/does_not_exist.json";
  try {
    load_scene_file(path);
    FAIL() << "no error";
  } catch (const SceneError& e) {
    EXPECT_EQ(std::string(e.what()).rfind(path + ": ", 0), 0U) << e.what();
  }
}

TEST(SceneFiles, SyntaxErrorNamesFileAndBytePosition) {
  const std::string text = "{\n  \"name\": \"x\",,\n  \"seed\": 2\n}\n";
  std::size_t byte = 0;
  try {
    const json parsed = json::parse(text);
    ADD_FAILURE() << "test text is valid JSON: " << parsed.dump();
  } catch (const json::parse_error& e) {
    byte = e.byte;
  }
  ASSERT_GT(byte, 0U);
  const std::string path = write_temp_file("shearcell_bad_syntax.json", text);
  try {
    load_scene_file(path);
    FAIL() << "no error";
  } catch (const SceneError& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind(path + ": ", 0), 0U) << what;
    EXPECT_NE(what.find("syntax error at byte " + std::to_string(byte)), std::string::npos) << what;
  }
}

TEST(SceneFiles, InvalidSceneNamesFileAndKey) {
  const std::string path =
      write_temp_file("shearcell_bad_value.json", R"({"material": {"restitution": 1.5}})");
  try {
    load_scene_file(path);
    FAIL() << "no error";
  } catch (const SceneError& e) {
    EXPECT_EQ(std::string(e.what()), path + ": material.restitution: must be in [0.001, 1], got 1.5");
    EXPECT_EQ(e.key_path(), "material.restitution");
  }
}

TEST(SceneFiles, WrittenSceneLoadsBack) {
  const Scene s = every_field_changed();
  const std::string path = write_temp_file("shearcell_written.json", scene_to_json(s).dump(2));
  EXPECT_EQ(load_scene_file(path), s);
}

// ---------------------------------------------------------------------------------------------
// The schema and the C++ must describe the same format.

using Path = std::vector<std::string>;

std::string dotted(const Path& p) {
  std::string out;
  for (const auto& k : p) out += (out.empty() ? "" : ".") + k;
  return out;
}

json::json_pointer pointer(const Path& p) {
  std::string s;
  for (const auto& k : p) s += "/" + k;
  return json::json_pointer(s);
}

json load_schema() { return read_json_file(kProtoDir + "/scene.schema.json"); }

/// Calls f(path, property schema) for every leaf property (one without "properties").
void for_each_leaf(const json& node, const Path& path,
                   const std::function<void(const Path&, const json&)>& f) {
  for (const auto& [key, sub] : node.at("properties").items()) {
    Path p = path;
    p.push_back(key);
    if (sub.contains("properties")) {
      for_each_leaf(sub, p, f);
    } else {
      f(p, sub);
    }
  }
}

/// Every key scene_to_json can emit: a default scene, merged with ones that set wall_velocity,
/// shear_stress and stress_ratio (each of which excludes inertial_number).
json all_emitted_keys() {
  json j = scene_to_json(Scene{});
  for (int drive = 0; drive < 3; ++drive) {
    Scene with;
    with.simulation.control.inertial_number.reset();
    (drive == 0   ? with.simulation.control.wall_velocity
     : drive == 1 ? with.simulation.control.shear_stress
                  : with.simulation.control.stress_ratio) = 0.5;
    j.update(scene_to_json(with), /*merge_objects=*/true);
  }
  return j;
}

void expect_same_keys(const json& schema_node, const json& emitted, const Path& path) {
  SCOPED_TRACE("at " + (path.empty() ? std::string("(top level)") : dotted(path)));
  ASSERT_TRUE(emitted.is_object());
  std::set<std::string> schema_keys;
  std::set<std::string> emitted_keys;
  for (const auto& [key, sub] : schema_node.at("properties").items()) schema_keys.insert(key);
  for (const auto& [key, sub] : emitted.items()) emitted_keys.insert(key);
  EXPECT_EQ(schema_keys, emitted_keys);
  for (const auto& [key, sub] : schema_node.at("properties").items()) {
    if (!sub.contains("properties") || !emitted.contains(key)) continue;
    Path p = path;
    p.push_back(key);
    expect_same_keys(sub, emitted.at(key), p);
  }
}

TEST(SceneSchema, Identity) {
  const json schema = load_schema();
  EXPECT_EQ(schema.at("$id"), "https://shearcell.dev/schemas/scene/v1.json");
  EXPECT_EQ(schema.at("$schema"), "https://json-schema.org/draft/2020-12/schema");
  EXPECT_TRUE(schema.at("title").is_string());
  EXPECT_EQ(schema.at("properties").at("schema").at("const"), "shearcell/scene/v1");
}

TEST(SceneSchema, PropertyNamesMatchEmittedKeysAtEveryLevel) {
  expect_same_keys(load_schema(), all_emitted_keys(), {});
}

TEST(SceneSchema, DefaultsMatchDefaultScene) {
  const json emitted = scene_to_json(Scene{});
  int compared = 0;
  for_each_leaf(load_schema(), {}, [&](const Path& p, const json& prop) {
    SCOPED_TRACE(dotted(p));
    if (!prop.contains("default")) {
      // Only the drives other than inertial_number have no default: a default scene sets
      // inertial_number instead.
      EXPECT_TRUE(dotted(p) == "control.wall_velocity" || dotted(p) == "control.shear_stress" ||
                  dotted(p) == "control.stress_ratio")
          << dotted(p);
      EXPECT_FALSE(emitted.contains(pointer(p)));
      return;
    }
    ASSERT_TRUE(emitted.contains(pointer(p)));
    EXPECT_EQ(prop.at("default"), emitted.at(pointer(p)));
    ++compared;
  });
  // run.max_time, run.flow's two and run.protocol's five the 46th to 53rd, the runaway cap 54th
  EXPECT_EQ(compared, 54);
}

TEST(SceneSchema, ClosedAndDocumentedEverywhere) {
  const std::function<void(const json&, const Path&)> check = [&](const json& node,
                                                                  const Path& path) {
    SCOPED_TRACE(path.empty() ? std::string("(top level)") : dotted(path));
    EXPECT_TRUE(node.contains("description") && node.at("description").is_string());
    if (node.contains("properties")) {
      EXPECT_EQ(node.value("type", ""), "object");
      EXPECT_EQ(node.value("additionalProperties", json(true)), json(false));
      for (const auto& [key, sub] : node.at("properties").items()) {
        Path p = path;
        p.push_back(key);
        check(sub, p);
      }
    } else {
      EXPECT_NE(node.value("description", "").find("Unit:"), std::string::npos)
          << "leaf description without a unit";
    }
  };
  check(load_schema(), {});
}

/// True when parse_scene rejects `value` at `path` because it is out of range (a cross-field
/// error, such as too few grains for the cell length, does not count).
bool out_of_range(const Path& path, const json& value) {
  json j = json::object();
  j[pointer(path)] = value;
  try {
    parse_scene(j);
  } catch (const SceneError& e) {
    const std::string what = e.what();
    if (e.key_path() == dotted(path) && what.find(": must be ") != std::string::npos) return true;
    // The rules of several keys (physical_limits.h): the probed value is in its own range.
    const bool several_keys = what.find("too few grains") != std::string::npos ||
                              what.find("too few blocks") != std::string::npos ||
                              what.find("stability limit") != std::string::npos ||
                              what.find("samples, more than") != std::string::npos ||
                              what.find("a block would hold no sample") != std::string::npos ||
                              what.find("would shear this layer") != std::string::npos ||
                              what.find("before its first average") != std::string::npos ||
                              what.find("must exceed run.flow.jammed_inertial_number") !=
                                  std::string::npos;
    EXPECT_TRUE(several_keys) << "unexpected error: " << what;
  }
  return false;
}

TEST(SceneSchema, BoundsMatchReader) {
  int probes = 0;
  for_each_leaf(load_schema(), {}, [&](const Path& p, const json& prop) {
    const bool is_int = prop.value("type", "") == "integer";
    // The nearest representable values on either side of a bound.
    const auto below = [&](const json& b) -> json {
      if (is_int) return b.get<std::int64_t>() - 1;
      return std::nextafter(b.get<double>(), -std::numeric_limits<double>::infinity());
    };
    const auto above = [&](const json& b) -> std::optional<json> {
      if (is_int) {
        if (b.is_number_unsigned() &&
            b.get<std::uint64_t>() > std::uint64_t(std::numeric_limits<std::int64_t>::max())) {
          return std::nullopt;  // seed: nothing above the full uint64 range to try
        }
        return b.get<std::int64_t>() + 1;
      }
      return std::nextafter(b.get<double>(), std::numeric_limits<double>::infinity());
    };
    const auto probe = [&](const char* what, const json& v, bool expect_rejected) {
      SCOPED_TRACE(dotted(p) + " " + what + " " + v.dump());
      EXPECT_EQ(out_of_range(p, v), expect_rejected);
      ++probes;
    };
    if (prop.contains("minimum")) {
      probe("minimum", prop["minimum"], false);
      probe("below minimum", below(prop["minimum"]), true);
    }
    if (prop.contains("exclusiveMinimum")) {
      probe("exclusiveMinimum", prop["exclusiveMinimum"], true);
      probe("above exclusiveMinimum", *above(prop["exclusiveMinimum"]), false);
    }
    if (prop.contains("maximum")) {
      probe("maximum", prop["maximum"], false);
      if (const auto v = above(prop["maximum"])) probe("above maximum", *v, true);
    }
    if (prop.contains("exclusiveMaximum")) {
      probe("exclusiveMaximum", prop["exclusiveMaximum"], true);
      probe("below exclusiveMaximum", below(prop["exclusiveMaximum"]), false);
    }
    if (prop.value("type", "") == "number" && !prop.contains("minimum") &&
        !prop.contains("exclusiveMinimum")) {
      // Unbounded below in the schema: the reader must accept negative values too.
      probe("negative", -1e6, false);
    }
  });
  EXPECT_GT(probes, 50);
}

TEST(SceneSchema, TypesEnumsAndConstsMatchReader) {
  for_each_leaf(load_schema(), {}, [&](const Path& p, const json& prop) {
    SCOPED_TRACE(dotted(p));
    const std::string type = prop.at("type");
    const auto parse_with = [&](const json& v) {
      json j = json::object();
      j[pointer(p)] = v;
      return parse_scene(j);
    };
    // A value of the wrong JSON type is rejected, naming the key.
    const json wrong = (type == "string") ? json(1) : json("1");
    const auto e = error_of([&] {
      json j = json::object();
      j[pointer(p)] = wrong;
      return j;
    }());
    if (e) {
      EXPECT_EQ(e->key_path(), dotted(p));
      EXPECT_NE(std::string(e->what()).find("expected"), std::string::npos) << e->what();
    }
    if (type == "integer") {
      const auto e2 = error_of([&] {
        json j = json::object();
        j[pointer(p)] = 1000.5;
        return j;
      }());
      if (e2) {
        EXPECT_NE(std::string(e2->what()).find("expected an integer"), std::string::npos);
      }
    }
    if (prop.contains("enum")) {
      for (const auto& choice : prop["enum"]) EXPECT_NO_THROW(parse_with(choice)) << choice;
      EXPECT_THROW(parse_with("not_a_choice"), SceneError);
    }
    if (prop.contains("const")) {
      EXPECT_NO_THROW(parse_with(prop["const"]));
      EXPECT_THROW(parse_with("not_the_const"), SceneError);
    }
    if (prop.contains("minLength")) {
      EXPECT_THROW(parse_with(std::string(prop["minLength"].get<std::size_t>() - 1, 'x')),
                   SceneError);
    }
    if (prop.contains("maxLength") && !prop.contains("const")) {
      const auto n = prop["maxLength"].get<std::size_t>();
      EXPECT_NO_THROW(parse_with(std::string(n, 'x')));
      EXPECT_THROW(parse_with(std::string(n + 1, 'x')), SceneError);
    }
  });
}

TEST(SceneSchema, ExamplesUseOnlySchemaKeys) {
  // Every key an example uses is a schema property at the same level.
  const json schema = load_schema();
  const std::function<void(const json&, const json&, const Path&)> check =
      [&](const json& node, const json& doc, const Path& path) {
        for (const auto& [key, value] : doc.items()) {
          Path p = path;
          p.push_back(key);
          SCOPED_TRACE(dotted(p));
          if (!node.contains("properties")) {  // a map (run.target_error): its names' enum
            const json& names = node.at("propertyNames").at("enum");
            ASSERT_NE(std::find(names.begin(), names.end(), key), names.end());
            continue;
          }
          ASSERT_TRUE(node.at("properties").contains(key));
          if (value.is_object()) check(node.at("properties").at(key), value, p);
        }
      };
  for (const char* name : {"standard.json", "dense_frictionless.json"}) {
    SCOPED_TRACE(name);
    check(schema, read_json_file(kExamplesDir + "/" + name), {});
  }
}

}  // namespace

namespace {

// The schema file itself is the contract (check_scene_against_schema, valijson): a document
// it refuses is refused with the key path and the schema's rule, and every shipped example
// and every scene this reader writes pass it.
TEST(SceneSchemaFile, RefusesWhatTheFileRefusesNamingTheKey) {
  using shearcell::proto::check_scene_against_schema;
  using shearcell::proto::SceneError;
  try {
    check_scene_against_schema({{"control", {{"pressure", -1}}}});
    ADD_FAILURE() << "a negative pressure passed the schema";
  } catch (const SceneError& e) {
    EXPECT_EQ(e.key_path(), "control.pressure");
    EXPECT_NE(std::string(e.what()).find("got integer -1"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("scene.schema.json"), std::string::npos) << e.what();
  }
  try {
    check_scene_against_schema({{"material", {{"frictoin", 0.3}}}});
    ADD_FAILURE() << "an unknown key passed the schema";
  } catch (const SceneError& e) {
    EXPECT_NE(std::string(e.what()).find("frictoin"), std::string::npos) << e.what();
  }
  // The full ranges of integers (seed up to 2^64 - 1, integral floats) are the schema's too.
  EXPECT_NO_THROW(check_scene_against_schema(
      {{"seed", std::numeric_limits<std::uint64_t>::max()}, {"grains", {{"count", 500.0}}}}));
  EXPECT_NO_THROW(check_scene_against_schema(
      shearcell::proto::scene_to_json(shearcell::proto::Scene{})));
}

}  // namespace
