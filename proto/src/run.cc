// The run resource (shearcell/run/v1), its control block and the error codes of the daemon
// protocol. Readers are strict: unknown keys are refused at every level and every message
// begins with the dotted key path of the offending value, as the scene reader's do
// ("spec.control.pressure: must be > 0, got -1"). The small object reader below mirrors the
// one of scene.cc instead of sharing it, because that one throws SceneError and this one
// ProtoError; the wording of the messages is the same.
#include "shearcell/proto/run.h"
#include "control_keys.h"
#include "json_text.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <cmath>
#include <initializer_list>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <limits>
#include <set>
#include <utility>

namespace shearcell::proto {

using nlohmann::json;

namespace {

// ---------------------------------------------------------------------------------------------
// Formatting

using detail::format_number;
using detail::json_quoted;
using detail::type_description;

[[noreturn]] void fail(const std::string& where, const std::string& problem) {
  throw ProtoError(ErrorCode::invalid_argument, where + ": " + problem);
}

// ---------------------------------------------------------------------------------------------
// Ranges (the same wording as the scene reader: "must be in (0, 10], got 11")

using detail::Range;

// The control keys and ranges are scene.cc's too: control_keys.h.
using detail::kControlKeys;
using detail::kProtocolHoldRange;
using detail::kProtocolKeys;
using detail::kProtocolRateRange;
using detail::kGravityRange;
using detail::kInertialNumberRange;
using detail::kPressureRange;
using detail::kDriveKeys;
using detail::kShearStressRange;
using detail::kStressRatioRange;
using detail::kWallVelocityRange;

// ---------------------------------------------------------------------------------------------
// Object: one JSON object of a document, the path that leads to it, and its known keys.

class Object {
 public:
  Object(const json& node, std::string path, std::initializer_list<std::string_view> keys)
      : Object(node, std::move(path), std::vector<std::string_view>(keys)) {}
  Object(const json& node, std::string path, std::vector<std::string_view> keys)
      : node_(node), path_(std::move(path)), keys_(std::move(keys)) {
    if (!node_.is_object()) {
      fail(path_.empty() ? std::string("document") : path_,
           "expected an object, got " + type_description(node_));
    }
    for (const auto& item : node_.items()) {
      if (std::find(keys_.begin(), keys_.end(), item.key()) == keys_.end()) {
        std::string known;
        for (const auto k : keys_) known += (known.empty() ? "" : ", ") + std::string(k);
        fail(path_of(item.key()), "unknown key; known keys: " + known);
      }
    }
  }

  std::string path_of(std::string_view key) const {
    return path_.empty() ? std::string(key) : path_ + "." + std::string(key);
  }

  /// The value at `key`, or nullptr when absent or null.
  const json* find(std::string_view key) const {
    const auto it = node_.find(std::string(key));
    return (it == node_.end() || it->is_null()) ? nullptr : &*it;
  }

  const json& required(std::string_view key) const {
    const json* v = find(key);
    if (!v) fail(path_of(key), "required key missing");
    return *v;
  }

  double number(std::string_view key, const json& v, Range range) const {
    if (!v.is_number()) fail(path_of(key), "expected a number, got " + type_description(v));
    const double x = v.get<double>();
    if (!std::isfinite(x)) fail(path_of(key), "must be a finite number, got " + format_number(x));
    if (!range.contains(x)) {
      fail(path_of(key), range.violation(x, format_number(x)));
    }
    return x;
  }
  double number(std::string_view key, Range range) const {
    return number(key, required(key), range);
  }
  std::optional<double> optional_number(std::string_view key, Range range) const {
    const json* v = find(key);
    return v ? std::optional(number(key, *v, range)) : std::nullopt;
  }

  /// A JSON integer >= min (a number with a fraction, or a float literal, is refused).
  std::uint64_t count(std::string_view key, std::uint64_t min = 0) const {
    const json& v = required(key);
    if (!v.is_number_integer()) {
      fail(path_of(key), "expected a non-negative integer, got " + type_description(v));
    }
    if (!v.is_number_unsigned() && v.get<std::int64_t>() < 0) {
      fail(path_of(key), "must be >= " + std::to_string(min) + ", got " + v.dump());
    }
    const auto n = v.get<std::uint64_t>();
    if (n < min) fail(path_of(key), "must be >= " + std::to_string(min) + ", got " + v.dump());
    return n;
  }

