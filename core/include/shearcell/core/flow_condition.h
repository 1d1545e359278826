// Flowing or Jammed: a compute (read-only) of the moving wall's motion at a run's samples.
//
// The criterion is the wall's own inertial number over a window of time,
//   I_w = (|gamma(t) - gamma(t - W)| / W) sqrt(m/P),
// gamma the shear strain (the integral of V/H dt, so I_w is the mean of (V/H) sqrt(m/P) over
// the window, wrap-free and exact for a varying H): Jammed when I_w is below
// `jammed_inertial_number`, Flowing otherwise, Unknown until the shear phase has lasted W.
// Why the wall and not the grains: under stress control the wall is what the prescribed S
// drives, and it shears the layer only if the layer yields; a kinetic-energy criterion needs a
// scale (rattlers keep some energy in a jammed packing), a wall velocity does not. Why a
// window: a jammed packing still creeps and rings elastically (a displacement of order
// (S/k_n) H, 1e-3 d for S/P = 0.4, H = 17 d, kappa = 1e4, that relaxes within a few
// sqrt(m/P)), while a flowing one at the smallest I it sustains (1e-3 to 1e-2 near mu*_min)
// shears far more than threshold * W. With W = 20 sqrt(m/P) and a threshold of 1e-5, a wall
// that moves 4e-3 d over the window in a 20 d cell is still jammed. The criterion's lag is
// at most W plus one sample interval: a transition is reported that much after the wall's
// velocity crossed it, which sets the resolution of a threshold measured on a ramp
// (rate * (W + sample interval)).
// The creep rate is the mean I_w of the current jammed period: the strain since the
// transition to Jammed over its duration, times sqrt(m/P).
#pragma once

#include <cstdint>
#include <deque>
#include <iosfwd>
#include <vector>

namespace shearcell {

enum class FlowState : std::uint8_t { unknown = 0, flowing = 1, jammed = 2 };
const char* flow_state_name(FlowState s);  ///< "unknown", "flowing", "jammed"

struct FlowConditionDef {
  double window = 20;                    ///< W, in sqrt(m/P)
  double jammed_inertial_number = 1e-5;  ///< Jammed when I_w is below this
  /// Under stress control a run fails (SimulationError naming this cap and the S/P) once the
  /// moving wall's inertial number (V/H) sqrt(m/P) at a sample exceeds this. The default 1:
  /// past I = 1 the layer is no longer a dense flow (the paper's collisional limit is I of
  /// order 0.3; mu*(I) of mu = 0.4 grains stays below about 0.6 up to there), so the S/P is
  /// more than the layer can resist and the wall would only accelerate until the blow-up
  /// guard stopped it, blaming the time step. (Not part of the condition: ShearRun checks it.)
  double runaway_inertial_number = 1.0;
  bool operator==(const FlowConditionDef&) const = default;
};

/// A change of the condition, where the criterion first held.
struct FlowTransition {
  FlowState from = FlowState::unknown, to = FlowState::unknown;
  std::uint64_t step = 0;
  double time = 0, strain = 0;   ///< T; shear strain
  double stress_ratio = 0;       ///< the applied S/P (the measured S_w/P under velocity control)
  double wall_inertial_number = 0;  ///< I_w then
  bool operator==(const FlowTransition&) const = default;
};

/// A Flowing period of a run: from its transition into Flowing to the one out of it (nullptr
/// while it goes on), and the shear strain it took.
struct FlowEpisode {
  const FlowTransition* start = nullptr;
  const FlowTransition* end = nullptr;
  double strain = 0;
};

/// The shear strain a Flowing period must take to count as flow in a threshold (mu_start,
/// mu_stop): a jammed packing near its threshold slips now and then by enough to pass the
/// criterion for one window (I_w > 1e-5 over W = 20 sqrt(m/P) is a strain of 2e-4), a flicker
/// that is neither its failure nor, when it ends, the stop of a flow. docs/threshold.md counted
/// 1-17 flickers per ramp at mu = 0.4 and up to 92 at mu = 0, none reaching 0.05 strain, while
/// a flowing layer near mu*_min (I of 1e-3 to 1e-2) takes 0.05 within 5-50 sqrt(m/P).
inline constexpr double kMinFlowEpisodeStrain = 0.05;

/// The Flowing periods of `transitions` (FlowCondition::transitions()) that took at least
/// `min_strain`, oldest first; `strain_now` is the run's shear strain, for a period that goes on.
std::vector<FlowEpisode> flow_episodes(const std::vector<FlowTransition>& transitions,
                                       double strain_now, double min_strain = kMinFlowEpisodeStrain);

class FlowCondition {
 public:
  explicit FlowCondition(FlowConditionDef def = {}) : def_(def) {}

  /// One sample of the shear phase: step, time (T), shear strain, the pressure P in force
  /// (m/T^2, m = 1) and the S/P applied then. Times must not go backwards.
  void add(std::uint64_t step, double time, double strain, double pressure, double stress_ratio);

  FlowState state() const { return state_; }
  /// I_w over the last window (NaN while Unknown).
  double wall_inertial_number() const { return wall_inertial_number_; }
  /// The mean I_w since the transition to Jammed (NaN unless Jammed, or at its first sample).
  double creep_inertial_number() const;
  /// How long the current jammed period has lasted, in T (0 unless Jammed).
  double jammed_time() const { return state_ == FlowState::jammed ? last_time_ - jam_time_ : 0.0; }
  const std::vector<FlowTransition>& transitions() const { return transitions_; }
  const FlowConditionDef& def() const { return def_; }

  void save(std::ostream& out) const;
  /// The state save() wrote, under `def` (the scene's).
  static FlowCondition load(const FlowConditionDef& def, std::istream& in);

 private:
  struct Point {
    double time = 0, strain = 0;
  };
  FlowConditionDef def_;
  std::deque<Point> window_;  // the samples of the last W, and the last one before it
  FlowState state_ = FlowState::unknown;
  double wall_inertial_number_ = 0;
  double last_time_ = 0, last_strain_ = 0, last_pressure_ = 1;
  double jam_time_ = 0, jam_strain_ = 0;
  std::vector<FlowTransition> transitions_;
};

}  // namespace shearcell
