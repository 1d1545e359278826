// The stages of one step, timed one by one (Google Benchmark) on the standard scene's sheared
// packing at n = 1000 and 16000 grains (bench/tiled_packing.h): neighbour-list build and its
// displacement check, contact forces (frictional, frictionless, threaded), the integrator's
// predictor and corrector, the pressure control and the wall sums, and one observables
// record. Items are particles, so items_per_second compares with bench_scene's throughput.
//
//   build/bench/bench_stages [--benchmark_filter=Forces] [--benchmark_repetitions=5]
#include <benchmark/benchmark.h>

#include <map>
#include <memory>
#include <sstream>

#include "shearcell/core/observables.h"
#include "tiled_packing.h"

namespace shearcell {

/// The private stages of Simulation (a friend of it).
struct StageAccess {
  static void predict(Simulation& s) { s.predict(); }
  static void correct(Simulation& s) { s.correct(); }
  static void forces(Simulation& s) { s.compute_forces(); }
  static void pressure(Simulation& s) { s.control_pressure(); }
  static void rebuild(Simulation& s) {
    s.pairs_.build(s.grains_, s.length_, s.numerics_.skin, s.walls_.offset, s.walls_.height);
  }
  static bool check(Simulation& s) {
    return s.pairs_.needs_rebuild(s.grains_, s.length_, s.walls_.offset);
  }
  static void friction(Simulation& s, bool on) { s.friction_enabled_ = on; }
};

namespace {

/// A fresh copy of the sheared packing of size k (made once, then loaded from its
/// checkpoint): a stage timed alone (a predictor without its corrector) spoils the state,
/// so no benchmark inherits another's.
std::unique_ptr<Simulation> packing(int k, int threads = 1) {
  static std::map<int, std::string> made;
  std::string& bytes = made[k];
  if (bytes.empty()) {
    const std::string scene = std::string(SHEARCELL_EXAMPLES_DIR) + "/standard.json";
    static const auto base = bench::prepared_standard(scene, "build/bench-cache");
    auto sim = bench::tiled(*base, bench::standard_def(scene), k, IntegratorKind::gear3, 1);
    sim->advance(500);
    std::ostringstream out;
    sim->save(out);
    bytes = out.str();
  }
  std::istringstream in(bytes);
  auto sim = Simulation::load(in);
  sim->set_threads(threads);
  return sim;
}

void per_particle(benchmark::State& state, const Simulation& sim) {
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(sim.grains().flowing));
  state.counters["pairs"] = static_cast<double>(sim.pairs().size());
}

void NeighbourBuild(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)));
  Simulation& sim = *owned;
  for (auto _ : state) StageAccess::rebuild(sim);
  per_particle(state, sim);
}
BENCHMARK(NeighbourBuild)->Arg(1)->Arg(4);

void NeighbourCheck(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)));
  Simulation& sim = *owned;
  for (auto _ : state) benchmark::DoNotOptimize(StageAccess::check(sim));
  per_particle(state, sim);
}
BENCHMARK(NeighbourCheck)->Arg(1)->Arg(4);

void Forces(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)), static_cast<int>(state.range(2)));
  Simulation& sim = *owned;
  StageAccess::friction(sim, state.range(1) != 0);
  for (auto _ : state) StageAccess::forces(sim);
  StageAccess::friction(sim, true);
  per_particle(state, sim);
  state.SetLabel(std::string(state.range(1) ? "mu=0.4" : "mu=0") +
                 " threads=" + std::to_string(state.range(2)));
}
BENCHMARK(Forces)->Args({1, 1, 1})->Args({1, 0, 1})->Args({4, 1, 1})->Args({4, 0, 1})->Args({4, 1,
                                                                                             2});

void Predict(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)));
  Simulation& sim = *owned;
  for (auto _ : state) StageAccess::predict(sim);
  per_particle(state, sim);
}
BENCHMARK(Predict)->Arg(1)->Arg(4);

void Correct(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)));
  Simulation& sim = *owned;
  for (auto _ : state) StageAccess::correct(sim);
  per_particle(state, sim);
}
BENCHMARK(Correct)->Arg(1)->Arg(4);

void PressureControl(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)));
  Simulation& sim = *owned;
  for (auto _ : state) StageAccess::pressure(sim);
  per_particle(state, sim);
}
BENCHMARK(PressureControl)->Arg(1)->Arg(4);

void ObservablesRecord(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)));
  Simulation& sim = *owned;
  ObservablesRecorder recorder{ObservablesDef{}};
  for (auto _ : state) benchmark::DoNotOptimize(recorder.record(sim));
  per_particle(state, sim);
}
BENCHMARK(ObservablesRecord)->Arg(1)->Arg(4);

void WholeStep(benchmark::State& state) {
  const auto owned = packing(static_cast<int>(state.range(0)), static_cast<int>(state.range(1)));
  Simulation& sim = *owned;
  for (auto _ : state) sim.step();
  per_particle(state, sim);
}
BENCHMARK(WholeStep)->Args({1, 1})->Args({4, 1})->Args({4, 2});

}  // namespace
}  // namespace shearcell

BENCHMARK_MAIN();
