// The run driver shared by the offline runner and the daemon: a run saved and loaded halfway
// continues bit for bit, statistics included; the stop criteria and the statistics restart
// behave as a user reads them in the scene.
#include <gtest/gtest.h>

#include <cmath>
#include <sstream>

#include "shearcell/core/shear_run.h"

namespace shearcell {
namespace {

ShearRunDef small_run() {
  ShearRunDef def;
  def.simulation.seed = 9;
  def.simulation.grains.count = 200;
  def.simulation.cell.length = 15;
  def.simulation.control.inertial_number = 0.1;
  def.simulation.preparation.window = 1.0;
  def.monitor = shear_monitor_config(0.25, 0.005, 0.25, 10, 1e-3);
  def.shear_strain = 2.0;
  return def;
}

TEST(ShearRun, SavedHalfwayContinuesBitForBitWithItsStatistics) {
  const ShearRunDef def = small_run();
  ShearRun straight(def);
  int samples = 0;
  while (straight.advance(100000, [&](const RunSample&) { ++samples; }) == StopReason::none) {
  }
  ShearRun first(def);
  while (first.simulation().phase() != Phase::shear || first.simulation().shear_strain() < 1.0)
    first.advance(100, [](const RunSample&) {});
  std::stringstream bytes;
  first.save(bytes);
  const auto resumed = ShearRun::load(def, bytes);
  while (resumed->advance(100000, [](const RunSample&) {}) == StopReason::none) {
  }
  EXPECT_EQ(resumed->simulation().state_hash(), straight.simulation().state_hash());
  const Observables a = straight.observables(), b = resumed->observables();
  EXPECT_EQ(a.samples, b.samples);
  EXPECT_EQ(a.friction.value, b.friction.value);
  // 2 strain is too short for an error (NaN); what it rests on is the same bit for bit.
  EXPECT_TRUE(a.friction.error == b.friction.error ||
              (std::isnan(a.friction.error) && std::isnan(b.friction.error)));
  EXPECT_EQ(a.friction.effective_samples, b.friction.effective_samples);
  EXPECT_EQ(straight.monitor().verdict(), resumed->monitor().verdict());
  EXPECT_GE(samples, 30);  // preparation samples plus 2 / 0.05 shear samples
}

TEST(ShearRun, StopsAtTheStrainOrOnceSteadyLongEnough) {
  ShearRunDef def = small_run();
  def.shear_strain = 20.0;
  def.steady_strain = 1.0;
  ShearRun run(def);
  StopReason reason = StopReason::none;
  while (reason == StopReason::none) reason = run.advance(100000, [](const RunSample&) {});
  EXPECT_EQ(reason, StopReason::steady_strain);
  ASSERT_TRUE(run.monitor().steady_since());
  EXPECT_GE(run.simulation().shear_strain() - *run.monitor().steady_since(), 1.0);
  EXPECT_LT(run.simulation().shear_strain(), 20.0);
  bool steady = false;
  const Observables o = run.observables(&steady);
  EXPECT_TRUE(steady);
  EXPECT_GE(o.from_strain, *run.monitor().steady_since());
}

TEST(ShearRun, RestartedStatisticsBelongToTheNewSetpoints) {
  ShearRun run(small_run());
  while (run.simulation().phase() != Phase::shear || run.simulation().shear_strain() < 1.0)
    run.advance(100, [](const RunSample&) {});
  run.simulation().set_pressure(2.0);
  run.restart_statistics("test");
  EXPECT_EQ(run.recorder().samples(), 0u);
  EXPECT_EQ(run.monitor().verdict(), SteadyVerdict::unknown);
  run.advance(2000, [](const RunSample&) {});
  EXPECT_GT(run.recorder().samples(), 0u);
  EXPECT_GE(run.observables().from_strain, 1.0);
}

// run.target_error: the run stops once steady and the friction's error on the steady part is
// at most the target, before the strain cap, and the observables it reports carry that error;
// the estimate of the strain still needed is 0 then, and was positive before.
TEST(ShearRun, StopsOnceTheTargetErrorIsReached) {
  ShearRunDef def = small_run();
  def.shear_strain = 60.0;
  def.target_error = {{"friction", 0.01}};
  ShearRun run(def);
  StopReason reason = StopReason::none;
  bool estimated_before = false;
  while (reason == StopReason::none) {
    reason = run.advance(2000, [](const RunSample&) {});
    const Precision& p = run.precision();
    if (!p.reached && std::isfinite(p.strain_needed) && p.strain_needed > 0) estimated_before = true;
  }
  EXPECT_EQ(reason, StopReason::target_error);
  EXPECT_LT(run.simulation().shear_strain(), 60.0);
  const Precision& p = run.precision();
  ASSERT_EQ(p.targets.size(), 1u);
  EXPECT_TRUE(p.reached);
  EXPECT_LE(p.targets[0].error, 0.01);
  EXPECT_EQ(p.strain_needed, 0.0);
  EXPECT_TRUE(estimated_before);
  bool steady = false;
  const Observables o = run.observables(&steady);
  EXPECT_TRUE(steady);
  EXPECT_LE(o.friction.error, 0.01);
  EXPECT_GE(o.friction.effective_samples, 10.0);
}

}  // namespace
}  // namespace shearcell
