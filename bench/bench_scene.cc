// Whole-scene throughput: particle-steps per second of the standard scene's sheared packing
// at n = 1000 k^2 grains (bench/tiled_packing.h: the 1000-grain packing tiled k x k, or,
// with --packings prepared, the scene prepared at that size), for each integrator, with and
// without the optional diagnostics (profiles and contact network recorded every 0.05 of
// strain, as a run does), on 1 or more threads. The cost per particle-step against n shows
// what the memory hierarchy costs; threads on the same n give the scaling. Printed beside
// the rate: neighbour builds per 1000 steps and the median distance in memory between a
// pair's two grains (docs/performance.md, "On packings prepared at their size").
//
//   build/bench/bench_scene [--grains 1000,4000,16000,64000] [--threads 1,2]
//       [--integrators gear3,velocity_verlet] [--diagnostics off,on] [--seconds 2]
//       [--repeats 3] [--packings tiled,prepared] [--prepared-strain 0.5] [--json FILE]
//
// Each configuration: a warm-up of 500 steps (the tiling's seams relax, the caches fill),
// then `repeats` timed runs of about `seconds` each, the packings' runs taken in turn; the
// median is printed. On a shared machine compare within one invocation, never across
// invocations.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "shearcell/core/observables.h"
#include "tiled_packing.h"

