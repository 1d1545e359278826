#include "shearcell/proto/scene.h"

#include <array>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <initializer_list>
#include <limits>
#include <optional>
#include <sstream>
#include <string>
#include <string_view>
#include <system_error>
#include <utility>
#include <vector>

#include "control_keys.h"
#include "shearcell/proto/json_reader.h"
#include "shearcell/proto/physical_limits.h"
#include "json_text.h"

namespace shearcell::proto {

using nlohmann::json;

SceneError::SceneError(const std::string& message, std::string key_path)
    : std::runtime_error(message), key_path_(std::move(key_path)) {}

namespace {

// ---------------------------------------------------------------------------------------------
// Formatting helpers

using detail::format_number;
using detail::json_quoted;
using detail::type_description;

/// Number of Unicode code points in a UTF-8 string (what JSON Schema's maxLength counts).
std::size_t code_points(std::string_view s) {
  std::size_t n = 0;
  for (const char c : s) {
    if ((static_cast<unsigned char>(c) & 0xC0U) != 0x80U) ++n;
  }
  return n;
}

// ---------------------------------------------------------------------------------------------
// Ranges of admissible values, mirrored by minimum / maximum / exclusive* in scene.schema.json

using detail::Range;

// ---------------------------------------------------------------------------------------------
// Enumerations: one table per enum, used both to read and to write

template <class E>
using EnumTable = std::initializer_list<std::pair<std::string_view, E>>;

const EnumTable<PreparationKind> kPreparationKinds = {
    {"loose", PreparationKind::loose},
    {"dense", PreparationKind::dense},
};

const EnumTable<AccuracyPreset> kAccuracyPresets = {
    {"custom", AccuracyPreset::custom},
    {"fast", AccuracyPreset::fast},
    {"balanced", AccuracyPreset::balanced},
    {"paper", AccuracyPreset::paper},
};

const EnumTable<ProtocolKind> kProtocolKinds = {
    {"none", ProtocolKind::none},
    {"ramp", ProtocolKind::ramp},
    {"step", ProtocolKind::step},
};

const EnumTable<IntegratorKind> kIntegratorKinds = {
    {"gear3", IntegratorKind::gear3},
    {"velocity_verlet", IntegratorKind::velocity_verlet},
};

template <class E>
std::string enum_name(E value, EnumTable<E> table) {
  for (const auto& [name, v] : table) {
    if (v == value) return std::string(name);
  }
  return "?";
}

// ---------------------------------------------------------------------------------------------
// Reader: one JSON object of the scene, the dotted path that leads to it, and its known keys.
// Errors about one key go through fail(), so their messages read "<path>.<key>: <problem>" and
// SceneError::key_path() is "<path>.<key>".

// Keys an earlier scene format had: refused with what replaced them, not as unknown keys.
struct RetiredKey {
  std::string_view section, key, why;
};
constexpr std::string_view kNoWindow =
    "no longer a key: the monitor has no fixed window since it detects the warm-up's end and "
    "changes itself (core/steady_state.h); its false alarms are set by "
    "steady_state.false_alarm_rate, the data a verdict needs by steady_state.min_effective_samples";
constexpr RetiredKey kRetiredKeys[] = {
    {"steady_state", "window_strain", kNoWindow},
    {"steady_state", "z", kNoWindow},
};

class Reader {
 public:
  /// Reads `node` (which must be an object with no keys outside `keys`) found at `path`.
  Reader(const json& node, std::string path, std::initializer_list<std::string_view> keys)
      : Reader(node, std::move(path), std::vector<std::string_view>(keys)) {}
  Reader(const json& node, std::string path, std::vector<std::string_view> keys)
      : node_(node), path_(std::move(path)), keys_(std::move(keys)) {
    if (!node_.is_object()) {
      if (path_.empty()) {
        throw SceneError("a scene must be a JSON object, got " + type_description(node_));
      }
      throw SceneError(path_ + ": expected an object, got " + type_description(node_), path_);
    }
    for (const auto& item : node_.items()) {
      for (const RetiredKey& r : kRetiredKeys)
        if (path_ == r.section && item.key() == r.key) fail(item.key(), std::string(r.why));
      if (!is_known(item.key())) {
        std::string known;
        for (const auto k : keys_) known += (known.empty() ? "" : ", ") + std::string(k);
        fail(item.key(), "unknown key; known keys: " + known);
      }
    }
  }

