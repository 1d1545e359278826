#include "simulate.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <ctime>
#include <optional>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <vector>

#include "output_writers.h"
#include "shearcell/core/checkpoint.h"
#include "shearcell/core/observables.h"
#include "shearcell/core/steady_state.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/scene.h"

namespace shearcell::client {

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

class Progress {
 public:
  explicit Progress(bool quiet) : quiet_(quiet), tty_(::isatty(STDERR_FILENO) != 0) {}
  void update(const Simulation& sim, double target_strain, double elapsed, const char* verdict) {
    if (quiet_ || elapsed - last_ < 1.0) return;
    last_ = elapsed;
    char line[256];
    if (sim.phase() == Phase::compression) {
      std::snprintf(line, sizeof line, "preparing: t = %.1f  H = %.2f d  P_w = %.3f  nu = %.3f",
                    sim.time(), sim.walls().height, sim.wall_pressure(), sim.solid_fraction());
    } else {
      const double strain = sim.shear_strain();
      if (strain > 0 && shear_started_at_ < 0) shear_started_at_ = elapsed;
      const double rate = strain / std::max(1e-9, elapsed - std::max(0.0, shear_started_at_));
      const double eta = rate > 0 ? (target_strain - strain) / rate : 0;
      std::snprintf(line, sizeof line,
                    "shearing: strain %.2f / %.2f (%3.0f%%)  H = %.2f d  nu = %.3f  %s  ETA %.0f s",
                    strain, target_strain, 100 * strain / target_strain, sim.walls().height,
                    sim.solid_fraction(), verdict, eta);
    }
    std::fprintf(stderr, tty_ ? "\r%-90s" : "%s\n", line);
  }
  void finish() {
    if (!quiet_ && tty_) std::fprintf(stderr, "\n");
  }

 private:
  bool quiet_, tty_;
  double last_ = -1e9, shear_started_at_ = -1;
};

std::string read_file(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

const char* verdict_name(SteadyVerdict v) {
  switch (v) {
    case SteadyVerdict::steady: return "steady";
    case SteadyVerdict::transient: return "transient";
    default: return "unknown";
  }
}

// The monitor watches H, mu* and nu of the central layer and E_c (Sec. IV.A: "constant
// time-averaged quantities of the flowing layer, like kinetic energy and solid fraction").
SteadyStateConfig monitor_config(const proto::SteadyStateDef& def) {
  SteadyStateConfig c;
  for (const char* name : {"height", "friction", "solid_fraction", "kinetic_energy"})
    c.series.push_back({name, def.relative_tolerance});
  c.block_strain = def.block_strain;
  c.window_strain = def.window_strain;
  c.z = def.z;
  c.burn_in_strain = def.burn_in_strain;
  return c;
}

nlohmann::json steady_state_json(const SteadyStateMonitor& monitor, double strain) {
  nlohmann::json drift = nlohmann::json::object();
  const auto& tests = monitor.drift();
  for (std::size_t k = 0; k < tests.size(); ++k)
    drift[monitor.config().series[k].name] = {{"mean", tests[k].mean},
                                              {"trend", tests[k].trend},
                                              {"trend_threshold", tests[k].trend_threshold},
                                              {"shift", tests[k].shift},
                                              {"shift_threshold", tests[k].shift_threshold},
                                              {"stationary", tests[k].stationary}};
  const auto since = monitor.steady_since();
  return {{"verdict", verdict_name(monitor.verdict())},
          {"steady_since", since ? nlohmann::json(*since) : nlohmann::json()},
          {"steady_strain", since ? nlohmann::json(strain - *since) : nlohmann::json()},
          {"drifting", monitor.drifting_series()},
          {"drift", drift}};
}

// Runner state that a resumed run needs besides the simulation: the observables' sums, the
// monitor, and where the next sample falls. Stored after the simulation in checkpoint.bin,
// so one atomic rename keeps the three consistent.
constexpr char kRunnerMagic[8] = {'S', 'C', 'R', 'U', 'N', 'N', 'E', 'R'};

}  // namespace

int run_simulate(const SimulateOptions& options) {
  proto::Scene scene;
  try {
    scene = proto::load_scene_file(options.scene_path);
  } catch (const proto::SceneError& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 2;
  }
  const fs::path out(options.out_dir);
  const fs::path checkpoint_path = out / "checkpoint.bin";
  const fs::path series_path = out / "timeseries.csv";
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) {
    std::fprintf(stderr, "error: cannot create output directory %s: %s\n", out.c_str(),
                 ec.message().c_str());
    return 4;
  }

