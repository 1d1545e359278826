// The flow threshold under stress control (issue 18): a run whose wall is driven by S/P keeps
// sampling on time when its wall jams (it shears no more strain) and ends at run.max_time.
// Each test states the physical fact it checks.
#include <gtest/gtest.h>

#include <cmath>
#include <sstream>
#include <vector>

#include "shearcell/core/shear_run.h"

namespace shearcell {
namespace {

// A small dense packing of mu = 0.4 grains (300 grains, L = 15 d, H about 17 d), whose flow
// needs S/P above mu*_min of about 0.25, driven by S/P from the start of shear.
ShearRunDef dense_stress_run(double stress_ratio, double max_time) {
  ShearRunDef def;
  SimulationDef& sim = def.simulation;
  sim.seed = 11;
  sim.grains.count = 300;
  sim.cell.length = 15;
  sim.preparation.kind = PreparationKind::dense;
  sim.preparation.window = 2.0;
  sim.numerics.integrator = IntegratorKind::velocity_verlet;
  sim.numerics.time_step = 0.04;
  sim.control.inertial_number.reset();
  sim.control.stress_ratio = stress_ratio;
  def.monitor = shear_monitor_config(0.25, 0.005, 0.25, 10, 1e-3);
  def.shear_strain = 1e6;  // the strain cap out of the way: max_time ends these runs
  def.max_time = max_time;
  return def;
}

// Under stress control a wall that stops (S/P = 0.1, well below the threshold) shears no
// more strain, yet the run goes on sampling every run.sample_every_time (0.5 sqrt(m/P)) and
// ends at run.max_time: over 60 sqrt(m/P) of shear there is a sample in every interval of
// 0.5 plus one step, while the strain stays far below one sample_every_strain.
TEST(FlowThreshold, AJammedWallKeepsSamplingOnTimeAndEndsAtMaxTime) {
  ShearRun run(dense_stress_run(0.1, 60));
  std::vector<RunSample> shear;
  StopReason why = StopReason::none;
  while ((why = run.advance(100000, [&](const RunSample& s) {
            if (s.phase == Phase::shear) shear.push_back(s);
          })) == StopReason::none) {
  }
  EXPECT_EQ(why, StopReason::max_time);
  const Simulation& sim = run.simulation();
  const double shear_time = sim.time() - sim.preparation().shear_start_time;
  EXPECT_GE(shear_time, 60.0);
  EXPECT_LT(shear_time, 60.0 + 2 * sim.time_step());
  EXPECT_LT(sim.shear_strain(), 0.05) << "the wall jammed: less than one strain interval";
  ASSERT_GE(shear.size(), 110U);
  EXPECT_LE(shear.size(), 122U);
  for (std::size_t k = 1; k < shear.size(); ++k)
    ASSERT_LE(shear[k].time - shear[k - 1].time, 0.5 + 1.01 * sim.time_step()) << "sample " << k;
  // The first is a strain sample (strain 0 is on the grid); the others are time samples,
  // which carry no instantaneous bulk values and feed no averages.
  EXPECT_TRUE(shear.front().instant.has_value());
  EXPECT_FALSE(shear.back().instant.has_value());
  RecordProperty("samples", std::to_string(shear.size()));
}

// Runs `def` to its end; the shear samples.
std::vector<RunSample> run_to_end(ShearRun& run) {
  std::vector<RunSample> shear;
  while (run.advance(100000, [&](const RunSample& s) {
    if (s.phase == Phase::shear) shear.push_back(s);
  }) == StopReason::none) {
  }
  return shear;
}

// Well below the threshold (S/P = 0.1 against mu*_min of about 0.25) the dense packing
// carries S statically: after one window W = 20 sqrt(m/P) of its elastic give the wall's
// mean inertial number is far below the criterion's 1e-5, the condition says Jammed from
// there on (one transition, unknown -> jammed, at the first full window), and the creep rate,
// the mean I_w since then, is below 1e-6 (measured: see the recorded property).
TEST(FlowThreshold, BelowTheThresholdTheWallIsJammedAndReportsItsCreep) {
  ShearRun run(dense_stress_run(0.1, 100));
  const std::vector<RunSample> shear = run_to_end(run);
  const FlowCondition& flow = run.flow();
  EXPECT_EQ(flow.state(), FlowState::jammed);
  ASSERT_EQ(flow.transitions().size(), 1U);
  const FlowTransition& t = flow.transitions().front();
  EXPECT_EQ(t.from, FlowState::unknown);
  EXPECT_EQ(t.to, FlowState::jammed);
  const double shear_start = run.simulation().preparation().shear_start_time;
  EXPECT_GE(t.time - shear_start, 20.0);
  EXPECT_LT(t.time - shear_start, 21.0) << "at the first full window";
  EXPECT_DOUBLE_EQ(t.stress_ratio, 0.1);
  const double creep = flow.creep_inertial_number();
  EXPECT_TRUE(std::isfinite(creep));
  EXPECT_LT(creep, 1e-6);
  EXPECT_GE(flow.jammed_time(), 79.0);
  EXPECT_EQ(shear.back().flow, FlowState::jammed);
  EXPECT_LT(shear.back().wall_inertial_number, 1e-5);
  EXPECT_DOUBLE_EQ(shear.back().stress_ratio, 0.1);
  EXPECT_EQ(shear.front().flow, FlowState::unknown) << "before one window";
  std::ostringstream measured;
  measured << "creep I " << creep << ", last I_w " << flow.wall_inertial_number()
           << ", at transition " << t.wall_inertial_number;
  RecordProperty("measured", measured.str());
}

// Well above it (S/P = 0.5, twice mu*_min, still below mu* at I = 1) the wall yields and the
// layer flows: Flowing from the first full window on, at I_w of order 0.1 (far above 1e-5),
// with no creep rate (it is not jammed).
TEST(FlowThreshold, WellAboveTheThresholdTheWallFlows) {
  ShearRun run(dense_stress_run(0.5, 60));
  const std::vector<RunSample> shear = run_to_end(run);
  const FlowCondition& flow = run.flow();
  EXPECT_EQ(flow.state(), FlowState::flowing);
  ASSERT_GE(flow.transitions().size(), 1U);
  EXPECT_EQ(flow.transitions().front().to, FlowState::flowing);
  EXPECT_EQ(flow.transitions().size(), 1U) << "it never jammed";
  EXPECT_GT(flow.wall_inertial_number(), 1e-2);
  EXPECT_TRUE(std::isnan(flow.creep_inertial_number()));
  EXPECT_GT(run.simulation().shear_strain(), 1.0);
  RecordProperty("wall_inertial_number", std::to_string(flow.wall_inertial_number()));
}

}  // namespace
}  // namespace shearcell
