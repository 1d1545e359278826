// A plane-shear run as a scene's "run" block asks for it: the simulation, sampled at a fixed
// cadence (time during preparation, shear strain while shearing, and under stress control
// time as well: a wall that stops shears no more strain), its observables recorder and
// steady-state monitor fed at each strain sample, and the stop criteria (strain reached,
// steady over enough strain, or shear time reached). The offline runner and the daemon's workers both drive one
// in chunks of steps and do their own I/O with what each sample reports.
#pragma once

#include <cstdint>
#include <iosfwd>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "shearcell/core/flow_condition.h"
#include "shearcell/core/observables.h"
#include "shearcell/core/simulation.h"
#include "shearcell/core/steady_state.h"
#include "shearcell/core/stress_protocol.h"

namespace shearcell {

/// An absolute error wanted on one bulk value (named as in bulk_value_names()).
struct TargetError {
  std::string observable;
  double error = 0;
  bool operator==(const TargetError&) const = default;
};

struct ShearRunDef {
  SimulationDef simulation;
  ObservablesDef observables;
  SteadyStateConfig monitor;          ///< series: height, friction, solid_fraction, kinetic_energy
  double shear_strain = 10;           ///< stop at this strain
  double steady_strain = 0;           ///< > 0: stop once steady over this strain
  /// Non-empty: stop once steady and every listed error is reached on the steady part.
  std::vector<TargetError> target_error;
  double sample_every_strain = 0.05;  ///< while shearing
  /// During preparation, and under stress control while shearing as well, in sqrt(m/P).
  double sample_every_time = 0.5;
  /// > 0: stop once the shear phase has lasted this long, in sqrt(m/P) of the scene's P
  /// (control.pressure). What ends a stress-controlled run whose wall jammed.
  double max_time = 0;
  FlowConditionDef flow;              ///< the Flowing / Jammed criterion (flow_condition.h)
  /// A ramp or step of S/P over the shear phase (stress_protocol.h); kind none: the control
  /// block's drive alone.
  StressProtocolDef protocol;
};

/// The monitor's four series, in the order ShearRun feeds them.
SteadyStateConfig shear_monitor_config(double block_strain, double relative_tolerance,
                                       double burn_in_strain, double min_effective_samples,
                                       double false_alarm_rate);

/// How far a run is from its target errors, as of the last closed monitor block.
struct Precision {
  struct Target {
    std::string observable;
    double target = 0;
    double error = 0;  ///< NaN while the steady part is too short to estimate it
    double effective_samples = 0;
    bool reached = false;
  };
  std::vector<Target> targets;
  bool reached = false;  ///< steady and every target reached
  /// Strain still to shear for every target, from error ~ 1 / sqrt(steady strain); NaN when
  /// not steady or some error cannot be estimated yet, 0 once reached.
  double strain_needed = 0;
};

/// Where statistics last started afresh (the start of shear or a control change).
struct StatisticsRestart {
  std::uint64_t step = 0;
  double strain = 0;
  std::string reason;  ///< "start", or what the caller said ("control change, generation 3")
};

/// What one sample saw. `verdict` is set while shearing, `instant` at the strain samples
/// (a time sample of a stress-controlled run, taken because the strain did not advance,
/// carries none: the recorder and monitor average over strain).
struct RunSample {
  Phase phase = Phase::compression;
  std::uint64_t step = 0;
  double time = 0, strain = 0, height = 0;
  double wall_pressure = 0, wall_shear_stress = 0, kinetic_energy = 0, solid_fraction = 0;
  double wall_velocity = 0;  ///< V of the moving wall (under stress control, the integrated one)
  double stress_ratio = 0;   ///< the applied S/P under stress control; NaN under velocity control
  FlowState flow = FlowState::unknown;  ///< while shearing (flow_condition.h)
  double wall_inertial_number = 0;      ///< I_w of the criterion (NaN while unknown)
  std::size_t contacts = 0;
  std::optional<InstantObservables> instant;
  SteadyVerdict verdict = SteadyVerdict::unknown;
};

/// The flow threshold a protocol measured (NaN where it did not): mu_start, the applied S/P
/// at the first Jammed -> Flowing transition once S/P rises, mu_stop where the flow that ran as
/// S/P began to fall turned Jammed (none when the packing held the hold's S/P), with their
/// shear times (sqrt(m/P)); only a Flowing period that takes at least kMinFlowEpisodeStrain
/// counts (flow_condition.h: a flicker is not a flow), so mu_start appears once its flow has
/// sheared that much. The criterion sees a transition
/// at most one window and one sample interval late, so on a ramp the threshold lies within
/// `resolution` = rate * (window + sample_every_time) below mu_start (above mu_stop).
struct FlowThresholds {
  double mu_start = std::numeric_limits<double>::quiet_NaN();
  double mu_start_time = std::numeric_limits<double>::quiet_NaN();
  double mu_stop = std::numeric_limits<double>::quiet_NaN();
  double mu_stop_time = std::numeric_limits<double>::quiet_NaN();
  double resolution = std::numeric_limits<double>::quiet_NaN();
};

enum class StopReason : std::uint8_t { none, shear_strain, steady_strain, target_error, max_time };

class ShearRun {
 public:
  /// Builds the plane-shear simulation of `def` (random deposit, preparation).
  explicit ShearRun(const ShearRunDef& def);

