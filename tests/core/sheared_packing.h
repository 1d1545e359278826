// A small dense packing sheared between rough walls under pressure control, for the tests
// that compare two runs of one trajectory bit for bit (test_threads, test_neighbor_list).
#pragma once

#include <cmath>
#include <numbers>
#include <random>

#include "shearcell/core/simulation.h"

namespace shearcell::testing {

/// A dense, disordered packing (diameters 0.9 to 0.98 d on a triangular lattice of 16/17 d,
/// so that the grains start slightly overlapping) sheared between rough walls under pressure
/// control: from the first step it has contacts that open, close and slide, and neighbour rebuilds.
inline SystemSetup sheared_packing(double friction, double gravity) {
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

}  // namespace shearcell::testing
