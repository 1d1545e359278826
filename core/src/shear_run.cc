#include "shearcell/core/shear_run.h"

#include <algorithm>
#include <cmath>
#include <istream>
#include <ostream>

namespace shearcell {

namespace {

// After the simulation's own checkpoint, so one file (one rename) keeps them consistent.
constexpr char kRunnerMagic[8] = {'S', 'C', 'R', 'U', 'N', 'N', 'E', 'R'};

}  // namespace

SteadyStateConfig shear_monitor_config(double block_strain, double window_strain, double z,
                                       double relative_tolerance, double burn_in_strain) {
  SteadyStateConfig c;
  // Sec. IV.A: steady means constant time-averaged H, mu*, nu and E_c.
  for (const char* name : {"height", "friction", "solid_fraction", "kinetic_energy"})
    c.series.push_back({name, relative_tolerance});
  c.block_strain = block_strain;
  c.window_strain = window_strain;
  c.z = z;
  c.burn_in_strain = burn_in_strain;
  return c;
}

ShearRun::ShearRun(const ShearRunDef& def)
    : ShearRun(def, std::make_unique<Simulation>(def.simulation)) {}

ShearRun::ShearRun(const ShearRunDef& def, std::unique_ptr<Simulation> sim)
    : def_(def), sim_(std::move(sim)), recorder_(def.observables), monitor_(def.monitor) {
  next_time_sample_ = sim_->time();
  next_strain_sample_ = sim_->shear_strain();
  monitor_.reset(sim_->shear_strain());  // the recorder's block grid, from this strain
  recorder_.reset(sim_->shear_strain());
}

StopReason ShearRun::stop_reason() const {
  if (sim_->phase() != Phase::shear) return StopReason::none;
  if (sim_->shear_strain() >= def_.shear_strain) return StopReason::shear_strain;
  const auto since = monitor_.steady_since();
  if (def_.steady_strain > 0 && since && sim_->shear_strain() - *since >= def_.steady_strain)
    return StopReason::steady_strain;
  return StopReason::none;
}

void ShearRun::set_targets(double shear_strain, double steady_strain) {
  def_.shear_strain = shear_strain;
  def_.steady_strain = steady_strain;
}

void ShearRun::restart_statistics() {
  recorder_.reset(sim_->shear_strain());
  monitor_.reset(sim_->shear_strain());
}

RunSample ShearRun::take_sample() {
  const Simulation& sim = *sim_;
  RunSample s;
  s.phase = sim.phase();
  s.step = sim.step_index();
  s.time = sim.time();
  s.strain = sim.shear_strain();
  s.height = sim.walls().height;
  s.wall_pressure = sim.wall_pressure();
  s.wall_shear_stress = sim.wall_shear_stress();
  s.kinetic_energy = sim.kinetic_energy();
  s.solid_fraction = sim.solid_fraction();
  s.contacts = sim.contact_count();
  // A sample never carries a non-finite value into the outputs or the monitor: the guard
  // checks the state every 16 steps, a sample may come in between.
  for (const double v :
       {s.height, s.wall_pressure, s.wall_shear_stress, s.kinetic_energy, s.solid_fraction})
    if (!std::isfinite(v)) throw sim.blow_up_error("a measured value is no longer finite");
  if (s.phase == Phase::shear) {
    const InstantObservables now = recorder_.record(sim);
    const double values[] = {now.height, now.friction, now.solid_fraction, now.kinetic_energy};
    monitor_.add(now.strain, values);
    s.instant = now;
    s.verdict = monitor_.verdict();
    // Samples stay on the grid k * interval, so they are evenly spread in strain.
    const double interval = def_.sample_every_strain;
    next_strain_sample_ +=
        interval * std::max(1.0, std::ceil((sim.shear_strain() - next_strain_sample_) / interval));
  } else {
    const double inertial_time = 1.0 / std::sqrt(sim.setpoints().pressure);  // m = 1
    next_time_sample_ = sim.time() + def_.sample_every_time * inertial_time;
  }
  return s;
}

Observables ShearRun::observables(bool* steady) const {
  const auto since = monitor_.steady_since();
  if (steady) *steady = since.has_value();
  const double from =
      since ? *since : std::max(0.0, sim_->shear_strain() - def_.monitor.window_strain);
  return recorder_.derive(from);
}

void ShearRun::save(std::ostream& out) const {
  sim_->save(out);
  out.write(kRunnerMagic, sizeof kRunnerMagic);
  out.write(reinterpret_cast<const char*>(&next_time_sample_), sizeof next_time_sample_);
  out.write(reinterpret_cast<const char*>(&next_strain_sample_), sizeof next_strain_sample_);
  recorder_.save(out);
  monitor_.save(out);
}

std::unique_ptr<ShearRun> ShearRun::load(const ShearRunDef& def, std::istream& in) {
  std::unique_ptr<ShearRun> run(new ShearRun(def, Simulation::load(in)));
  run->sim_->set_threads(def.simulation.numerics.threads);  // not part of the state
  char magic[8];
  if (in.read(magic, sizeof magic) && std::equal(magic, magic + 8, kRunnerMagic)) {
    in.read(reinterpret_cast<char*>(&run->next_time_sample_), sizeof run->next_time_sample_);
    in.read(reinterpret_cast<char*>(&run->next_strain_sample_), sizeof run->next_strain_sample_);
    run->recorder_ = ObservablesRecorder::load(in);
    run->monitor_ = SteadyStateMonitor::load(in);
  }
  return run;
}

}  // namespace shearcell