namespace {

using namespace shearcell;
using Clock = std::chrono::steady_clock;

/// The median distance in memory, in grains, between the two grains of a listed pair: how
/// far the force loop reaches from grain i for grain j's data (a packing numbered in space
/// keeps it small).
double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

double median_pair_span(const Simulation& sim) {
  const NeighborList& pairs = sim.pairs();
  std::vector<double> span(pairs.size());
  for (std::size_t p = 0; p < pairs.size(); ++p)
    span[p] = static_cast<double>(pairs.second[p] - pairs.first[p]);
  return median(std::move(span));
}

/// Particle-steps per second of `sim` over about `seconds`, recording diagnostics every
/// `sample_steps` steps when `recorder` is given.
double throughput(Simulation& sim, double seconds, ObservablesRecorder* recorder,
                  std::uint64_t sample_steps) {
  const auto start = Clock::now();
  std::uint64_t steps = 0;
  double elapsed = 0;
  while (elapsed < seconds) {
    for (int s = 0; s < 100; ++s) {
      sim.step();
      if (recorder && ++steps % sample_steps == 0) recorder->record(sim);
    }
    if (!recorder) steps += 100;
    elapsed = std::chrono::duration<double>(Clock::now() - start).count();
  }
  return static_cast<double>(steps) * static_cast<double>(sim.grains().flowing) / elapsed;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Whole-scene throughput of the standard scene's packing"};
  std::vector<int> grains = {1000, 4000, 16000, 64000}, threads = {1};
  std::vector<std::string> integrators = {"gear3", "velocity_verlet"}, diagnostics = {"off", "on"};
  std::vector<std::string> packings = {"tiled"};
  double seconds = 2;
  int repeats = 3;
  std::string json_path, scene = std::string(SHEARCELL_EXAMPLES_DIR) + "/standard.json";
  std::string cache = "build/bench-cache";
  app.add_option("--grains", grains, "Sizes, each 1000 k^2")->delimiter(',');
  app.add_option("--threads", threads, "Thread counts")->delimiter(',');
  app.add_option("--integrators", integrators)->delimiter(',');
  app.add_option("--diagnostics", diagnostics, "off, on")->delimiter(',');
  app.add_option("--seconds", seconds, "Length of one timed run");
  app.add_option("--repeats", repeats, "Timed runs per configuration (the median is kept)");
  app.add_option("--json", json_path, "Also write the results here");
  app.add_option("--scene", scene, "The scene whose sheared state is tiled");
  app.add_option("--packings", packings,
                 "tiled (the 1000-grain packing k x k), prepared (the scene at n grains, "
                 "prepared and sheared to --prepared-strain, cached)")
      ->delimiter(',')
      ->check(CLI::IsMember({"tiled", "prepared"}));
  double prepared_strain = 0.5;
  app.add_option("--prepared-strain", prepared_strain,
                 "Shear strain the prepared packings are sheared to before they are timed")
      ->check(CLI::PositiveNumber);
  app.add_option("--cache", cache, "Where the prepared scene is kept between invocations");
  CLI11_PARSE(app, argc, argv);

  nlohmann::json results = nlohmann::json::array();
  std::printf("%7s %-8s %-16s %-5s %7s %14s %12s %8s %8s %s\n", "grains", "packing",
              "integrator", "diag", "threads", "particle-st/s", "ns/part-st", "builds/k", "span",
              "runs");
  for (const int n : grains) {
    const int k = static_cast<int>(std::lround(std::sqrt(n / 1000.0)));
    if (k < 1 || 1000 * k * k != n) {
      std::fprintf(stderr, "--grains: %d is not 1000 k^2\n", n);
      return 2;
    }
    for (const std::string& name : integrators) {
      const IntegratorKind kind =
          name == "gear3" ? IntegratorKind::gear3 : IntegratorKind::velocity_verlet;
      for (const std::string& diag : diagnostics) {
        for (const int t : threads) {
          // One simulation per packing, timed in turn: their runs are interleaved.
          std::vector<std::unique_ptr<Simulation>> sims;
          std::vector<std::uint64_t> sample_steps;
          for (const std::string& packing : packings) {
            sims.push_back(
                bench::timed_packing(packing, scene, cache, k, prepared_strain, kind, t));
            sims.back()->advance(500);
            const Simulation& sim = *sims.back();
            const double rate = sim.walls().velocity / sim.walls().height;  // shear rate
            sample_steps.push_back(
                static_cast<std::uint64_t>(std::max(1.0, 0.05 / (rate * sim.time_step()))));
          }
          std::vector<ObservablesRecorder> recorders(sims.size(),
                                                     ObservablesRecorder(ObservablesDef{}));
          std::vector<std::vector<double>> rates(sims.size());
          std::vector<std::uint64_t> first_step, first_build;
          for (const auto& sim : sims)
            first_step.push_back(sim->step_index()), first_build.push_back(sim->pairs().builds);
          for (int r = 0; r < repeats; ++r)
            for (std::size_t q = 0; q < sims.size(); ++q)
              rates[q].push_back(throughput(*sims[q], seconds,
                                            diag == "on" ? &recorders[q] : nullptr,
                                            sample_steps[q]));
          for (std::size_t q = 0; q < sims.size(); ++q) {
            const Simulation& sim = *sims[q];
            const double m = median(rates[q]);
            std::string runs;
            for (double x : rates[q])
              runs += (runs.empty() ? "" : " ") + std::to_string(x / 1e6).substr(0, 5);
            // Neighbour builds per 1000 timed steps: a packing whose flow is far from the mean
            // shear (the neighbour check's reference) rebuilds more often.
            const double builds_per_1000_steps =
                1000.0 * static_cast<double>(sim.pairs().builds - first_build[q]) /
                static_cast<double>(sim.step_index() - first_step[q]);
            const double span = median_pair_span(sim);
            std::printf("%7zu %-8s %-16s %-5s %7d %14.4g %12.2f %8.2f %8.0f %s (M/s)\n",
                        sim.grains().flowing, packings[q].c_str(), name.c_str(), diag.c_str(), t,
                        m, 1e9 / m, builds_per_1000_steps, span, runs.c_str());
            std::fflush(stdout);
            results.push_back({{"grains", sim.grains().flowing},
                               {"packing", packings[q]},
                               {"integrator", name},
                               {"diagnostics", diag == "on"},
                               {"threads", t},
                               {"particle_steps_per_second", m},
                               {"runs", rates[q]},
                               {"pairs", sim.pairs().size()},
                               {"builds_per_1000_steps", builds_per_1000_steps},
                               {"median_pair_span", span},
                               {"contacts", sim.contact_count()}});
          }
        }
      }
    }
  }
  if (!json_path.empty()) std::ofstream(json_path) << results.dump(2) << "\n";
  return 0;
}
