// Benchmark packings of any size from the standard scene without preparing each one: the
// standard scene (examples/standard.json: 1000 grains, L = 40 d, I_g = 0.1) is prepared once
// (loose protocol, then 0.5 of shear strain) and cached as a checkpoint; a packing of
// k x k times as many grains is that sheared state tiled k times along x and k times along y
// between walls k L long, with the wall velocity scaled by k so that I_g stays 0.1, and the
// velocity profile scaled with it. The seams between stacked copies relax within a few
// hundred steps (warm_up); what is measured is a dense, sheared, frictional packing of the
// standard scene's material at the standard time step.
#pragma once

#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <numbers>
#include <sstream>
#include <stdexcept>
#include <string>

#include "shearcell/core/plane_shear.h"
#include "shearcell/core/simulation.h"
#include "shearcell/proto/scene.h"

namespace shearcell::bench {

inline SimulationDef standard_def(const std::string& scene_path) {
  return proto::load_scene_file(scene_path).simulation;
}

/// The standard scene, prepared and sheared to a strain of 0.5: from `cache` when it holds
/// it (a checkpoint written by an earlier run of this function), else made and cached. With
/// k > 1 the scene itself at 1000 k^2 grains in a cell k L long (the tiled packing's size and
/// aspect), prepared from its own random deposit: a packing without seams, for comparing
/// against the tiled one; sheared to `strain` instead of 0.5 when asked.
inline std::unique_ptr<Simulation> prepared_standard(const std::string& scene_path,
                                                     const std::filesystem::path& cache,
                                                     int k = 1, double strain = 0.5) {
  std::string name = "standard-sheared";
  if (k != 1) name += "-k" + std::to_string(k);
  if (strain != 0.5) name += "-strain" + std::to_string(strain);
  const std::filesystem::path file = cache / (name + ".ckpt");
  if (std::ifstream in(file, std::ios::binary); in) {
    try {
      return Simulation::load(in);
    } catch (const std::exception&) {
      // A checkpoint of another format version: made again below.
    }
  }
  SimulationDef def = standard_def(scene_path);
  def.grains.count *= k * k;
  def.cell.length *= k;
  auto sim = std::make_unique<Simulation>(def);
  while (sim->phase() != Phase::shear || sim->shear_strain() < strain) sim->step();
  std::filesystem::create_directories(cache);
  std::ofstream out(file, std::ios::binary);
  sim->save(out);
  return sim;
}

/// `base` tiled k x k (see above); `threads` and `integrator` for the new simulation.
inline std::unique_ptr<Simulation> tiled(const Simulation& base, const SimulationDef& def, int k,
                                         IntegratorKind integrator, int threads) {
  const GrainState& g = base.grains();
  const double length = base.length(), height = base.walls().height;
  const double velocity = base.walls().velocity;
  SystemSetup setup;
  setup.material = def.material;
  setup.numerics = def.numerics;
  setup.numerics.integrator = integrator;
  setup.numerics.threads = threads;
  setup.length = k * length;
  setup.reference_pressure = def.control.pressure;
  setup.areal_density = 4.0 / (std::numbers::pi * mean_squared_diameter(def.grains.polydispersity));
  setup.pressure = base.setpoints().pressure;
  setup.wall_velocity = k * velocity;
  setup.top_wall_height = k * height;
  setup.pressure_control = true;
  for (int a = 0; a < k; ++a) {
    for (std::size_t i = g.bottom_begin; i < g.top_begin; ++i)
      setup.bottom_wall.push_back({g.x[i] + a * length, 2 * g.radius[i]});
    for (std::size_t i = g.top_begin; i < g.size(); ++i)
      setup.top_wall.push_back({g.x[i] + a * length, 2 * g.radius[i]});
    for (int b = 0; b < k; ++b) {
      for (std::size_t i = 0; i < g.flowing; ++i) {
        GrainSpec s;
        s.x = g.x[i] + a * length;
        s.y = g.y[i] + b * height;
        // The fluctuation about the mean profile, on the new profile V' y' / H'.
        s.vx = g.vx[i] - velocity * g.y[i] / height + (k * velocity) * s.y / (k * height);
        s.vy = g.vy[i];
        s.omega = g.omega[i];
        s.diameter = 2 * g.radius[i];
        setup.grains.push_back(s);
      }
    }
  }
  return std::make_unique<Simulation>(setup);
}

/// The packing a bench times, of n = 1000 k^2 grains: "tiled" (the prepared standard scene
/// tiled k x k) or "prepared" (the scene prepared at that size and sheared to `strain`, a
/// 1 x 1 tiling of itself), stepped with `integrator` on `threads`. Both come from the cache.
inline std::unique_ptr<Simulation> timed_packing(const std::string& packing,
                                                 const std::string& scene_path,
                                                 const std::filesystem::path& cache, int k,
                                                 double strain, IntegratorKind integrator,
                                                 int threads) {
  const SimulationDef def = standard_def(scene_path);
  if (packing == "tiled")
    return tiled(*prepared_standard(scene_path, cache), def, k, integrator, threads);
  return tiled(*prepared_standard(scene_path, cache, k, strain), def, 1, integrator, threads);
}

}  // namespace shearcell::bench
