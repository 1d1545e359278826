// The cell-list Verlet list finds exactly the pairs a brute-force search finds (periodic
// along x, wall-wall pairs excluded), in (first, second) order, whatever the threads that
// build it, and a rebuild keeps the history of surviving pairs.
#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <numbers>
#include <random>
#include <memory>
#include <set>
#include <tuple>
#include <vector>

#include "shearcell/core/neighbor_list.h"
#include "shearcell/core/plane_shear.h"
#include "shearcell/core/simulation.h"
#include "sheared_packing.h"
#include "thread_team.h"

namespace shearcell {
namespace {

GrainState random_grains(std::size_t flowing, std::size_t walls, double length, double height,
                         std::uint64_t seed) {
  GrainState g;
  g.resize(flowing + walls);
  g.flowing = flowing;
  g.bottom_begin = g.top_begin = flowing;
  std::mt19937_64 rng(seed);
  for (std::size_t i = 0; i < g.size(); ++i) {
    g.x[i] = length * draw_unit(rng);
    g.y[i] = height * draw_unit(rng);
    g.radius[i] = 0.5 * draw_diameter(rng, 0.2);
  }
  return g;
}

std::set<std::pair<std::uint32_t, std::uint32_t>> brute_force(const GrainState& g, double length,
                                                              double skin) {
  std::set<std::pair<std::uint32_t, std::uint32_t>> pairs;
  for (std::uint32_t i = 0; i < g.size(); ++i)
    for (std::uint32_t j = i + 1; j < g.size(); ++j) {
      if (i >= g.flowing && j >= g.flowing) continue;
      const double dx = periodic_dx(g.x[j] - g.x[i], length), dy = g.y[j] - g.y[i];
      const double reach = g.radius[i] + g.radius[j] + skin;
      if (dx * dx + dy * dy < reach * reach) pairs.insert({i, j});
    }
  return pairs;
}

TEST(NeighborList, MatchesBruteForce) {
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const double length = 12.3;
    GrainState g = random_grains(400, 40, length, 20.0, seed);
    NeighborList list;
    list.build(g, length, 0.3);
    std::set<std::pair<std::uint32_t, std::uint32_t>> found;
    for (std::size_t p = 0; p < list.size(); ++p) {
      ASSERT_LT(list.first[p], list.second[p]);
      if (p > 0) {  // the force loop and the history merge need the (first, second) order
        ASSERT_LT(std::make_pair(list.first[p - 1], list.second[p - 1]),
                  std::make_pair(list.first[p], list.second[p]));
      }
      found.insert({list.first[p], list.second[p]});
    }
    EXPECT_EQ(found.size(), list.size()) << "duplicate pairs";
    EXPECT_EQ(found, brute_force(g, length, 0.3)) << "seed " << seed;
  }
}

TEST(NeighborList, RebuildCarriesHistoryOfSurvivingPairs) {
  const double length = 12.3;
  GrainState g = random_grains(300, 0, length, 15.0, 3);
  NeighborList list;
  list.build(g, length, 0.3);
  std::map<std::pair<std::uint32_t, std::uint32_t>, double> history;
  for (std::size_t p = 0; p < list.size(); ++p) {
    list.tangential_displacement[p] = 1.0 + static_cast<double>(p);
    history[{list.first[p], list.second[p]}] = list.tangential_displacement[p];
  }
  std::mt19937_64 rng(11);
  for (std::size_t i = 0; i < g.size(); ++i) {
    g.x[i] = std::fmod(g.x[i] + 0.5 * (draw_unit(rng) - 0.5) + length, length);
    g.y[i] += 0.5 * (draw_unit(rng) - 0.5);
  }
  EXPECT_TRUE(list.needs_rebuild(g, length));
  list.build(g, length, 0.3);
  std::size_t carried = 0;
  for (std::size_t p = 0; p < list.size(); ++p) {
    const auto it = history.find({list.first[p], list.second[p]});
    if (it == history.end()) {
      EXPECT_EQ(list.tangential_displacement[p], 0.0);
    } else {
      EXPECT_EQ(list.tangential_displacement[p], it->second);
      ++carried;
    }
  }
  EXPECT_GT(carried, list.size() / 2);
}

TEST(NeighborList, AnyTeamBuildsTheSameListWithTheSameHistory) {
  // Each thread lists the pairs of a range of first grains and merges them with the old
  // list; the concatenation must be one thread's list, pair for pair, history included.
  // 40 threads on 400 grains: ranges of 10 grains, some of whose pairs all reach beyond.
  const double length = 12.3;
  std::vector<NeighborList> lists;
  for (const int threads : {1, 2, 3, 40}) {
    GrainState g = random_grains(400, 40, length, 20.0, 9);
    std::unique_ptr<detail::ThreadTeam> team;
    if (threads > 1) team = std::make_unique<detail::ThreadTeam>(threads);
    NeighborList list;
    list.build(g, length, 0.3, 0, 0, team.get());
    for (std::size_t p = 0; p < list.size(); ++p)
      list.tangential_displacement[p] = 1.0 + static_cast<double>(p);
    std::mt19937_64 rng(4);
    for (std::size_t i = 0; i < g.flowing; ++i) {
      g.x[i] = std::fmod(g.x[i] + 0.5 * (draw_unit(rng) - 0.5) + length, length);
      g.y[i] += 0.5 * (draw_unit(rng) - 0.5);
    }
    list.build(g, length, 0.3, 0, 0, team.get());
    lists.push_back(std::move(list));
  }
  ASSERT_GT(lists[0].size(), 500u);
  for (std::size_t k = 1; k < lists.size(); ++k) {
    EXPECT_EQ(lists[k].first, lists[0].first) << "team " << k;
    EXPECT_EQ(lists[k].second, lists[0].second) << "team " << k;
    EXPECT_EQ(lists[k].tangential_displacement, lists[0].tangential_displacement) << "team " << k;
  }
}

TEST(NeighborList, RebuildTriggeredByHalfSkinDisplacement) {
  const double length = 12.3;
  GrainState g = random_grains(50, 0, length, 10.0, 5);
  NeighborList list;
  list.build(g, length, 0.3);
  g.x[7] = std::fmod(g.x[7] + 0.149, length);
  EXPECT_FALSE(list.needs_rebuild(g, length));
  g.x[7] = std::fmod(g.x[7] + 0.002, length);
  EXPECT_TRUE(list.needs_rebuild(g, length));
}

TEST(NeighborList, AffineShearAloneNeedsNoRebuildUntilItsOwnBound) {
  // Every grain carried by the mean flow u = gamma y x (the top wall moved gamma H): no pair
  // changes its distance by more than the pure shear of its separation, so the list holds
  // until (1 - s(gamma)) (c_max + skin) reaches the skin, s(g) = sqrt(1 + g^2/4) - g/2.
  const double length = 20, height = 10, skin = 0.3;
  const GrainState start = random_grains(150, 0, length, height, 11);
  NeighborList list;
  list.build(start, length, skin, /*shear_offset=*/3.0, height);
  const double c_max = list.max_contact_distance;
  const auto sheared = [&](double gamma) {
    GrainState g = start;
    for (std::size_t i = 0; i < g.size(); ++i) g.x[i] = std::fmod(g.x[i] + gamma * g.y[i], length);
    return g;
  };
  // The largest strain the bound allows: 1 - s(gamma) = skin / (c_max + skin).
  double lo = 0, hi = 1;
  for (int k = 0; k < 60; ++k) {
    const double g = 0.5 * (lo + hi);
    (1 - (std::sqrt(1 + 0.25 * g * g) - 0.5 * g)) * (c_max + skin) < skin ? lo = g : hi = g;
  }
  EXPECT_GT(lo, 0.15) << "far beyond what skin/2 of plain displacement allows: 0.15 / H";
  EXPECT_FALSE(list.needs_rebuild(sheared(0.99 * lo), length, 3.0 + 0.99 * lo * height));
  EXPECT_TRUE(list.needs_rebuild(sheared(1.01 * lo), length, 3.0 + 1.01 * lo * height));
  // Without the wall's offset, the same displacements are plain motion: rebuild.
  EXPECT_TRUE(list.needs_rebuild(sheared(0.5 * lo), length, 3.0));
}

TEST(NeighborList, NoPairLeftOutTouchesWhileTheShearedListHolds) {
  // The guarantee itself: random packings, sheared by random strains plus random non-affine
  // displacements; whenever needs_rebuild says the list holds, every touching pair (brute
  // force) is in the list.
  const double length = 15, height = 12, skin = 0.3;
  std::mt19937_64 rng(3);
  int held = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const GrainState start = random_grains(120, 0, length, height, 100 + trial);
    NeighborList list;
    list.build(start, length, skin, 0.0, height);
    std::set<std::pair<std::uint32_t, std::uint32_t>> listed;
    for (std::size_t p = 0; p < list.size(); ++p) listed.insert({list.first[p], list.second[p]});
    const double gamma = 0.3 * (2 * draw_unit(rng) - 1);
    const double wiggle = 0.15 * draw_unit(rng);
    GrainState g = start;
    for (std::size_t i = 0; i < g.size(); ++i) {
      const double angle = 2 * std::numbers::pi * draw_unit(rng), r = wiggle * draw_unit(rng);
      g.x[i] = std::fmod(g.x[i] + gamma * g.y[i] + r * std::cos(angle) + 2 * length, length);
      g.y[i] += r * std::sin(angle);
    }
    if (list.needs_rebuild(g, length, gamma * height)) continue;
    ++held;
    for (const auto& pair : brute_force(g, length, 0.0))
      EXPECT_TRUE(listed.count(pair)) << "trial " << trial << ": pair " << pair.first << ","
                                      << pair.second << " touches but was left out";
  }
  EXPECT_GT(held, 50) << "enough trials where the list held";
}


