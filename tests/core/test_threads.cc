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
#include <thread>

#include "shearcell/core/simulation.h"
#include "sheared_packing.h"
#include "thread_team.h"

namespace shearcell {
namespace {

using testing::sheared_packing;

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

TEST(Threads, SwitchingBackAndForthBetweenBuildsChangesNothing) {
  // Two threads keep their own copies of the history of the pairs that cross ranges; steps
  // on one thread in between, with no neighbour build to make a new plan, must not leave
  // those copies behind.
  const SystemSetup setup = sheared_packing(0.4, 0.0);
  Simulation one(setup), switched(setup);
  one.advance(1200);
  const std::uint64_t builds = switched.pairs().builds;
  for (int s = 0; s < 24; ++s) {
    switched.set_threads(s % 2 == 0 ? 2 : 1);
    switched.advance(50);
  }
  EXPECT_GT(switched.pairs().builds, builds) << "the run must rebuild its neighbour list";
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

TEST(Threads, ManySmallRangesAreTheSameAsOneThread) {
  // 24 threads on 255 grains: about ten grains each, so most pairs are cross pairs, some
  // ranges hold no pair of their own and some none at all; every force must still be summed
  // in pair order. A team larger than the CPUs, too: its waiting threads must yield.
  const SystemSetup setup = sheared_packing(0.4, 0.0);
  EXPECT_EQ(hashes(setup, 1, 2, 600), hashes(setup, 24, 2, 600));
}

TEST(Threads, MoreThreadsThanGrainsAreTheSameAsOne) {
  // 40 threads on two rows of 17 grains: some threads own no grain, others grains whose
  // pairs all reach another thread or a wall.
  SystemSetup setup = sheared_packing(0.4, 0.0);
  setup.grains.resize(34);
  setup.top_wall_height = 2.8;
  std::uint64_t by_threads[2];
  for (const int threads : {1, 40}) {
    setup.numerics.threads = threads;
    Simulation sim(setup);
    sim.advance(1200);
    EXPECT_GT(sim.contact_count(), 20u) << "grains in contact with each other and the walls";
    EXPECT_GT(sim.pairs().builds, 1u) << "the plan is made again";
    by_threads[threads == 1 ? 0 : 1] = sim.state_hash();
  }
  EXPECT_EQ(by_threads[0], by_threads[1]);
}

TEST(ThreadTeam, ABusyTeamMakesNoWakeUpCallsWhileAnotherSleeps) {
  // libstdc++'s std::atomic::notify counts the sleepers of a table shared by the whole
  // process, so with another team asleep a notify at each start and join was a futex call
  // each time, whether or not this team's threads slept. A team must wake up only its own
  // sleepers. Rounds follow each other within microseconds, so the busy team's worker
  // spins and hardly ever sleeps (after 250 us without work): even on a loaded machine far
  // fewer than one round in ten needs a wake-up, against two calls per round before.
  detail::ThreadTeam asleep(2), busy(2);
  std::this_thread::sleep_for(std::chrono::milliseconds(20));  // its worker is asleep now
  asleep.run(2, [](int, std::size_t, std::size_t) {});
  // Its sleeping worker woken for its one round (and the caller too, if it fell asleep
  // waiting for that worker to wake).
  EXPECT_GE(asleep.wakeups(), 1u);
  EXPECT_LE(asleep.wakeups(), 2u);
  std::this_thread::sleep_for(std::chrono::milliseconds(20));  // and asleep again
  std::atomic<int> sum{0};
  const std::uint64_t before = busy.wakeups();
  constexpr int kRounds = 2000;
  for (int k = 0; k < kRounds; ++k)
    busy.run(2, [&](int chunk, std::size_t, std::size_t) { sum += chunk + 1; });
  EXPECT_EQ(sum.load(), 3 * kRounds);
  EXPECT_LT(busy.wakeups() - before, static_cast<std::uint64_t>(kRounds / 10));
}

TEST(Threads, ZeroThreadsIsRefused) {
  Simulation sim(sheared_packing(0.4, 0.0));
  EXPECT_THROW(sim.set_threads(0), std::invalid_argument);
}

}  // namespace
}  // namespace shearcell
