// What one run needs from a batch system: CPUs, memory and a wall-time limit, estimated from
// the scene alone (no simulation built), for an sbatch request (`shearcell sweep
// --emit-slurm-array`; the daemon's Slurm executor can ask the same). The estimate is an
// upper bound by design: a job killed at its time limit loses its work, while a generous
// limit only costs some scheduling priority.
//
// Time: the most simulated time a run can take, preparation.max_time (the compression gives
// up there) plus the shear to run.shear_strain (steady_strain and target_error only stop it
// earlier), in steps of numerics.time_step collision times, each step costing grains.count
// particle-steps at kMinParticleStepsPerSecond (one thread; more threads only go faster),
// times kTimeMargin, plus kStartupSeconds. run.max_wall_seconds, when set, bounds it: the run
// stops itself there. Memory: kBaseBytes + kBytesPerGrain per grain. The constants and what
// they were measured against are in resource_estimate.cc.
#pragma once

#include <cstdint>

#include "shearcell/proto/scene.h"

namespace shearcell::session {

struct ResourceEstimate {
  int cpus = 1;                     ///< numerics.threads
  double steps = 0;                 ///< upper bound of the run's steps (preparation and shear)
  double seconds = 0;               ///< wall-time limit to ask for, margins included
  std::uint64_t memory_bytes = 0;   ///< resident memory to ask for, margin included
};

ResourceEstimate estimate_resources(const proto::Scene& scene);

}  // namespace shearcell::session
