// The flow threshold under stress control (issue 18): a run whose wall is driven by S/P keeps
// sampling on time when its wall jams (it shears no more strain) and ends at run.max_time.
// Each test states the physical fact it checks.
#include <gtest/gtest.h>

#include <cmath>
#include <sstream>
#include <string>
#include <vector>

#include "dense_stress_packing.h"
#include "shearcell/core/shear_run.h"

namespace shearcell {
namespace {

// A small dense packing of mu = 0.4 grains (300 grains, L = 15 d, H about 17 d), whose flow
// needs S/P above mu*_min of about 0.25, driven by S/P from the start of shear.
ShearRunDef dense_stress_run(double stress_ratio, double max_time) {
  ShearRunDef def;
  def.simulation = testing::dense_stress_packing(stress_ratio);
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

namespace shearcell {
namespace {

ShearRunDef ramp_run(double from, double to, double rate, double hold, double max_time) {
  ShearRunDef def = dense_stress_run(from, max_time);
  def.protocol = {ProtocolKind::ramp, from, to, rate, hold};
  return def;
}

// An up-ramp of S/P from 0.1 to 0.6 at 1e-3 per sqrt(m/P), after 30 sqrt(m/P) at 0.1 (the
// packing jams first), on the dense mu = 0.4 packing: the wall starts to flow at mu_start
// between mu*_min (about 0.25: below it no steady flow exists) and 0.55, and the S/P
// applied follows the ramp exactly. The resolution is rate (W + sample interval) = 0.0205.
TEST(FlowProtocol, AnUpRampStartsTheFlowBetweenStatedBounds) {
  ShearRun run(ramp_run(0.1, 0.6, 1e-3, 30, 600));
  double checked = 0;
  std::vector<RunSample> shear;
  while (run.advance(100000, [&](const RunSample& s) {
    if (s.phase != Phase::shear) return;
    shear.push_back(s);
  }) == StopReason::none) {
  }
  for (const RunSample& s : shear) {
    const double t = (s.time - run.simulation().preparation().shear_start_time);
    // The S/P in force at a sample was set before its step, at t - dt.
    const double expected = run.def().protocol.stress_ratio(t - run.simulation().time_step());
    ASSERT_NEAR(s.stress_ratio, expected, 1e-12) << "at t = " << t;
    ++checked;
  }
  EXPECT_GT(checked, 1000);
  const FlowThresholds found = run.thresholds();
  EXPECT_GT(found.mu_start, 0.25);
  EXPECT_LT(found.mu_start, 0.55);
  EXPECT_NEAR(found.resolution, 0.0205, 1e-12);
  ASSERT_GE(run.flow().transitions().size(), 2U);
  EXPECT_EQ(run.flow().transitions().front().to, FlowState::jammed) << "jammed at S/P = 0.1 first";
  EXPECT_EQ(run.flow().state(), FlowState::flowing);
  EXPECT_TRUE(std::isnan(found.mu_stop)) << "an up-ramp measures no mu_stop";
  std::ostringstream measured;
  measured << "mu_start " << found.mu_start << " at t " << found.mu_start_time << ", "
           << run.flow().transitions().size() << " transitions";
  RecordProperty("measured", measured.str());
}

// A down-ramp from a flowing state (60 sqrt(m/P) at S/P = 0.5, where the layer flows at
// I_w of about 0.05) to 0.1 at 1e-3 per sqrt(m/P): the flow stops at mu_stop between 0.1 and
// 0.45, and the wall is Jammed at the end. (The layer is still accelerating after 60: it
// relaxes to the friction law over T = (n/L) H / (2 b), about 200 sqrt(m/P) here. A ramp at
// rate r stops the flow about r T below mu*_min, the layer's momentum carrying it on, so
// this fast ramp's mu_stop, measured 0.121, lies far below mu*_min = 0.25; a ramp at 3e-5
// stops within 0.01 of it: docs/threshold.md.)
TEST(FlowProtocol, ADownRampFromAFlowingStateStops) {
  ShearRun run(ramp_run(0.5, 0.1, 1e-3, 60, 520));
  while (run.advance(100000, [](const RunSample&) {}) == StopReason::none) {
  }
  const FlowThresholds found = run.thresholds();
  EXPECT_GT(found.mu_stop, 0.1);
  EXPECT_LT(found.mu_stop, 0.45);
  EXPECT_EQ(run.flow().state(), FlowState::jammed);
  EXPECT_EQ(run.flow().transitions().front().to, FlowState::flowing) << "flowing before the ramp";
  std::ostringstream measured;
  measured << "mu_stop " << found.mu_stop << " at t " << found.mu_stop_time;
  RecordProperty("measured", measured.str());
}

// A run saved in the middle of a ramp and restored continues bit for bit: the S/P is a
// function of the simulated time alone, and the flow condition's window and transitions are
// in the checkpoint.
TEST(FlowProtocol, ResumedMidRampIsBitIdentical) {
  const ShearRunDef def = ramp_run(0.1, 0.6, 5e-3, 10, 80);
  ShearRun straight(def);
  while (straight.advance(100000, [](const RunSample&) {}) == StopReason::none) {
  }
  ShearRun first(def);
  while (first.simulation().phase() != Phase::shear || first.shear_time() < 40)
    first.advance(1000, [](const RunSample&) {});
  ASSERT_TRUE(first.protocol_active());
  std::stringstream bytes;
  first.save(bytes);
  const auto resumed = ShearRun::load(def, bytes);
  EXPECT_EQ(resumed->simulation().setpoints().stress_ratio, first.simulation().setpoints().stress_ratio);
  while (resumed->advance(100000, [](const RunSample&) {}) == StopReason::none) {
  }
  EXPECT_EQ(resumed->simulation().state_hash(), straight.simulation().state_hash());
  EXPECT_EQ(resumed->flow().transitions(), straight.flow().transitions());
  EXPECT_EQ(resumed->simulation().setpoints().stress_ratio, straight.simulation().setpoints().stress_ratio);
  EXPECT_GT(straight.simulation().setpoints().stress_ratio, 0.3) << "the ramp moved on";
}

// A protocol started live (ShearRun::start_protocol, a control change's control.protocol)
// runs on a clock that starts there: S/P = its from until then plus the hold, then the ramp;
// the runner checkpoint keeps it and its clock, so a run saved mid-ramp continues bit for bit.
TEST(FlowProtocol, ALiveProtocolRunsOnItsOwnClockAndSurvivesACheckpoint) {
  const ShearRunDef def = dense_stress_run(0.1, 30);
  const StressProtocolDef ramp{ProtocolKind::ramp, 0.1, 0.4, 0.03, 2};
  const auto start_at_ten = [&](ShearRun& run) {
    while (run.simulation().phase() != Phase::shear || run.shear_time() < 10)
      run.advance(100, [](const RunSample&) {});
    run.start_protocol(ramp);
  };
  ShearRun straight(def);
  EXPECT_FALSE(straight.protocol_active());
  start_at_ten(straight);
  ASSERT_TRUE(straight.protocol_active());
  const double start = straight.protocol_start();
  EXPECT_NEAR(start, 10, 0.1);
  std::vector<RunSample> shear;
  while (straight.advance(100000, [&](const RunSample& s) {
    if (s.phase == Phase::shear) shear.push_back(s);
  }) == StopReason::none) {
  }
  const Simulation& sim = straight.simulation();
  const double shear_start = sim.preparation().shear_start_time;
  std::size_t ramping = 0;
  for (const RunSample& s : shear) {
    const double t = s.time - shear_start - start;  // P = 1: T = sqrt(m/P)
    // Set before the step that the sample follows: one time step behind the sample's time.
    const double expected = ramp.stress_ratio(t - sim.time_step());
    EXPECT_NEAR(s.stress_ratio, expected, 1e-12) << "t = " << t;
    ramping += t > 2 && expected < 0.4 ? 1 : 0;
  }
  EXPECT_GE(ramping, 15U);
  EXPECT_EQ(sim.setpoints().stress_ratio, 0.4);
  EXPECT_EQ(straight.protocol().kind, ProtocolKind::ramp);

  ShearRun first(def);
  start_at_ten(first);
  while (first.shear_time() < 15) first.advance(100, [](const RunSample&) {});
  std::stringstream bytes;
  first.save(bytes);
  const auto resumed = ShearRun::load(def, bytes);
  EXPECT_TRUE(resumed->protocol_active());
  EXPECT_EQ(resumed->protocol(), ramp);
  EXPECT_EQ(resumed->protocol_start(), first.protocol_start());
  while (resumed->advance(100000, [](const RunSample&) {}) == StopReason::none) {
  }
  EXPECT_EQ(resumed->simulation().state_hash(), straight.simulation().state_hash());
  EXPECT_EQ(resumed->simulation().setpoints().stress_ratio, 0.4);
}

}  // namespace
}  // namespace shearcell

namespace shearcell {
namespace {

// Far above the threshold (S/P = 1.5, more than mu* of a dense flow at any I) the wall only
// accelerates: the run fails once the wall's inertial number passes 1, with a message that
// names the S/P, not the time step, before the blow-up guard would fire.
TEST(FlowThreshold, ARunawayWallFailsNamingTheStressRatio) {
  ShearRun run(dense_stress_run(1.5, 200));
  try {
    while (run.advance(100000, [](const RunSample&) {}) == StopReason::none) {
    }
    FAIL() << "the run ended without failing";
  } catch (const SimulationError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("runs away"), std::string::npos) << what;
    EXPECT_NE(what.find("S/P = 1.5"), std::string::npos) << what;
    EXPECT_EQ(what.find("time step dt"), std::string::npos) << what;
    RecordProperty("message", what);
    const Simulation& sim = run.simulation();
    RecordProperty("shear_time", std::to_string(sim.time() - sim.preparation().shear_start_time));
  }
}


// The cap is run.flow.runaway_inertial_number: at S/P = 0.5, which flows at I_w of about 0.05
// under the default cap of 1, a cap of 0.02 fails the run at the first sample whose wall
// inertial number (V/H) sqrt(m/P) exceeds 0.02, the message naming the key and the value.
TEST(FlowThreshold, ALowerRunawayCapFailsTheRunAtItNamingTheKey) {
  ShearRunDef def = dense_stress_run(0.5, 60);
  def.flow.runaway_inertial_number = 0.02;
  ShearRun run(def);
  std::vector<double> wall_inertial;  // (V/H) sqrt(m/P) of each shear sample that passed
  try {
    while (run.advance(100000, [&](const RunSample& s) {
      if (s.phase == Phase::shear) wall_inertial.push_back(std::abs(s.wall_velocity) / s.height);
    }) == StopReason::none) {
    }
    FAIL() << "the run ended without failing";
  } catch (const SimulationError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("runs away"), std::string::npos) << what;
    EXPECT_NE(what.find("run.flow.runaway_inertial_number = 0.02"), std::string::npos) << what;
    EXPECT_NE(what.find("S/P = 0.5"), std::string::npos) << what;
    ASSERT_FALSE(wall_inertial.empty());
    for (const double i : wall_inertial) EXPECT_LE(i, 0.02);  // P = 1: sqrt(m/P) = 1
    const Simulation& sim = run.simulation();
    const double v = std::abs(sim.walls().velocity) / sim.walls().height;
    EXPECT_GT(v, 0.02) << "it failed at the cap";
    EXPECT_LT(v, 0.05) << "at the cap, not after a runaway";
    EXPECT_LT(sim.time() - sim.preparation().shear_start_time, 60.0);
    RecordProperty("message", what);
  }
}

}  // namespace
}  // namespace shearcell

namespace shearcell {
namespace {

FlowTransition transition(FlowState from, FlowState to, double strain, double stress_ratio) {
  FlowTransition t;
  t.from = from, t.to = to, t.strain = strain, t.stress_ratio = stress_ratio;
  return t;
}

// A threshold counts flow, not flickers: a jammed packing that slips past the criterion for a
// window (here 0.001 strain, two flickers) neither starts the flow nor, when that ends, stops
// it; the flow that takes 0.05 strain (kMinFlowEpisodeStrain) does, and one that goes on counts
// once the run's strain has gone 0.05 past its start.
TEST(FlowEpisodes, FlickersOfAJammedPackingAreNotFlow) {
  using S = FlowState;
  const std::vector<FlowTransition> t = {
      transition(S::unknown, S::jammed, 0.0, 0.30),
      transition(S::jammed, S::flowing, 0.010, 0.35),  // flicker
      transition(S::flowing, S::jammed, 0.011, 0.36),
      transition(S::jammed, S::flowing, 0.020, 0.40),  // flicker
      transition(S::flowing, S::jammed, 0.021, 0.41),
      transition(S::jammed, S::flowing, 0.030, 0.44),  // the flow
      transition(S::flowing, S::jammed, 2.500, 0.20),
      transition(S::jammed, S::flowing, 2.600, 0.30),  // goes on
  };
  const auto episodes = flow_episodes(t, 2.640);
  ASSERT_EQ(episodes.size(), 1u) << "two flickers and a flow of 0.04 so far are not flow yet";
  EXPECT_EQ(episodes[0].start->stress_ratio, 0.44);
  EXPECT_EQ(episodes[0].end->stress_ratio, 0.20);
  EXPECT_NEAR(episodes[0].strain, 2.47, 1e-12);
  const auto later = flow_episodes(t, 2.700);
  ASSERT_EQ(later.size(), 2u);
  EXPECT_EQ(later[1].end, nullptr) << "the last flow goes on";
  EXPECT_EQ(flow_episodes(t, 2.7, 0.0).size(), 4u) << "with no minimum every period counts";
}

}  // namespace
}  // namespace shearcell
