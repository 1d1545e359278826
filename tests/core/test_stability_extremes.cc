// Numerical stability at the extremes of the parameter space (see docs/stability.md):
//  * at an absurd time step (dt = 2 tau_c) the blow-up guard stops the run with an error that
//    names the time step (and advises stiffer grains only when they are soft), before a
//    non-finite value reaches the grain state;
//  * at the default dt = 0.01 tau_c the extreme but valid corners, e = 0.01 and 0.99, mu = 0
//    and 10, kappa = 1e2 and 1e6, integrate stably with both integrators, each checked
//    against a physical fact that an unstable integration would break.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <ostream>
#include <random>
#include <string>
#include <tuple>

#include "shearcell/core/neighbor_list.h"
#include "shearcell/core/plane_shear.h"
#include "shearcell/core/simulation.h"

namespace shearcell {
namespace {

constexpr IntegratorKind kIntegrators[] = {IntegratorKind::gear3, IntegratorKind::velocity_verlet};

const char* name_of(IntegratorKind integrator) {
  return integrator == IntegratorKind::gear3 ? "gear3" : "velocity_verlet";
}

bool state_is_finite(const Simulation& sim) {
  const GrainState& g = sim.grains();
  for (std::size_t i = 0; i < g.size(); ++i)
    for (const double v : {g.x[i], g.y[i], g.vx[i], g.vy[i], g.omega[i], g.fx[i], g.fy[i], g.torque[i]})
      if (!std::isfinite(v)) return false;
  return std::isfinite(sim.walls().height) && std::isfinite(sim.walls().height_rate);
}

// ---------------------------------------------------------------------------------------
// (a) dt = 2 tau_c: a collision would last half a step.

struct Material {
  double friction, restitution, kappa;
};

void PrintTo(const Material& m, std::ostream* os) {
  *os << "mu = " << m.friction << ", e = " << m.restitution << ", kappa = " << m.kappa;
}

/// A scene of `grains` grains in a cell of `length` d, of material m, on `integrator`.
SimulationDef scene_of(const Material& m, IntegratorKind integrator, int grains, double length) {
  SimulationDef def;
  def.grains.count = grains;
  def.cell.length = length;
  def.material.friction = m.friction;
  def.material.restitution = m.restitution;
  def.material.kappa = m.kappa;
  def.numerics.integrator = integrator;
  return def;
}

TEST(StabilityExtremes, AbsurdTimeStepStopsWithTheTimeStepNamedAndFiniteState) {
  for (const IntegratorKind integrator : kIntegrators)
    for (const Material m : {Material{0.4, 0.1, 1e4}, Material{0.0, 0.99, 1e4},
                             Material{10.0, 0.01, 1e2}, Material{0.4, 0.5, 1e6}}) {
      SCOPED_TRACE(std::string(name_of(integrator)) + " mu = " + std::to_string(m.friction) +
                   " e = " + std::to_string(m.restitution) + " kappa = " + std::to_string(m.kappa));
      SimulationDef def = scene_of(m, integrator, 200, 15);
      def.numerics.time_step = 2.0;
      Simulation sim(def);
      bool stopped = false;
      try {
        sim.advance(100000);
      } catch (const SimulationError& e) {
        stopped = true;
        const std::string message = e.what();
        EXPECT_NE(message.find("time step dt = 2 tau_c"), std::string::npos) << message;
        EXPECT_NE(message.find("numerics.time_step"), std::string::npos) << message;
        EXPECT_NE(message.find("at step " + std::to_string(sim.step_index())), std::string::npos)
            << message;
        // dt is in tau_c units: stiffer grains do not shorten it against the collisions, so
        // raising kappa is advised only for grains soft enough to overlap by themselves.
        EXPECT_EQ(message.find("raise kappa") != std::string::npos, m.kappa < 1e3) << message;
      }
      EXPECT_TRUE(stopped) << "no blow-up detected with dt = 2 tau_c";
      EXPECT_TRUE(state_is_finite(sim)) << "a non-finite value reached the state before the guard";
    }
}

// ---------------------------------------------------------------------------------------
// (b) A gas in a periodic box without walls or gravity: every contact either stores energy
// (normal and tangential springs) or dissipates it (viscous damping, Coulomb sliding), so
// the total mechanical energy E_c + E_el can only decrease. An unstable integration pumps
// energy in.

struct GasRun {
  double initial_energy, max_energy, final_energy;
  double max_step_rise;  // largest E(t + dt) - E(t)
  std::uint64_t contact_steps;
  double max_overlap;  // largest h / ((d_i + d_j)/2) seen
  bool finite;
};

GasRun run_gas(const Material& m, IntegratorKind integrator) {
  SystemSetup setup;
  setup.material.friction = m.friction;
  setup.material.restitution = m.restitution;
  setup.material.kappa = m.kappa;
  setup.numerics.integrator = integrator;  // time_step: the default 0.01 tau_c
  setup.length = 24;
  setup.areal_density = 4 / std::numbers::pi;  // a grain of diameter 1 has mass 1
  setup.pressure_control = false;
  std::mt19937_64 rng(11);
  const double spacing = 1.5;
  const int rows = 8, columns = 16;
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < columns; ++c) {
      GrainSpec g;
      g.diameter = draw_diameter(rng, 0.2);
      g.x = (c + 0.5) * spacing + 0.1 * (draw_unit(rng) - 0.5);
      g.y = (r + 0.5) * spacing + 0.1 * (draw_unit(rng) - 0.5);
      // Converging rows and columns, so that every grain collides within a time unit.
      g.vx = 0.5 * (draw_unit(rng) - 0.5) + (c % 2 == 0 ? 0.3 : -0.3);
      g.vy = 0.5 * (draw_unit(rng) - 0.5) + (r % 2 == 0 ? 0.3 : -0.3);
      g.omega = 2.0 * (draw_unit(rng) - 0.5);
      setup.grains.push_back(g);
    }
  Simulation sim(setup);
  auto energy = [&] { return sim.kinetic_energy() + sim.elastic_energy(); };
  GasRun run{energy(), 0, 0, 0, 0, 0, true};
  run.max_energy = run.initial_energy;
  double previous = run.initial_energy;
  // Two time units (several collisions per grain), and at least 4000 steps.
  const auto steps = std::max<std::uint64_t>(4000, static_cast<std::uint64_t>(2.0 / sim.time_step()));
  for (std::uint64_t s = 0; s < steps; ++s) {
    sim.step();
    const double now = energy();
    run.max_step_rise = std::max(run.max_step_rise, now - previous);
    run.max_energy = std::max(run.max_energy, now);
    previous = now;
    run.max_overlap = std::max(run.max_overlap, sim.max_overlap());
    if (sim.contact_count() > 0) ++run.contact_steps;
  }
  run.final_energy = energy();
  run.finite = state_is_finite(sim) && std::isfinite(run.max_energy);
  return run;
}

class DissipativeGas : public ::testing::TestWithParam<std::tuple<Material, IntegratorKind>> {};

TEST_P(DissipativeGas, NeverGainsEnergyAtTheDefaultTimeStep) {
  const auto [m, integrator] = GetParam();
  const GasRun run = run_gas(m, integrator);
  ASSERT_TRUE(run.finite);
  EXPECT_GT(run.contact_steps, 1000u) << "the grains must actually collide";
  // E never rises above E0, and no step raises it by more than the integration error of a
  // step inside a collision (below 1e-5 E0 at dt = 0.01 tau_c): an unstable integration
  // grows the energy by a factor every step.
  EXPECT_LE(run.max_energy, run.initial_energy * (1 + 1e-4));
  EXPECT_LT(run.max_step_rise, 1e-4 * run.initial_energy);
  // A binary collision at relative speed v overlaps by at most v sqrt(m_ij / k_n) (the
  // undamped oscillator). Here |v| <= 1.6 d per time unit and m_ij <= 0.72 m, so
  // h <= 1.4 d / sqrt(kappa), and h / ((d_i + d_j)/2) <= 1.7 / sqrt(kappa): impacts overlap as
  // 1/sqrt(kappa). 2 / sqrt(kappa) leaves room for a third grain joining a collision.
  EXPECT_LT(run.max_overlap, 2.0 / std::sqrt(m.kappa));
  if (m.restitution >= 0.99 && m.friction == 0) {
    // Nearly elastic and frictionless: each collision keeps 98 % of the normal part of the
    // relative kinetic energy; an over-damped integration would lose much more.
    EXPECT_GT(run.final_energy, 0.8 * run.initial_energy);
  }
  if (m.restitution <= 0.01) {
    // Nearly perfectly inelastic: colliding grains lose almost all their normal relative
    // motion, so the gas loses a large part of its energy.
    EXPECT_LT(run.final_energy, 0.8 * run.initial_energy);
  }
}

std::string gas_name(const ::testing::TestParamInfo<DissipativeGas::ParamType>& info) {
  const auto& [m, integrator] = info.param;
  auto number = [](double x) {
    std::string s = std::to_string(x);
    s.erase(s.find_last_not_of('0') + 1);
    if (s.back() == '.') s.pop_back();
    for (char& c : s)
      if (c == '.') c = 'p';
    return s;
  };
  return "mu" + number(m.friction) + "_e" + number(m.restitution) + "_kappa" +
         number(m.kappa) + "_" + name_of(integrator);
}

INSTANTIATE_TEST_SUITE_P(
    Corners, DissipativeGas,
    ::testing::Combine(::testing::Values(Material{0.0, 0.01, 1e4}, Material{10.0, 0.01, 1e4},
                                         Material{0.0, 0.99, 1e4}, Material{10.0, 0.99, 1e4},
                                         Material{0.4, 0.1, 1e2}, Material{0.4, 0.1, 1e6}),
                       ::testing::ValuesIn(kIntegrators)),
    gas_name);

// ---------------------------------------------------------------------------------------
// (c) Soft grains at the prescribed pressure: a contact carries a force of order P d, so its
// overlap is h ~ P d / k_n = d / kappa. Between kappa = 1e2 and 1e4 the mean overlap of a
// packing compressed to P scales as 1/kappa.

struct Packing {
  double mean_overlap;  // over the contacts, h / ((d_i + d_j)/2)
  double max_overlap;   // largest seen over the sheared steps
  bool finite;
};

Packing compressed_packing(double kappa, IntegratorKind integrator) {
  SimulationDef def;
  def.seed = 3;
  def.grains.count = 60;
  def.cell.length = 10;
  def.preparation.deposit_solid_fraction = 0.6;
  def.material.kappa = kappa;
  def.numerics.integrator = integrator;
  def.control.inertial_number = 1e-3;  // quasi-static after the preparation
  Simulation sim(def);
  while (sim.phase() == Phase::compression) sim.step();
  EXPECT_TRUE(sim.preparation().converged);
  Packing p{0, 0, true};
  for (int s = 0; s < 5000; ++s) {
    sim.step();
    p.max_overlap = std::max(p.max_overlap, sim.max_overlap());
  }
  const GrainState& g = sim.grains();
  double sum = 0;
  int contacts = 0;
  for (std::size_t k = 0; k < sim.pairs().size(); ++k) {
    const std::uint32_t i = sim.pairs().first[k], j = sim.pairs().second[k];
    const double dx = periodic_dx(g.x[j] - g.x[i], sim.length()), dy = g.y[j] - g.y[i];
    const double contact = g.radius[i] + g.radius[j];
    const double h = contact - std::hypot(dx, dy);
    if (h > 0) sum += h / contact, ++contacts;
  }
  EXPECT_GT(contacts, 60) << "a jammed packing has more contacts than grains";
  p.mean_overlap = contacts > 0 ? sum / contacts : 0;
  p.finite = state_is_finite(sim);
  return p;
}

TEST(StabilityExtremes, OverlapsAtPressureScaleAsOneOverKappa) {
  for (const IntegratorKind integrator : kIntegrators) {
    SCOPED_TRACE(name_of(integrator));
    const Packing soft = compressed_packing(1e2, integrator);
    const Packing standard = compressed_packing(1e4, integrator);
    ASSERT_TRUE(soft.finite && standard.finite);
    // Mean overlap of order 1/kappa (a mean contact force of order P d) ...
    EXPECT_GT(soft.mean_overlap * 1e2, 0.3);
    EXPECT_LT(soft.mean_overlap * 1e2, 3.0);
    EXPECT_GT(standard.mean_overlap * 1e4, 0.3);
    EXPECT_LT(standard.mean_overlap * 1e4, 3.0);
    // ... so 100 times stiffer grains overlap about 100 times less (within a factor 2).
    const double ratio = soft.mean_overlap / standard.mean_overlap;
    EXPECT_GT(ratio, 50.0);
    EXPECT_LT(ratio, 200.0);
    // With kappa = 1e2 even the largest overlap (the strongest force chains, a few times the
    // mean force) stays below 10 / kappa = 0.1 d, half the guard's limit.
    EXPECT_LT(soft.max_overlap, 0.1);
  }
}

// ---------------------------------------------------------------------------------------
// (d) Stiff grains, kappa = 1e6: a grain dropped from 0.05 d onto a fixed wall grain under
// gravity g hits it at v = sqrt(2 g 0.05). The contact is a damped linear oscillator of mass
// m (the wall grain does not move), so its overlap peaks at
// (v / omega_0) exp(-xi acos(xi) / sqrt(1 - xi^2)), omega_0 = sqrt(k_n / m), with the damping
// ratio xi = -ln e / sqrt(pi^2 + ln^2 e) of eq. (restit): h ~ 1/sqrt(kappa) for impacts.
// Gravity adds m g / k_n = 1e-6 d. With no friction, the energy E_c + m g y + E_el never
// rises, and at e = 0.1 the grain comes to rest at h = m g / k_n.

TEST(StabilityExtremes, StiffGrainDroppedOnTheWallOverlapsAsTheDampedOscillator) {
  for (const IntegratorKind integrator : kIntegrators)
    for (const double e : {0.1, 0.99}) {
      SCOPED_TRACE(std::string(name_of(integrator)) + " e = " + std::to_string(e));
      const double kappa = 1e6, gravity = 1.0, drop = 0.05, mass = 1.0;
      SystemSetup setup;
      setup.material.friction = 0.0;  // the grain falls straight: no tangential force
      setup.material.restitution = e;
      setup.material.kappa = kappa;   // k_n = kappa (reference pressure 1)
      setup.numerics.integrator = integrator;
      setup.length = 10;
      setup.areal_density = 4 / std::numbers::pi;  // mass 1 for diameter 1
      setup.gravity = gravity;
      setup.pressure_control = false;
      setup.bottom_wall = {WallGrainSpec{.x = 5.0, .diameter = 1.0}};
      setup.grains = {GrainSpec{.x = 5.0, .y = 1.0 + drop, .diameter = 1.0}};
      Simulation sim(setup);
      const double impact_speed = std::sqrt(2 * gravity * drop);
      const double log_e = std::log(e);
      const double xi = -log_e / std::sqrt(std::numbers::pi * std::numbers::pi + log_e * log_e);
      const double peak = impact_speed * std::sqrt(mass / kappa) *
                          std::exp(-xi * std::acos(xi) / std::sqrt(1 - xi * xi));
      const double sag = mass * gravity / kappa;
      double max_overlap = 0;
      const double initial_energy = mass * gravity * drop;  // potential measured from y = 1
      double max_energy = initial_energy;
      const auto steps = static_cast<std::uint64_t>(1.5 / sim.time_step());  // 1.5 time units
      for (std::uint64_t s = 0; s < steps; ++s) {
        sim.step();
        max_overlap = std::max(max_overlap, sim.max_overlap());  // contact distance = 1
        const double energy =
            sim.kinetic_energy() + mass * gravity * (sim.grains().y[0] - 1.0) + sim.elastic_energy();
        max_energy = std::max(max_energy, energy);
      }
      ASSERT_TRUE(state_is_finite(sim));
      EXPECT_NEAR(max_overlap, peak, 0.01 * peak + sag);
      EXPECT_LE(max_energy, initial_energy * (1 + 1e-3));
      if (e == 0.1) {
        EXPECT_NEAR(1.0 - sim.grains().y[0], sag, 0.01 * sag);
        EXPECT_LT(std::abs(sim.grains().vy[0]), 1e-6);
      }
    }
}

// ---------------------------------------------------------------------------------------
// (e) Plane shear at the corners e = 0.01 / 0.99 and mu = 0 / 10: after the preparation,
// 5000 steps of shear at I_g = 0.1. The grains move between a fixed wall and one at V, so
// their kinetic energy stays below M V^2 / 2 (M their mass; the mean profile carries
// M V^2 / 6, spin and fluctuations at I_g = 0.1 less again); collisions at the flow's
// velocity fluctuations (~ 2 gammadot d = 0.2 d per time unit) overlap by
// ~ 0.2 sqrt(m_ij / k_n) ~ 1.4e-3 d at kappa = 1e4, a few times that in multi-grain
// contacts, so below 0.02 d, a tenth of the guard's limit.

TEST(StabilityExtremes, ShearAtTheCornersStaysBoundedAtTheDefaultTimeStep) {
  for (const IntegratorKind integrator : kIntegrators)
    for (const Material m : {Material{0.0, 0.01, 1e4}, Material{10.0, 0.01, 1e4},
                             Material{0.0, 0.99, 1e4}, Material{10.0, 0.99, 1e4}}) {
      SCOPED_TRACE(std::string(name_of(integrator)) + " mu = " + std::to_string(m.friction) +
                   " e = " + std::to_string(m.restitution));
      SimulationDef def = scene_of(m, integrator, 60, 10);
      def.seed = 5;
      def.preparation.deposit_solid_fraction = 0.6;
      def.control.inertial_number = 0.1;
      Simulation sim(def);
      while (sim.phase() == Phase::compression) sim.step();
      const double wall_speed = sim.walls().velocity;
      ASSERT_GT(wall_speed, 0.0);
      double max_overlap = 0, max_energy = 0;
      for (int s = 0; s < 5000; ++s) {
        sim.step();
        max_overlap = std::max(max_overlap, sim.max_overlap());
        max_energy = std::max(max_energy, sim.kinetic_energy());
      }
      ASSERT_TRUE(state_is_finite(sim));
      double mass = 0;
      for (std::size_t i = 0; i < sim.grains().flowing; ++i) mass += sim.grains().mass[i];
      EXPECT_LT(max_energy, 0.5 * mass * wall_speed * wall_speed);
      EXPECT_LT(max_overlap, 0.02);
    }
}

}  // namespace
}  // namespace shearcell
