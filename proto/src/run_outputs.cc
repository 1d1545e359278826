#include "shearcell/proto/run_outputs.h"

#include <cmath>
#include <cstdio>

#include "shearcell/proto/columns.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/provenance.h"

namespace shearcell::proto {

ShearRunDef shear_run_def(const Scene& scene) {
  ShearRunDef def;
  def.simulation = scene.simulation;
  def.observables = scene.observables;
  const SteadyStateDef& s = scene.steady_state;
  def.monitor = shear_monitor_config(s.block_strain, s.relative_tolerance, s.burn_in_strain,
                                     s.min_effective_samples, s.false_alarm_rate);
  def.shear_strain = scene.run.shear_strain;
  def.steady_strain = scene.run.steady_strain;
  def.target_error = scene.run.target_error;
  def.sample_every_strain = scene.run.sample_every_strain;
  def.sample_every_time = scene.run.sample_every_time;
  def.max_time = scene.run.max_time;
  def.flow = scene.run.flow;
  def.protocol = scene.run.protocol;
  return def;
}

const char* verdict_name(SteadyVerdict v) {
  switch (v) {
    case SteadyVerdict::steady: return "steady";
    case SteadyVerdict::transient: return "transient";
    default: return "unknown";
  }
}

const char* stop_reason_name(StopReason r) {
  switch (r) {
    case StopReason::shear_strain: return "shear_strain";
    case StopReason::steady_strain: return "steady_strain";
    case StopReason::target_error: return "target_error";
    case StopReason::max_time: return "max_time";
    default: return "none";
  }
}

namespace {

nlohmann::json finite(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

}  // namespace

nlohmann::json steady_state_json(const SteadyStateMonitor& monitor, double strain,
                                 const StatisticsRestart& restart) {
  nlohmann::json series = nlohmann::json::object();
  const auto& status = monitor.series_status();
  for (std::size_t k = 0; k < status.size(); ++k) {
    const SeriesStatus& s = status[k];
    series[monitor.config().series[k].name] = {
        {"start_strain", s.start_strain},
        {"mean", s.mean},
        {"error", s.reliable ? finite(s.error) : nlohmann::json()},
        {"effective_samples", s.effective_samples},
        {"correlation_strain", s.correlation_strain},
        {"cusum", s.cusum},
        {"stationary", s.stationary}};
  }
  const auto since = monitor.steady_since();
  nlohmann::json change;
  if (const auto& c = monitor.last_change())
    change = {{"alarm_strain", c->alarm_strain},
              {"change_strain", c->change_strain},
              {"series", c->series}};
  return {{"verdict", verdict_name(monitor.verdict())},
          {"steady_since", since ? nlohmann::json(*since) : nlohmann::json()},
          {"steady_strain", since ? nlohmann::json(strain - *since) : nlohmann::json()},
          {"drifting", monitor.drifting_series()},
          {"detection",
           {{"started_at_strain", restart.strain},
            {"started_at_step", restart.step},
            {"reason", restart.reason},
            {"floor_strain", monitor.detection_start()}}},
          {"changes_detected", monitor.changes_detected()},
          {"last_change", change},
          {"cusum_threshold", monitor.threshold()},
          {"false_alarm_rate", monitor.config().false_alarm_rate},
          {"series", series}};
}

nlohmann::json flow_json(const FlowCondition& flow) {
  nlohmann::json transitions = nlohmann::json::array();
  for (const FlowTransition& t : flow.transitions())
    transitions.push_back({{"from", flow_state_name(t.from)},
                           {"to", flow_state_name(t.to)},
                           {"step", t.step},
                           {"time", t.time},
                           {"strain", t.strain},
                           {"stress_ratio", finite(t.stress_ratio)},
                           {"wall_inertial_number", finite(t.wall_inertial_number)}});
  const bool known = flow.state() != FlowState::unknown;
  return {{"condition", flow_state_name(flow.state())},
          {"wall_inertial_number", known ? finite(flow.wall_inertial_number()) : nlohmann::json()},
          {"creep_inertial_number", finite(flow.creep_inertial_number())},
          {"jammed_time", flow.jammed_time()},
          {"criterion",
           {{"window", flow.def().window},
            {"jammed_inertial_number", flow.def().jammed_inertial_number},
            {"runaway_inertial_number", flow.def().runaway_inertial_number}}},
          {"transitions", transitions}};
}

nlohmann::json protocol_json(const ShearRun& run) {
  // The scene's run.protocol, or the one a live control change started last.
  const StressProtocolDef& p = run.protocol();
  if (p.kind == ProtocolKind::none) return nullptr;
  const FlowThresholds found = run.thresholds();  // core/shear_run.h: the criterion's lag
  const bool active = run.protocol_active();
  const double start = run.protocol_start();
  return {{"kind", p.kind == ProtocolKind::ramp ? "ramp" : "step"},
          {"from", p.from},
          {"to", p.to},
          {"rate", p.rate},
          {"hold", p.hold},
          {"active", active},
          {"start_time", start},
          {"shear_time", run.shear_time()},
          {"end_time", start + p.end_time()},
          {"stress_ratio", active ? nlohmann::json(p.stress_ratio(run.shear_time() - start))
                                  : nlohmann::json()},
          {"mu_start", finite(found.mu_start)},
          {"mu_start_time", finite(found.mu_start_time)},
          {"mu_stop", finite(found.mu_stop)},
          {"mu_stop_time", finite(found.mu_stop_time)},
          {"resolution", finite(found.resolution)}};
}

nlohmann::json precision_json(const Precision& p) {
  nlohmann::json targets = nlohmann::json::object();
  for (const Precision::Target& t : p.targets)
    targets[t.observable] = {{"target", t.target},
                             {"error", finite(t.error)},
                             {"effective_samples", t.effective_samples},
                             {"reached", t.reached}};
  return {{"targets", targets}, {"reached", p.reached}, {"strain_needed", finite(p.strain_needed)}};
}

nlohmann::json summary_json(const Scene& scene, const ShearRun& run, const RunOutcome& outcome) {
  const Simulation& sim = run.simulation();
  bool steady = false;
  const Observables observed = run.observables(&steady);
  nlohmann::json observables = observables_to_json(observed);
  // Not steady: from the monitor's best start so far (or where detection began).
  observables["averaged_over"] = steady ? "steady" : "provisional";
  nlohmann::json summary = {
      {"schema", kSummaryFormat},
      {"status", outcome.status},
      {"stop_reason", outcome.stop_reason},
      {"scene", scene_to_json(scene)},
      {"steps", sim.step_index()},
      {"time", sim.time()},
      {"time_step", sim.time_step()},
      {"collision_time", sim.collision_time()},
      {"shear_strain", sim.shear_strain()},
      {"wall_seconds", outcome.wall_seconds},
      {"cpu_seconds", outcome.cpu_seconds},
      {"particle_steps_per_second", outcome.particle_steps_per_second},
      {"preparation",
       {{"converged", sim.preparation().converged},
        {"shear_start_time", sim.preparation().shear_start_time}}},
      {"final",
       {{"height", sim.walls().height},
        {"solid_fraction", sim.solid_fraction()},
        {"wall_pressure", sim.wall_pressure()},
        {"wall_shear_stress", sim.wall_shear_stress()},
        {"wall_velocity", sim.walls().velocity},
        {"contacts", sim.contact_count()}}},
      {"steady_state", steady_state_json(run.monitor(), sim.shear_strain(), run.last_restart())},
      {"precision", precision_json(run.precision())},
      {"flow", flow_json(run.flow())},
      {"protocol", protocol_json(run)},
      {"observables", observables},
  };
  nlohmann::json provenance = provenance_json();
  provenance["start_time"] = outcome.start_time;
  provenance["end_time"] = outcome.end_time;
  summary["provenance"] = std::move(provenance);
  nlohmann::json history = nlohmann::json::array();
  for (const ControlChange& c : outcome.control_history) history.push_back(control_change_to_json(c));
  summary["control"] = {{"in_effect", control_to_json(outcome.control)}, {"history", history}};
  if (!outcome.error.empty()) summary["error"] = outcome.error;
  return summary;
}

}  // namespace shearcell::proto
