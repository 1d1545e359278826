// What the observables cost against the time step they sample: one step of the standard
// scene (1000 grains, sheared at I_g = 0.1) and one record() with each set of diagnostics.
// A run records once per 0.05 of strain, about 1400 steps at I_g = 0.1 and 7000 at 0.02, so
// the overhead per step is record / (steps between samples).
//   build/bench/bench_observables [--benchmark_repetitions=5]
#include <benchmark/benchmark.h>

#include "shearcell/core/observables.h"
#include "shearcell/core/simulation.h"

namespace shearcell {
namespace {

Simulation& sheared() {
  static Simulation* sim = [] {
    SimulationDef def;
    def.control.inertial_number = 0.1;
    auto* s = new Simulation(def);
    while (s->phase() != Phase::shear || s->shear_strain() < 0.5) s->step();
    return s;
  }();
  return *sim;
}

void Step(benchmark::State& state) {
  Simulation& sim = sheared();
  for (auto _ : state) sim.step();
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(sim.grains().flowing));
}
BENCHMARK(Step);

void Record(benchmark::State& state) {
  Simulation& sim = sheared();
  ObservablesDef def;
  def.profiles = state.range(0) != 0;
  def.network = state.range(1) != 0;
  ObservablesRecorder recorder(def);
  for (auto _ : state) benchmark::DoNotOptimize(recorder.record(sim));
  state.SetLabel(std::string(def.profiles ? "profiles" : "") + (def.network ? "+network" : ""));
}
BENCHMARK(Record)->Args({0, 0})->Args({1, 0})->Args({0, 1})->Args({1, 1});

void Derive(benchmark::State& state) {
  Simulation& sim = sheared();
  ObservablesRecorder recorder{ObservablesDef{}};
  for (int k = 0; k < 200; ++k) recorder.record(sim);
  for (auto _ : state) benchmark::DoNotOptimize(recorder.derive(0.0));
}
BENCHMARK(Derive);

}  // namespace
}  // namespace shearcell

BENCHMARK_MAIN();
