// The files a plane-shear run writes, shared by the offline runner and the daemon:
// summary.json (format "shearcell/summary/v3"), the rows of timeseries.csv, and the
// steady-state verdict as JSON. Names and units: proto/OUTPUTS.md.
#pragma once

#include <string>

#include <nlohmann/json.hpp>

#include "shearcell/core/shear_run.h"
#include "shearcell/proto/scene.h"

namespace shearcell::proto {

inline constexpr const char* kSummaryFormat = "shearcell/summary/v3";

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

/// The time-series columns with their units, in CSV header form, and one row.
std::string time_series_header();
std::string time_series_row(const RunSample& s);

/// How a run ended, for its summary.
struct RunOutcome {
  std::string status = "completed";         ///< completed, stopped, failed, cancelled
  std::string stop_reason = "shear_strain";  ///< shear_strain, steady_strain, max_wall_seconds, ...
  double wall_seconds = 0, cpu_seconds = 0;
  double particle_steps_per_second = 0;
  std::string error;                         ///< set when failed
};

/// summary.json: the scene, clocks and cost, final state, steady state and observables.
nlohmann::json summary_json(const Scene& scene, const ShearRun& run, const RunOutcome& outcome);

}  // namespace shearcell::proto
