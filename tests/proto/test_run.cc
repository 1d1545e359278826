// Tests of the daemon contract: the run resource (proto/run.h) against its golden examples and
// its schema, control merge patches, labels, error codes and problem documents, the ZeroMQ
// message examples against their schemas, and the OpenAPI document. No JSON Schema validator
// is available to C++ here, so, as in test_scene.cc, the schemas are checked by comparing key
// sets with what the C++ writes and with the golden files, and by probing bounds.
#include <gtest/gtest.h>

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <tuple>
#include <vector>

#include "shearcell/proto/columns.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/provenance.h"
#include "shearcell/proto/run.h"
#include "shearcell/proto/run_outputs.h"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using namespace shearcell;
using namespace shearcell::proto;

const fs::path kProtoDir = SHEARCELL_PROTO_DIR;
const fs::path kExamplesDir = SHEARCELL_EXAMPLES_DIR;
constexpr const char* kRunId = "r-3f9a0c1b2d4e";

json read_json_file(const fs::path& path) {
  std::ifstream in(path);
  if (!in) {
    ADD_FAILURE() << "cannot open " << path;
    return json();
  }
  return json::parse(in);
}

std::string read_text_file(const fs::path& path) {
  std::ifstream in(path);
  EXPECT_TRUE(in) << "cannot open " << path;
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

/// Files of `dir` whose name starts with `prefix` and ends with `suffix`, sorted.
std::vector<fs::path> files_in(const fs::path& dir, const std::string& prefix,
                               const std::string& suffix) {
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string name = e.path().filename().string();
    if (e.is_regular_file() && name.starts_with(prefix) && name.ends_with(suffix)) {
      out.push_back(e.path());
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::set<std::string> keys_of(const json& j) {
  std::set<std::string> out;
  for (const auto& item : j.items()) out.insert(item.key());
  return out;
}

/// The ProtoError `f` throws; a test failure if it throws none.
template <class F>
std::optional<ProtoError> error_of(F&& f) {
  try {
    f();
  } catch (const ProtoError& e) {
    return e;
  }
  ADD_FAILURE() << "no ProtoError thrown";
  return std::nullopt;
}

/// f() must throw ProtoError(invalid_argument) whose message begins with `prefix`.
template <class F>
void expect_invalid(F&& f, const std::string& prefix) {
  const auto e = error_of(f);
  if (!e) return;
  EXPECT_EQ(e->code(), ErrorCode::invalid_argument);
  EXPECT_EQ(std::string(e->what()).rfind(prefix, 0), 0U) << e->what();
}

std::vector<fs::path> golden_runs() { return files_in(kProtoDir / "examples", "run_", ".json"); }

// ---------------------------------------------------------------------------------------------
// Schemas: a set of documents found by $id or by path under proto/, and $ref resolution.

struct Located {
  std::string file;  // path under proto/
  const json* root = nullptr;
  const json* node = nullptr;
};

class SchemaSet {
 public:
  SchemaSet() {
    for (const fs::path& dir : {kProtoDir, kProtoDir / "messages"}) {
      for (const fs::path& p : files_in(dir, "", ".json")) add(fs::relative(p, kProtoDir).string());
    }
  }

  Located file(const std::string& rel) const {
    const auto it = docs_.find(rel);
    if (it == docs_.end()) return {};
    return {rel, &it->second, &it->second};
  }

  /// Resolves `ref` as written in `from`: "#/..." inside it, an absolute $id (with fragment),
  /// or a path relative to `from`'s directory. node is nullptr when it does not resolve.
  Located resolve(const Located& from, const std::string& ref) const {
    const auto hash = ref.find('#');
    const std::string target = ref.substr(0, hash);
    const std::string fragment = hash == std::string::npos ? "" : ref.substr(hash + 1);
    Located doc;
    if (target.empty()) {
      doc = {from.file, from.root, from.root};
    } else if (const auto it = ids_.find(target); it != ids_.end()) {
      doc = file(it->second);
    } else {
      const fs::path rel = (fs::path(from.file).parent_path() / target).lexically_normal();
      doc = file(rel.string());
    }
    if (!doc.root) return {};
    if (fragment.empty()) return doc;
    try {
      const json::json_pointer ptr(fragment);
      if (!doc.root->contains(ptr)) return {doc.file, doc.root, nullptr};
      doc.node = &doc.root->at(ptr);
    } catch (const json::exception&) {
      doc.node = nullptr;
    }
    return doc;
  }

  /// Follows $ref chains until a node without $ref.
  Located deref(Located at) const {
    for (int i = 0; i < 16 && at.node && at.node->contains("$ref"); ++i) {
      at = resolve(at, at.node->at("$ref").get<std::string>());
    }
    return at;
  }

  /// The property `key` of the (dereferenced) object schema `at`; node nullptr when absent.
  Located property(const Located& at, const std::string& key) const {
    const Located s = deref(at);
    if (!s.node || !s.node->contains("properties") || !s.node->at("properties").contains(key)) {
      return {s.file, s.root, nullptr};
    }
    return {s.file, s.root, &s.node->at("properties").at(key)};
  }

  const std::map<std::string, json>& docs() const { return docs_; }

 private:
  void add(const std::string& rel) {
    json doc = read_json_file(kProtoDir / rel);
    if (doc.is_object() && doc.contains("$id")) ids_[doc["$id"].get<std::string>()] = rel;
    docs_.emplace(rel, std::move(doc));
  }

  std::map<std::string, json> docs_;
  std::map<std::string, std::string> ids_;
};

const SchemaSet& schemas() {
  static const SchemaSet set;
  return set;
}

std::set<std::string> property_names(const Located& schema) {
  const Located s = schemas().deref(schema);
  if (!s.node || !s.node->contains("properties")) return {};
  return keys_of(s.node->at("properties"));
}

std::set<std::string> required_names(const Located& schema) {
  const Located s = schemas().deref(schema);
  std::set<std::string> out;
  if (s.node && s.node->contains("required")) {
    for (const auto& k : s.node->at("required")) out.insert(k.get<std::string>());
  }
  return out;
}

/// Every key of `doc` is a property of `schema` and every required one is there, at every
/// level (objects and array items), following $refs into other files (the scene schema too).
void expect_schema_keys(const Located& schema, const json& doc, const std::string& path) {
  SCOPED_TRACE(path.empty() ? std::string("(top level)") : path);
  const Located s = schemas().deref(schema);
  ASSERT_TRUE(s.node) << "unresolved schema";
  if (doc.is_array() && s.node->contains("items")) {
    for (std::size_t i = 0; i < doc.size(); ++i) {
      expect_schema_keys({s.file, s.root, &s.node->at("items")}, doc[i],
                         path + "[" + std::to_string(i) + "]");
    }
    return;
  }
  if (!doc.is_object() || !s.node->contains("properties")) return;
  const std::set<std::string> props = property_names(s);
  for (const auto& [key, value] : doc.items()) {
    EXPECT_TRUE(props.count(key)) << "key " << key << " is not in the schema";
  }
  for (const std::string& key : required_names(s)) {
    EXPECT_TRUE(doc.contains(key)) << "required key " << key << " missing";
  }
  for (const auto& [key, value] : doc.items()) {
    const Located sub = schemas().property(s, key);
    if (sub.node) expect_schema_keys(sub, value, path.empty() ? key : path + "." + key);
  }
}

/// Calls f(file, node, where) for every {"$ref": ...} in `j`.
void for_each_ref(const json& j, const std::string& where,
                  const std::function<void(const std::string&, const std::string&)>& f) {
  if (j.is_object()) {
    for (const auto& [key, value] : j.items()) {
      if (key == "$ref" && value.is_string()) f(value.get<std::string>(), where);
      for_each_ref(value, where + "/" + key, f);
    }
  } else if (j.is_array()) {
    for (std::size_t i = 0; i < j.size(); ++i)
      for_each_ref(j[i], where + "/" + std::to_string(i), f);
  }
}

// ---------------------------------------------------------------------------------------------
// A run with every optional field set

proto::Run full_run() {
  proto::Run run;
  run.metadata.id = kRunId;
  run.metadata.labels = {{"project", "rheology"}, {"ig", "0.1"}};
  run.metadata.create_time = "2025-06-02T09:15:00Z";
  run.metadata.generation = 3;
  run.metadata.request_id = "req-1";
  run.spec.scene = parse_scene({{"name", "full"}, {"control", {{"wall_velocity", 1.5}}}});
  run.spec.control = control_of(run.spec.scene);
  run.spec.control.pressure = 2.0;
  run.spec.control_source = {{"via", "rest"},
                             {"request", std::string("PATCH /v1/runs/") + kRunId},
                             {"peer", "127.0.0.1:50000"},
                             {"patch", {{"pressure", 2.0}}}};
  run.status.provenance = proto::provenance_json();
  run.status.executor = {"slurm", 2, "4711", 31337, "node-7"};
  run.status.state = RunState::running;
  run.status.step = 123456789012ULL;
  run.status.time = 12.5;
  run.status.strain = 3.25;
  run.status.phase = "shear";
  run.status.observed_generation = 2;
  run.status.steps_per_second = 4.5e4;
  Condition steady;
  steady.type = "SteadyState";
  steady.status = "True";
  steady.since_strain = 1.5;
  steady.reason = "Stationary";
  steady.message = "all four series stationary";
  steady.last_transition_time = "2025-06-02T09:16:00.5Z";
  run.status.conditions.push_back(steady);
  Condition full;  // a disk that filled, then had room again
  full.type = "StorageFull";
  full.status = "False";
  full.reason = "SpaceAvailable";
  full.message = "the run's writes succeed again";
  full.path = "/var/lib/shearcell/runs/r-0123456789ab/checkpoint.bin";
  full.os_error = "No space left on device";
  full.last_transition_time = "2025-06-02T09:17:00Z";
  run.status.conditions.push_back(full);
  Observables o;
  o.has_bulk = true;
  o.has_network = true;
  o.shear_layer_width = BulkValue{};
  run.status.observables = observables_to_json(o);
  const SteadyStateMonitor monitor(shear_monitor_config(0.5, 0.005, 1.0, 10, 1e-3));
  run.status.statistics = {{"steady_state", steady_state_json(monitor, 2.0, {0, 0.0, "start"})},
                           {"precision", precision_json(Precision{})}};
  run.status.error = "not really";
  run.status.start_time = "2025-06-02T09:15:01Z";
  run.status.end_time = "2025-06-02T09:20:00Z";
  return run;
}

proto::Run minimal_run() {
  proto::Run run;
  run.metadata.id = kRunId;
  run.metadata.create_time = "2025-06-02T09:15:00Z";
  Condition unknown;
  unknown.type = "SteadyState";
  run.status.conditions.push_back(unknown);
  return run;
}

json running_golden() { return read_json_file(kProtoDir / "examples/run_running.json"); }

// ---------------------------------------------------------------------------------------------
// Golden runs

TEST(RunGolden, EveryStateHasAnExample) {
  std::set<std::string> states;
  for (const fs::path& p : golden_runs()) {
    SCOPED_TRACE(p.filename().string());
    const json j = read_json_file(p);
    const std::string state = j.at("status").at("state");
    states.insert(state);
    // run_<state>.json holds a run in that state.
    std::string expected = p.stem().string().substr(4);
    for (char& c : expected) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
    EXPECT_EQ(state, expected);
    if (state == "RUNNING") {
      EXPECT_FALSE(j["status"]["conditions"].empty());
      EXPECT_TRUE(j["status"]["observables"].is_object());
    }
    if (state == "FAILED") {
      EXPECT_FALSE(j["status"].value("error", "").empty());
    }
  }
  EXPECT_EQ(states, (std::set<std::string>{"PENDING", "RUNNING", "PAUSED", "SUCCEEDED", "FAILED",
                                           "CANCELLED"}));
}

TEST(RunGolden, RoundTripIsExact) {
  ASSERT_GE(golden_runs().size(), 6U);
  for (const fs::path& p : golden_runs()) {
    SCOPED_TRACE(p.filename().string());
    const json golden = read_json_file(p);
    const proto::Run run = run_from_json(golden);
    const json written = run_to_json(run);
    EXPECT_EQ(written, golden) << written.dump(2);
    // And the written document reads back to the same document again.
    EXPECT_EQ(run_to_json(run_from_json(written)), written);
  }
}

TEST(RunGolden, GoldenKeysAreSchemaKeys) {
  const Located run_schema = schemas().file("run.schema.json");
  for (const fs::path& p : golden_runs()) {
    SCOPED_TRACE(p.filename().string());
    expect_schema_keys(run_schema, read_json_file(p), "");
  }
}

TEST(RunGolden, RunningExampleCarriesItsValues) {
  const proto::Run run = run_from_json(running_golden());
  EXPECT_EQ(run.metadata.id, kRunId);
  EXPECT_EQ(run.metadata.labels.at("project"), "rheology");
  EXPECT_EQ(run.metadata.request_id, "ig-scan-0.1-seed-1");
  EXPECT_EQ(run.status.state, RunState::running);
  EXPECT_EQ(run.status.phase, "shear");
  ASSERT_EQ(run.status.conditions.size(), 1U);
  EXPECT_EQ(run.status.conditions[0].type, "SteadyState");
  EXPECT_EQ(run.status.conditions[0].status, "True");
  EXPECT_EQ(run.status.conditions[0].since_strain, 2.5);
  EXPECT_EQ(run.spec.control, control_of(run.spec.scene));
  EXPECT_EQ(run.spec.scene.name, "ig-0.1");
}

// ---------------------------------------------------------------------------------------------
// Run round trip and errors

TEST(RunRoundTrip, EveryOptionalField) {
  const proto::Run run = full_run();
  const proto::Run back = run_from_json(run_to_json(run));
  EXPECT_EQ(back.metadata.id, run.metadata.id);
  EXPECT_EQ(back.metadata.labels, run.metadata.labels);
  EXPECT_EQ(back.metadata.create_time, run.metadata.create_time);
  EXPECT_EQ(back.metadata.generation, run.metadata.generation);
  EXPECT_EQ(back.metadata.request_id, run.metadata.request_id);
  EXPECT_EQ(back.spec.scene, run.spec.scene);
  EXPECT_EQ(back.spec.control, run.spec.control);
  EXPECT_EQ(back.spec.control_source, run.spec.control_source);
  EXPECT_EQ(back.status.provenance, run.status.provenance);
  EXPECT_EQ(back.status.state, run.status.state);
  EXPECT_EQ(back.status.step, run.status.step);
  EXPECT_EQ(back.status.time, run.status.time);
  EXPECT_EQ(back.status.strain, run.status.strain);
  EXPECT_EQ(back.status.phase, run.status.phase);
  EXPECT_EQ(back.status.observed_generation, run.status.observed_generation);
  EXPECT_EQ(back.status.steps_per_second, run.status.steps_per_second);
  EXPECT_EQ(back.status.conditions, run.status.conditions);
  EXPECT_EQ(back.status.observables, run.status.observables);
  EXPECT_EQ(back.status.error, run.status.error);
  EXPECT_EQ(back.status.start_time, run.status.start_time);
  EXPECT_EQ(back.status.end_time, run.status.end_time);
  EXPECT_EQ(run_to_json(back), run_to_json(run));
}

TEST(RunRoundTrip, EmptyOptionalsAreLeftOut) {
  const json j = run_to_json(minimal_run());
  EXPECT_EQ(j.at("format"), "shearcell/run/v1");
  EXPECT_FALSE(j["metadata"].contains("request_id"));
  EXPECT_EQ(j["metadata"]["labels"], json::object());
  EXPECT_FALSE(j["status"].contains("error"));
  EXPECT_FALSE(j["status"].contains("start_time"));
  EXPECT_FALSE(j["status"].contains("end_time"));
  EXPECT_TRUE(j["status"]["observables"].is_null());
  EXPECT_EQ(j["status"]["conditions"][0], (json{{"type", "SteadyState"}, {"status", "Unknown"}}));
  EXPECT_EQ(j["status"]["state"], "PENDING");
  EXPECT_EQ(run_to_json(run_from_json(j)), j);
}

TEST(RunRoundTrip, StatusAlone) {
  const RunStatus s = full_run().status;
  const json j = status_to_json(s);
  EXPECT_EQ(j, run_to_json(full_run())["status"]);
  EXPECT_EQ(status_to_json(status_from_json(j)), j);
  expect_invalid([&] { status_from_json(json{{"state", "RUNNING"}}); }, "status.phase: ");
}

TEST(RunErrors, NameTheKeyPath) {
  const json good = running_golden();
  const auto with = [&](const std::string& pointer, const json& value) {
    json j = good;
    j[json::json_pointer(pointer)] = value;
    return j;
  };
  const auto expect_bad = [](const json& j, const std::string& prefix) {
    SCOPED_TRACE(prefix);
    expect_invalid([&] { run_from_json(j); }, prefix);
  };
  expect_bad(json::array(), "document: expected an object");
  expect_bad(with("/frobnicate", 1), "frobnicate: unknown key; known keys: format, metadata");
  expect_bad(with("/status/frobnicate", 1), "status.frobnicate: unknown key");
  expect_bad(with("/status/executor", {{"kind", "docker"}, {"attempt", 1}}),
             "status.executor.kind: expected one of \"threads\", \"process\", \"slurm\"");
  expect_bad(with("/status/executor", {{"kind", "slurm"}}), "status.executor.attempt: ");
  expect_bad(with("/status/executor", {{"kind", "slurm"}, {"attempt", -1}}),
             "status.executor.attempt: must be >= 0");
  expect_bad(with("/format", "shearcell/run/v2"), "format: unsupported run format version");
  expect_bad(with("/format", "other"), "format: unknown format");
  expect_bad(with("/metadata/id", "r-XYZ"), "metadata.id: expected \"r-\" and 12");
  expect_bad(with("/metadata/id", "r-3f9a0c1b2d4"), "metadata.id: ");
  expect_bad(with("/metadata/create_time", "yesterday"),
             "metadata.create_time: expected an RFC 3339");
  expect_bad(with("/metadata/create_time", "2025-06-02T09:15:00+02:00"), "metadata.create_time: ");
  expect_bad(with("/metadata/generation", 0), "metadata.generation: must be >= 1, got 0");
  expect_bad(with("/metadata/generation", 1.5),
             "metadata.generation: expected a non-negative integer");
  expect_bad(with("/metadata/labels/Team", "a"), "metadata.labels.Team: key \"Team\"");
  expect_bad(with("/metadata/labels/team", 3), "metadata.labels.team: expected a string");
  expect_bad(with("/metadata/request_id", "has space"), "metadata.request_id: must be 1 to 128");
  expect_bad(with("/spec/scene/grains/count", 0),
             "spec.scene.grains.count: must be in [1, 10000000]");
  expect_bad(with("/spec/scene", json::array()), "spec.scene: a scene must be a JSON object");
  expect_bad(with("/spec/control/wall_velocity", 1.0),
             "spec.control.wall_velocity and spec.control.inertial_number: mutually exclusive");
  expect_bad(with("/spec/control/pressure", -1), "spec.control.pressure: must be in [1e-12, 1000000000000], got -1");
  expect_bad(with("/status/state", "running"), "status.state: expected one of \"PENDING\"");
  expect_bad(with("/status/phase", "done"),
             "status.phase: expected one of \"compression\", \"shear\"");
  expect_bad(with("/status/step", -1), "status.step: must be >= 0, got -1");
  expect_bad(with("/status/time", -1.0), "status.time: must be >= 0");
  expect_bad(with("/status/observed_generation", 2),
             "status.observed_generation: must be <= metadata.generation (1), got 2");
  expect_bad(with("/status/observables", 3), "status.observables: expected an object or null");
  expect_bad(with("/status/conditions/0/status", "Yes"),
             "status.conditions[0].status: expected one of");
  expect_bad(with("/status/conditions/1", good["status"]["conditions"][0]),
             "status.conditions[1].type: condition \"SteadyState\" given twice");
  expect_bad(with("/status/conditions/0/type", "steady state"), "status.conditions[0].type: ");

  json missing = good;
  missing["metadata"].erase("create_time");
  expect_bad(missing, "metadata.create_time: required key missing");
  missing = good;
  missing.erase("status");
  expect_bad(missing, "status: required key missing");
}

// ---------------------------------------------------------------------------------------------
// Control and merge patches

Control velocity_control(double v) {
  Control c;
  c.pressure = 2.0;
  c.wall_velocity = v;
  c.inertial_number.reset();
  c.gravity = 0.5;
  return c;
}

/// Stress control: S/P = `value` (ratio) or S = `value` m/T^2, at P = 2.
Control stress_control(double value, bool ratio) {
  Control c;
  c.pressure = 2.0;
  c.inertial_number.reset();
  (ratio ? c.stress_ratio : c.shear_stress) = value;
  return c;
}

// Velocity and stress control replace each other as wall_velocity and inertial_number do:
// the drive given wins, every other is cleared.
TEST(MergeControl, StressAndVelocityControlReplaceEachOther) {
  const Control by_ratio = merge_control(velocity_control(1.5), {{"stress_ratio", 0.4}});
  EXPECT_EQ(by_ratio.stress_ratio, 0.4);
  EXPECT_FALSE(by_ratio.wall_velocity || by_ratio.inertial_number || by_ratio.shear_stress);
  EXPECT_EQ(by_ratio.pressure, 2.0);
  EXPECT_EQ(drive_of(by_ratio), WallDrive::stress_ratio);
  const Control by_stress = merge_control(by_ratio, {{"shear_stress", 0.9}});
  EXPECT_EQ(by_stress.shear_stress, 0.9);
  EXPECT_FALSE(by_stress.stress_ratio);
  const Control back = merge_control(by_stress, {{"wall_velocity", 2.0}});
  EXPECT_EQ(back, velocity_control(2.0));
  const Control by_inertial =
      merge_control(by_stress, {{"shear_stress", nullptr}, {"inertial_number", 0.1}});
  EXPECT_EQ(by_inertial.inertial_number, 0.1);
  EXPECT_FALSE(by_inertial.shear_stress);
  for (const Control& c : {by_ratio, by_stress}) EXPECT_EQ(control_from_json(control_to_json(c)), c);
  EXPECT_EQ(control_to_json(by_ratio), (json{{"pressure", 2.0}, {"gravity", 0.5}, {"stress_ratio", 0.4}}));
}

// Bad stress setpoints are refused with the key path and the rule.
TEST(MergeControl, StressControlErrorsNameTheKey) {
  expect_invalid([] { merge_control(Control{}, {{"stress_ratio", 0.4}, {"wall_velocity", 1.0}}); },
                 "control.wall_velocity and control.stress_ratio: mutually exclusive: give one of "
                 "wall_velocity, inertial_number (velocity control), shear_stress and stress_ratio "
                 "(stress control)");
  expect_invalid([] { merge_control(Control{}, {{"shear_stress", 1.0}, {"stress_ratio", 0.4}}); },
                 "control.shear_stress and control.stress_ratio: mutually exclusive");
  expect_invalid([] { merge_control(Control{}, {{"stress_ratio", -0.1}}); },
                 "control.stress_ratio: must be in [0, 10], got -0.1");
  expect_invalid([] { merge_control(Control{}, {{"stress_ratio", 11}}); },
                 "control.stress_ratio: must be in [0, 10], got 11: S/P is an applied friction");
  expect_invalid([] { merge_control(Control{}, {{"shear_stress", -2}}); },
                 "control.shear_stress: must be >= 0, got -2");
  expect_invalid([] { merge_control(Control{}, {{"shear_stress", "high"}}); },
                 "control.shear_stress: expected a number, got string");
  expect_invalid([] { merge_control(stress_control(0.4, true), {{"stress_ratio", nullptr}}); },
                 "control.stress_ratio: cannot be removed without setting control.shear_stress or "
                 "another drive of the moving wall");
  expect_invalid([] { control_from_json({{"pressure", 1}, {"gravity", 0}, {"stress_ratio", 0.3},
                                         {"inertial_number", 0.1}}); },
                 "control.inertial_number and control.stress_ratio: mutually exclusive");
  EXPECT_EQ(merge_control(Control{}, {{"stress_ratio", 0}}).stress_ratio, 0.0);
  EXPECT_EQ(merge_control(Control{}, {{"shear_stress", 0}}).shear_stress, 0.0);
}

// control.protocol (a live S/P protocol): it replaces the drive with stress_ratio = from; a
// patch that leaves it out, or gives it as it is, keeps it; another drive or null ends it;
// it round-trips; conflicts and bad values are refused naming the key.
TEST(MergeControl, AProtocolStartsAndEnds) {
  const json ramp = {{"kind", "ramp"}, {"from", 0.1}, {"to", 0.6}, {"rate", 0.002}};
  const Control on = merge_control(velocity_control(1.5), {{"protocol", ramp}});
  ASSERT_TRUE(on.protocol);
  EXPECT_EQ(*on.protocol, (StressProtocolDef{ProtocolKind::ramp, 0.1, 0.6, 0.002, 0}));
  EXPECT_EQ(on.stress_ratio, 0.1);
  EXPECT_FALSE(on.wall_velocity || on.inertial_number || on.shear_stress);
  EXPECT_EQ(drive_of(on), WallDrive::stress_ratio);
  EXPECT_EQ(control_to_json(on).at("protocol"),
            (json{{"kind", "ramp"}, {"from", 0.1}, {"to", 0.6}, {"rate", 0.002}, {"hold", 0.0}}));
  EXPECT_EQ(control_from_json(control_to_json(on)), on);
  // A pressure change keeps it; so does stress_ratio = from alongside it.
  EXPECT_EQ(merge_control(on, {{"pressure", 3.0}}).protocol, on.protocol);
  EXPECT_EQ(merge_control(velocity_control(1.5), {{"protocol", ramp}, {"stress_ratio", 0.1}}), on);
  // A step with the defaults of run.protocol (rate 1e-3, hold 0).
  const Control step = merge_control(on, {{"protocol", {{"kind", "step"}, {"to", 0.5}, {"hold", 30}}}});
  EXPECT_EQ(*step.protocol, (StressProtocolDef{ProtocolKind::step, 0, 0.5, 1e-3, 30}));
  EXPECT_EQ(step.stress_ratio, 0.0);
  // Another drive, or null, ends it.
  const Control by_velocity = merge_control(on, {{"wall_velocity", 2.0}});
  EXPECT_EQ(by_velocity, velocity_control(2.0));
  const Control by_ratio = merge_control(on, {{"stress_ratio", 0.3}});
  EXPECT_FALSE(by_ratio.protocol);
  EXPECT_EQ(by_ratio.stress_ratio, 0.3);
  const Control ended = merge_control(on, {{"protocol", nullptr}});
  EXPECT_FALSE(ended.protocol);
  EXPECT_EQ(ended.stress_ratio, 0.1);
  EXPECT_FALSE(control_to_json(ended).contains("protocol"));
  // Conflicts and bad values.
  expect_invalid([&] { merge_control(Control{}, {{"protocol", ramp}, {"wall_velocity", 1.0}}); },
                 "control.protocol and control.wall_velocity: mutually exclusive");
  expect_invalid([&] { merge_control(Control{}, {{"protocol", ramp}, {"stress_ratio", 0.2}}); },
                 "control.protocol and control.stress_ratio: the protocol starts from its own S/P");
  expect_invalid([] { merge_control(Control{}, {{"protocol", {{"kind", "none"}}}}); },
                 "control.protocol.kind: expected \"ramp\" or \"step\"");
  expect_invalid([] { merge_control(Control{}, {{"protocol", {{"from", 0.1}}}}); },
                 "control.protocol.kind: required key missing");
  expect_invalid([] { merge_control(Control{}, {{"protocol", {{"kind", "ramp"}, {"rate", 2}}}}); },
                 "control.protocol.rate: must be in (0, 1], got 2");
  expect_invalid([] { merge_control(Control{}, {{"protocol", {{"kind", "ramp"}, {"to", 11}}}}); },
                 "control.protocol.to: must be in [0, 10], got 11");
  expect_invalid([] { merge_control(Control{}, {{"protocol", {{"kind", "ramp"}, {"speed", 1}}}}); },
                 "control.protocol.speed: unknown key");
  expect_invalid([] { merge_control(Control{}, {{"protocol", 0.4}}); },
                 "control.protocol: expected an object");
}

TEST(MergeControl, PressureChangeKeepsWallVelocity) {
  const Control c = merge_control(velocity_control(1.5), {{"pressure", 3.0}});
  EXPECT_EQ(c.pressure, 3.0);
  EXPECT_EQ(c.wall_velocity, 1.5);
  EXPECT_FALSE(c.inertial_number);
  EXPECT_EQ(c.gravity, 0.5);
}

TEST(MergeControl, WallVelocityAndInertialNumberReplaceEachOther) {
  const Control by_inertial = merge_control(velocity_control(1.5), {{"inertial_number", 0.05}});
  EXPECT_EQ(by_inertial.inertial_number, 0.05);
  EXPECT_FALSE(by_inertial.wall_velocity);
  EXPECT_EQ(by_inertial.pressure, 2.0);

  const Control by_velocity = merge_control(by_inertial, {{"wall_velocity", -0.5}});
  EXPECT_EQ(by_velocity.wall_velocity, -0.5);
  EXPECT_FALSE(by_velocity.inertial_number);

  // RFC 7396: null removes; removing the one not set is a no-op.
  const Control switched =
      merge_control(by_velocity, {{"wall_velocity", nullptr}, {"inertial_number", 0.2}});
  EXPECT_EQ(switched.inertial_number, 0.2);
  EXPECT_FALSE(switched.wall_velocity);
  EXPECT_EQ(merge_control(by_velocity, {{"inertial_number", nullptr}}), by_velocity);
}

TEST(MergeControl, EmptyPatchKeepsEverything) {
  EXPECT_EQ(merge_control(velocity_control(1.5), json::object()), velocity_control(1.5));
  EXPECT_EQ(merge_control(Control{}, json::object()), Control{});
}

TEST(MergeControl, NullPressureAndGravityRefused) {
  expect_invalid(
      [] {
        merge_control(Control{}, {{"pressure", nullptr}});
      },
      "control.pressure: cannot be removed (null); give a number in [1e-12, 1000000000000]");
  expect_invalid(
      [] {
        merge_control(Control{}, {{"gravity", nullptr}});
      },
      "control.gravity: cannot be removed (null)");
}

TEST(MergeControl, UnknownKeyRefusedNamingIt) {
  expect_invalid(
      [] {
        merge_control(Control{}, {{"pressure", 2.0}, {"temperature", 300}});
      },
      "control.temperature: unknown key; known keys: pressure, wall_velocity, "
      "inertial_number, gravity");
}

TEST(MergeControl, NegativePressureRefused) {
  const auto e = error_of([] { merge_control(Control{}, {{"pressure", -1}}); });
  ASSERT_TRUE(e);
  EXPECT_STREQ(e->what(), "control.pressure: must be in [1e-12, 1000000000000], got -1");
  EXPECT_EQ(e->code(), ErrorCode::invalid_argument);
}

TEST(MergeControl, RangesAndTypes) {
  expect_invalid(
      [] {
        merge_control(Control{}, {{"pressure", 0}});
      },
      "control.pressure: must be in [1e-12, 1000000000000], got 0");
  expect_invalid(
      [] {
        merge_control(Control{}, {{"inertial_number", 0}});
      },
      "control.inertial_number: must be in [1e-06, 1], got 0");
  expect_invalid(
      [] {
        merge_control(Control{}, {{"inertial_number", 1.5}});
      },
      "control.inertial_number: must be in [1e-06, 1], got 1.5: above 1 the flow is no longer dense");
  EXPECT_EQ(merge_control(Control{}, {{"inertial_number", 1}}).inertial_number, 1.0);
  expect_invalid(
      [] {
        merge_control(Control{}, {{"gravity", -0.1}});
      },
      "control.gravity: must be >= 0, got -0.1");
  EXPECT_EQ(merge_control(Control{}, {{"gravity", 0}}).gravity, 0.0);
  EXPECT_EQ(merge_control(Control{}, {{"wall_velocity", -1e6}}).wall_velocity, -1e6);
  expect_invalid(
      [] {
        merge_control(Control{}, {{"wall_velocity", "fast"}});
      },
      "control.wall_velocity: expected a number, got string");
  expect_invalid(
      [] {
        merge_control(Control{}, {{"pressure", true}});
      },
      "control.pressure: expected a number, got boolean");
}

TEST(MergeControl, StructuralErrors) {
  expect_invalid([] { merge_control(Control{}, json::array()); },
                 "control: a merge patch must be a JSON object");
  expect_invalid(
      [] {
        merge_control(Control{}, {{"wall_velocity", 1.0}, {"inertial_number", 0.1}});
      },
      "control.wall_velocity and control.inertial_number: mutually exclusive");
  // Removing the only shear setpoint leaves the run without one.
  expect_invalid(
      [] {
        merge_control(Control{}, {{"inertial_number", nullptr}});
      },
      "control.inertial_number: cannot be removed without setting control.wall_velocity");
  expect_invalid(
      [] {
        merge_control(velocity_control(1), {{"wall_velocity", nullptr}});
      },
      "control.wall_velocity: cannot be removed without setting control.inertial_number");
}

TEST(MergeControl, ExamplePatchTurnsRunningIntoPausedSetpoints) {
  const json patch = read_json_file(kProtoDir / "examples/control_patch.json");
  const proto::Run running = run_from_json(running_golden());
  const proto::Run paused = run_from_json(read_json_file(kProtoDir / "examples/run_paused.json"));
  EXPECT_EQ(merge_control(running.spec.control, patch), paused.spec.control);
  EXPECT_EQ(paused.metadata.generation, running.metadata.generation + 1);
}

TEST(Control, OfSceneAndDefault) {
  EXPECT_EQ(Control{}, control_of(Scene{}));
  const Control c = control_of(
      parse_scene({{"control", {{"pressure", 3}, {"wall_velocity", 2}, {"gravity", 0.1}}}}));
  EXPECT_EQ(c.pressure, 3.0);
  EXPECT_EQ(c.wall_velocity, 2.0);
  EXPECT_FALSE(c.inertial_number);
  EXPECT_EQ(c.gravity, 0.1);
}

TEST(Control, JsonRoundTrip) {
  for (const Control& c : {Control{}, velocity_control(-2.5)}) {
    EXPECT_EQ(control_from_json(control_to_json(c)), c);
  }
  EXPECT_EQ(control_to_json(velocity_control(1)),
            (json{{"pressure", 2.0}, {"gravity", 0.5}, {"wall_velocity", 1.0}}));
  expect_invalid(
      [] {
        control_from_json({{"gravity", 0}, {"inertial_number", 0.1}});
      },
      "control.pressure: required key missing");
  expect_invalid(
      [] {
        control_from_json({{"pressure", 1}, {"gravity", 0}});
      },
      "control: needs one of control.wall_velocity and control.inertial_number");
}

// ---------------------------------------------------------------------------------------------
// Control schema

TEST(ControlSchema, IdentityAndKeys) {
  const Located control = schemas().file("control.schema.json");
  ASSERT_TRUE(control.node);
  EXPECT_EQ(control.root->at("$id"), "https://shearcell.dev/schemas/control/v1.json");
  EXPECT_EQ(control.root->at("$schema"), "https://json-schema.org/draft/2020-12/schema");
  json emitted = control_to_json(Control{});
  emitted.update(control_to_json(velocity_control(1)));
  emitted.update(control_to_json(stress_control(0.4, /*ratio=*/true)));
  emitted.update(control_to_json(stress_control(0.8, /*ratio=*/false)));
  Control ramp = stress_control(0.1, /*ratio=*/true);
  ramp.protocol = StressProtocolDef{ProtocolKind::ramp, 0.1, 0.6, 1e-3, 5};
  emitted.update(control_to_json(ramp));
  EXPECT_EQ(property_names(control), keys_of(emitted));
  EXPECT_EQ(required_names(control), (std::set<std::string>{"pressure", "gravity"}));
  EXPECT_EQ(property_names(schemas().resolve(control, "#/$defs/patch")), keys_of(emitted));
}

TEST(ControlSchema, BoundsMatchMergeControl) {
  const Located control = schemas().file("control.schema.json");
  int probes = 0;
  for (const Located& schema : {control, schemas().resolve(control, "#/$defs/patch")}) {
    for (const auto& [key, prop] : schema.node->at("properties").items()) {
      if (key == "protocol") continue;  // an object: MergeControl.AProtocolStartsAndEnds
      const auto accepted = [&, k = key](double v) {
        try {
          merge_control(Control{}, {{k, v}});
          return true;
        } catch (const ProtoError& e) {
          EXPECT_NE(std::string(e.what()).find(": must be "), std::string::npos) << e.what();
          return false;
        }
      };
      const auto down = [](double x) { return std::nextafter(x, -INFINITY); };
      const auto up = [](double x) { return std::nextafter(x, INFINITY); };
      SCOPED_TRACE(key);
      if (prop.contains("minimum")) {
        EXPECT_TRUE(accepted(prop["minimum"]));
        EXPECT_FALSE(accepted(down(prop["minimum"])));
        probes += 2;
      }
      if (prop.contains("exclusiveMinimum")) {
        EXPECT_FALSE(accepted(prop["exclusiveMinimum"]));
        EXPECT_TRUE(accepted(up(prop["exclusiveMinimum"])));
        probes += 2;
      }
      if (prop.contains("maximum")) {
        EXPECT_TRUE(accepted(prop["maximum"]));
        EXPECT_FALSE(accepted(up(prop["maximum"])));
        probes += 2;
      }
      if (!prop.contains("minimum") && !prop.contains("exclusiveMinimum")) {
        EXPECT_TRUE(accepted(-1e6));
        ++probes;
      }
    }
  }
  // pressure, wall_velocity, inertial_number, gravity, shear_stress, stress_ratio
  EXPECT_EQ(probes, 2 * (4 + 1 + 4 + 2 + 2 + 4));
}

TEST(ControlSchema, AgreesWithSceneSchemaControl) {
  const Located control = schemas().file("control.schema.json");
  const Located scene_control =
      schemas().resolve(schemas().file("scene.schema.json"), "#/properties/control");
  ASSERT_TRUE(scene_control.node);
  // protocol is a live key only: a scene's protocol is run.protocol, with the same keys.
  std::set<std::string> live = property_names(scene_control);
  live.insert("protocol");
  EXPECT_EQ(property_names(control), live);
  const Located scene_protocol =
      schemas().resolve(schemas().file("scene.schema.json"), "#/properties/run/properties/protocol");
  EXPECT_EQ(property_names(schemas().property(control, "protocol")), property_names(scene_protocol));
  for (const auto& [key, prop] : control.node->at("properties").items()) {
    SCOPED_TRACE(key);
    if (key == "protocol") continue;
    const json& theirs = scene_control.node->at("properties").at(key);
    for (const char* k : {"type", "minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum"}) {
      EXPECT_EQ(prop.value(k, json()), theirs.value(k, json())) << k;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// States, codes, problems

TEST(RunStates, NamesRoundTrip) {
  const std::vector<RunState> all = {RunState::pending,   RunState::running, RunState::paused,
                                     RunState::succeeded, RunState::failed,  RunState::cancelled};
  std::set<std::string> names;
  for (const RunState s : all) {
    names.insert(std::string(state_name(s)));
    EXPECT_EQ(parse_state(state_name(s)), s);
    std::string lower(state_name(s));
    for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    EXPECT_EQ(parse_state(lower), s);
  }
  EXPECT_EQ(names, (std::set<std::string>{"PENDING", "RUNNING", "PAUSED", "SUCCEEDED", "FAILED",
                                          "CANCELLED"}));
  EXPECT_EQ(parse_state("bogus"), std::nullopt);
  EXPECT_EQ(parse_state(""), std::nullopt);
  EXPECT_EQ(parse_state("RUNNINGX"), std::nullopt);
  std::set<RunState> terminal;
  for (const RunState s : all) {
    if (is_terminal(s)) terminal.insert(s);
  }
  EXPECT_EQ(terminal,
            (std::set<RunState>{RunState::succeeded, RunState::failed, RunState::cancelled}));
}

const std::vector<std::tuple<ErrorCode, std::string, int>> kCodeTable = {
    {ErrorCode::invalid_argument, "INVALID_ARGUMENT", 400},
    {ErrorCode::unauthenticated, "UNAUTHENTICATED", 401},
    {ErrorCode::permission_denied, "PERMISSION_DENIED", 403},
    {ErrorCode::not_found, "NOT_FOUND", 404},
    {ErrorCode::conflict, "CONFLICT", 409},
    {ErrorCode::precondition_failed, "PRECONDITION_FAILED", 412},
    {ErrorCode::payload_too_large, "PAYLOAD_TOO_LARGE", 413},
    {ErrorCode::unsupported_version, "UNSUPPORTED_VERSION", 400},
    {ErrorCode::unavailable, "UNAVAILABLE", 503},
    {ErrorCode::internal, "INTERNAL", 500},
};

TEST(ErrorCodes, NamesAndStatuses) {
  for (const auto& [code, name, status] : kCodeTable) {
    EXPECT_EQ(code_name(code), name);
    EXPECT_EQ(http_status(code), status) << name;
    EXPECT_EQ(parse_code(name), code);
  }
  EXPECT_EQ(parse_code("invalid_argument"), std::nullopt);
  EXPECT_EQ(parse_code("TEAPOT"), std::nullopt);
}

TEST(ErrorCodes, SchemaEnumIsTheCodeList) {
  const Located error = schemas().file("messages/error.schema.json");
  std::set<std::string> listed;
  for (const auto& c : error.node->at("properties").at("code").at("enum")) listed.insert(c);
  std::set<std::string> ours;
  for (const auto& [code, name, status] : kCodeTable) ours.insert(name);
  EXPECT_EQ(listed, ours);
}

TEST(ErrorCodes, DaemonDocTableListsEveryCodeWithItsStatus) {
  const std::string doc = read_text_file(kProtoDir / "DAEMON.md");
  for (const auto& [code, name, status] : kCodeTable) {
    const std::regex row("\\|\\s*`" + name + "`\\s*\\|\\s*" + std::to_string(status) + "\\s*\\|");
    EXPECT_TRUE(std::regex_search(doc, row)) << name << " " << status << " not in DAEMON.md";
  }
}

TEST(Problem, Fields) {
  const json p = problem_json(ErrorCode::precondition_failed, "generation is 4, If-Match gave 3",
                              "/v1/runs/r-3f9a0c1b2d4e");
  EXPECT_EQ(p.at("type"), "https://shearcell.dev/problems/precondition_failed");
  EXPECT_EQ(p.at("status"), 412);
  EXPECT_EQ(p.at("code"), "PRECONDITION_FAILED");
  EXPECT_EQ(p.at("detail"), "generation is 4, If-Match gave 3");
  EXPECT_EQ(p.at("instance"), "/v1/runs/r-3f9a0c1b2d4e");
  EXPECT_FALSE(p.at("title").get<std::string>().empty());
  EXPECT_EQ(keys_of(p), property_names(schemas().file("messages/error.schema.json")));

  const json q = problem_json(ErrorCode::not_found, "no run r-000000000000");
  EXPECT_FALSE(q.contains("instance"));
  EXPECT_EQ(q.at("status"), 404);
  EXPECT_EQ(q.at("type"), "https://shearcell.dev/problems/not_found");
  EXPECT_NE(q.at("title"), p.at("title"));
}

TEST(Problem, GoldenIsWhatProblemJsonWrites) {
  const json golden = read_json_file(kProtoDir / "examples/problem.json");
  const auto code = parse_code(golden.at("code").get<std::string>());
  ASSERT_TRUE(code);
  EXPECT_EQ(problem_json(*code, golden.at("detail").get<std::string>(),
                         golden.at("instance").get<std::string>()),
            golden);
  // Its detail is the message merge_control gives for that mistake.
  const auto e = error_of([] { merge_control(Control{}, {{"pressure", -1}}); });
  ASSERT_TRUE(e);
  EXPECT_EQ(golden.at("detail"), e->what());
}

// ---------------------------------------------------------------------------------------------
// Labels

TEST(Labels, ValidOnes) {
  EXPECT_NO_THROW(check_labels({}));
  EXPECT_NO_THROW(check_labels({{"project", "rheology"},
                                {"a", ""},
                                {"0", "X"},
                                {"a.b/c-d_e9", "Mixed-Case_1.2"},
                                {std::string(63, 'k'), std::string(63, 'v')}}));
  std::map<std::string, std::string> many;
  for (char c = 'a'; c < 'a' + 26; ++c) many.try_emplace(std::string(1, c), 1, 'v');
  for (char c = '0'; c < '6'; ++c) many.try_emplace(std::string(1, c), 1, 'v');
  ASSERT_EQ(many.size(), 32U);
  EXPECT_NO_THROW(check_labels(many));
  many["zz"] = "v";
  expect_invalid([&] { check_labels(many); }, "labels: at most 32 labels, got 33");
}

TEST(Labels, InvalidKeysAndValuesNameTheLabel) {
  for (const std::string& key :
       std::vector<std::string>{"Team", "-team", "team-", "te am", "team/", std::string(64, 'k')}) {
    SCOPED_TRACE(key);
    expect_invalid(
        [&] {
          check_labels({{key, "x"}});
        },
        "labels." + key + ": key " + json(key).dump() + " must be 1 to 63 characters");
  }
  expect_invalid([] { check_labels({{"", "x"}}); }, "labels: key \"\" must be");
  expect_invalid(
      [] {
        check_labels({{"team", "a b"}});
      },
      "labels.team: value must be at most 63 characters of [A-Za-z0-9_.-], got \"a b\"");
  expect_invalid([] { check_labels({{"team", std::string(64, 'v')}}); }, "labels.team: value");
  expect_invalid([] { check_labels({{"team", "a/b"}}); }, "labels.team: value");
}

TEST(LabelSelector, Parses) {
  EXPECT_EQ(parse_label_selector("project=rheology, sweep = ig-scan"),
            (std::map<std::string, std::string>{{"project", "rheology"}, {"sweep", "ig-scan"}}));
  EXPECT_EQ(parse_label_selector("a="), (std::map<std::string, std::string>{{"a", ""}}));
  EXPECT_TRUE(parse_label_selector("").empty());
  EXPECT_TRUE(parse_label_selector("  ").empty());
}

TEST(LabelSelector, Errors) {
  expect_invalid([] { parse_label_selector("project"); },
                 "label_selector: expected key=value terms separated by commas, got \"project\"");
  expect_invalid([] { parse_label_selector("a=b,,c=d"); }, "label_selector: expected key=value");
  expect_invalid([] { parse_label_selector("a=b,"); }, "label_selector: expected key=value");
  expect_invalid([] { parse_label_selector("a=b,a=c"); }, "label_selector: key \"a\" given twice");
  expect_invalid([] { parse_label_selector("Bad=x"); }, "label_selector: \"Bad=x\": key \"Bad\"");
  expect_invalid([] { parse_label_selector("a=b=c"); }, "label_selector: \"a=b=c\": value");
}

// ---------------------------------------------------------------------------------------------
// Create requests

TEST(CreateRequest, WrappedAndBare) {
  const json body = read_json_file(kProtoDir / "examples/create_request.json");
  const CreateRequest wrapped = parse_create_request(body);
  EXPECT_EQ(wrapped.scene, load_scene_file((kExamplesDir / "standard.json").string()));
  EXPECT_EQ(wrapped.labels.at("sweep"), "ig-scan");
  EXPECT_EQ(wrapped.request_id, "ig-scan-0.1-seed-1");
  expect_schema_keys(
      {"openapi.json", &schemas().docs().at("openapi.json"),
       &schemas().docs().at("openapi.json")["components"]["schemas"]["CreateRequest"]["oneOf"][0]},
      body, "");

  const CreateRequest bare = parse_create_request(body.at("scene"));
  EXPECT_EQ(bare.scene, wrapped.scene);
  EXPECT_TRUE(bare.labels.empty());
  EXPECT_TRUE(bare.request_id.empty());
  EXPECT_EQ(parse_create_request(json::object()).scene, Scene{});
}

TEST(CreateRequest, Errors) {
  expect_invalid(
      [] {
        parse_create_request({{"scene", {{"grains", {{"count", 0}}}}}});
      },
      "scene.grains.count: must be in [1, 10000000], got 0");
  expect_invalid(
      [] {
        parse_create_request({{"grains", {{"count", 0}}}});
      },
      "grains.count: must be in [1, 10000000], got 0");
  expect_invalid(
      [] {
        parse_create_request({{"scene", 1}});
      },
      "scene: a scene must be a JSON object");
  expect_invalid(
      [] {
        parse_create_request({{"labels", {{"a", "b"}}}});
      },
      "scene: required key missing");
  expect_invalid(
      [] {
        parse_create_request({{"scene", json::object()}, {"extra", 1}});
      },
      "extra: unknown key; known keys: scene, labels, request_id");
  expect_invalid(
      [] {
        parse_create_request({{"scene", json::object()}, {"labels", {{"A", "b"}}}});
      },
      "labels.A: key");
  expect_invalid(
      [] {
        parse_create_request({{"scene", json::object()}, {"request_id", ""}});
      },
      "request_id: must be 1 to 128");
  expect_invalid([] { parse_create_request(json::array()); },
                 "request: the body must be a JSON object");
}

// ---------------------------------------------------------------------------------------------
// Run schema against the C++

TEST(RunSchema, Identity) {
  const Located run = schemas().file("run.schema.json");
  ASSERT_TRUE(run.node);
  EXPECT_EQ(run.root->at("$id"), "https://shearcell.dev/schemas/run/v1.json");
  EXPECT_EQ(run.root->at("$schema"), "https://json-schema.org/draft/2020-12/schema");
  EXPECT_EQ(run.root->at("properties").at("format").at("const"), std::string(kRunFormat));
  const Located spec = schemas().deref(schemas().property(run, "spec"));
  EXPECT_EQ(spec.node->at("properties").at("scene").at("$ref"),
            schemas().file("scene.schema.json").root->at("$id"));
  EXPECT_EQ(spec.node->at("properties").at("control").at("$ref"),
            schemas().file("control.schema.json").root->at("$id"));
}

TEST(RunSchema, PropertyNamesMatchEmittedKeysAtEveryLevel) {
  const json full = run_to_json(full_run());
  const Located run = schemas().file("run.schema.json");
  const auto at = [&](std::initializer_list<const char*> path) {
    Located l = run;
    for (const char* k : path) l = schemas().property(l, k);
    return l;
  };
  EXPECT_EQ(property_names(run), keys_of(full));
  EXPECT_EQ(property_names(at({"metadata"})), keys_of(full["metadata"]));
  EXPECT_EQ(property_names(at({"spec"})), keys_of(full["spec"]));
  EXPECT_EQ(property_names(at({"status"})), keys_of(full["status"]));
  const Located condition = schemas().deref(at({"status", "conditions"}));
  std::set<std::string> condition_keys;  // SteadyState's and StorageFull's together
  for (const json& c : full["status"]["conditions"])
    for (const std::string& k : keys_of(c)) condition_keys.insert(k);
  EXPECT_EQ(property_names({condition.file, condition.root, &condition.node->at("items")}),
            condition_keys);
  // The observables object is observables_to_json's, with every part measured.
  const json& obs = full["status"]["observables"];
  const Located observables = at({"status", "observables"});
  EXPECT_EQ(property_names(observables), keys_of(obs));
  for (const char* part : {"wall", "bulk", "network", "gravity"}) {
    SCOPED_TRACE(part);
    EXPECT_EQ(property_names(schemas().property(observables, part)), keys_of(obs[part]));
  }
  EXPECT_EQ(property_names(schemas().property(observables, "height")), keys_of(obs["height"]));
  // And everything written is described, nested levels included.
  expect_schema_keys(run, full, "");
}

TEST(RunSchema, RequiredKeysAreTheOnesAlwaysWritten) {
  const json minimal = run_to_json(minimal_run());
  const Located run = schemas().file("run.schema.json");
  EXPECT_EQ(required_names(run), keys_of(minimal));
  EXPECT_EQ(required_names(schemas().property(run, "metadata")), keys_of(minimal["metadata"]));
  EXPECT_EQ(required_names(schemas().property(run, "status")), keys_of(minimal["status"]));
  expect_schema_keys(run, minimal, "");
}

TEST(Schemas, ClosedAndDocumentedEverywhere) {
  int leaves = 0;
  const std::function<void(const json&, const std::string&)> check = [&](const json& node,
                                                                         const std::string& where) {
    SCOPED_TRACE(where);
    if (node.contains("oneOf") && !node.contains("properties")) {  // several forms (submit/v1)
      EXPECT_TRUE(node.contains("description") && node["description"].is_string());
      for (std::size_t i = 0; i < node["oneOf"].size(); ++i) {
        check(node["oneOf"][i], where + ".oneOf[" + std::to_string(i) + "]");
      }
    } else if (node.contains("properties")) {
      EXPECT_TRUE(node.contains("description") && node["description"].is_string());
      EXPECT_EQ(node.value("additionalProperties", json(true)), json(false));
      for (const auto& [key, sub] : node["properties"].items()) check(sub, where + "." + key);
    } else if (node.contains("$ref")) {
      EXPECT_TRUE(node.contains("description")) << "a $ref property without a description";
    } else {
      EXPECT_NE(node.value("description", "").find("Unit:"), std::string::npos)
          << "leaf description without a unit";
      ++leaves;
    }
  };
  for (const auto& [file, doc] : schemas().docs()) {
    if (!file.ends_with(".schema.json") || file == "scene.schema.json") continue;
    check(doc, file);
    if (doc.contains("$defs")) {
      for (const auto& [name, def] : doc["$defs"].items()) check(def, file + "#/$defs/" + name);
    }
  }
  EXPECT_GT(leaves, 100);
}

TEST(Schemas, EveryRefResolves) {
  int refs = 0;
  for (const auto& [file, doc] : schemas().docs()) {
    if (!doc.is_object()) continue;
    const Located from{file, &doc, &doc};
    for_each_ref(doc, file, [&](const std::string& ref, const std::string& where) {
      ++refs;
      const Located to = schemas().resolve(from, ref);
      EXPECT_TRUE(to.node) << where << ": $ref " << ref << " does not resolve";
    });
  }
  EXPECT_GT(refs, 50);
  // The resolver does refuse what does not exist.
  const Located run = schemas().file("run.schema.json");
  EXPECT_FALSE(schemas().resolve(run, "#/$defs/nothing").node);
  EXPECT_FALSE(schemas().resolve(run, "nothing.schema.json").node);
  EXPECT_FALSE(schemas().resolve(run, "https://shearcell.dev/schemas/nothing/v1.json").node);
}

TEST(Schemas, IdsAreVersionedAndUnique) {
  std::set<std::string> ids;
  for (const auto& [file, doc] : schemas().docs()) {
    if (!file.ends_with(".schema.json")) continue;
    SCOPED_TRACE(file);
    const std::string id = doc.at("$id");
    EXPECT_TRUE(std::regex_match(
        id, std::regex(R"(https://shearcell\.dev/schemas/[a-z_/]+/v[0-9]+\.json)")))
        << id;
    EXPECT_EQ(doc.at("$schema"), "https://json-schema.org/draft/2020-12/schema");
    EXPECT_TRUE(ids.insert(id).second) << "duplicate $id " << id;
  }
}

// ---------------------------------------------------------------------------------------------
// ZeroMQ messages

struct Example {
  std::string name;  // file stem = message name
  json doc;          // {"socket", "topic"?, "header", "body", ...}
};

std::vector<Example> message_examples() {
  std::vector<Example> out;
  for (const fs::path& p : files_in(kProtoDir / "examples/messages", "", ".json")) {
    out.push_back({p.stem().string(), read_json_file(p)});
  }
  return out;
}

Located message_schema(const std::string& name) {
  return schemas().file("messages/" + name + ".schema.json");
}

/// A request's schema says so in x-socket ("control (request)").
bool is_request(const std::string& name) {
  const Located schema = message_schema(name);
  return schema.root && schema.root->value("x-socket", "").find("(request)") != std::string::npos;
}

/// The closed object form of a body schema: the schema itself, or for a body of several forms
/// (submit/v1: the create request, or the scene alone) its first one.
Located body_form(const Located& schema) {
  if (schema.node && schema.node->contains("oneOf")) {
    return schemas().deref({schema.file, schema.root, &schema.node->at("oneOf").at(0)});
  }
  return schema;
}

TEST(Messages, EveryTypeHasASchemaAndAnExample) {
  std::set<std::string> with_schema;
  for (const auto& [file, doc] : schemas().docs()) {
    if (file.starts_with("messages/") && file != "messages/envelope.schema.json") {
      with_schema.insert(file.substr(9, file.size() - 9 - std::string(".schema.json").size()));
    }
  }
  std::set<std::string> with_example;
  for (const Example& e : message_examples()) with_example.insert(e.name);
  EXPECT_EQ(with_schema, with_example);
  EXPECT_EQ(with_schema,
            (std::set<std::string>{"hello", "hello_reply", "error", "state", "obs", "profile",
                                   "log", "control", "heartbeat", "snapshot", "submit",
                                   "submit_reply", "list", "list_reply", "run", "delete_reply",
                                   "observables", "observables_reply", "files_reply",
                                   "get_file", "file", "get_logs", "logs_reply"}));
}

TEST(Messages, HeaderHasExactlyTheEnvelopeKeys) {
  const Located envelope = schemas().file("messages/envelope.schema.json");
  const std::set<std::string> keys = {"protocol",   "type", "run",      "seq",
                                      "generation", "step", "sim_time", "wall_time"};
  EXPECT_EQ(property_names(envelope), keys);
  EXPECT_EQ(required_names(envelope), keys);
  for (const Example& e : message_examples()) {
    SCOPED_TRACE(e.name);
    const json& h = e.doc.at("header");
    EXPECT_EQ(keys_of(h), keys);
    EXPECT_EQ(h.at("protocol"), std::string(kProtocol));
    EXPECT_EQ(h.at("type"), message_schema(e.name).root->at("x-message-type"));
    EXPECT_EQ(h.at("type"), e.name + "/v1");
    EXPECT_TRUE(h.at("seq").is_number_unsigned());
    EXPECT_TRUE(std::regex_match(h.at("wall_time").get<std::string>(),
                                 std::regex(R"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d{1,9})?Z)")));
    if (h.at("run").is_null() || is_request(e.name)) {
      // Messages about the daemon carry no run clocks, and a client does not know them.
      EXPECT_TRUE(h.at("generation").is_null());
      EXPECT_TRUE(h.at("step").is_null());
      EXPECT_TRUE(h.at("sim_time").is_null());
    } else {
      EXPECT_TRUE(std::regex_match(h.at("run").get<std::string>(), std::regex("r-[0-9a-f]{12}")));
      EXPECT_GE(h.at("generation").get<std::int64_t>(), 1);
      EXPECT_TRUE(h.at("step").is_number_unsigned());
      EXPECT_TRUE(h.at("sim_time").is_number());
    }
  }
  EXPECT_EQ(kProtocol,
            "shearcell/" + std::to_string(kProtocolMajor) + "." + std::to_string(kProtocolMinor));
}

TEST(Messages, BodyHasExactlyTheKeysItsSchemaLists) {
  for (const Example& e : message_examples()) {
    SCOPED_TRACE(e.name);
    const Located schema = body_form(message_schema(e.name));
    ASSERT_TRUE(schema.node);
    EXPECT_EQ(schema.node->value("additionalProperties", json(true)), json(false));
    EXPECT_EQ(keys_of(e.doc.at("body")), property_names(schema));
    expect_schema_keys(schema, e.doc.at("body"), "body");
  }
}

TEST(Messages, TopicsAndSockets) {
  const std::regex topic_shape(R"((r/r-[0-9a-f]{12}/(state|obs|profile|log)/|sys/hb/))");
  for (const Example& e : message_examples()) {
    SCOPED_TRACE(e.name);
    const json& schema = *message_schema(e.name).root;
    const std::string socket = e.doc.at("socket");
    EXPECT_TRUE(socket == "control" || socket == "data" || socket == "snapshot") << socket;
    if (schema.contains("x-topic")) {
      // Published: the topic frame is the schema's, with the run of the header.
      std::string topic = schema.at("x-topic");
      if (const auto pos = topic.find("<run>"); pos != std::string::npos) {
        topic.replace(pos, 5, e.doc.at("header").at("run").get<std::string>());
      }
      EXPECT_EQ(e.doc.at("topic"), topic);
      EXPECT_TRUE(std::regex_match(topic, topic_shape)) << topic;
      EXPECT_EQ(socket, "data");
    } else {
      EXPECT_FALSE(e.doc.contains("topic")) << "a reply has no topic frame";
      EXPECT_NE(socket, "data");
    }
  }
}

json example_body(const std::string& name) {
  return read_json_file(kProtoDir / ("examples/messages/" + name + ".json")).at("body");
}

TEST(Messages, StateBodyIsTheRunStatusAndControl) {
  const json body = example_body("state");
  EXPECT_EQ(status_to_json(status_from_json(body.at("status"))), body.at("status"));
  EXPECT_EQ(control_to_json(control_from_json(body.at("control"))), body.at("control"));
  const json golden = running_golden();
  EXPECT_EQ(body.at("status"), golden.at("status"));
  EXPECT_EQ(body.at("control"), golden.at("spec").at("control"));
}

TEST(Messages, ControlAnnouncementCarriesGenerationAndSetpoints) {
  const json m = read_json_file(kProtoDir / "examples/messages/control.json");
  const json& body = m.at("body");
  EXPECT_EQ(body.at("generation"), m.at("header").at("generation"));
  EXPECT_EQ(body.at("step"), m.at("header").at("step"));
  EXPECT_EQ(body.at("time"), m.at("header").at("sim_time"));
  EXPECT_EQ(control_to_json(control_from_json(body.at("control"))), body.at("control"));
  // Announced on the state topic, so that a state follower sees changes in order.
  EXPECT_EQ(message_schema("control").root->at("x-topic"),
            message_schema("state").root->at("x-topic"));
}

TEST(Messages, ObsBodyIsTheObservableColumnsWithoutStepAndTime) {
  // obs/v1 is made from the observables page's columns (columns.h), step and time in the
  // envelope: its keys are the schema's, all required, stress control's included.
  const std::set<std::string> props = property_names(message_schema("obs"));
  EXPECT_EQ(keys_of(obs_json(SeriesRow{})), props);
  EXPECT_EQ(required_names(message_schema("obs")), props);
  for (const char* k : {"wall_velocity", "stress_ratio", "wall_inertial_number", "flow"})
    EXPECT_TRUE(props.count(k)) << k;
  std::set<std::string> page;
  for (const auto& c : observable_columns()) page.insert(c.name);
  page.erase("step");
  page.erase("time");
  EXPECT_EQ(page, props);
  std::set<std::string> verdicts;
  for (const auto& v : message_schema("obs").node->at("properties").at("steady").at("enum")) {
    verdicts.insert(v);
  }
  EXPECT_EQ(verdicts, (std::set<std::string>{"unknown", "transient", "steady"}));
  std::set<std::string> conditions;
  for (const auto& v : message_schema("obs").node->at("properties").at("flow").at("enum")) {
    conditions.insert(v);
  }
  EXPECT_EQ(conditions, (std::set<std::string>{"unknown", "flowing", "jammed"}));
  // A stress-controlled sample: its values, a word for the condition, null for what is not
  // finite (a time sample's bulk columns).
  SeriesRow row;
  row.shearing = true;
  row.wall_velocity = 0.25;
  row.stress_ratio = 0.3;
  row.wall_inertial_number = 1e-3;
  row.flow = FlowState::jammed;
  row.bulk_friction = std::nan("");
  const json body = obs_json(row);
  EXPECT_EQ(body.at("wall_velocity"), 0.25);
  EXPECT_EQ(body.at("stress_ratio"), 0.3);
  EXPECT_EQ(body.at("wall_inertial_number"), 1e-3);
  EXPECT_EQ(body.at("flow"), "jammed");
  EXPECT_TRUE(body.at("friction").is_null());
}

TEST(Messages, ProfileColumnsAreThoseOfProfilesCsv) {
  const std::string csv = profiles_csv(Observables{});
  std::set<std::string> columns;
  std::stringstream header(csv.substr(0, csv.find('\n')));
  for (std::string cell; std::getline(header, cell, ',');)
    columns.insert(cell.substr(0, cell.find('[')));
  EXPECT_EQ(columns.size(), 22U);
  std::set<std::string> arrays;
  const Located schema = message_schema("profile");
  for (const auto& [key, prop] : schema.node->at("properties").items()) {
    if (prop.value("type", "") == "array") arrays.insert(key);
  }
  EXPECT_EQ(arrays, columns);
  // Every column of the example has one entry per bin.
  const json body = example_body("profile");
  for (const std::string& c : columns) EXPECT_EQ(body.at(c).size(), body.at("y").size()) << c;
}

TEST(Messages, SnapshotFramesAreLittleEndianFloat64Columns) {
  const json m = read_json_file(kProtoDir / "examples/messages/snapshot.json");
  const json& body = m.at("body");
  EXPECT_EQ(body.at("dtype"), "<f8");
  const std::vector<std::string> order = {"x", "y", "vx", "vy", "omega", "r"};
  EXPECT_EQ(body.at("columns"), json(order));
  EXPECT_EQ(message_schema("snapshot").node->at("properties").at("columns").at("const"),
            json(order));
  const std::size_t count = body.at("count");
  ASSERT_EQ(m.at("frames_hex").size(), order.size());
  for (std::size_t k = 0; k < order.size(); ++k) {
    SCOPED_TRACE(order[k]);
    const std::string hex = m["frames_hex"][k];
    ASSERT_EQ(hex.size(), 2 * 8 * count);  // count values of 8 bytes, no padding
    std::vector<unsigned char> bytes;
    for (std::size_t i = 0; i < hex.size(); i += 2) {
      bytes.push_back(static_cast<unsigned char>(std::stoi(hex.substr(i, 2), nullptr, 16)));
    }
    const json& expected = m.at("frames_decoded").at(order[k]);
    ASSERT_EQ(expected.size(), count);
    for (std::size_t i = 0; i < count; ++i) {
      std::uint64_t bits = 0;
      for (int b = 7; b >= 0; --b) bits = (bits << 8) | bytes[8 * i + static_cast<std::size_t>(b)];
      EXPECT_EQ(std::bit_cast<double>(bits), expected[i].get<double>()) << "value " << i;
    }
  }
}

TEST(Messages, ErrorBodyIsAProblemDocument) {
  const json body = example_body("error");
  const auto code = parse_code(body.at("code").get<std::string>());
  ASSERT_TRUE(code);
  EXPECT_EQ(problem_json(*code, body.at("detail").get<std::string>(),
                         body.at("instance").get<std::string>()),
            body);
}

TEST(Messages, HeartbeatListsTopicsWithTheirLastSeq) {
  std::map<std::string, std::uint64_t> published;
  for (const Example& e : message_examples()) {
    if (e.doc.contains("topic")) {
      const std::string topic = e.doc.at("topic");
      published[topic] =
          std::max(published[topic], e.doc.at("header").at("seq").get<std::uint64_t>());
    }
  }
  const json body = example_body("heartbeat");
  for (const auto& [topic, seq] : body.at("last_seq").items()) {
    SCOPED_TRACE(topic);
    EXPECT_TRUE(
        std::regex_match(topic, std::regex(R"(r/r-[0-9a-f]{12}/(state|obs|profile|log)/)")));
    // No example message on that topic is later than what the heartbeat says.
    if (published.count(topic)) {
      EXPECT_GE(seq.get<std::uint64_t>(), published[topic]);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// ZeroMQ requests for the REST operations: the same documents as the routes

const json& openapi();

std::set<std::string> openapi_property_names(const json& schema) {
  return keys_of(schema.at("properties"));
}

TEST(Messages, SubmitBodyIsTheCreateRequest) {
  const json body = example_body("submit");
  EXPECT_EQ(body, read_json_file(kProtoDir / "examples/create_request.json"));
  const CreateRequest parsed = parse_create_request(body);
  EXPECT_EQ(parsed.request_id, body.at("request_id"));
  const json& forms = message_schema("submit").node->at("oneOf");
  ASSERT_EQ(forms.size(), 2U);
  const json& rest = openapi().at("components").at("schemas").at("CreateRequest").at("oneOf");
  EXPECT_EQ(keys_of(forms[0].at("properties")), openapi_property_names(rest[0]));
  EXPECT_EQ(forms[0].at("required"), rest[0].at("required"));
  // The other form is the scene alone, which the reader takes as well.
  EXPECT_EQ(forms[1].at("$ref"), schemas().file("scene.schema.json").root->at("$id"));
  EXPECT_EQ(parse_create_request(body.at("scene")).scene, parsed.scene);
}

TEST(Messages, RunRepliesCarryTheRunResource) {
  const json submitted = example_body("submit_reply");
  EXPECT_EQ(keys_of(submitted), (std::set<std::string>{"run", "created"}));
  EXPECT_EQ(run_to_json(run_from_json(submitted.at("run"))), submitted.at("run"));
  EXPECT_EQ(submitted.at("run").at("status").at("state"), "PENDING");
  EXPECT_EQ(submitted.at("run").at("metadata").at("request_id"),
            example_body("submit").at("request_id"));

  // get/v1 answers with run/v1, whose body is the run document itself.
  const json m = read_json_file(kProtoDir / "examples/messages/run.json");
  EXPECT_EQ(m.at("body"), running_golden());
  EXPECT_EQ(property_names(message_schema("run")),
            property_names(schemas().file("run.schema.json")));
  EXPECT_EQ(required_names(message_schema("run")),
            required_names(schemas().file("run.schema.json")));
  EXPECT_EQ(m.at("header").at("run"), m.at("body").at("metadata").at("id"));
  EXPECT_EQ(m.at("header").at("generation"), m.at("body").at("metadata").at("generation"));
  EXPECT_EQ(m.at("header").at("step"), m.at("body").at("status").at("step"));

  const json deleted = read_json_file(kProtoDir / "examples/messages/delete_reply.json");
  EXPECT_EQ(deleted.at("body").at("run"), deleted.at("header").at("run"));
  EXPECT_TRUE(deleted.at("body").at("cancelled").is_boolean());
}

TEST(Messages, ListIsGetRunsAndItsPage) {
  std::set<std::string> params;
  for (const auto& p : openapi().at("paths").at("/v1/runs").at("get").at("parameters")) {
    params.insert(p.at("name"));
  }
  EXPECT_EQ(property_names(message_schema("list")), params);
  EXPECT_TRUE(required_names(message_schema("list")).empty());
  const json& rest = openapi().at("components").at("schemas").at("RunList");
  EXPECT_EQ(property_names(message_schema("list_reply")), openapi_property_names(rest));
  const json body = example_body("list_reply");
  for (const json& run : body.at("runs")) EXPECT_EQ(run_to_json(run_from_json(run)), run);
  // The filter of the example request holds for the page.
  const json query = example_body("list");
  const auto selector = parse_label_selector(query.at("label_selector").get<std::string>());
  ASSERT_EQ(body.at("runs").size(), query.at("limit").get<std::size_t>());
  for (const json& run : body.at("runs")) {
    EXPECT_EQ(run.at("status").at("state"), query.at("state"));
    for (const auto& [k, v] : selector) EXPECT_EQ(run.at("metadata").at("labels").at(k), v);
  }
}

TEST(Messages, ObservablesReplyIsTheObservablesPage) {
  const json& page = openapi().at("components").at("schemas").at("ObservablesPage");
  const Located reply = message_schema("observables_reply");
  EXPECT_EQ(property_names(reply), openapi_property_names(page));
  EXPECT_EQ(required_names(reply), required_names({"openapi.json", &openapi(), &page}));
  const Located columns = schemas().property(reply, "columns");
  EXPECT_EQ(property_names(columns), openapi_property_names(page.at("properties").at("columns")));
  // step and time, then the keys of obs/v1.
  std::set<std::string> expected = property_names(message_schema("obs"));
  expected.insert("step");
  expected.insert("time");
  EXPECT_EQ(property_names(columns), expected);
  EXPECT_EQ(required_names(columns), expected);

  EXPECT_EQ(property_names(message_schema("observables")),
            (std::set<std::string>{"since_step", "limit"}));
  const json request = example_body("observables");
  const json m = read_json_file(kProtoDir / "examples/messages/observables_reply.json");
  const json& body = m.at("body");
  EXPECT_EQ(body.at("run"), m.at("header").at("run"));
  EXPECT_EQ(body.at("since_step"), request.at("since_step"));
  const std::size_t n = body.at("columns").at("step").size();
  ASSERT_GT(n, 0U);
  EXPECT_LE(n, request.at("limit").get<std::size_t>());
  for (const auto& [name, values] : body.at("columns").items()) EXPECT_EQ(values.size(), n) << name;
  EXPECT_GE(body.at("columns").at("step")[0], request.at("since_step"));
  EXPECT_EQ(body.at("next_since_step"),
            body.at("columns").at("step")[n - 1].get<std::uint64_t>() + 1);
  // The last sample is the obs/v1 example, published at that step.
  const json obs = read_json_file(kProtoDir / "examples/messages/obs.json");
  EXPECT_EQ(body.at("columns").at("step")[n - 1], obs.at("header").at("step"));
  EXPECT_EQ(body.at("columns").at("time")[n - 1], obs.at("header").at("sim_time"));
  for (const auto& [key, value] : obs.at("body").items()) {
    EXPECT_EQ(body.at("columns").at(key)[n - 1], value) << key;
  }
}

TEST(Messages, HelloReplyNamesEveryMessageType) {
  const json formats = example_body("hello_reply").at("formats");
  EXPECT_EQ(formats.at("run"), std::string(kRunFormat));
  for (const Example& e : message_examples()) {
    SCOPED_TRACE(e.name);
    // A message type, or the document of that name (run/v1's body is the run document; the
    // observables/v1 request shares its name with the observables document).
    ASSERT_TRUE(formats.contains(e.name));
    const std::string f = formats.at(e.name);
    EXPECT_TRUE(f == e.name + "/v1" || f == "shearcell/" + e.name + "/v1") << f;
  }
  for (const auto& [name, value] : formats.items()) {
    const std::string f = value;
    if (f.starts_with("shearcell/")) continue;  // a document format
    EXPECT_EQ(f, name + "/v1");
    EXPECT_TRUE(message_schema(name).root) << "no schema for " << f;
  }
}

// ---------------------------------------------------------------------------------------------
// OpenAPI

const json& openapi() { return schemas().docs().at("openapi.json"); }

TEST(OpenApi, ParsesAsOpenApi31) {
  const json& doc = openapi();
  ASSERT_TRUE(doc.is_object());
  EXPECT_TRUE(doc.at("openapi").get<std::string>().starts_with("3.1."));
  EXPECT_TRUE(doc.at("info").at("title").is_string());
  EXPECT_TRUE(doc.at("info").at("version").is_string());
  EXPECT_TRUE(doc.at("paths").is_object());
}

TEST(OpenApi, EveryRouteIsThere) {
  const std::vector<std::pair<std::string, std::string>> routes = {
      {"/v1", "get"},
      {"/v1/runs", "post"},
      {"/v1/runs", "get"},
      {"/v1/runs/{id}", "get"},
      {"/v1/runs/{id}", "patch"},
      {"/v1/runs/{id}", "delete"},
      {"/v1/runs/{id}:pause", "post"},
      {"/v1/runs/{id}:resume", "post"},
      {"/v1/runs/{id}:cancel", "post"},
      {"/v1/runs/{id}/observables", "get"},
      {"/v1/runs/{id}/profiles/latest", "get"},
      {"/v1/runs/{id}/snapshot", "get"},
      {"/v1/runs/{id}/files", "get"},
      {"/v1/runs/{id}/files/{name}", "get"},
      {"/v1/runs/{id}/logs", "get"},
      {"/v1/runs/{id}/events", "get"},
      {"/v1/openapi.json", "get"},
      {"/livez", "get"},
      {"/readyz", "get"},
      {"/metrics", "get"},
      {"/", "get"},
      {"/ui/{file}", "get"},
  };
  const json& paths = openapi().at("paths");
  std::set<std::string> operation_ids;
  for (const auto& [path, method] : routes) {
    SCOPED_TRACE(method + " " + path);
    ASSERT_TRUE(paths.contains(path));
    ASSERT_TRUE(paths.at(path).contains(method));
    const json& op = paths.at(path).at(method);
    EXPECT_TRUE(op.at("responses").is_object());
    EXPECT_TRUE(operation_ids.insert(op.at("operationId").get<std::string>()).second);
  }
  // No route the list does not know.
  std::size_t operations = 0;
  for (const auto& [path, item] : paths.items()) {
    for (const auto& [key, value] : item.items()) {
      if (key != "parameters") ++operations;
    }
  }
  EXPECT_EQ(operations, routes.size());
}

TEST(OpenApi, EveryRefResolvesToAComponentOrAFileUnderProto) {
  const Located doc = schemas().file("openapi.json");
  int refs = 0;
  for_each_ref(openapi(), "", [&](const std::string& ref, const std::string& where) {
    ++refs;
    SCOPED_TRACE(where + ": " + ref);
    if (ref.starts_with("#")) {
      EXPECT_TRUE(ref.starts_with("#/components/"));
    } else {
      const std::string file = ref.substr(0, ref.find('#'));
      EXPECT_TRUE(fs::is_regular_file(kProtoDir / file)) << file;
    }
    EXPECT_TRUE(schemas().resolve(doc, ref).node) << "does not resolve";
  });
  EXPECT_GT(refs, 40);
}

TEST(OpenApi, ResponsesUseTheRunAndProblemSchemas) {
  const Located doc = schemas().file("openapi.json");
  const json& components = openapi().at("components");
  EXPECT_EQ(components.at("schemas").at("Run").at("$ref"), "run.schema.json");
  EXPECT_EQ(components.at("schemas").at("Problem").at("$ref"), "messages/error.schema.json");
  int errors = 0;
  for (const auto& [path, item] : openapi().at("paths").items()) {
    for (const auto& [method, op] : item.items()) {
      if (method == "parameters") continue;
      for (const auto& [status, response] : op.at("responses").items()) {
        SCOPED_TRACE(method + " " + path + " " + status);
        if (status[0] != '4' && status[0] != '5') continue;
        ++errors;
        const Located r = schemas().deref({doc.file, doc.root, &response});
        ASSERT_TRUE(r.node);
        ASSERT_TRUE(r.node->at("content").contains("application/problem+json"));
        EXPECT_EQ(r.node->at("content").at("application/problem+json").at("schema").at("$ref"),
                  "#/components/schemas/Problem");
      }
    }
  }
  EXPECT_GT(errors, 30);
  // The run routes answer with the run resource.
  const json& get = openapi().at("paths").at("/v1/runs/{id}").at("get");
  EXPECT_EQ(
      get.at("responses").at("200").at("content").at("application/json").at("schema").at("$ref"),
      "#/components/schemas/Run");
}

TEST(OpenApi, CreatePatchAndEvents) {
  const json& paths = openapi().at("paths");
  const json& post = paths.at("/v1/runs").at("post");
  EXPECT_TRUE(post.at("responses").at("201").at("headers").contains("Location"));
  EXPECT_EQ(post.at("requestBody").at("content").at("application/json").at("schema").at("$ref"),
            "#/components/schemas/CreateRequest");
  const json& patch = paths.at("/v1/runs/{id}").at("patch");
  EXPECT_TRUE(patch.at("responses").contains("412"));
  EXPECT_EQ(patch.at("parameters").at(0).at("$ref"), "#/components/parameters/IfMatch");
  EXPECT_EQ(openapi().at("components").at("parameters").at("IfMatch").at("name"), "If-Match");
  EXPECT_TRUE(patch.at("requestBody").at("content").contains("application/merge-patch+json"));
  const json& list = paths.at("/v1/runs").at("get");
  std::set<std::string> params;
  for (const auto& p : list.at("parameters")) params.insert(p.at("name"));
  EXPECT_EQ(params, (std::set<std::string>{"state", "label_selector", "limit", "page_token"}));
  const json& obs = paths.at("/v1/runs/{id}/observables").at("get");
  params.clear();
  for (const auto& p : obs.at("parameters")) {
    if (p.contains("name")) params.insert(p.at("name"));
  }
  EXPECT_EQ(params, (std::set<std::string>{"since_step", "format"}));
  EXPECT_TRUE(obs.at("responses").at("200").at("content").contains("text/csv"));
  const json& events = paths.at("/v1/runs/{id}/events").at("get");
  EXPECT_TRUE(events.at("responses").at("200").at("content").contains("text/event-stream"));
  bool last_event_id = false;
  for (const auto& p : events.at("parameters")) {
    last_event_id |= p.value("name", "") == "Last-Event-ID" && p.value("in", "") == "header";
  }
  EXPECT_TRUE(last_event_id);
  EXPECT_TRUE(paths.at("/metrics")
                  .at("get")
                  .at("responses")
                  .at("200")
                  .at("content")
                  .begin()
                  .key()
                  .starts_with("text/plain"));
}

TEST(OpenApi, DeleteCancelsALiveRunInsteadOfRefusingIt) {
  const json& del = openapi().at("paths").at("/v1/runs/{id}").at("delete").at("responses");
  EXPECT_TRUE(del.contains("204"));
  EXPECT_TRUE(del.contains("404"));
  EXPECT_FALSE(del.contains("409"));
  // Pause and resume still refuse terminal runs.
  for (const char* action :
       {"/v1/runs/{id}:pause", "/v1/runs/{id}:resume", "/v1/runs/{id}:cancel"}) {
    EXPECT_TRUE(openapi().at("paths").at(action).at("post").at("responses").contains("409"))
        << action;
  }
}

TEST(OpenApi, BearerAuthOptionalOnLoopbackAndNeverOnProbes) {
  const json& scheme = openapi().at("components").at("securitySchemes").at("bearerAuth");
  EXPECT_EQ(scheme.at("type"), "http");
  EXPECT_EQ(scheme.at("scheme"), "bearer");
  EXPECT_EQ(openapi().at("security"), (json{json::object(), {{"bearerAuth", json::array()}}}));
  EXPECT_EQ(openapi().at("paths").at("/livez").at("get").at("security"), json::array());
  EXPECT_EQ(openapi().at("paths").at("/readyz").at("get").at("security"), json::array());
}

TEST(OpenApi, ExternalExamplesExistAndAreValidDocuments) {
  int examples = 0;
  const std::function<void(const json&)> walk = [&](const json& j) {
    if (j.is_object()) {
      for (const auto& [key, value] : j.items()) {
        if (key == "externalValue") {
          ++examples;
          EXPECT_TRUE(fs::is_regular_file(kProtoDir / value.get<std::string>())) << value;
        }
        walk(value);
      }
    } else if (j.is_array()) {
      for (const auto& v : j) walk(v);
    }
  };
  walk(openapi());
  EXPECT_GE(examples, 4);
}

}  // namespace
