// The scene file: a JSON description of one plane-shear run (format "shearcell/scene/v1").
// parse_scene() validates a JSON document against the rules of proto/scene.schema.json (plus a
// few cross-field checks no schema can express), then against the schema file itself (built
// in, valijson), and fills the core definition structs;
// scene_to_json() writes a scene back with every default filled in. See proto/README.md.
//
// Units: lengths in mean grain diameters d, masses in mean grain masses m; the time unit is set
// by the number given to control.pressure (sqrt(m/P) is the inertial time).
#pragma once

#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "shearcell/core/definition.h"
#include "shearcell/core/observables.h"
#include "shearcell/core/shear_run.h"

namespace shearcell::proto {

/// The only scene format this build reads, and the value of the "schema" key.
inline constexpr std::string_view kSceneFormat = "shearcell/scene/v1";

/// Target inertial number used when a scene gives neither control.wall_velocity nor
/// control.inertial_number (core/definition.h).
using shearcell::kDefaultInertialNumber;

/// How long to run, and how often to sample.
struct RunDef {
  double shear_strain = 10.0;  ///< stop when the shear strain since shearing began reaches this
  /// > 0: stop earlier, once the run has been steady over this much shear strain.
  double steady_strain = 0.0;
  /// Non-empty: stop earlier, once steady and every listed bulk value's error (absolute, on
  /// the steady part) is at most its target; names as in summary.json observables.bulk.
  std::vector<TargetError> target_error;
  /// Sampling interval while shearing, in shear strain (time series, observables, monitor):
  /// 200 samples over the paper's steady period of strain 10 (Sec. IV.A).
  double sample_every_strain = 0.05;
  /// Sampling interval during preparation, and under stress control while shearing (as well
  /// as every sample_every_strain: a jammed wall shears no strain), in sqrt(m/P).
  double sample_every_time = 0.5;
  double max_wall_seconds = 0;     ///< wall-clock budget in seconds; 0 = no limit
  /// > 0: stop once the shear phase has lasted this long, in sqrt(m/P) of control.pressure
  /// (stop_reason max_time): what ends a stress-controlled run whose wall jammed.
  double max_time = 0;
  /// The Flowing / Jammed criterion (core/flow_condition.h): window W in sqrt(m/P) and the
  /// wall inertial number below which the wall is jammed.
  FlowConditionDef flow;
  /// A ramp or step of S/P over the shear phase (core/stress_protocol.h), in sqrt(m/P) of
  /// control.pressure; the control block's drive is then stress_ratio = protocol.from.
  StressProtocolDef protocol;

  bool operator==(const RunDef&) const = default;
};

/// The steady-state monitor's settings (core/steady_state.h). It watches H, mu*, nu and E_c.
struct SteadyStateDef {
  double block_strain = 0.5;          ///< cadence of the monitor's tests, its CUSUM's block
  double relative_tolerance = 0.005;  ///< changes below this fraction of the mean never alarm
  double burn_in_strain = 1.0;        ///< strain after shear start never kept (relaxation)
  double min_effective_samples = 10;  ///< per series, after the start, to call it steady
  double false_alarm_rate = 1e-3;     ///< per 100 strain of stationary data, all series

  bool operator==(const SteadyStateDef&) const = default;
};

/// The SimulationDef of a scene that gives no keys: the definition.h defaults.
inline SimulationDef default_scene_simulation() { return SimulationDef{}; }

/// A complete scene. A default-constructed Scene equals parse_scene({}).
/// Named points of the speed/accuracy trade, measured in docs/accuracy.md. A preset sets
/// numerics.integrator, numerics.time_step, run.steady_strain, observables.profiles and
/// observables.network; any of those keys given in the scene overrides it. custom: none.
enum class AccuracyPreset : std::uint8_t { custom, fast, balanced, paper };

struct Scene;
/// Sets the preset's keys on `scene` (custom changes nothing).
void apply_accuracy_preset(AccuracyPreset preset, Scene& scene);

struct Scene {
  std::string schema{kSceneFormat};
  std::string name = "unnamed";
  AccuracyPreset accuracy = AccuracyPreset::custom;
  SimulationDef simulation = default_scene_simulation();
  RunDef run;
  ObservablesDef observables;  ///< block_strain is steady_state.block_strain
  SteadyStateDef steady_state;

  /// Field-by-field equality (the core structs define no comparison of their own).
  friend bool operator==(const Scene& a, const Scene& b);
};

/// A scene that cannot be read. what() begins with the key path of the offending value,
/// e.g. "material.restitution: must be in (0, 1], got 1.5"; errors from load_scene_file()
/// are prefixed with the file name.
class SceneError : public std::runtime_error {
 public:
  explicit SceneError(const std::string& message, std::string key_path = {});

  /// Dotted path of the offending key ("material.restitution"); empty when the error is not
  /// about one key (unreadable file, JSON syntax error, a document that is not an object).
  const std::string& key_path() const noexcept { return key_path_; }

 private:
  std::string key_path_;
};

/// Validates a scene document against proto/scene.schema.json itself (built in; valijson).
/// Throws SceneError naming the key path and the schema's rule ("control.pressure: Expected
/// number greater than 0.000000, got -1 (proto/scene.schema.json)"). parse_scene calls it
/// after its own checks, whose messages are the more precise.
void check_scene_against_schema(const nlohmann::json& document);

/// Validates `j` and returns the scene it describes. Every key is optional; absent keys take
/// the defaults of definition.h / RunDef. Throws SceneError on the first problem found.
Scene parse_scene(const nlohmann::json& j);

/// Reads and parses a scene file. Throws SceneError naming the file when it cannot be read,
/// is not valid JSON (with the byte position of the syntax error), or is not a valid scene.
Scene load_scene_file(const std::string& path);

/// The full scene as JSON, every default filled in, such that parse_scene(scene_to_json(s)) == s
/// for any scene parse_scene() can return. Of control.wall_velocity and control.inertial_number,
/// only the one that is set is written.
nlohmann::json scene_to_json(const Scene& s);

}  // namespace shearcell::proto
