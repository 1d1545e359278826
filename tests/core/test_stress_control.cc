// Stress control of the moving wall (issue 18): under a prescribed shear stress S the wall's
// x motion follows M dV/dt = L (S - S_w). Each test checks one physical fact: the wall's
// momentum balance, the arrest of a dense packing well below the flow threshold, the steady
// flow well above it at the I of the velocity-controlled friction law, the continuity of a
// live switch between the two controls, and checkpoints that continue bit for bit.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <vector>

#include "dense_stress_packing.h"
#include "shearcell/core/shear_run.h"
#include "shearcell/core/simulation.h"

namespace shearcell {
namespace {

// A small cell (200 grains, L = 15 d, H about 14 d), sheared at I_g = 0.1 after a short
// loose preparation.
SimulationDef small_cell(IntegratorKind integrator) {
  SimulationDef def;
  def.seed = 4;
  def.grains.count = 200;
  def.cell.length = 15;
  def.control.inertial_number = 0.1;
  def.preparation.window = 1.0;
  def.preparation.max_time = 20;
  def.numerics.integrator = integrator;
  return def;
}

void shear(Simulation& sim, std::uint64_t steps) {
  while (sim.phase() == Phase::compression) sim.step();
  sim.advance(steps);
}

std::string saved(const Simulation& sim) {
  std::ostringstream out;
  sim.save(out);
  return out.str();
}

class StressControl : public ::testing::TestWithParam<IntegratorKind> {};

// (a) Newton's law for the wall: over a stress-controlled stretch, M (V(t2) - V(t1)) is L
// times the time integral of S - S_w. Velocity Verlet advances V by the trapezoid of the
// accelerations, so the balance holds to rounding; Gear's corrector is not a quadrature of
// the accelerations, so it holds to the scheme's truncation error (measured 1e-7 of the
// impulses). For both, the acceleration the wall carries is L (S - S_w) / M of the last
// forces exactly.
TEST_P(StressControl, WallMomentumChangeIsTheImpulseOfTheStressMismatch) {
  const IntegratorKind integrator = GetParam();
  Simulation sim(small_cell(integrator));
  shear(sim, 5000);
  const double length = sim.length(), mass = sim.wall_mass();
  // About L m: the wall's grains' own mass (numerics.wall_mass = 1).
  EXPECT_NEAR(mass, top_wall_grain_mass(sim.grains()), 1e-12 * mass);
  EXPECT_NEAR(mass / length, 1.0, 0.1);
  sim.set_stress_ratio(0.2);
  const double v1 = sim.walls().velocity;
  auto impulse_rate = [&] {
    return length * (sim.setpoints().applied_shear_stress() - sim.wall_shear_stress());
  };
  double impulse = 0, scale = 0, previous = impulse_rate();
  for (int k = 0; k < 4000; ++k) {
    sim.step();
    const double now = impulse_rate();
    impulse += 0.5 * sim.time_step() * (previous + now);
    scale += 0.5 * sim.time_step() * (std::abs(previous) + std::abs(now));
    previous = now;
    ASSERT_NEAR(sim.walls().acceleration, now / mass, 1e-12 * std::abs(now / mass) + 1e-15)
        << "step " << k;
  }
  const double momentum_change = mass * (sim.walls().velocity - v1);
  const double tolerance = integrator == IntegratorKind::velocity_verlet ? 1e-11 : 1e-5;
  EXPECT_NEAR(momentum_change, impulse, tolerance * scale)
      << "M dV = " << momentum_change << ", L int (S - S_w) dt = " << impulse;
  EXPECT_GT(std::abs(momentum_change), 0.1 * scale) << "the wall did change its velocity";
  std::ostringstream measured;
  measured << (momentum_change - impulse) / scale;  // 1e-7 (gear3), 3e-13 (verlet)
  RecordProperty("relative_mismatch", measured.str());
}

// (f) A stress-controlled run saved halfway and restored continues bit for bit, with its
// drive, its setpoint and the wall's integrated velocity, acceleration (and Gear's jerk).
TEST_P(StressControl, CheckpointContinuesBitForBit) {
  const IntegratorKind integrator = GetParam();
  Simulation straight(small_cell(integrator)), stopped(small_cell(integrator));
  shear(straight, 2000);
  shear(stopped, 2000);
  straight.set_stress_ratio(0.35);
  stopped.set_stress_ratio(0.35);
  straight.advance(3000);
  stopped.advance(3000);
  const std::string bytes = saved(stopped);
  std::istringstream in(bytes);
  const auto restored = Simulation::load(in);
  EXPECT_EQ(restored->setpoints().drive, WallDrive::stress_ratio);
  EXPECT_EQ(restored->setpoints().stress_ratio, 0.35);
  EXPECT_EQ(restored->walls().velocity, stopped.walls().velocity);
  EXPECT_EQ(restored->walls().acceleration, stopped.walls().acceleration);
  EXPECT_EQ(restored->walls().jerk, stopped.walls().jerk);
  EXPECT_EQ(restored->wall_mass(), stopped.wall_mass());
  EXPECT_EQ(saved(*restored), bytes);
  restored->advance(4000);
  straight.advance(4000);
  EXPECT_EQ(restored->state_hash(), straight.state_hash());
  EXPECT_NE(straight.walls().acceleration, 0.0);
}

INSTANTIATE_TEST_SUITE_P(Integrators, StressControl,
                         ::testing::Values(IntegratorKind::gear3, IntegratorKind::velocity_verlet),
                         [](const auto& info) {
                           return info.param == IntegratorKind::gear3 ? "gear3" : "verlet";
                         });

// (f) The same for the whole run (statistics and monitor included) of a scene whose control
// block prescribes S/P from the start.
TEST(StressControlRun, SavedHalfwayContinuesBitForBit) {
  ShearRunDef def;
  def.simulation = small_cell(IntegratorKind::velocity_verlet);
  def.simulation.control.inertial_number.reset();
  def.simulation.control.stress_ratio = 0.4;
  def.simulation.numerics.time_step = 0.04;
  def.monitor = shear_monitor_config(0.25, 0.005, 0.25, 10, 1e-3);
  def.shear_strain = 2.0;
  ShearRun straight(def);
  while (straight.advance(100000, [](const RunSample&) {}) == StopReason::none) {
  }
  ShearRun first(def);
  while (first.simulation().phase() != Phase::shear || first.simulation().shear_strain() < 1.0)
    first.advance(100, [](const RunSample&) {});
  std::stringstream bytes;
  first.save(bytes);
  const auto resumed = ShearRun::load(def, bytes);
  EXPECT_TRUE(resumed->simulation().wall_integrated());
  while (resumed->advance(100000, [](const RunSample&) {}) == StopReason::none) {
  }
  EXPECT_EQ(resumed->simulation().state_hash(), straight.simulation().state_hash());
  EXPECT_EQ(resumed->observables().friction.value, straight.observables().friction.value);
  EXPECT_GE(straight.simulation().shear_strain(), 2.0);
}

// (d) A live switch velocity -> stress -> velocity keeps the run continuous. The first
// step under stress control starts from the wall's velocity, so it differs from the step
// velocity control would have taken only by the wall's acceleration (dt^2/2 dV/dt in its
// position, dt dV/dt in its velocity): grain positions and contact forces agree with the
// unswitched run's to far less than one step's own change of them. Back to velocity control
// at the wall's current velocity, the same holds the other way.
TEST(StressControlSwitch, VelocityToStressToVelocityHasNoJump) {
  const SimulationDef def = small_cell(IntegratorKind::gear3);
  Simulation sim(def);
  shear(sim, 5000);
  // The largest change of any position and any force over one step.
  struct Change {
    double position = 0, force = 0;
  };
  auto change = [](const Simulation& a, const Simulation& b) {
    Change c;
    const GrainState &ga = a.grains(), &gb = b.grains();
    for (std::size_t i = 0; i < ga.size(); ++i) {
      c.position = std::max({c.position, std::abs(periodic_dx(gb.x[i] - ga.x[i], a.length())),
                             std::abs(gb.y[i] - ga.y[i])});
      c.force = std::max({c.force, std::abs(gb.fx[i] - ga.fx[i]), std::abs(gb.fy[i] - ga.fy[i])});
    }
    return c;
  };
  auto copy = [](const Simulation& s) {
    std::stringstream bytes;
    s.save(bytes);
    return Simulation::load(bytes);
  };

  for (const bool to_stress : {true, false}) {
    SCOPED_TRACE(to_stress ? "velocity -> stress" : "stress -> velocity");
    const auto before = copy(sim);
    const auto unswitched = copy(sim);
    unswitched->step();
    const Change one_step = change(*before, *unswitched);
    const double velocity = sim.walls().velocity;
    if (to_stress)
      sim.set_stress_ratio(0.36);
    else
      sim.set_wall_velocity(velocity);
    EXPECT_EQ(sim.walls().velocity, velocity) << "the wall keeps its velocity";
    sim.step();
    const Change jump = change(*unswitched, sim);
    // Measured: 1e-5 of a step's displacement (the wall's dt^2/2 dV/dt), and 3 % of a
    // step's change of the forces (the viscous forces on the wall's contacts see its
    // velocity change by dt dV/dt more or less).
    EXPECT_LT(jump.position, 1e-4 * one_step.position) << "positions: a step moves grains by "
                                                       << one_step.position;
    EXPECT_LT(jump.force, 0.1 * one_step.force) << "forces: a step changes them by "
                                                << one_step.force;
    EXPECT_EQ(sim.walls().height, unswitched->walls().height);
    EXPECT_NEAR(sim.walls().velocity, velocity, 1e-3 * std::abs(velocity));
    EXPECT_EQ(sim.wall_integrated(), to_stress);
    RecordProperty(to_stress ? "to_stress_position_ratio" : "to_velocity_position_ratio",
                   std::to_string(jump.position / one_step.position));
    RecordProperty(to_stress ? "to_stress_force_ratio" : "to_velocity_force_ratio",
                   std::to_string(jump.force / one_step.force));
    sim.advance(3000);  // under the new control for a while
  }
  EXPECT_EQ(sim.walls().acceleration, 0.0);
  EXPECT_EQ(sim.setpoints().drive, WallDrive::wall_velocity);
}

// (b) Well below the flow threshold (S/P = 0.1 on a dense packing of mu = 0.4 grains, whose
// flow needs S/P above mu*_min of about 0.25) the wall creeps by an elastic thousandth of a
// diameter and stops: the packing carries S statically (S_w = S) and the wall's mean
// velocity over the last 50 sqrt(m/P) is below 1e-6 d sqrt(P/m), an inertial number
// V / H sqrt(m/P) under 5e-8 (1e-8 measured).
TEST(StressControlThreshold, BelowTheThresholdTheWallStops) {
  Simulation sim(testing::dense_stress_packing(0.1));
  while (sim.phase() == Phase::compression) sim.step();
  ASSERT_TRUE(sim.preparation().converged);
  EXPECT_EQ(sim.walls().velocity, 0.0) << "a dense preparation leaves the wall at rest";
  ASSERT_TRUE(sim.wall_integrated());
  const double start = sim.time();
  const double start_offset = sim.walls().offset;
  double velocity_sum = 0, window_offset = 0;
  std::uint64_t window_steps = 0;
  while (sim.time() < start + 200) {
    sim.step();
    if (sim.time() >= start + 150) {
      if (window_steps == 0) window_offset = sim.walls().offset;
      velocity_sum += sim.walls().velocity;
      ++window_steps;
    }
  }
  const double mean_velocity = velocity_sum / static_cast<double>(window_steps);
  const double crept = periodic_dx(sim.walls().offset - start_offset, sim.length());
  EXPECT_LT(std::abs(mean_velocity), 1e-6) << "the wall still moves";
  EXPECT_LT(std::abs(periodic_dx(sim.walls().offset - window_offset, sim.length())), 1e-4);
  EXPECT_GT(crept, 0.0) << "it gave way elastically first";
  EXPECT_LT(crept, 0.05) << "by a fraction of a diameter only";
  EXPECT_NEAR(sim.wall_shear_stress() / sim.wall_pressure(), 0.1, 0.002);
  std::ostringstream measured;
  measured << "mean velocity " << mean_velocity << " d/T, crept " << crept << " d";
  RecordProperty("measured", measured.str());
}

// The central layer's (I, mu*) averaged over the samples of a run past strain 30 (all three
// runs below are steady by then), with the standard error of batch means (8 batches).
struct LawPoint {
  double inertial_number = 0, inertial_number_error = 0;
  double friction = 0, friction_error = 0;
  double wall_friction = 0;  ///< <S_w> / <P_w> over the same samples
};

LawPoint measure(const ShearRunDef& def) {
  ShearRun run(def);
  std::vector<double> i_values, mu_values;
  double wall_shear = 0, wall_pressure = 0;
  while (run.advance(100000, [&](const RunSample& s) {
           if (s.phase != Phase::shear || !s.instant || s.strain < 30) return;
           i_values.push_back(s.instant->inertial_number);
           mu_values.push_back(s.instant->friction);
           wall_shear += s.wall_shear_stress;
           wall_pressure += s.wall_pressure;
         }) == StopReason::none) {
  }
  auto mean_and_error = [](const std::vector<double>& v) {
    constexpr std::size_t kBatches = 8;
    const std::size_t per = v.size() / kBatches;
    std::vector<double> means(kBatches, 0.0);
    for (std::size_t b = 0; b < kBatches; ++b) {
      for (std::size_t k = 0; k < per; ++k) means[b] += v[b * per + k];
      means[b] /= static_cast<double>(per);
    }
    double mean = 0, var = 0;
    for (const double m : means) mean += m / kBatches;
    for (const double m : means) var += (m - mean) * (m - mean) / (kBatches - 1);
    return std::pair(mean, std::sqrt(var / kBatches));
  };
  LawPoint p;
  std::tie(p.inertial_number, p.inertial_number_error) = mean_and_error(i_values);
  std::tie(p.friction, p.friction_error) = mean_and_error(mu_values);
  p.wall_friction = wall_shear / wall_pressure;
  return p;
}

ShearRunDef law_run(double shear_strain) {
  ShearRunDef def;
  SimulationDef& s = def.simulation;
  s.seed = 11;
  s.grains.count = 300;
  s.cell.length = 15;
  s.preparation.window = 2.0;
  s.numerics.integrator = IntegratorKind::velocity_verlet;
  s.numerics.time_step = 0.04;
  def.monitor = shear_monitor_config(0.25, 0.005, 1.0, 10, 1e-3);
  def.shear_strain = shear_strain;
  return def;
}

// (c) Well above the threshold (S/P = 0.36, mu*_min about 0.25) the layer flows and settles
// at the inertial number that the velocity-controlled friction law of the same cell gives
// for its mu*: the law is measured at I_g = 0.05 and 0.15 (the central layer's I about 0.036
// and 0.115, mu* about 0.31 and 0.40) and interpolated linearly, as eq. (mu(i)) has it, to
// the stress-controlled run's measured mu*. Its I agrees within three standard errors (the
// runs' own and the law's, propagated). The wall's mean stress ratio is the prescribed one.
TEST(StressControlThreshold, AboveTheThresholdTheFlowFollowsTheFrictionLaw) {
  constexpr double kStrain = 100, kRatio = 0.36;
  ShearRunDef slow = law_run(kStrain), fast = law_run(kStrain), stress = law_run(kStrain);
  slow.simulation.control.inertial_number = 0.05;
  fast.simulation.control.inertial_number = 0.15;
  stress.simulation.control.inertial_number.reset();
  stress.simulation.control.stress_ratio = kRatio;
  const LawPoint a = measure(slow), b = measure(fast), s = measure(stress);
  const double slope = (b.inertial_number - a.inertial_number) / (b.friction - a.friction);
  const double weight = (s.friction - a.friction) / (b.friction - a.friction);
  const double predicted = a.inertial_number + slope * (s.friction - a.friction);
  // Errors of the interpolated I from each input, then of the comparison.
  const double predicted_error = std::hypot(
      (1 - weight) * a.inertial_number_error, weight * b.inertial_number_error,
      slope * std::hypot(s.friction_error, (1 - weight) * a.friction_error,
                         weight * b.friction_error));
  const double error = std::hypot(predicted_error, s.inertial_number_error);
  EXPECT_GT(s.inertial_number, 0.01) << "the layer flows";
  EXPECT_NEAR(s.inertial_number, predicted, 3 * error)
      << "law: (" << a.inertial_number << ", " << a.friction << ") to (" << b.inertial_number
      << ", " << b.friction << "); stress run: I = " << s.inertial_number << " +- "
      << s.inertial_number_error << " at mu* = " << s.friction << " +- " << s.friction_error;
  EXPECT_NEAR(s.wall_friction, kRatio, 0.02);
  RecordProperty("stress_run_I", std::to_string(s.inertial_number));
  RecordProperty("law_I", std::to_string(predicted));
  RecordProperty("error", std::to_string(error));
}

}  // namespace
}  // namespace shearcell
