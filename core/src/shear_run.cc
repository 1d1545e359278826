#include "byte_stream.h"
#include "shearcell/core/shear_run.h"

#include "shearcell/core/checkpoint.h"

#include <algorithm>
#include <cmath>
#include <istream>
#include <limits>
#include <ostream>
#include <sstream>

namespace shearcell {

namespace {

// After the simulation's own checkpoint, so one file (one rename) keeps them consistent.
// "SCRUNNR5": monitor v3, the statistics' restart, the flow condition, whether a live change
// ended the S/P protocol, and the protocol in force with its clock's start (a live change may
// have started one); "SCRUNNR4" (the scene's protocol from the start of shear) and
// "SCRUNNR3" (no flow condition: it starts afresh) are still read, an older runner part is
// not.
constexpr char kRunnerMagic[8] = {'S', 'C', 'R', 'U', 'N', 'N', 'R', '5'};
constexpr char kRunnerMagic4[8] = {'S', 'C', 'R', 'U', 'N', 'N', 'R', '4'};
constexpr char kRunnerMagic3[8] = {'S', 'C', 'R', 'U', 'N', 'N', 'R', '3'};
// The kinetic energy's relative tolerance in the steady-state onset (shear_monitor_config).
constexpr double kKineticEnergyTolerance = 0.05;

}  // namespace

SteadyStateConfig shear_monitor_config(double block_strain, double relative_tolerance,
                                       double burn_in_strain, double min_effective_samples,
                                       double false_alarm_rate) {
  SteadyStateConfig c;
  // Sec. IV.A: steady means constant time-averaged H, mu*, nu and E_c. The kinetic energy
  // takes part in the onset only: its slow variations are part of the steady flow (Sec. V.C:
  // it "fluctuates in time, with sudden peaks [...] and slow variations"). In 30 replicas at
  // I_g = 0.3 its 10-strain means wandered by +-8% over some 50 strain, and it raised 0.23
  // alarms per 100 strain against the designed 0.001 (bench/monitor_replay).
  for (const char* name : {"height", "friction", "solid_fraction"})
    c.series.push_back({name, relative_tolerance});
  // In the onset its halves may differ by 5% (the 10-strain means wander by 8%), a relaxation
  // by more: E_c must have relaxed, as Sec. IV.A asks, without waiting on its slow modes.
  c.series.push_back({"kinetic_energy", std::max(relative_tolerance, kKineticEnergyTolerance),
                      /*detect_changes=*/false});
  c.block_strain = block_strain;
  c.burn_in_strain = burn_in_strain;
  c.min_effective_samples = min_effective_samples;
  c.false_alarm_rate = false_alarm_rate;
  return c;
}

ShearRun::ShearRun(const ShearRunDef& def)
    : ShearRun(def, std::make_unique<Simulation>(def.simulation)) {}

ShearRun::ShearRun(const ShearRunDef& def, std::unique_ptr<Simulation> sim)
    : def_(def),
      sim_(std::move(sim)),
      recorder_(def.observables),
      monitor_(def.monitor),
      flow_(def.flow),
      protocol_(def.protocol) {
  next_time_sample_ = sim_->time();
  next_strain_sample_ = sim_->shear_strain();
  monitor_.reset(sim_->shear_strain());  // the recorder's block grid, from this strain
  recorder_.reset(sim_->shear_strain());
  restart_ = {sim_->step_index(), sim_->shear_strain(), "start"};
  update_precision();
}

StopReason ShearRun::stop_reason() const {
  if (sim_->phase() != Phase::shear) return StopReason::none;
  if (sim_->shear_strain() >= def_.shear_strain) return StopReason::shear_strain;
  if (def_.max_time > 0 && shear_time() >= def_.max_time) return StopReason::max_time;
  const auto since = monitor_.steady_since();
  if (def_.steady_strain > 0 && since && sim_->shear_strain() - *since >= def_.steady_strain)
    return StopReason::steady_strain;
  if (!def_.target_error.empty() && precision_.reached) return StopReason::target_error;
  return StopReason::none;
}

double ShearRun::shear_time() const {
  const double inertial_time = 1.0 / std::sqrt(def_.simulation.control.pressure);  // m = 1
  return (sim_->time() - sim_->preparation().shear_start_time) / inertial_time;
}

FlowThresholds ShearRun::thresholds() const {
  FlowThresholds out;
  const StressProtocolDef& p = protocol_;
  if (p.kind == ProtocolKind::none) return out;
  const double inertial_time = 1.0 / std::sqrt(def_.simulation.control.pressure);  // m = 1
  const double shear_start = sim_->preparation().shear_start_time;
  const bool up = p.to > p.from, down = p.to < p.from;
  const auto shear_time_of = [&](const FlowTransition& t) {
    return (t.time - shear_start) / inertial_time;
  };
  const double changing = protocol_start_ + p.hold;  // S/P began to change
  // Only flow that shears (kMinFlowEpisodeStrain): mu_start where the first such flow out of a
  // jammed state after the hold began; mu_stop where the flow that ran as S/P began to fall
  // ended (none when the packing held the hold's S/P). A flicker's start or end is neither.
  for (const FlowEpisode& e : flow_episodes(flow_.transitions(), sim_->shear_strain())) {
    const double began = shear_time_of(*e.start);
    if (up && std::isnan(out.mu_start) && e.start->from == FlowState::jammed && began >= changing)
      out.mu_start = e.start->stress_ratio, out.mu_start_time = began;
    if (down && std::isnan(out.mu_stop) && e.end && began <= changing &&
        shear_time_of(*e.end) >= changing)
      out.mu_stop = e.end->stress_ratio, out.mu_stop_time = shear_time_of(*e.end);
  }
  if (p.kind == ProtocolKind::ramp)
    out.resolution = p.rate * (flow_.def().window + def_.sample_every_time);
  return out;
}

void ShearRun::apply_protocol() {
  // While shearing only; the preparation ends with the scene's control.stress_ratio (from).
  if (sim_->phase() != Phase::shear) return;
  const double ratio = protocol_.stress_ratio(shear_time() - protocol_start_);
  const Setpoints& s = sim_->setpoints();
  if (s.drive != WallDrive::stress_ratio || s.stress_ratio != ratio) sim_->set_stress_ratio(ratio);
}

void ShearRun::start_protocol(const StressProtocolDef& p) {
  protocol_ = p;
  protocol_start_ = sim_->phase() == Phase::shear ? shear_time() : 0.0;
  protocol_ended_ = false;
}

void ShearRun::set_targets(double shear_strain, double steady_strain,
                           const std::vector<TargetError>& target_error, double max_time) {
  def_.shear_strain = shear_strain;
  def_.max_time = max_time;
  def_.steady_strain = steady_strain;
  def_.target_error = target_error;
  precision_blocks_ = ~std::uint64_t{0};
  update_precision();
}

void ShearRun::restart_statistics(const std::string& reason) {
  recorder_.reset(sim_->shear_strain());
  monitor_.reset(sim_->shear_strain());
  restart_ = {sim_->step_index(), sim_->shear_strain(), reason};
  update_precision();
}

void ShearRun::update_precision() {
  // Once per closed monitor block: the errors need the whole steady part re-derived.
  if (monitor_.blocks_seen() == precision_blocks_) return;
  precision_blocks_ = monitor_.blocks_seen();
  Precision p;
  const auto since = monitor_.steady_since();
  const double nan = std::nan("");
  Observables o;
  if (since && !def_.target_error.empty()) o = recorder_.derive(*since);
  bool all = since.has_value() && o.has_bulk;
  double needed = 0;
  const double steady_strain = since ? sim_->shear_strain() - *since : 0.0;
  for (const TargetError& t : def_.target_error) {
    Precision::Target out{t.observable, t.error, nan, 0, false};
    if (const BulkValue* v = o.has_bulk ? find_bulk_value(o, t.observable) : nullptr) {
      out.error = v->error;
      out.effective_samples = v->effective_samples;
      out.reached = std::isfinite(v->error) && v->error <= t.error;
      // error^2 ~ 1 / steady strain: the steady strain that reaches the target.
      const double ratio = v->error / t.error;
      needed = std::isfinite(ratio) ? std::max(needed, steady_strain * (ratio * ratio - 1)) : nan;
    } else {
      needed = nan;
    }
    all = all && out.reached;
    p.targets.push_back(std::move(out));
  }
  p.reached = all;
  p.strain_needed = all ? 0.0 : (since ? needed : nan);
  precision_ = std::move(p);
}

RunSample ShearRun::take_sample(bool strain_due) {
  const Simulation& sim = *sim_;
  RunSample s;
  s.phase = sim.phase();
  s.step = sim.step_index();
  s.time = sim.time();
  s.strain = sim.shear_strain();
  s.height = sim.walls().height;
  s.wall_pressure = sim.wall_pressure();
  s.wall_shear_stress = sim.wall_shear_stress();
  s.wall_velocity = sim.walls().velocity;
  s.stress_ratio = sim.wall_integrated() ? sim.setpoints().applied_shear_stress() /
                                               sim.setpoints().pressure
                                         : std::nan("");
  s.kinetic_energy = sim.kinetic_energy();
  s.solid_fraction = sim.solid_fraction();
  s.contacts = sim.contact_count();
  // A sample never carries a non-finite value into the outputs or the monitor: the guard
  // checks the state every 16 steps, a sample may come in between.
  for (const double v :
       {s.height, s.wall_pressure, s.wall_shear_stress, s.wall_velocity, s.kinetic_energy,
        s.solid_fraction})
    if (!std::isfinite(v)) throw sim.blow_up_error("a measured value is no longer finite");
  const double inertial_time = 1.0 / std::sqrt(sim.setpoints().pressure);  // m = 1
  if (s.phase == Phase::shear && sim.wall_integrated() && s.height > 0) {
    const double wall_inertial_number = std::abs(s.wall_velocity) / s.height * inertial_time;
    // flow_condition.h, FlowConditionDef::runaway_inertial_number: why the cap.
    const double cap = def_.flow.runaway_inertial_number;
    if (wall_inertial_number > cap) {
      const Setpoints& set = sim.setpoints();
      std::ostringstream message;
      message << "the moving wall runs away under stress control at step " << s.step
              << " (t = " << s.time << "): its inertial number (V/H) sqrt(m/P) = "
              << wall_inertial_number << " exceeds run.flow.runaway_inertial_number = " << cap
              << (cap == 1.0 ? " (the default), past dense flow" : "")
              << ". The applied S/P = " << set.applied_shear_stress() / set.pressure
              << " (" << (set.drive == WallDrive::stress_ratio ? "stress_ratio" : "shear_stress")
              << (protocol_active() ? ", from its protocol" : "")
              << ") is more than the layer resists at that rate (its mu*(I) stays below about "
                 "0.6 for mu = 0.4 up to I = 1): lower the S/P, not the time step.";
      throw SimulationError(message.str());
    }
  }
  if (s.phase == Phase::shear) {
    // The S/P the transitions record: the applied one, or under velocity control the wall's.
    const double ratio = std::isfinite(s.stress_ratio) ? s.stress_ratio
                         : s.wall_pressure != 0      ? s.wall_shear_stress / s.wall_pressure
                                                     : std::nan("");
    flow_.add(s.step, s.time, s.strain, sim.setpoints().pressure, ratio);
    s.flow = flow_.state();
    s.wall_inertial_number =
        s.flow == FlowState::unknown ? std::nan("") : flow_.wall_inertial_number();
  }
  if (s.phase == Phase::shear && !strain_due) {
    // A time sample under stress control: the series and the live view, not the averages.
    s.verdict = monitor_.verdict();
  } else if (s.phase == Phase::shear) {
    const InstantObservables now = recorder_.record(sim);
    const double values[] = {now.height, now.friction, now.solid_fraction, now.kinetic_energy};
    monitor_.add(now.strain, values);
    update_precision();
    s.instant = now;
    s.verdict = monitor_.verdict();
    // Samples stay on the grid k * interval, so they are evenly spread in strain.
    const double interval = def_.sample_every_strain;
    next_strain_sample_ +=
        interval * std::max(1.0, std::ceil((sim.shear_strain() - next_strain_sample_) / interval));
  }
  // Preparation, and shear under stress control: the next time sample one interval on
  // (velocity control leaves it alone while shearing, so its checkpoints stay as they were).
  if (s.phase != Phase::shear || sim.wall_integrated())
    next_time_sample_ = sim.time() + def_.sample_every_time * inertial_time;
  return s;
}

Observables ShearRun::observables(bool* steady) const {
  const auto since = monitor_.steady_since();
  if (steady) *steady = since.has_value();
  if (since) return recorder_.derive(*since);
  // Not steady: from the best start so far; where that holds no block yet, from where
  // detection began, and within the burn-in from the first block.
  Observables o = recorder_.derive(monitor_.best_start().value_or(monitor_.detection_start()));
  if (o.samples == 0) o = recorder_.derive(monitor_.detection_start());
  if (o.samples == 0) o = recorder_.derive(-std::numeric_limits<double>::infinity());
  return o;
}

void ShearRun::save(std::ostream& out) const {
  sim_->save(out);
  bytes::Writer w;
  w.raw(std::string_view(kRunnerMagic, sizeof kRunnerMagic));
  w(next_time_sample_), w(next_strain_sample_);
  out.write(w.bytes().data(), static_cast<std::streamsize>(w.bytes().size()));
  recorder_.save(out);
  monitor_.save(out);
  bytes::Writer tail;
  tail(restart_.step), tail(restart_.strain), tail(restart_.reason);
  out.write(tail.bytes().data(), static_cast<std::streamsize>(tail.bytes().size()));
  flow_.save(out);
  bytes::Writer protocol;
  protocol(protocol_ended_);
  protocol(protocol_.kind), protocol(protocol_.from), protocol(protocol_.to),
      protocol(protocol_.rate), protocol(protocol_.hold), protocol(protocol_start_);
  out.write(protocol.bytes().data(), static_cast<std::streamsize>(protocol.bytes().size()));
}

std::unique_ptr<ShearRun> ShearRun::load(const ShearRunDef& def, std::istream& in) {
  std::unique_ptr<ShearRun> run(new ShearRun(def, Simulation::load(in)));
  run->sim_->set_threads(def.simulation.numerics.threads);  // not part of the state
  char magic[8];
  const bool read = static_cast<bool>(in.read(magic, sizeof magic));
  const bool current = read && std::equal(magic, magic + 8, kRunnerMagic);
  const bool version4 = read && std::equal(magic, magic + 8, kRunnerMagic4);
  if (current || version4 || (read && std::equal(magic, magic + 8, kRunnerMagic3))) {
    bytes::Reader head(bytes::StreamSource(in), "runner checkpoint");
    head(run->next_time_sample_), head(run->next_strain_sample_);
    run->recorder_ = ObservablesRecorder::load(in);
    run->monitor_ = SteadyStateMonitor::load(in);
    StatisticsRestart& r = run->restart_;
    bytes::Reader tail(bytes::StreamSource(in), "runner checkpoint");
    tail(r.step), tail(r.strain), tail(r.reason);
    if (r.reason.size() > 4096) throw CheckpointError("runner checkpoint is truncated or corrupt");
    if (current || version4) {
      run->flow_ = FlowCondition::load(def.flow, in);
      bytes::Reader protocol(bytes::StreamSource(in), "runner checkpoint");
      protocol(run->protocol_ended_);
      if (current) {
        StressProtocolDef& p = run->protocol_;
        protocol(p.kind), protocol(p.from), protocol(p.to), protocol(p.rate), protocol(p.hold);
        protocol(run->protocol_start_);
        if (p.kind != ProtocolKind::none && p.kind != ProtocolKind::ramp &&
            p.kind != ProtocolKind::step)
          throw CheckpointError("runner checkpoint is truncated or corrupt");
      }
    }
  }
  // The precision of the loaded state, so that a resumed run stops where it would have.
  run->precision_blocks_ = ~std::uint64_t{0};
  run->update_precision();
  return run;
}

}  // namespace shearcell