  /// The nested object at `key` (an empty one when absent).
  Reader section(std::string_view key, std::initializer_list<std::string_view> keys) const {
    return section(key, std::vector<std::string_view>(keys));
  }
  Reader section(std::string_view key, std::vector<std::string_view> keys) const {
    const json* v = find(key);
    static const json kEmpty = json::object();
    return Reader(v ? *v : kEmpty, path_of(key), std::move(keys));
  }

  bool has(std::string_view key) const { return find(key) != nullptr; }

  void number(std::string_view key, double& out, Range range) const {
    if (const json* v = find(key)) out = checked_number(key, *v, range);
  }

  void optional_number(std::string_view key, std::optional<double>& out, Range range) const {
    if (const json* v = find(key)) out = checked_number(key, *v, range);
  }

  /// An integer; a number with a fractional part is an error, 3.0 is accepted as 3.
  template <class T>
  void integer(std::string_view key, T& out, Range range) const {
    const json* v = find(key);
    if (!v) return;
    if (v->is_number_unsigned()) {
      out = checked_integer<T>(key, v->get<std::uint64_t>(), range);
    } else if (v->is_number_integer()) {
      out = checked_integer<T>(key, v->get<std::int64_t>(), range);
    } else if (v->is_number_float()) {
      const double x = v->get<double>();
      constexpr double kExact = 9007199254740992.0;  // 2^53: beyond, doubles skip integers
      if (!std::isfinite(x) || x != std::floor(x)) {
        fail(key, "expected an integer, got " + format_number(x));
      }
      if (std::fabs(x) > kExact) {
        fail(key, "expected an integer, got " + format_number(x) +
                      " (write integers beyond 2^53 as plain integer literals)");
      }
      out = checked_integer<T>(key, static_cast<std::int64_t>(x), range);
    } else {
      fail(key, "expected an integer, got " + type_description(*v));
    }
  }

  void boolean(std::string_view key, bool& out) const {
    const json* v = find(key);
    if (!v) return;
    if (!v->is_boolean()) fail(key, "expected a boolean, got " + type_description(*v));
    out = v->get<bool>();
  }

  /// A string of 1 to max_length code points.
  void string(std::string_view key, std::string& out, std::size_t max_length) const {
    const json* v = find(key);
    if (!v) return;
    if (!v->is_string()) fail(key, "expected a string, got " + type_description(*v));
    const auto& s = v->get_ref<const std::string&>();
    if (s.empty()) fail(key, "must not be empty");
    if (code_points(s) > max_length) {
      fail(key, "must be at most " + std::to_string(max_length) + " characters long, got " +
                    std::to_string(code_points(s)));
    }
    out = s;
  }

  template <class E>
  void enumeration(std::string_view key, E& out, EnumTable<E> table) const {
    const json* v = find(key);
    if (!v) return;
    std::string choices;
    for (const auto& [name, value] : table) {
      choices += (choices.empty() ? "" : ", ") + json_quoted(name);
    }
    if (!v->is_string()) {
      fail(key, "expected one of " + choices + ", got " + type_description(*v));
    }
    const auto& s = v->get_ref<const std::string&>();
    for (const auto& [name, value] : table) {
      if (name == s) {
        out = value;
        return;
      }
    }
    fail(key, "expected one of " + choices + ", got " + json_quoted(s));
  }

  /// run.target_error: an object from bulk value name (observables.bulk) to the absolute
  /// error wanted, > 0.
  void target_errors(std::string_view key, std::vector<TargetError>& out) const {
    const json* v = find(key);
    if (!v) return;
    if (!v->is_object()) fail(key, "expected an object from bulk value name to absolute error, got " +
                                        type_description(*v));
    std::string names;
    for (const NamedBulkValue& n : bulk_value_names())
      names += (names.empty() ? "" : ", ") + std::string(n.name);
    out.clear();
    for (const auto& item : v->items()) {
      const std::string entry = std::string(key) + "." + item.key();
      bool known = false;
      for (const NamedBulkValue& n : bulk_value_names()) known = known || item.key() == n.name;
      if (!known) fail(entry, "not a bulk value of summary.json observables.bulk; known: " + names);
      out.push_back({item.key(), checked_number(entry, item.value(), Range::above(0))});
    }
  }

