// The reported error of a time average is the scatter of that average over independent
// replicas: 16 runs of one 200-grain layer (the same seed, so the same grain sizes and
// deposit) whose time steps differ by a relative 1e-6 r, which changes the physics by nothing
// measurable (the time step's bias goes as dt^2) but, the dynamics being chaotic, makes the
// trajectories independent after a few strain. Each is sheared to 80 strain and averaged over
// the steady part its monitor found. (Replicas with different seeds also differ in their grain
// sizes: that sample-to-sample scatter is not a time-average error, see docs/coverage.md.)
// The full study (30 replicas of 400 grains at three I_g, coverage fractions) is
// validation/coverage.py; this is its light, always-run form.
//
// What it bounds: the median reported error of mu*, nu and I lies within a factor 1.5 of the
// replicas' standard deviation. The standard deviation of 16 replicas is itself uncertain
// (sqrt(chi2_15 / 15)): an honest error passes with probability about 96% per observable for
// random seeds, an error off by a factor 2 fails with probability above 99%. The seeds are
// fixed, so the test is deterministic.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <thread>
#include <vector>

#include "shearcell/core/shear_run.h"

namespace shearcell {
namespace {

constexpr int kReplicas = 16;

ShearRunDef replica(int r) {
  ShearRunDef def;
  def.simulation.seed = 3;
  def.simulation.grains.count = 200;
  def.simulation.cell.length = 15;
  def.simulation.control.inertial_number = 0.1;
  def.simulation.preparation.window = 1.0;
  def.simulation.numerics.integrator = IntegratorKind::velocity_verlet;
  // The fast preset's step (the error bar is what is tested), made unique to the replica.
  def.simulation.numerics.time_step = 0.04 * (1 + 1e-6 * r);
  def.observables.network = false;
  def.monitor = shear_monitor_config(0.5, 0.005, 1.0, 10, 1e-3);
  def.shear_strain = 80.0;
  return def;
}

struct Measured {
  BulkValue friction, solid_fraction, inertial_number;
  bool steady = false;
};

std::vector<Measured> run_replicas() {
  std::vector<Measured> out(kReplicas);
  const auto work = [&](int first) {
    for (int r = first; r < kReplicas; r += 2) {
      ShearRun run(replica(r));
      while (run.advance(100000, [](const RunSample&) {}) == StopReason::none) {
      }
      const Observables o = run.observables(&out[r].steady);
      out[r].friction = o.friction;
      out[r].solid_fraction = o.solid_fraction;
      out[r].inertial_number = o.inertial_number;
    }
  };
  std::thread second(work, 1);
  work(0);
  second.join();
  return out;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

TEST(ErrorCoverage, MedianReportedErrorIsTheReplicaScatterWithinAFactorOfOnePointFive) {
  const std::vector<Measured> replicas = run_replicas();
  int steady = 0;
  for (const Measured& m : replicas) steady += m.steady;
  EXPECT_GE(steady, kReplicas - 2) << "replicas steady by strain 80";
  for (const auto member : {&Measured::friction, &Measured::solid_fraction,
                            &Measured::inertial_number}) {
    std::vector<double> values, errors;
    for (const Measured& m : replicas) {
      values.push_back((m.*member).value);
      if (std::isfinite((m.*member).error)) errors.push_back((m.*member).error);
    }
    ASSERT_GE(errors.size(), static_cast<std::size_t>(kReplicas - 4))
        << "replicas with an error (the rest were too short to estimate one)";
    double mean = 0;
    for (double v : values) mean += v;
    mean /= static_cast<double>(values.size());
    double sq = 0;
    for (double v : values) sq += (v - mean) * (v - mean);
    const double scatter = std::sqrt(sq / static_cast<double>(values.size() - 1));
    const double ratio = median(errors) / scatter;
    EXPECT_GT(ratio, 1 / 1.5) << "errors too small: median " << median(errors) << ", scatter "
                              << scatter << " (mean " << mean << ")";
    EXPECT_LT(ratio, 1.5) << "errors too large: median " << median(errors) << ", scatter "
                          << scatter << " (mean " << mean << ")";
  }
}

}  // namespace
}  // namespace shearcell
