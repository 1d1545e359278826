// The threaded step gives the same trajectory as the single-threaded one, bit for bit: the
// force stage sums each grain's pair forces in the same order whatever the thread count
// (contact_forces.cc), and every other stage is element-wise. Checked through state_hash,
// which covers every state column, the pair list and its tangential history, walls and
// clocks, over enough steps for neighbour rebuilds, contacts opening and closing, the
// frictionless compaction and the frictional shear.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <numbers>
#include <random>
#include <stdexcept>

#include "shearcell/core/simulation.h"

namespace shearcell {
namespace {

/// A dense, disordered packing (diameters 0.9 to 0.98 d on a triangular lattice of 16/17 d,
/// so that the grains start slightly overlapping) sheared between rough walls under pressure
/// control: from the first step it has contacts that open, close and slide, and neighbour rebuilds.
SystemSetup sheared_packing(double friction, double gravity) {
  SystemSetup setup;
  setup.length = 16;
  setup.areal_density = 4 / std::numbers::pi;
  setup.material.friction = friction;
  setup.pressure = 1;
  setup.wall_velocity = 2.0;
  setup.gravity = gravity;
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> diameter(0.9, 0.98);
  const int per_row = 17;  // a whole number of sites per period: no overlap across x = 0
  const double spacing = setup.length / per_row;
  int row = 0;
  for (double y = 1.0; y < 14.0; y += spacing * std::sqrt(0.75), ++row) {
    for (int k = 0; k < per_row; ++k) {
      GrainSpec g;
      g.x = (k + 0.5 * (row % 2)) * spacing, g.y = y, g.diameter = diameter(rng);
      setup.grains.push_back(g);
    }
  }
  setup.top_wall_height = 14.5;
  for (double x = 0.5; x < setup.length; x += 1.0) {
    setup.bottom_wall.push_back({x, 1.0});
    setup.top_wall.push_back({x, 1.0});
  }
  return setup;
}

/// The state hashes after each of `chunks` chunks of `steps` steps on `threads` threads.
std::vector<std::uint64_t> hashes(SystemSetup setup, int threads, int chunks, int steps) {
  setup.numerics.threads = threads;
  Simulation sim(setup);
  EXPECT_EQ(sim.threads(), threads);
  std::vector<std::uint64_t> out;
  for (int c = 0; c < chunks; ++c) {
    sim.advance(steps);
    EXPECT_GT(sim.contact_count(), 100u) << "a dense packing";
    out.push_back(sim.state_hash());
  }
  EXPECT_GT(sim.pairs().builds, 3u) << "the run must rebuild its neighbour list";
  return out;
}

TEST(Threads, FrictionalShearIsTheSameOnOneAndTwoThreads) {
  const SystemSetup setup = sheared_packing(0.4, 0.0);
  EXPECT_EQ(hashes(setup, 1, 4, 800), hashes(setup, 2, 4, 800));
}

TEST(Threads, FrictionlessShearWithGravityIsTheSameOnOneAndThreeThreads) {
  // mu = 0: the force stage does no tangential work at all; g > 0 adds the body force.
  const SystemSetup setup = sheared_packing(0.0, 0.5);
  EXPECT_EQ(hashes(setup, 1, 4, 800), hashes(setup, 3, 4, 800));
}

TEST(Threads, SwitchingTheThreadCountMidRunChangesNothing) {
  // A checkpoint may be resumed with another numerics.threads: the trajectory goes on.
  const SystemSetup setup = sheared_packing(0.4, 0.0);
  Simulation one(setup), switched(setup);
  one.advance(2400);
  switched.advance(800);
  switched.set_threads(2);
  switched.advance(800);
  switched.set_threads(1);
  switched.advance(800);
  EXPECT_EQ(one.state_hash(), switched.state_hash());
}

TEST(Threads, PlaneShearSceneIsTheSameOnOneAndTwoThreads) {
  // The scene path too (numerics.threads of the scene; random deposit, loose preparation).
  SimulationDef def;
  def.grains.count = 300;
  def.cell.length = 16;
  std::vector<std::uint64_t> by_threads[2];
  for (int t = 1; t <= 2; ++t) {
    def.numerics.threads = t;
    Simulation sim(def);
    EXPECT_EQ(sim.threads(), t);
    sim.advance(2000);
    by_threads[t - 1] = {sim.state_hash(), sim.pairs().builds};
  }
  EXPECT_EQ(by_threads[0], by_threads[1]);
}

TEST(Threads, ZeroThreadsIsRefused) {
  Simulation sim(sheared_packing(0.4, 0.0));
  EXPECT_THROW(sim.set_threads(0), std::invalid_argument);
}

}  // namespace
}  // namespace shearcell