  /// Dotted path of this object ("material"; empty for the document itself).
  const std::string& path() const { return path_; }

  std::string path_of(std::string_view key) const {
    return path_.empty() ? std::string(key) : path_ + "." + std::string(key);
  }

  [[noreturn]] void fail(std::string_view key, const std::string& problem) const {
    const std::string where = path_of(key);
    throw SceneError(where + ": " + problem, where);
  }

 private:
  bool is_known(std::string_view key) const {
    for (const auto k : keys_) {
      if (k == key) return true;
    }
    return false;
  }

  const json* find(std::string_view key) const {
    if (!is_known(key)) {
      // A read of a key not declared for this section is a bug in this file, not in the scene.
      throw std::logic_error("scene reader: undeclared key " + path_of(key));
    }
    const auto it = node_.find(std::string(key));
    return it == node_.end() ? nullptr : &*it;
  }

  double checked_number(std::string_view key, const json& v, Range range) const {
    if (!v.is_number()) fail(key, "expected a number, got " + type_description(v));
    const double x = v.get<double>();
    if (!std::isfinite(x)) fail(key, "must be a finite number, got " + format_number(x));
    if (!range.contains(x)) fail(key, range.violation(x, format_number(x)));
    return x;
  }

  template <class T, class I>
  T checked_integer(std::string_view key, I value, Range range) const {
    // Bounds of integer keys are small integers or +-infinity, so the double comparison is exact
    // where it matters and only needs to tell "inside" from "far outside" elsewhere.
    if (!range.contains(static_cast<double>(value)) || !std::in_range<T>(value)) {
      fail(key, range.violation(static_cast<double>(value), std::to_string(value)));
    }
    return static_cast<T>(value);
  }