  std::string string(std::string_view key, const json& v) const {
    if (!v.is_string()) fail(path_of(key), "expected a string, got " + type_description(v));
    return v.get<std::string>();
  }
  std::string string(std::string_view key) const { return string(key, required(key)); }
  /// Empty when absent or null; when given, it must not be empty.
  std::string optional_string(std::string_view key) const {
    const json* v = find(key);
    if (!v) return {};
    std::string s = string(key, *v);
    if (s.empty()) fail(path_of(key), "must not be empty (leave the key out instead)");
    return s;
  }

 private:
  const json& node_;
  std::string path_;
  std::vector<std::string_view> keys_;
};

// ---------------------------------------------------------------------------------------------
// Field formats

// ASCII only, whatever the locale.
bool is_lower_hex(char c) { return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'); }
bool is_digit(char c) { return c >= '0' && c <= '9'; }
bool is_upper(char c) { return c >= 'A' && c <= 'Z'; }
bool is_alnum(char c) { return is_digit(c) || is_upper(c) || (c >= 'a' && c <= 'z'); }

/// "r-" followed by 12 lowercase hexadecimal digits.
bool is_run_id(std::string_view s) {
  return s.size() == 14 && s.starts_with("r-") && std::all_of(s.begin() + 2, s.end(), is_lower_hex);
}

/// RFC 3339 in UTC: YYYY-MM-DDTHH:MM:SS[.fraction]Z (the shape only, not the calendar).
bool is_utc_timestamp(std::string_view s) {
  static constexpr std::string_view kShape = "dddd-dd-ddTdd:dd:dd";
  if (s.size() < kShape.size() + 1 || s.back() != 'Z') return false;
  for (std::size_t i = 0; i < kShape.size(); ++i) {
    if (kShape[i] == 'd' ? !is_digit(s[i]) : s[i] != kShape[i]) return false;
  }
  const std::string_view rest = s.substr(kShape.size(), s.size() - kShape.size() - 1);
  if (rest.empty()) return true;
  return rest.size() >= 2 && rest.size() <= 10 && rest[0] == '.' &&
         std::all_of(rest.begin() + 1, rest.end(), is_digit);
}

std::string timestamp(const Object& o, std::string_view key, bool required) {
  const json* v = required ? &o.required(key) : o.find(key);
  if (!v) return {};
  const std::string s = o.string(key, *v);
  if (!is_utc_timestamp(s)) {
    fail(o.path_of(key),
         "expected an RFC 3339 UTC time such as \"2025-01-31T12:00:00Z\", got " + json_quoted(s));
  }
  return s;
}

bool is_request_id(std::string_view s) {
  return !s.empty() && s.size() <= 128 && std::all_of(s.begin(), s.end(), [](char c) {
    return is_alnum(c) || c == '_' || c == '.' || c == ':' || c == '-';
  });
}

std::string request_id(const Object& o, std::string_view key) {
  const json* v = o.find(key);
  const std::string s = v ? o.string(key, *v) : std::string();
  if (v && !is_request_id(s)) {
    fail(o.path_of(key), "must be 1 to 128 characters of [A-Za-z0-9_.:-], got " + json_quoted(s));
  }
  return s;
}

// ---------------------------------------------------------------------------------------------
// Labels

constexpr std::size_t kMaxLabels = 32;
constexpr std::size_t kMaxLabelLength = 63;

bool is_key_end(char c) { return (c >= 'a' && c <= 'z') || is_digit(c); }
bool is_key_char(char c) { return is_key_end(c) || c == '_' || c == '.' || c == '-' || c == '/'; }
bool is_value_char(char c) { return is_alnum(c) || c == '_' || c == '.' || c == '-'; }

/// Why key=value is not a valid label, or empty when it is.
std::string label_problem(std::string_view key, std::string_view value) {
  const bool key_ok = !key.empty() && key.size() <= kMaxLabelLength && is_key_end(key.front()) &&
                      is_key_end(key.back()) && std::all_of(key.begin(), key.end(), is_key_char);
  if (!key_ok) {
    return "key " + json_quoted(key) +
           " must be 1 to 63 characters of [a-z0-9_.-/] that begin and end with [a-z0-9]";
  }
  if (value.size() > kMaxLabelLength || !std::all_of(value.begin(), value.end(), is_value_char)) {
    return "value must be at most 63 characters of [A-Za-z0-9_.-], got " + json_quoted(value);
  }
  return {};
}

/// check_labels with the labels object at `path` ("labels", "metadata.labels").
void check_labels_at(const std::map<std::string, std::string>& labels, const std::string& path) {
  if (labels.size() > kMaxLabels) {
    fail(path,
         "at most " + std::to_string(kMaxLabels) + " labels, got " + std::to_string(labels.size()));
  }
  for (const auto& [key, value] : labels) {
    const std::string problem = label_problem(key, value);
    if (!problem.empty()) fail(key.empty() ? path : path + "." + key, problem);
  }
}

std::map<std::string, std::string> read_labels(const Object& parent, std::string_view key) {
  std::map<std::string, std::string> labels;
  const json* v = parent.find(key);
  if (!v) return labels;
  if (!v->is_object()) {
    fail(parent.path_of(key), "expected an object of strings, got " + type_description(*v));
  }
  for (const auto& [k, value] : v->items()) {
    if (!value.is_string()) {
      fail(parent.path_of(key) + "." + k, "expected a string, got " + type_description(value));
    }
    labels.emplace(k, value.get<std::string>());
  }
  check_labels_at(labels, parent.path_of(key));
  return labels;
}

/// parse_scene, its SceneError as a ProtoError whose key path starts with `path` (a SceneError's
/// message begins with its own key path when it has one).
Scene read_scene(const json& j, const std::string& path) {
  try {
    return parse_scene(j);
  } catch (const SceneError& e) {
    const std::string what = e.what();
    if (path.empty()) throw ProtoError(ErrorCode::invalid_argument, what);
    throw ProtoError(ErrorCode::invalid_argument,
                     e.key_path().empty() ? path + ": " + what : path + "." + what);
  }
}

// ---------------------------------------------------------------------------------------------
// Control

// The range of each drive key (control_keys.h).
Range drive_range(std::string_view key) {
  if (key == "wall_velocity") return kWallVelocityRange;
  if (key == "inertial_number") return kInertialNumberRange;
  if (key == "shear_stress") return kShearStressRange;
  return kStressRatioRange;
}

/// The member of `c` (const or not) that holds drive `key`.
template <typename C>
auto& drive_value(C& c, std::string_view key) {
  if (key == "wall_velocity") return c.wall_velocity;
  if (key == "inertial_number") return c.inertial_number;
  if (key == "shear_stress") return c.shear_stress;
  return c.stress_ratio;
}

// Two drives given at once: "control.a and control.b: mutually exclusive: ...".
[[noreturn]] void fail_two_drives(const Object& o, std::string_view a, std::string_view b) {
  fail(o.path_of(a) + " and " + o.path_of(b),
       "mutually exclusive: give one of wall_velocity, inertial_number (velocity control), "
       "shear_stress and stress_ratio (stress control)");
}

// A control block's protocol (the keys and ranges of the scene's run.protocol; kind ramp or
// step: null, not "none", removes one). Absent keys take run.protocol's defaults.
StressProtocolDef read_protocol(const Object& control, const json& v) {
  const Object o(v, control.path_of("protocol"), kProtocolKeys);
  StressProtocolDef p;
  const std::string kind = o.string("kind");
  if (kind == "ramp") {
    p.kind = ProtocolKind::ramp;
  } else if (kind == "step") {
    p.kind = ProtocolKind::step;
  } else {
    fail(o.path_of("kind"), "expected \"ramp\" or \"step\", got " + json_quoted(kind) +
                                " (null in place of the protocol ends one)");
  }
  if (const json* x = o.find("from")) p.from = o.number("from", *x, kStressRatioRange);
  if (const json* x = o.find("to")) p.to = o.number("to", *x, kStressRatioRange);
  if (const json* x = o.find("rate")) p.rate = o.number("rate", *x, kProtocolRateRange);
  if (const json* x = o.find("hold")) p.hold = o.number("hold", *x, kProtocolHoldRange);
  return p;
}

json protocol_to_json(const StressProtocolDef& p) {
  return {{"kind", p.kind == ProtocolKind::step ? "step" : "ramp"},
          {"from", p.from},
          {"to", p.to},
          {"rate", p.rate},
          {"hold", p.hold}};
}

// A protocol drives S/P from its `from`: the drive is stress_ratio = from, and a patch or
// document that gives another drive, or another S/P, with it is refused naming both keys.
void check_protocol_drive(const Object& o, const StressProtocolDef& p,
                          const std::vector<std::string_view>& given, const Control& c) {
  for (const std::string_view key : given) {
    if (key == "stress_ratio" && c.stress_ratio && *c.stress_ratio == p.from) continue;
    fail(o.path_of("protocol") + " and " + o.path_of(key),
         key == "stress_ratio"
             ? "the protocol starts from its own S/P: give stress_ratio = protocol.from (" +
                   format_number(p.from) + ") or leave it out"
             : "mutually exclusive: a protocol drives the wall by S/P (stress_ratio = "
               "protocol.from); leave " + std::string(key) + " out");
  }
}

Control read_control(const json& j, const std::string& path) {
  const Object o(j, path, kControlKeys);
  Control c;
  c.pressure = o.number("pressure", kPressureRange);
  c.gravity = o.number("gravity", kGravityRange);
  std::vector<std::string_view> given;
  for (const std::string_view key : kDriveKeys) {
    drive_value(c, key) = o.optional_number(key, drive_range(key));
    if (drive_value(c, key)) given.push_back(key);
  }
  if (const json* v = o.find("protocol")) {
    c.protocol = read_protocol(o, *v);
    check_protocol_drive(o, *c.protocol, given, c);
    c.stress_ratio = c.protocol->from;
    return c;
  }
  if (given.size() > 1) fail_two_drives(o, given[0], given[1]);
  if (given.empty()) {
    fail(path, "needs one of " + o.path_of("wall_velocity") + " and " +
                   o.path_of("inertial_number") + " (velocity control), or of " +
                   o.path_of("shear_stress") + " and " + o.path_of("stress_ratio") +
                   " (stress control)");
  }
  return c;
}

// ---------------------------------------------------------------------------------------------
// Status

constexpr std::array<std::pair<std::string_view, RunState>, 6> kStates = {{
    {"PENDING", RunState::pending},
    {"RUNNING", RunState::running},
    {"PAUSED", RunState::paused},
    {"SUCCEEDED", RunState::succeeded},
    {"FAILED", RunState::failed},
    {"CANCELLED", RunState::cancelled},
}};

constexpr std::array<std::string_view, 2> kPhases = {"compression", "shear"};
constexpr std::array<std::string_view, 3> kExecutorKinds = {"threads", "process", "slurm"};
constexpr std::array<std::string_view, 3> kConditionStatuses = {"True", "False", "Unknown"};

template <std::size_t N>
std::string one_of(const Object& o, std::string_view key,
                   const std::array<std::string_view, N>& choices) {
  const std::string s = o.string(key);
  if (std::find(choices.begin(), choices.end(), s) != choices.end()) return s;
  std::string list;
  for (const auto c : choices) list += (list.empty() ? "" : ", ") + json_quoted(c);
  fail(o.path_of(key), "expected one of " + list + ", got " + json_quoted(s));
}

json condition_to_json(const Condition& c) {
  json j = {{"type", c.type}, {"status", c.status}};
  if (c.since_strain) j["since_strain"] = *c.since_strain;
  if (!c.reason.empty()) j["reason"] = c.reason;
  if (!c.message.empty()) j["message"] = c.message;
  if (!c.last_transition_time.empty()) j["last_transition_time"] = c.last_transition_time;
  if (!c.path.empty()) j["path"] = c.path;
  if (!c.os_error.empty()) j["os_error"] = c.os_error;
  return j;
}

Condition read_condition(const json& j, const std::string& path) {
  const Object o(j, path,
                 {"type", "status", "since_strain", "reason", "message", "last_transition_time",
                  "path", "os_error"});
  Condition c;
  c.type = o.string("type");
  if (c.type.empty() || !is_upper(c.type.front()) ||
      !std::all_of(c.type.begin(), c.type.end(), is_alnum)) {
    fail(o.path_of("type"),
         "expected a CamelCase word such as \"SteadyState\", got " + json_quoted(c.type));
  }
  c.status = one_of(o, "status", kConditionStatuses);
  c.since_strain = o.optional_number("since_strain", Range::any());
  c.reason = o.optional_string("reason");
  c.message = o.optional_string("message");
  c.last_transition_time = timestamp(o, "last_transition_time", false);
  c.path = o.optional_string("path");
  c.os_error = o.optional_string("os_error");
  return c;
}

RunStatus read_status(const json& j, const std::string& path) {
  const Object o(
      j, path,
      {"state", "phase", "step", "time", "strain", "observed_generation", "steps_per_second",
       "conditions", "observables", "statistics", "error", "start_time", "end_time",
       "provenance", "executor"});
  RunStatus s;
  {
    const std::string name = o.string("state");
    std::string list;
    bool found = false;
    for (const auto& [n, state] : kStates) {
      list += (list.empty() ? "" : ", ") + json_quoted(n);
      if (n == name) {
        s.state = state;
        found = true;
      }
    }
    if (!found) fail(o.path_of("state"), "expected one of " + list + ", got " + json_quoted(name));
  }
  s.phase = one_of(o, "phase", kPhases);
  s.step = o.count("step");
  s.time = o.number("time", Range::at_least(0));
  s.strain = o.number("strain", Range::any());
  s.observed_generation = o.count("observed_generation");
  s.steps_per_second = o.number("steps_per_second", Range::at_least(0));
  if (const json* conditions = o.find("conditions")) {
    if (!conditions->is_array()) {
      fail(o.path_of("conditions"), "expected an array, got " + type_description(*conditions));
    }
    std::set<std::string> types;
    for (std::size_t i = 0; i < conditions->size(); ++i) {
      const std::string where = o.path_of("conditions") + "[" + std::to_string(i) + "]";
      Condition c = read_condition((*conditions)[i], where);
      if (!types.insert(c.type).second) {
        fail(where + ".type", "condition " + json_quoted(c.type) + " given twice");
      }
      s.conditions.push_back(std::move(c));
    }
  }
  if (const json* obs = o.find("observables")) {
    if (!obs->is_object()) {
      fail(o.path_of("observables"), "expected an object or null, got " + type_description(*obs));
    }
    s.observables = *obs;
  }
  if (const json* stats = o.find("statistics")) {
    if (!stats->is_object() && !stats->is_null())
      fail(o.path_of("statistics"), "expected an object or null, got " + type_description(*stats));
    s.statistics = *stats;
  }
  if (const json* provenance = o.find("provenance")) {
    if (!provenance->is_object())
      fail(o.path_of("provenance"), "expected an object, got " + type_description(*provenance));
    s.provenance = *provenance;
  }
  if (const json* executor = o.find("executor")) {
    const Object e(*executor, o.path_of("executor"), {"kind", "attempt", "job_id", "pid", "host"});
    s.executor.kind = one_of(e, "kind", kExecutorKinds);
    s.executor.attempt = e.count("attempt");
    s.executor.job_id = e.optional_string("job_id");
    if (e.find("pid")) s.executor.pid = static_cast<std::int64_t>(e.count("pid"));
    s.executor.host = e.optional_string("host");
  }
  s.error = o.optional_string("error");
  s.start_time = timestamp(o, "start_time", false);
  s.end_time = timestamp(o, "end_time", false);
  return s;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// States

std::string_view state_name(RunState s) {
  for (const auto& [name, state] : kStates) {
    if (state == s) return name;
  }
  return "UNKNOWN";
}

std::optional<RunState> parse_state(std::string_view name) {
  for (const auto& [n, state] : kStates) {
    if (n.size() == name.size() && std::equal(n.begin(), n.end(), name.begin(), [](char a, char b) {
          return std::toupper(static_cast<unsigned char>(a)) ==
                 std::toupper(static_cast<unsigned char>(b));
        })) {
      return state;
    }
  }
  return std::nullopt;
}

bool is_terminal(RunState s) {
  return s == RunState::succeeded || s == RunState::failed || s == RunState::cancelled;
}

// ---------------------------------------------------------------------------------------------
// Control

json control_to_json(const Control& c) {
  json j = {{"pressure", c.pressure}, {"gravity", c.gravity}};
  if (c.wall_velocity) j["wall_velocity"] = *c.wall_velocity;
  if (c.inertial_number) j["inertial_number"] = *c.inertial_number;
  if (c.shear_stress) j["shear_stress"] = *c.shear_stress;
  if (c.stress_ratio) j["stress_ratio"] = *c.stress_ratio;
  if (c.protocol) j["protocol"] = protocol_to_json(*c.protocol);
  return j;
}

Control control_from_json(const json& j) { return read_control(j, "control"); }

Control merge_control(const Control& current, const json& patch) {
  if (!patch.is_object()) {
    fail("control", "a merge patch must be a JSON object, got " + type_description(patch));
  }
  const Object o(patch, "control", kControlKeys);
  Control c = current;
  // pressure and gravity have no default to fall back to, so RFC 7396's "null removes" has no
  // meaning for them.
  for (const char* key : {"pressure", "gravity"}) {
    if (patch.contains(key) && patch.at(key).is_null()) {
      fail(o.path_of(key),
           "cannot be removed (null); give a number " +
               (std::string_view(key) == "pressure" ? kPressureRange : kGravityRange).describe());
    }
  }
  if (const json* v = o.find("pressure")) c.pressure = o.number("pressure", *v, kPressureRange);
  if (const json* v = o.find("gravity")) c.gravity = o.number("gravity", *v, kGravityRange);

  // The drives: at most one given as a number, which replaces the one in force; null
  // removes one, which needs another in the same patch.
  std::vector<std::string_view> given;
  for (const std::string_view key : kDriveKeys)
    if (o.find(key)) given.push_back(key);
  // A protocol: it replaces the drive with stress_ratio = its from; it goes on (the patch
  // leaves it out, or gives it as it is) until a patch gives another drive or null.
  if (const json* v = o.find("protocol")) {
    const StressProtocolDef p = read_protocol(o, *v);
    Control given_values;
    for (const std::string_view key : given)
      drive_value(given_values, key) = o.number(key, *o.find(key), drive_range(key));
    check_protocol_drive(o, p, given, given_values);
    for (const std::string_view other : kDriveKeys) drive_value(c, other).reset();
    c.stress_ratio = p.from;
    c.protocol = p;
    return c;
  }
  if (!given.empty() || patch.contains("protocol")) c.protocol.reset();
  if (given.size() > 1) fail_two_drives(o, given[0], given[1]);
  for (const std::string_view key : kDriveKeys) {
    if (patch.contains(std::string(key)) && patch.at(std::string(key)).is_null())
      drive_value(c, key).reset();
  }
  if (!given.empty()) {
    const std::string_view key = given[0];
    const double value = o.number(key, *o.find(key), drive_range(key));
    for (const std::string_view other : kDriveKeys) drive_value(c, other).reset();
    drive_value(c, key) = value;
  }
  bool any = false;
  for (const std::string_view key : kDriveKeys) any = any || drive_value(c, key).has_value();
  if (!any) {
    // The one removed, and its partner of the same kind of control.
    std::string_view removed = "inertial_number";
    for (const std::string_view key : kDriveKeys)
      if (drive_value(current, key)) removed = key;
    const std::string_view other = removed == "wall_velocity"     ? "inertial_number"
                                   : removed == "inertial_number" ? "wall_velocity"
                                   : removed == "shear_stress"    ? "stress_ratio"
                                                                  : "shear_stress";
    fail(o.path_of(removed), "cannot be removed without setting " + o.path_of(other) +
                                 " or another drive of the moving wall (a run needs one of "
                                 "wall_velocity, inertial_number, shear_stress, stress_ratio)");
  }
  return c;
}

Control control_of(const Scene& scene) { return scene.simulation.control; }

// ---------------------------------------------------------------------------------------------
// Labels

void check_labels(const std::map<std::string, std::string>& labels) {
  check_labels_at(labels, "labels");
}

std::map<std::string, std::string> parse_label_selector(std::string_view selector) {
  const auto trim = [](std::string_view s) {
    while (!s.empty() && s.front() == ' ') s.remove_prefix(1);
    while (!s.empty() && s.back() == ' ') s.remove_suffix(1);
    return s;
  };
  std::map<std::string, std::string> out;
  if (trim(selector).empty()) return out;
  std::size_t start = 0;
  while (start <= selector.size()) {
    const std::size_t comma = std::min(selector.find(',', start), selector.size());
    const std::string_view term = trim(selector.substr(start, comma - start));
    const std::size_t eq = term.find('=');
    if (term.empty() || eq == std::string_view::npos) {
      fail("label_selector", "expected key=value terms separated by commas, got " +
                                 json_quoted(term) + " in " + json_quoted(selector));
    }
    const std::string key(trim(term.substr(0, eq)));
    const std::string value(trim(term.substr(eq + 1)));
    const std::string problem = label_problem(key, value);
    if (!problem.empty()) fail("label_selector", json_quoted(term) + ": " + problem);
    if (!out.emplace(key, value).second) {
      fail("label_selector", "key " + json_quoted(key) + " given twice");
    }
    start = comma + 1;
  }
  if (out.size() > kMaxLabels) {
    fail("label_selector",
         "at most " + std::to_string(kMaxLabels) + " terms, got " + std::to_string(out.size()));
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Run

json status_to_json(const RunStatus& s) {
  json conditions = json::array();
  for (const Condition& c : s.conditions) conditions.push_back(condition_to_json(c));
  json j = {
      {"state", state_name(s.state)},
      {"phase", s.phase},
      {"step", s.step},
      {"time", s.time},
      {"strain", s.strain},
      {"observed_generation", s.observed_generation},
      {"steps_per_second", s.steps_per_second},
      {"conditions", std::move(conditions)},
      {"observables", s.observables.is_object() ? s.observables : json(nullptr)},
  };
  if (s.statistics.is_object()) j["statistics"] = s.statistics;
  if (s.provenance.is_object()) j["provenance"] = s.provenance;
  if (!s.executor.kind.empty()) {
    json e = {{"kind", s.executor.kind}, {"attempt", s.executor.attempt}};
    if (!s.executor.job_id.empty()) e["job_id"] = s.executor.job_id;
    if (s.executor.pid > 0) e["pid"] = s.executor.pid;
    if (!s.executor.host.empty()) e["host"] = s.executor.host;
    j["executor"] = std::move(e);
  }
  if (!s.error.empty()) j["error"] = s.error;
  if (!s.start_time.empty()) j["start_time"] = s.start_time;
  if (!s.end_time.empty()) j["end_time"] = s.end_time;
  return j;
}

RunStatus status_from_json(const json& j) { return read_status(j, "status"); }

namespace {

json spec_to_json(const RunSpec& spec) {
  json j = {{"scene", scene_to_json(spec.scene)}, {"control", control_to_json(spec.control)}};
  if (spec.control_source.is_object()) j["control_source"] = spec.control_source;
  return j;
}

}  // namespace

json run_to_json(const Run& run) {
  const RunMetadata& m = run.metadata;
  json metadata = {
      {"id", m.id},
      {"labels", json(m.labels)},
      {"create_time", m.create_time},
      {"generation", m.generation},
  };
  if (!m.request_id.empty()) metadata["request_id"] = m.request_id;
  return {
      {"format", kRunFormat},
      {"metadata", std::move(metadata)},
      {"spec", spec_to_json(run.spec)},
      {"status", status_to_json(run.status)},
  };
}

Run run_from_json(const json& j) {
  const Object root(j, "", {"format", "metadata", "spec", "status"});
  {
    const std::string format = root.string("format");
    if (format != kRunFormat) {
      fail("format",
           std::string(format.starts_with("shearcell/run/") ? "unsupported run format version "
                                                            : "unknown format ") +
               json_quoted(format) + "; this build reads " + json_quoted(kRunFormat) + " only");
    }
  }
  Run run;
  {
    const Object m(root.required("metadata"), "metadata",
                   {"id", "labels", "create_time", "generation", "request_id"});
    run.metadata.id = m.string("id");
    if (!is_run_id(run.metadata.id)) {
      fail("metadata.id", "expected \"r-\" and 12 lowercase hexadecimal digits, got " +
                              json_quoted(run.metadata.id));
    }
    run.metadata.labels = read_labels(m, "labels");
    run.metadata.create_time = timestamp(m, "create_time", true);
    run.metadata.generation = m.count("generation", 1);
    run.metadata.request_id = request_id(m, "request_id");
  }
  {
    const Object spec(root.required("spec"), "spec", {"scene", "control", "control_source"});
    run.spec.scene = read_scene(spec.required("scene"), "spec.scene");
    run.spec.control = read_control(spec.required("control"), "spec.control");
    if (const json* source = spec.find("control_source")) {
      if (!source->is_object())
        fail(spec.path_of("control_source"), "expected an object, got " + type_description(*source));
      run.spec.control_source = *source;
    }
  }
  run.status = read_status(root.required("status"), "status");
  if (run.status.observed_generation > run.metadata.generation) {
    fail("status.observed_generation", "must be <= metadata.generation (" +
                                           std::to_string(run.metadata.generation) + "), got " +
                                           std::to_string(run.status.observed_generation));
  }
  return run;
}

CreateRequest parse_create_request(const json& body) {
  if (!body.is_object()) {
    fail("request",
         "the body must be a JSON object (a scene, or {\"scene\", \"labels\", "
         "\"request_id\"}), got " +
             type_description(body));
  }
  CreateRequest req;
  const bool wrapped = body.contains("scene");
  const json* scene = &body;
  std::string prefix;
  if (wrapped) {
    const Object o(body, "", {"scene", "labels", "request_id"});
    scene = &o.required("scene");
    prefix = "scene";
    req.labels = read_labels(o, "labels");
    req.request_id = request_id(o, "request_id");
  } else if (body.contains("labels") || body.contains("request_id")) {
    fail("scene",
         "required key missing: a body with labels or request_id gives the scene "
         "under \"scene\"");
  }
  req.scene = read_scene(*scene, prefix);
  return req;
}

// ---------------------------------------------------------------------------------------------
// Errors

namespace {

struct CodeInfo {
  ErrorCode code;
  std::string_view name;
  int http;
  std::string_view title;
};

constexpr std::array<CodeInfo, 10> kCodes = {{
    {ErrorCode::invalid_argument, "INVALID_ARGUMENT", 400, "Invalid argument"},
    {ErrorCode::unauthenticated, "UNAUTHENTICATED", 401, "Unauthenticated"},
    {ErrorCode::permission_denied, "PERMISSION_DENIED", 403, "Permission denied"},
    {ErrorCode::not_found, "NOT_FOUND", 404, "Not found"},
    {ErrorCode::conflict, "CONFLICT", 409, "Conflict with the run's state"},
    {ErrorCode::precondition_failed, "PRECONDITION_FAILED", 412, "Generation mismatch"},
    {ErrorCode::payload_too_large, "PAYLOAD_TOO_LARGE", 413, "Payload too large"},
    {ErrorCode::unsupported_version, "UNSUPPORTED_VERSION", 400, "Unsupported protocol version"},
    {ErrorCode::unavailable, "UNAVAILABLE", 503, "Service unavailable"},
    {ErrorCode::internal, "INTERNAL", 500, "Internal error"},
}};

const CodeInfo& info(ErrorCode c) {
  for (const CodeInfo& i : kCodes) {
    if (i.code == c) return i;
  }
  return kCodes.back();  // internal
}

}  // namespace

std::string_view code_name(ErrorCode c) { return info(c).name; }

std::optional<ErrorCode> parse_code(std::string_view name) {
  for (const CodeInfo& i : kCodes) {
    if (i.name == name) return i.code;
  }
  return std::nullopt;
}

int http_status(ErrorCode c) { return info(c).http; }

json problem_json(ErrorCode code, const std::string& detail, const std::string& instance) {
  const CodeInfo& i = info(code);
  std::string lower(i.name);
  std::transform(lower.begin(), lower.end(), lower.begin(),
                 [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
  json j = {
      {"type", "https://shearcell.dev/problems/" + lower},
      {"title", i.title},
      {"status", i.http},
      {"detail", detail},
      {"code", i.name},
  };
  if (!instance.empty()) j["instance"] = instance;
  return j;
}

nlohmann::json control_change_to_json(const ControlChange& c) {
  return {{"generation", c.generation},
          {"step", c.step},
          {"time", c.time},
          {"strain", std::isfinite(c.strain) ? json(c.strain) : json()},
          {"control", control_to_json(c.control)},
          {"source", c.source},
          {"wall_time", c.wall_time}};
}

ControlChange control_change_from_json(const nlohmann::json& j) {
  if (!j.is_object())
    throw ProtoError(ErrorCode::invalid_argument, "control record: expected an object");
  ControlChange c;
  try {
    c.generation = j.at("generation").get<std::uint64_t>();
    c.step = j.at("step").get<std::uint64_t>();
    c.time = j.at("time").get<double>();
    c.strain = j.contains("strain") && j["strain"].is_number() ? j["strain"].get<double>()
                                                               : std::nan("");
    c.source = j.value("source", json::object());
    c.wall_time = j.value("wall_time", std::string());
  } catch (const json::exception& e) {
    throw ProtoError(ErrorCode::invalid_argument, std::string("control record: ") + e.what());
  }
  c.control = control_from_json(j.at("control"));
  return c;
}

std::string utc_now_rfc3339() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t seconds = std::chrono::system_clock::to_time_t(now);
  const auto millis =
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000;
  std::tm utc{};
  ::gmtime_r(&seconds, &utc);
  char text[40];
  const std::size_t n = std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%S", &utc);
  std::snprintf(text + n, sizeof text - n, ".%03dZ", static_cast<int>(millis));
  return text;
}

}  // namespace shearcell::proto