  std::unique_ptr<Simulation> sim;
  std::string series;
  ObservablesRecorder recorder(scene.observables);
  SteadyStateMonitor monitor(monitor_config(scene.steady_state));
  std::optional<double> resumed_next_sample;
  try {
    if (options.resume) {
      std::ifstream in(checkpoint_path, std::ios::binary);
      if (!in) {
        std::fprintf(stderr, "error: --resume: no checkpoint at %s\n", checkpoint_path.c_str());
        return 2;
      }
      sim = Simulation::load(in);
      char magic[8];
      if (in.read(magic, sizeof magic) && std::equal(magic, magic + 8, kRunnerMagic)) {
        double next = 0;
        in.read(reinterpret_cast<char*>(&next), sizeof next);
        resumed_next_sample = next;
        recorder = ObservablesRecorder::load(in);
        monitor = SteadyStateMonitor::load(in);
      }
      series = read_file(series_path);
    } else {
      sim = std::make_unique<Simulation>(scene.simulation);
    }
  } catch (const CheckpointError& e) {
    std::fprintf(stderr, "error: %s: %s\n", checkpoint_path.c_str(), e.what());
    return 4;
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "error: scene %s cannot be built: %s\n", options.scene_path.c_str(),
                 e.what());
    return 2;
  }
  if (series.empty()) series = time_series_header();

  const proto::RunDef& run = scene.run;
  const auto start = Clock::now();
  const std::uint64_t first_step = sim->step_index();
  Progress progress(options.quiet);
  double next_time_sample = sim->time();
  double next_strain_sample = resumed_next_sample.value_or(sim->shear_strain());
  double last_checkpoint = 0;
  std::string failure;
  bool budget_exhausted = false, reached_steady_strain = false;
  const double start_cpu = static_cast<double>(std::clock()) / CLOCKS_PER_SEC;
  if (!resumed_next_sample) monitor.reset(0.0);  // block grid of the recorder's, from strain 0

  auto save_checkpoint = [&] {
    std::ostringstream bytes;
    sim->save(bytes);
    bytes.write(kRunnerMagic, sizeof kRunnerMagic);
    bytes.write(reinterpret_cast<const char*>(&next_strain_sample), sizeof next_strain_sample);
    recorder.save(bytes);
    monitor.save(bytes);
    write_file_atomically(checkpoint_path, bytes.str());
    write_file_atomically(series_path, series);
  };

  try {
    while (sim->phase() == Phase::compression || sim->shear_strain() < run.shear_strain) {
      sim->step();
      const bool shearing = sim->phase() == Phase::shear;
      if (!shearing && sim->time() >= next_time_sample) {
        series += time_series_row(take_sample(*sim));
        const double inertial_time = 1.0 / std::sqrt(sim->setpoints().pressure);  // m = 1
        next_time_sample = sim->time() + run.sample_every_time * inertial_time;
      } else if (shearing && sim->shear_strain() >= next_strain_sample) {
        Sample s = take_sample(*sim);
        const InstantObservables now = recorder.record(*sim);
        const double values[] = {now.height, now.friction, now.solid_fraction, now.kinetic_energy};
        monitor.add(now.strain, values);
        if (scene.observables.profiles)
          s.bulk_solid_fraction = now.solid_fraction, s.bulk_friction = now.friction;
        if (scene.observables.network) s.coordination = now.coordination;
        s.steady = verdict_name(monitor.verdict());
        series += time_series_row(s);
        // Sample times stay on the grid k * interval, so samples are evenly spread.
        next_strain_sample += run.sample_every_strain *
                              std::max(1.0, std::ceil((sim->shear_strain() - next_strain_sample) /
                                                      run.sample_every_strain));
        const auto since = monitor.steady_since();
        if (run.steady_strain > 0 && since && sim->shear_strain() - *since >= run.steady_strain) {
          reached_steady_strain = true;
          break;
        }
      }
      if ((sim->step_index() & 1023) == 0) {
        const double elapsed = seconds_since(start);
        progress.update(*sim, run.shear_strain, elapsed, verdict_name(monitor.verdict()));
        if (elapsed - last_checkpoint > 60) {  // a long run survives a crash of the machine
          save_checkpoint();
          last_checkpoint = elapsed;
        }
        if (run.max_wall_seconds > 0 && elapsed > run.max_wall_seconds) {
          budget_exhausted = true;
          break;
        }
      }
    }
  } catch (const SimulationError& e) {
    failure = e.what();
  }
  progress.finish();
  const double wall_seconds = seconds_since(start);
  const std::uint64_t steps = sim->step_index() - first_step;

  // Only the steady part is averaged. A run that never became steady is averaged over its
  // last window (the monitor's best guess), and says so.
  const double strain = sim->shear_strain();
  const auto since = monitor.steady_since();
  const double average_from = since ? *since : std::max(0.0, strain - scene.steady_state.window_strain);
  const Observables observed = recorder.derive(average_from);
  nlohmann::json observables = proto::observables_to_json(observed);
  observables["averaged_over"] = since ? "steady" : "last_window";
  const std::size_t grains = sim->grains().flowing;
  const char* status = !failure.empty() ? "failed" : budget_exhausted ? "stopped" : "completed";
  const char* stop_reason = !failure.empty()        ? "failed"
                            : budget_exhausted      ? "max_wall_seconds"
                            : reached_steady_strain ? "steady_strain"
                                                    : "shear_strain";
  nlohmann::json summary = {
      {"schema", "shearcell/summary/v2"},
      {"status", status},
      {"stop_reason", stop_reason},
      {"scene", proto::scene_to_json(scene)},
      {"steps", sim->step_index()},
      {"time", sim->time()},
      {"time_step", sim->time_step()},
      {"collision_time", sim->collision_time()},
      {"shear_strain", sim->shear_strain()},
      {"wall_seconds", wall_seconds},
      {"cpu_seconds", static_cast<double>(std::clock()) / CLOCKS_PER_SEC - start_cpu},
      {"particle_steps_per_second",
       wall_seconds > 0 ? static_cast<double>(steps) * static_cast<double>(grains) / wall_seconds : 0.0},
      {"preparation",
       {{"converged", sim->preparation().converged},
        {"shear_start_time", sim->preparation().shear_start_time}}},
      {"final",
       {{"height", sim->walls().height},
        {"solid_fraction", sim->solid_fraction()},
        {"wall_pressure", sim->wall_pressure()},
        {"wall_shear_stress", sim->wall_shear_stress()},
        {"wall_velocity", sim->walls().velocity},
        {"contacts", sim->contact_count()}}},
      {"steady_state", steady_state_json(monitor, strain)},
      {"observables", observables},
  };
  if (!failure.empty()) summary["error"] = failure;

  try {
    // A failed run keeps its last good checkpoint; its series and summary still land.
    if (failure.empty())
      save_checkpoint();
    else
      write_file_atomically(series_path, series);
    write_json(out / "summary.json", summary);
    if (observed.has_bulk) write_file_atomically(out / "profiles.csv", proto::profiles_csv(observed));
    if (observed.has_network) write_file_atomically(out / "angular.csv", proto::angular_csv(observed));
    write_file_atomically(out / "snapshot.vtk", vtk_snapshot(*sim));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 4;
  }

  if (!failure.empty()) {
    std::fprintf(stderr, "error: %s\n", failure.c_str());
    return 3;
  }
  std::printf("%s: %s after %llu steps, shear strain %.3f, %.1f s (%.3g particle-steps/s)\n",
              scene.name.c_str(), status, static_cast<unsigned long long>(sim->step_index()),
              sim->shear_strain(), wall_seconds, summary["particle_steps_per_second"].get<double>());
  std::printf("  steady state: %s%s\n", verdict_name(monitor.verdict()),
              since ? (" since strain " + std::to_string(*since)).c_str() : "");
  if (observed.samples > 0) {
    std::printf("  over strain %.2f-%.2f (%llu samples): H = %.3f d, P_w = %.4f, mu*_w = %.4f\n",
                observed.from_strain, observed.to_strain,
                static_cast<unsigned long long>(observed.samples), observed.height.value,
                observed.wall_pressure.value, observed.wall_friction.value);
    if (observed.has_bulk)
      std::printf("  bulk: I = %.4f +- %.4f, mu* = %.4f +- %.4f, nu = %.4f +- %.4f\n",
                  observed.inertial_number.value, observed.inertial_number.error,
                  observed.friction.value, observed.friction.error, observed.solid_fraction.value,
                  observed.solid_fraction.error);
    if (observed.has_network)
      std::printf("  network: Z = %.3f, M = %.3f, fabric mu* = %.4f\n", observed.coordination.value,
                  observed.mobilization.value, observed.fabric_friction.value);
  }
  std::printf("  wrote %s/{summary.json,timeseries.csv,profiles.csv,angular.csv,snapshot.vtk,"
              "checkpoint.bin}\n", out.c_str());
  return budget_exhausted ? 5 : 0;
}

}  // namespace shearcell::client