// The skin changes the speed only: the list holds every touching pair whatever the skin, the
// pairs it holds beyond them add nothing, and the touching ones are summed in the same (i, j)
// order, so a thinner skin gives the same grains, bit for bit, through rebuilds, contacts
// opening and closing and sliding. (The pair lists themselves differ, hence no state_hash.)
TEST(NeighborList, TheSkinChangesNothingButTheNumberOfPairsListed) {
  std::vector<std::unique_ptr<Simulation>> runs;
  for (const double skin : {0.3, 0.05}) {
    SystemSetup setup = testing::sheared_packing(0.4, 0.0);
    setup.numerics.skin = skin;
    runs.push_back(std::make_unique<Simulation>(setup));
    runs.back()->advance(3000);
  }
  const Simulation &wide = *runs[0], &thin = *runs[1];
  EXPECT_GT(thin.pairs().builds, 2 * wide.pairs().builds) << "the thin skin rebuilds more often";
  EXPECT_LT(thin.pairs().size(), wide.pairs().size());
  EXPECT_GT(thin.contact_count(), 100u);
  const GrainState &a = wide.grains(), &b = thin.grains();
  for (const auto& [name, column_a, column_b] :
       {std::tuple{"x", &a.x, &b.x}, {"y", &a.y, &b.y}, {"vx", &a.vx, &b.vx}, {"vy", &a.vy, &b.vy},
        {"omega", &a.omega, &b.omega}, {"fx", &a.fx, &b.fx}, {"torque", &a.torque, &b.torque}})
    EXPECT_TRUE(*column_a == *column_b) << name;
  EXPECT_EQ(wide.walls().height, thin.walls().height);
  EXPECT_EQ(wide.contact_count(), thin.contact_count());
}

}  // namespace
}  // namespace shearcell
