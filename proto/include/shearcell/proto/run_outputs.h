// The files a plane-shear run writes, shared by the offline runner and the daemon:
// summary.json (format "shearcell/summary/v4") and the steady-state verdict as JSON (the
// CSV files' columns: columns.h). Names and units: proto/OUTPUTS.md.
#pragma once

#include <string>

#include <nlohmann/json.hpp>

#include "shearcell/core/shear_run.h"
#include "shearcell/proto/run.h"
#include "shearcell/proto/scene.h"

namespace shearcell::proto {

inline constexpr const char* kSummaryFormat = "shearcell/summary/v4";

/// The run driver's definition for a scene.
ShearRunDef shear_run_def(const Scene& scene);

const char* verdict_name(SteadyVerdict v);     ///< "unknown", "transient", "steady"
/// "none", "shear_strain", "steady_strain", "target_error"
const char* stop_reason_name(StopReason r);

/// {"verdict", "steady_since", "steady_strain", "drifting", "detection", "changes_detected",
///  "last_change", "cusum_threshold", "false_alarm_rate", "series": {name: {...}}}.
nlohmann::json steady_state_json(const SteadyStateMonitor& monitor, double strain,
                                 const StatisticsRestart& restart);
/// {"targets": {name: {"target", "error", "effective_samples", "reached"}}, "reached",
///  "strain_needed"}.
nlohmann::json precision_json(const Precision& precision);
/// summary.json's flow: the Flowing/Jammed condition, its criterion, creep and transitions.
nlohmann::json flow_json(const FlowCondition& flow);
/// summary.json's protocol: the run's S/P ramp or step, where it stands, mu_start and mu_stop
/// with the resolution the rate implies; null without one.
nlohmann::json protocol_json(const ShearRun& run);

/// How a run ended, for its summary.
struct RunOutcome {
  /// completed, stopped, failed, cancelled, interrupted (simulate's SIGINT/SIGTERM: resumable)
  std::string status = "completed";
  std::string stop_reason = "shear_strain";  ///< shear_strain, steady_strain, max_wall_seconds, ...
  double wall_seconds = 0, cpu_seconds = 0;  ///< of the last session (since start or resume)
  double particle_steps_per_second = 0;
  std::string error;                         ///< set when failed
  std::string start_time, end_time;          ///< the run's first start and its end, RFC 3339 UTC
  Control control;                           ///< in force at the end
  std::vector<ControlChange> control_history;  ///< oldest first, the scene's own first
};

/// summary.json: the scene as submitted, clocks and cost, provenance (software, host, start
/// and end), the control in force at the end and its history, final state, steady state and
/// observables.
nlohmann::json summary_json(const Scene& scene, const ShearRun& run, const RunOutcome& outcome);

}  // namespace shearcell::proto