  /// Advances at most `max_steps` steps, calling on_sample(const RunSample&) at every
  /// sample; stops early when the run is done and returns why (none: not done yet).
  /// SimulationError from the blow-up guard propagates.
  template <typename OnSample>
  StopReason advance(std::uint64_t max_steps, OnSample&& on_sample);

  StopReason stop_reason() const;
  /// After a setpoint change: the statistics restart (the monitor's burn-in included), so
  /// averages belong to one set of setpoints; `reason` is kept for the outputs.
  void restart_statistics(const std::string& reason);
  const StatisticsRestart& last_restart() const { return restart_; }
  /// The observables averaged over the steady part, or, when the run is not (yet) steady,
  /// from the monitor's best start so far (its detection start before any test); `steady`
  /// tells which.
  Observables observables(bool* steady = nullptr) const;
  /// The target errors' state (empty targets without run.target_error).
  const Precision& precision() const { return precision_; }

  Simulation& simulation() { return *sim_; }
  const Simulation& simulation() const { return *sim_; }
  const ObservablesRecorder& recorder() const { return recorder_; }
  const SteadyStateMonitor& monitor() const { return monitor_; }
  const FlowCondition& flow() const { return flow_; }
  /// Whether the protocol drives S/P now (it has one and no live change ended it).
  bool protocol_active() const { return protocol_.kind != ProtocolKind::none && !protocol_ended_; }
  /// A live control change ends the protocol: the change's setpoints are in force from then.
  void end_protocol() { protocol_ended_ = true; }
  /// A live control change starts `p` (in place of the scene's run.protocol or an earlier
  /// one): its clock starts now (at the start of shear when given before it), so S/P =
  /// p.stress_ratio(shear_time() - protocol_start()). Kept in the runner checkpoint.
  void start_protocol(const StressProtocolDef& p);
  /// The protocol of S/P last started (the scene's run.protocol until a live one), kind none
  /// when there never was one; protocol_active() tells whether it still drives S/P.
  const StressProtocolDef& protocol() const { return protocol_; }
  /// The shear time at which its clock started (0: the start of shear), sqrt(m/P).
  double protocol_start() const { return protocol_start_; }
  /// Time since shearing began, in sqrt(m/P) of the scene's P (the protocol's clock).
  double shear_time() const;
  /// mu_start and mu_stop of the protocol so far, from the flow condition's transitions.
  FlowThresholds thresholds() const;
  const ShearRunDef& def() const { return def_; }
  /// The stop criteria may change between advances (a resumed run takes the new scene's).
  void set_targets(double shear_strain, double steady_strain,
                   const std::vector<TargetError>& target_error, double max_time);

  /// Simulation checkpoint, then the runner's part: next sample times, recorder, monitor.
  void save(std::ostream& out) const;
  /// A checkpoint of an older runner (simulation only) gets fresh statistics.
  static std::unique_ptr<ShearRun> load(const ShearRunDef& def, std::istream& in);

 private:
  ShearRun(const ShearRunDef& def, std::unique_ptr<Simulation> sim);
  RunSample take_sample(bool strain_due);
  void apply_protocol();
  void update_precision();

  ShearRunDef def_;
  std::unique_ptr<Simulation> sim_;
  ObservablesRecorder recorder_;
  SteadyStateMonitor monitor_;
  FlowCondition flow_;
  StressProtocolDef protocol_;  // the scene's run.protocol, or the one a live change started
  double protocol_start_ = 0;   // its clock's start, shear time in sqrt(m/P)
  bool protocol_ended_ = false;
  double next_time_sample_ = 0, next_strain_sample_ = 0;
  StatisticsRestart restart_;
  Precision precision_;
  std::uint64_t precision_blocks_ = ~std::uint64_t{0};  // monitor blocks precision_ is of
};

template <typename OnSample>
StopReason ShearRun::advance(std::uint64_t max_steps, OnSample&& on_sample) {
  for (std::uint64_t s = 0; s < max_steps; ++s) {
    if (const StopReason reason = stop_reason(); reason != StopReason::none) return reason;
    if (protocol_active()) apply_protocol();
    sim_->step();
    if (sim_->phase() == Phase::shear) {
      // Under stress control on time as well: a jammed wall shears no strain.
      const bool strain_due = sim_->shear_strain() >= next_strain_sample_;
      if (strain_due || (sim_->wall_integrated() && sim_->time() >= next_time_sample_))
        on_sample(take_sample(strain_due));
    } else if (sim_->time() >= next_time_sample_) {
      on_sample(take_sample(false));
    }
  }
  return stop_reason();
}

}  // namespace shearcell