  const json& node_;
  std::string path_;
  std::vector<std::string_view> keys_;
};

// ---------------------------------------------------------------------------------------------
// Sections. The key lists below are the "properties" of scene.schema.json.

void read_grains(const Reader& r, GrainsDef& g) {
  r.integer("count", g.count, Range::closed(1, 10'000'000));
  r.number("polydispersity", g.polydispersity, Range::closed(0, 0.9));
}

void read_cell(const Reader& r, CellDef& c) { r.number("length", c.length, Range::at_least(10)); }

void read_material(const Reader& r, MaterialDef& m) {
  r.number("friction", m.friction, detail::kFrictionRange);
  r.number("restitution", m.restitution, detail::kRestitutionRange);
  r.number("stiffness_ratio", m.stiffness_ratio, Range::open_closed(0, 10));
  r.number("kappa", m.kappa, detail::kKappaRange);
  r.boolean("clip_attractive_normal_force", m.clip_attractive_normal_force);
}

void read_control(const Reader& r, ControlDef& c) {
  if (r.has("protocol")) {
    throw SceneError(r.path_of("protocol") +
                         ": a live control key (a PATCH of the control block, patch/v1, "
                         "shearcell set --protocol); a scene's S/P protocol is run.protocol",
                     r.path_of("protocol"));
  }
  r.number("pressure", c.pressure, detail::kPressureRange);
  // Exactly one drive of the moving wall; inertial_number when none is given.
  std::vector<std::string_view> given;
  for (const std::string_view key : detail::kDriveKeys)
    if (r.has(key)) given.push_back(key);
  if (given.size() > 1) {
    throw SceneError(r.path_of(given[0]) + " and " + r.path_of(given[1]) +
                         " are mutually exclusive: give one of wall_velocity, inertial_number "
                         "(velocity control), shear_stress and stress_ratio (stress control)",
                     r.path());
  }
  std::optional<double> wall_velocity, inertial_number, shear_stress, stress_ratio;
  r.optional_number("wall_velocity", wall_velocity, detail::kWallVelocityRange);
  r.optional_number("inertial_number", inertial_number, detail::kInertialNumberRange);
  r.optional_number("shear_stress", shear_stress, detail::kShearStressRange);
  r.optional_number("stress_ratio", stress_ratio, detail::kStressRatioRange);
  c.wall_velocity = wall_velocity;
  c.shear_stress = shear_stress;
  c.stress_ratio = stress_ratio;
  c.inertial_number = given.empty() ? std::optional(kDefaultInertialNumber) : inertial_number;
  r.number("gravity", c.gravity, detail::kGravityRange);
}

void read_preparation(const Reader& r, PreparationDef& p) {
  r.enumeration("kind", p.kind, kPreparationKinds);
  r.number("deposit_solid_fraction", p.deposit_solid_fraction, Range::open_closed(0, 0.6));
  r.number("shear_inertial_number", p.shear_inertial_number, Range::open_closed(0, 1));
  r.number("pressure_tolerance", p.pressure_tolerance, Range::open_closed(0, 0.5));
  r.number("window", p.window, Range::above(0));
  r.number("max_time", p.max_time, detail::kMaxPreparationTimeRange);
  r.boolean("affine_start", p.affine_start);
}

void read_numerics(const Reader& r, NumericsDef& n) {
  r.enumeration("integrator", n.integrator, kIntegratorKinds);
  r.number("time_step", n.time_step, Range::open_closed(0, 1));
  r.number("skin", n.skin, Range::open_closed(0, 2));
  r.number("pressure_damping", n.pressure_damping, detail::kPressureDampingRange);
  r.number("wall_mass", n.wall_mass, detail::kWallMassRange);
  r.number("max_overlap", n.max_overlap, Range::open(0, 1));
  r.integer("threads", n.threads, Range::closed(1, 256));
}

void read_run(const Reader& r, RunDef& run) {
  r.number("shear_strain", run.shear_strain, detail::kShearStrainRange);
  r.number("steady_strain", run.steady_strain, Range::at_least(0));
  r.target_errors("target_error", run.target_error);
  r.number("sample_every_strain", run.sample_every_strain, Range::above(0));
  r.number("sample_every_time", run.sample_every_time, Range::above(0));
  r.number("max_wall_seconds", run.max_wall_seconds, Range::at_least(0));
  r.number("max_time", run.max_time, Range::at_least(0));
  const Reader flow =
      r.section("flow", {"window", "jammed_inertial_number", "runaway_inertial_number"});
  flow.number("window", run.flow.window, Range::open_closed(0, 1e6));
  flow.number("jammed_inertial_number", run.flow.jammed_inertial_number, Range::open(0, 1));
  flow.number("runaway_inertial_number", run.flow.runaway_inertial_number,
              detail::kRunawayInertialNumberRange);
  if (run.flow.runaway_inertial_number <= run.flow.jammed_inertial_number) {
    throw SceneError(flow.path_of("runaway_inertial_number") +
                         ": must exceed run.flow.jammed_inertial_number (" +
                         format_number(run.flow.jammed_inertial_number) +
                         "): a wall faster than the cap fails the run, one slower than the "
                         "threshold is jammed",
                     flow.path_of("runaway_inertial_number"));
  }
  const Reader protocol = r.section("protocol", detail::kProtocolKeys);
  StressProtocolDef& p = run.protocol;
  protocol.enumeration("kind", p.kind, kProtocolKinds);
  protocol.number("from", p.from, detail::kStressRatioRange);
  protocol.number("to", p.to, detail::kStressRatioRange);
  protocol.number("rate", p.rate, detail::kProtocolRateRange);
  protocol.number("hold", p.hold, detail::kProtocolHoldRange);
}

void read_observables(const Reader& r, ObservablesDef& o) {
  r.boolean("profiles", o.profiles);
  r.boolean("network", o.network);
  r.number("bin_width", o.bin_width, detail::kBinWidthRange);
  r.number("wall_exclusion", o.wall_exclusion, Range::at_least(0));
  r.integer("angle_bins", o.angle_bins, Range::closed(4, 3600));
}

void read_steady_state(const Reader& r, SteadyStateDef& s) {
  r.number("block_strain", s.block_strain, Range::above(0));
  r.number("relative_tolerance", s.relative_tolerance, Range::closed(0, 1));
  r.number("burn_in_strain", s.burn_in_strain, Range::at_least(0));
  r.number("min_effective_samples", s.min_effective_samples, Range::closed(4, 1e6));
  r.number("false_alarm_rate", s.false_alarm_rate, Range::open(0, 1));
}

void read_schema(const Reader& r, std::string& schema) {
  if (!r.has("schema")) return;
  std::string given;
  r.string("schema", given, 128);
  if (given != kSceneFormat) {
    const bool ours = given.starts_with("shearcell/scene/");
    r.fail("schema", std::string(ours ? "unsupported scene format version " : "unknown format ") +
                         json_quoted(given) + "; this build reads " + json_quoted(kSceneFormat) +
                         " only");
  }
  schema = given;
}

/// Checks that involve more than one key.
void check_consistency(const Scene& s) {
  const auto& sim = s.simulation;
  if (sim.grains.count < sim.cell.length) {
    const std::string l = format_number(sim.cell.length);
    throw SceneError("grains.count: too few grains (" + std::to_string(sim.grains.count) +
                         ") for cell.length " + l + ": need at least " + l +
                         " so the layer is at least one grain thick",
                     "grains.count");
  }
  if (const auto v = scene_limit_violation(s)) throw SceneError(v->message, v->key_path);
}

// ---------------------------------------------------------------------------------------------
// Equality of the core structs (definition.h defines none)

bool same(const GrainsDef& a, const GrainsDef& b) {
  return a.count == b.count && a.polydispersity == b.polydispersity;
}
bool same(const CellDef& a, const CellDef& b) { return a.length == b.length; }
bool same(const MaterialDef& a, const MaterialDef& b) {
  return a.friction == b.friction && a.restitution == b.restitution &&
         a.stiffness_ratio == b.stiffness_ratio && a.kappa == b.kappa &&
         a.clip_attractive_normal_force == b.clip_attractive_normal_force;
}
bool same(const ControlDef& a, const ControlDef& b) {
  return a == b;
}
bool same(const PreparationDef& a, const PreparationDef& b) {
  return a.kind == b.kind && a.deposit_solid_fraction == b.deposit_solid_fraction &&
         a.shear_inertial_number == b.shear_inertial_number &&
         a.pressure_tolerance == b.pressure_tolerance && a.window == b.window &&
         a.max_time == b.max_time && a.affine_start == b.affine_start;
}
bool same(const NumericsDef& a, const NumericsDef& b) {
  return a.integrator == b.integrator && a.time_step == b.time_step && a.skin == b.skin &&
         a.pressure_damping == b.pressure_damping && a.wall_mass == b.wall_mass &&
         a.max_overlap == b.max_overlap && a.threads == b.threads;
}
bool same(const ObservablesDef& a, const ObservablesDef& b) {
  return a.profiles == b.profiles && a.network == b.network && a.bin_width == b.bin_width &&
         a.wall_exclusion == b.wall_exclusion && a.angle_bins == b.angle_bins &&
         a.block_strain == b.block_strain;
}
bool same(const SimulationDef& a, const SimulationDef& b) {
  return a.seed == b.seed && same(a.grains, b.grains) && same(a.cell, b.cell) &&
         same(a.material, b.material) && same(a.control, b.control) &&
         same(a.preparation, b.preparation) && same(a.numerics, b.numerics);
}

}  // namespace

bool operator==(const Scene& a, const Scene& b) {
  return a.schema == b.schema && a.name == b.name && a.accuracy == b.accuracy &&
         same(a.simulation, b.simulation) && a.run == b.run && same(a.observables, b.observables) &&
         a.steady_state == b.steady_state;
}

// ---------------------------------------------------------------------------------------------

void apply_accuracy_preset(AccuracyPreset preset, Scene& s) {
  // Each preset's cost and error at I_g = 0.01, 0.1 and 0.3: docs/accuracy.md.
  NumericsDef& n = s.simulation.numerics;
  switch (preset) {
    case AccuracyPreset::custom:
      return;
    // fast and balanced stop at a precision of mu* (run.target_error), within 40 strain.
    case AccuracyPreset::fast:  // below Verlet's smallest stability limit (e = 0.01: 0.0425)
      n.integrator = IntegratorKind::velocity_verlet, n.time_step = 0.04;
      s.run.target_error = {{"friction", 0.02}};
      s.run.shear_strain = 40;
      s.observables.profiles = true, s.observables.network = false;  // bulk values need bins
      return;
    case AccuracyPreset::balanced:  // below gear3's smallest stability limit (0.0238)
      n.integrator = IntegratorKind::gear3, n.time_step = 0.02;
      s.run.target_error = {{"friction", 0.01}};
      s.run.shear_strain = 40;
      s.observables.profiles = true, s.observables.network = false;
      return;
    case AccuracyPreset::paper:  // Sec. II.C: Gear's order three, dt = tau_c / 100
      n.integrator = IntegratorKind::gear3, n.time_step = 0.01;
      s.run.steady_strain = 10;  // Sec. IV.A: averages over a steady strain of 10
      s.observables.profiles = s.observables.network = true;
      return;
  }
}

Scene parse_scene(const json& j) {
  const Reader root(j, "",
                    {"schema", "name", "accuracy", "seed", "grains", "cell", "material", "control",
                     "preparation", "numerics", "run", "observables", "steady_state"});
  Scene s;
  SimulationDef& sim = s.simulation;

  read_schema(root, s.schema);
  root.string("name", s.name, 128);
  // The preset first: the sections' own keys then override it.
  root.enumeration("accuracy", s.accuracy, kAccuracyPresets);
  apply_accuracy_preset(s.accuracy, s);
  root.integer("seed", sim.seed, Range::at_least(0));
  read_grains(root.section("grains", {"count", "polydispersity"}), sim.grains);
  read_cell(root.section("cell", {"length"}), sim.cell);
  read_material(root.section("material", {"friction", "restitution", "stiffness_ratio", "kappa",
                                          "clip_attractive_normal_force"}),
                sim.material);
  read_control(root.section("control", detail::kControlKeys), sim.control);
  read_preparation(
      root.section("preparation", {"kind", "deposit_solid_fraction", "shear_inertial_number",
                                   "pressure_tolerance", "window", "max_time", "affine_start"}),
      sim.preparation);
  read_numerics(root.section("numerics", {"integrator", "time_step", "skin", "pressure_damping",
                                          "wall_mass", "max_overlap", "threads"}),
                sim.numerics);
  const Reader run = root.section("run", {"shear_strain", "steady_strain", "target_error",
                                          "sample_every_strain", "sample_every_time",
                                          "max_wall_seconds", "max_time", "flow", "protocol"});
  read_run(run, s.run);
  // A protocol drives S/P: the control block's drive is stress_ratio = protocol.from.
  if (s.run.protocol.kind != ProtocolKind::none) {
    const Reader control = root.section("control", detail::kControlKeys);
    const std::string from = "run.protocol.from";
    for (const std::string_view key : detail::kDriveKeys) {
      if (!control.has(key) || key == "stress_ratio") continue;
      throw SceneError(control.path_of(key) + ": conflicts with run.protocol, which prescribes S/P " +
                           "(the control block's drive is then stress_ratio = " + from + ")",
                       control.path_of(key));
    }
    if (control.has("stress_ratio") && *sim.control.stress_ratio != s.run.protocol.from)
      throw SceneError(control.path_of("stress_ratio") + ": differs from " + from +
                           ": the protocol starts from the control block's S/P",
                       control.path_of("stress_ratio"));
    sim.control.inertial_number.reset();
    sim.control.stress_ratio = s.run.protocol.from;
  }
  // The scene's own stop criterion replaces the preset's, not adds to it.
  if (run.has("target_error") && !run.has("steady_strain")) s.run.steady_strain = 0;
  if (run.has("steady_strain") && !run.has("target_error")) s.run.target_error.clear();
  read_observables(root.section("observables", {"profiles", "network", "bin_width",
                                                "wall_exclusion", "angle_bins"}),
                   s.observables);
  read_steady_state(root.section("steady_state", {"block_strain", "relative_tolerance",
                                                  "burn_in_strain", "min_effective_samples",
                                                  "false_alarm_rate"}),
                    s.steady_state);

  check_consistency(s);
  check_scene_against_schema(j);  // the contract file itself: whatever the checks above miss
  return s;
}

Scene load_scene_file(const std::string& path) {
  errno = 0;
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    const int err = errno;
    throw SceneError(path + ": cannot open scene file for reading" +
                     (err != 0 ? ": " + std::generic_category().message(err) : std::string()));
  }
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) throw SceneError(path + ": error while reading scene file");

  json j;
  try {
    j = parse_json_text(text.str());
  } catch (const JsonTextError& e) {
    throw SceneError(path + ": " + e.what(), e.key_path());
  }
  try {
    return parse_scene(j);
  } catch (const SceneError& e) {
    throw SceneError(path + ": " + e.what(), e.key_path());
  }
}

