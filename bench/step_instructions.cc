// The step of the standard scene's sheared packing under valgrind's callgrind, counted only
// over the stepped loop: instructions, data references and cache misses per particle-step,
// numbers that do not move with the machine's load (bench/instructions.sh runs it and
// prints the table of docs/performance.md, "Instructions per particle-step").
//
//   valgrind --tool=callgrind --collect-atstart=no --cache-sim=yes
//       build-instructions/bench/step_instructions [--grains 1000] [--steps 2500]
//       [--integrator gear3] [--diagnostics off] [--packing tiled] [--prepared-strain 0.5]
//
// The packing is bench/tiled_packing.h's (the cached prepared standard scene, tiled k x k,
// or with --packing prepared the scene prepared at n grains),
// warmed up by 500 steps outside the count. The steps are deterministic, so two runs of one
// binary count the same; a change of the code changes the count by what it costs. The
// window of 2500 steps at n = 1000 holds about two neighbour-list builds (one per 1250 steps
// in this scene), which are part of the cost.
#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <string>

#if __has_include(<valgrind/callgrind.h>)
#include <valgrind/callgrind.h>
#else  // without valgrind's headers: counts nothing, runs the same steps
#define CALLGRIND_TOGGLE_COLLECT
#define RUNNING_ON_VALGRIND 0
#endif

#include "shearcell/core/observables.h"
#include "tiled_packing.h"

int main(int argc, char** argv) {
  using namespace shearcell;
  CLI::App app{"The standard scene's step, counted by callgrind"};
  int grains = 1000;
  long steps = 2500;
  std::string integrator = "gear3", diagnostics = "off";
  std::string scene = std::string(SHEARCELL_EXAMPLES_DIR) + "/standard.json";
  std::string cache = "build/bench-cache";
  app.add_option("--grains", grains, "1000 k^2");
  app.add_option("--steps", steps, "Steps counted")->check(CLI::Range(1L, 100000000L));
  app.add_option("--integrator", integrator)->check(CLI::IsMember({"gear3", "velocity_verlet"}));
  app.add_option("--diagnostics", diagnostics, "off, or on: profiles and network every 0.05 strain")
      ->check(CLI::IsMember({"off", "on"}));
  app.add_option("--scene", scene, "The scene whose sheared state is tiled");
  std::string packing = "tiled";
  double prepared_strain = 0.5;
  app.add_option("--packing", packing,
                 "tiled (the 1000-grain packing k x k) or prepared (the scene at n grains, "
                 "prepared from its own deposit; bench/tiled_packing.h)")
      ->check(CLI::IsMember({"tiled", "prepared"}));
  app.add_option("--prepared-strain", prepared_strain,
                 "Shear strain the prepared packing is sheared to first")
      ->check(CLI::PositiveNumber);
  app.add_option("--cache", cache, "Where the prepared scene is kept between invocations");
  CLI11_PARSE(app, argc, argv);
  const int k = static_cast<int>(std::lround(std::sqrt(grains / 1000.0)));
  if (k < 1 || 1000 * k * k != grains) {
    std::fprintf(stderr, "--grains: %d is not 1000 k^2\n", grains);
    return 2;
  }
  const IntegratorKind kind =
      integrator == "gear3" ? IntegratorKind::gear3 : IntegratorKind::velocity_verlet;
  auto sim = bench::timed_packing(packing, scene, cache, k, prepared_strain, kind, 1);
  sim->advance(500);
  ObservablesRecorder recorder(ObservablesDef{});
  const double rate = sim->walls().velocity / sim->walls().height;
  const auto sample_steps =
      static_cast<long>(std::max(1.0, 0.05 / (rate * sim->time_step())));
  const bool record = diagnostics == "on";

  CALLGRIND_TOGGLE_COLLECT;
  for (long s = 1; s <= steps; ++s) {
    sim->step();
    if (record && s % sample_steps == 0) recorder.record(*sim);
  }
  CALLGRIND_TOGGLE_COLLECT;

  std::printf("{\"grains\": %zu, \"packing\": \"%s\", \"steps\": %ld, \"integrator\": \"%s\", "
              "\"diagnostics\": %s, \"pairs\": %zu, \"under_valgrind\": %s}\n",
              sim->grains().flowing, packing.c_str(), steps, integrator.c_str(),
              record ? "true" : "false", sim->pairs().size(),
              RUNNING_ON_VALGRIND ? "true" : "false");
  return 0;
}
