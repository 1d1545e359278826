// The constants of the resource estimate (resource_estimate.h) and where they come from.
#include "shearcell/session/resource_estimate.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "shearcell/core/contact_law.h"

namespace shearcell::session {

namespace {

// The whole run of the standard scene (examples/standard.json, 1000 grains, gear3, observables
// and outputs included) went at 2.7e7 particle-steps/s on one core of the 2.1 GHz AMD EPYC of
// docs/performance.md, shared with other work (summary.json's particle_steps_per_second, to
// strain 2); the step loop alone at 7.5e7. 1e7 leaves a factor 2.7 for a slower or busier
// core. The bound on the steps is the larger margin: the standard scene to strain 2 took
// 2.9e5 steps (its preparation converged at t = 60 of the 2000 allowed), the bound is 7.3e6,
// so the time asked for is 24 minutes for a run of 11 s (docs/slurm-sweep.md).
constexpr double kMinParticleStepsPerSecond = 1e7;
constexpr double kTimeMargin = 1.5;
constexpr double kStartupSeconds = 300;  // loading, first neighbour list, final files; queue jitter
// Peak RSS of `shearcell simulate` (GNU time's maximum resident set size): the standard scene
// (1000 grains, to strain 2) 12 MB; 10000 grains (L = 100, 15 s of preparation) 20 MB. The ask
// is 72 MB and 142 MB: the time series, profiles and files grow with the strain, not the grains.
constexpr double kBaseBytes = 64.0 * 1024 * 1024;
constexpr double kBytesPerGrain = 8.0 * 1024;

}  // namespace

ResourceEstimate estimate_resources(const proto::Scene& scene) {
  const SimulationDef& sim = scene.simulation;
  ResourceEstimate e;
  e.cpus = std::max(1, sim.numerics.threads);
  // Units as in the core: mean grain mass m = 1, d = 1, time unit T; the inertial time
  // sqrt(m/P) is 1/sqrt(P); the collision of two mean grains (reduced mass m/2) as
  // Simulation computes it, with k_n = kappa P.
  const double pressure = sim.control.pressure;
  const double inertial_time = 1.0 / std::sqrt(pressure);
  const double dt = sim.numerics.time_step *
                    collision_time(0.5, sim.material.kappa * pressure, sim.material.restitution);
  // The shear rate: I / sqrt(m/P) for a target I, V / H for a wall velocity with H bounded
  // below by a packing of solid fraction 0.9 (the slower the shear, the longer the run).
  // Without either (a default scene has the inertial number) the wall is stress-controlled.
  double shear_rate = 0;
  if (sim.control.wall_velocity) {
    const double p = sim.grains.polydispersity;
    const double area = sim.grains.count * std::numbers::pi / 4 * (1 + p * p / 3);
    const double height = area / (0.9 * sim.cell.length);
    shear_rate = *sim.control.wall_velocity / height;
  } else if (sim.control.inertial_number) {
    shear_rate = *sim.control.inertial_number / inertial_time;
  } else {
    // Stress control: the rate is what the layer makes of the stress, unknown before the run
    // (zero where it jams: then run.max_wall_seconds ends it); estimated as at the default I.
    shear_rate = kDefaultInertialNumber / inertial_time;
  }
  const double preparation_time = sim.preparation.max_time * inertial_time;
  const double shear_time = shear_rate > 0 ? scene.run.shear_strain / shear_rate : 0;
  e.steps = std::ceil((preparation_time + shear_time) / dt);
  const double particle_steps = e.steps * std::max(1, sim.grains.count);
  e.seconds = kStartupSeconds + kTimeMargin * particle_steps / kMinParticleStepsPerSecond;
  if (scene.run.max_wall_seconds > 0)
    e.seconds = std::min(e.seconds, scene.run.max_wall_seconds + kStartupSeconds);
  e.memory_bytes = static_cast<std::uint64_t>(kBaseBytes + kBytesPerGrain * sim.grains.count);
  return e;
}

}  // namespace shearcell::session