namespace {

json target_errors_json(const std::vector<TargetError>& targets) {
  json j = json::object();
  for (const TargetError& t : targets) j[t.observable] = t.error;
  return j;
}

}  // namespace

json scene_to_json(const Scene& s) {
  const SimulationDef& sim = s.simulation;
  json control = {
      {"pressure", sim.control.pressure},
      {"gravity", sim.control.gravity},
  };
  if (sim.control.wall_velocity) control["wall_velocity"] = *sim.control.wall_velocity;
  if (sim.control.inertial_number) control["inertial_number"] = *sim.control.inertial_number;
  if (sim.control.shear_stress) control["shear_stress"] = *sim.control.shear_stress;
  if (sim.control.stress_ratio) control["stress_ratio"] = *sim.control.stress_ratio;

  return {
      {"schema", s.schema},
      {"name", s.name},
      {"accuracy", enum_name(s.accuracy, kAccuracyPresets)},
      {"seed", sim.seed},
      {"grains",
       {
           {"count", sim.grains.count},
           {"polydispersity", sim.grains.polydispersity},
       }},
      {"cell", {{"length", sim.cell.length}}},
      {"material",
       {
           {"friction", sim.material.friction},
           {"restitution", sim.material.restitution},
           {"stiffness_ratio", sim.material.stiffness_ratio},
           {"kappa", sim.material.kappa},
           {"clip_attractive_normal_force", sim.material.clip_attractive_normal_force},
       }},
      {"control", control},
      {"preparation",
       {
           {"kind", enum_name(sim.preparation.kind, kPreparationKinds)},
           {"deposit_solid_fraction", sim.preparation.deposit_solid_fraction},
           {"shear_inertial_number", sim.preparation.shear_inertial_number},
           {"pressure_tolerance", sim.preparation.pressure_tolerance},
           {"window", sim.preparation.window},
           {"max_time", sim.preparation.max_time},
           {"affine_start", sim.preparation.affine_start},
       }},
      {"numerics",
       {
           {"integrator", enum_name(sim.numerics.integrator, kIntegratorKinds)},
           {"time_step", sim.numerics.time_step},
           {"skin", sim.numerics.skin},
           {"pressure_damping", sim.numerics.pressure_damping},
           {"wall_mass", sim.numerics.wall_mass},
           {"max_overlap", sim.numerics.max_overlap},
           {"threads", sim.numerics.threads},
       }},
      {"run",
       {
           {"shear_strain", s.run.shear_strain},
           {"steady_strain", s.run.steady_strain},
           {"target_error", target_errors_json(s.run.target_error)},
           {"sample_every_strain", s.run.sample_every_strain},
           {"sample_every_time", s.run.sample_every_time},
           {"max_wall_seconds", s.run.max_wall_seconds},
           {"max_time", s.run.max_time},
           {"flow",
            {{"window", s.run.flow.window},
             {"jammed_inertial_number", s.run.flow.jammed_inertial_number},
             {"runaway_inertial_number", s.run.flow.runaway_inertial_number}}},
           {"protocol",
            {{"kind", enum_name(s.run.protocol.kind, kProtocolKinds)},
             {"from", s.run.protocol.from},
             {"to", s.run.protocol.to},
             {"rate", s.run.protocol.rate},
             {"hold", s.run.protocol.hold}}},
       }},
      {"observables",
       {
           {"profiles", s.observables.profiles},
           {"network", s.observables.network},
           {"bin_width", s.observables.bin_width},
           {"wall_exclusion", s.observables.wall_exclusion},
           {"angle_bins", s.observables.angle_bins},
       }},
      {"steady_state",
       {
           {"block_strain", s.steady_state.block_strain},
           {"relative_tolerance", s.steady_state.relative_tolerance},
           {"burn_in_strain", s.steady_state.burn_in_strain},
           {"min_effective_samples", s.steady_state.min_effective_samples},
           {"false_alarm_rate", s.steady_state.false_alarm_rate},
       }},
  };
}

}  // namespace shearcell::proto
