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

/// One sheared packing per (k, threads), made once.
Simulation& packing(int k, int threads = 1) {
  static std::map<std::pair<int, int>, std::unique_ptr<Simulation>> made;
  auto& slot = made[{k, threads}];
  if (!slot) {
    const std::string scene = std::string(SHEARCELL_EXAMPLES_DIR) + "/standard.json";
    static const auto base = bench::prepared_standard(scene, "build/bench-cache");
    slot = bench::tiled(*base, bench::standard_def(scene), k, IntegratorKind::gear3, threads);
    slot->advance(500);
  }
  return *slot;
}

void per_particle(benchmark::State& state, const Simulation& sim) {
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(sim.grains().flowing));
  state.counters["pairs"] = static_cast<double>(sim.pairs().size());
}

void NeighbourBuild(benchmark::State& state) {
  Simulation& sim = packing(static_cast<int>(state.range(0)));
  for (auto _ : state) StageAccess::rebuild(sim);
  per_particle(state, sim);
}
BENCHMARK(NeighbourBuild)->Arg(1)->Arg(4);

void NeighbourCheck(benchmark::State& state) {
  Simulation& sim = packing(static_cast<int>(state.range(0)));
  for (auto _ : state) benchmark::DoNotOptimize(StageAccess::check(sim));
  per_particle(state, sim);
}
BENCHMARK(NeighbourCheck)->Arg(1)->Arg(4);

void Forces(benchmark::State& state) {
  Simulation& sim = packing(static_cast<int>(state.range(0)), static_cast<int>(state.range(2)));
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
  Simulation& sim = packing(static_cast<int>(state.range(0)));
  for (auto _ : state) StageAccess::predict(sim);
  per_particle(state, sim);
}
BENCHMARK(Predict)->Arg(1)->Arg(4);

void Correct(benchmark::State& state) {
  Simulation& sim = packing(static_cast<int>(state.range(0)));
  for (auto _ : state) StageAccess::correct(sim);
  per_particle(state, sim);
}
BENCHMARK(Correct)->Arg(1)->Arg(4);

void PressureControl(benchmark::State& state) {
  Simulation& sim = packing(static_cast<int>(state.range(0)));
  for (auto _ : state) StageAccess::pressure(sim);
  per_particle(state, sim);
}
BENCHMARK(PressureControl)->Arg(1)->Arg(4);

void ObservablesRecord(benchmark::State& state) {
  Simulation& sim = packing(static_cast<int>(state.range(0)));
  ObservablesRecorder recorder{ObservablesDef{}};
  for (auto _ : state) benchmark::DoNotOptimize(recorder.record(sim));
  per_particle(state, sim);
}
BENCHMARK(ObservablesRecord)->Arg(1)->Arg(4);

void WholeStep(benchmark::State& state) {
  Simulation& sim = packing(static_cast<int>(state.range(0)), static_cast<int>(state.range(1)));
  for (auto _ : state) sim.step();
  per_particle(state, sim);
}
BENCHMARK(WholeStep)->Args({1, 1})->Args({4, 1})->Args({4, 2});

}  // namespace
}  // namespace shearcell

BENCHMARK_MAIN();
