#include "simulate.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include "output_writers.h"
#include "run_view.h"
#include "shearcell/core/checkpoint.h"
#include "shearcell/core/shear_run.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/run_outputs.h"
#include "shearcell/proto/scene.h"
#include "shearcell/proto/snapshot_vtk.h"

namespace shearcell::client {

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

double cpu_seconds() { return static_cast<double>(std::clock()) / CLOCKS_PER_SEC; }

class Progress {
 public:
  explicit Progress(bool quiet) : quiet_(quiet), tty_(::isatty(STDERR_FILENO) != 0) {}
  void update(const ShearRun& run, double target_strain, double elapsed) {
    if (quiet_ || elapsed - last_ < 1.0) return;
    last_ = elapsed;
    const Simulation& sim = run.simulation();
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
                    sim.solid_fraction(), proto::verdict_name(run.monitor().verdict()), eta);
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

// "0.3605 ± 0.0051", or "0.3605 ± ?" where the error cannot be estimated (run_view's form).
std::string bulk_text(const BulkValue& v) {
  return with_error(v.value, std::isfinite(v.error) ? std::optional(v.error) : std::nullopt);
}

void print_result(const proto::Scene& scene, const ShearRun& run, const char* status,
                  double wall_seconds, double rate, const fs::path& out) {
  const Simulation& sim = run.simulation();
  std::printf("%s: %s after %llu steps, shear strain %.3f, %.1f s (%.3g particle-steps/s)\n",
              scene.name.c_str(), status, static_cast<unsigned long long>(sim.step_index()),
              sim.shear_strain(), wall_seconds, rate);
  const auto since = run.monitor().steady_since();
  if (since) {
    std::printf("  steady state: steady since strain %.2f\n", *since);
  } else {
    std::string names;
    for (const std::string& n : run.monitor().drifting_series())
      names += (names.empty() ? "" : ", ") + n;
    std::printf("  steady state: %s%s%s\n", proto::verdict_name(run.monitor().verdict()),
                names.empty() ? "" : " (too few effective samples or shifting: ",
                names.empty() ? "" : (names + ")").c_str());
  }
  const Observables o = run.observables();
  if (o.samples > 0) {
    std::printf("  over strain %.2f-%.2f (%llu samples): H = %.3f d, P_w = %.4f, mu*_w = %.4f\n",
                o.from_strain, o.to_strain, static_cast<unsigned long long>(o.samples),
                o.height.value, o.wall_pressure.value, o.wall_friction.value);
    if (o.has_bulk) {
      std::printf("  bulk: I = %s, mu* = %s, nu = %s\n", bulk_text(o.inertial_number).c_str(),
                  bulk_text(o.friction).c_str(), bulk_text(o.solid_fraction).c_str());
      if (!std::isfinite(o.friction.error))
        std::printf("  errors: ? where the averaged part is too short to estimate them (mu*: "
                    "%.0f effective samples; an error needs 10 and about 50 correlation "
                    "times); shear longer or set run.target_error\n",
                    o.friction.effective_samples);
    }
    for (const Precision::Target& t : run.precision().targets)
      std::printf("  target error of %s: %s (wanted %.3g)%s\n", t.observable.c_str(),
                  std::isfinite(t.error) ? number_text(t.error, "%.2g").c_str()
                                         : "not yet estimable",
                  t.target, t.reached ? ", reached" : "");
    if (o.has_network)
      std::printf("  network: Z = %.3f, M = %.3f, fabric mu* = %.4f\n", o.coordination.value,
                  o.mobilization.value, o.fabric_friction.value);
  }
  std::printf(
      "  wrote %s/{summary.json,timeseries.csv,profiles.csv,angular.csv,snapshot.vtk,"
      "checkpoint.bin}\n",
      out.c_str());
}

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

  const ShearRunDef def = proto::shear_run_def(scene);
  std::unique_ptr<ShearRun> run;
  std::string series;
  try {
    if (options.resume) {
      std::ifstream in(checkpoint_path, std::ios::binary);
      if (!in) {
        std::fprintf(stderr, "error: --resume: no checkpoint at %s\n", checkpoint_path.c_str());
        return 2;
      }
      run = ShearRun::load(def, in);
      series = read_file(series_path);
    } else {
      run = std::make_unique<ShearRun>(def);
    }
  } catch (const CheckpointError& e) {
    std::fprintf(stderr, "error: %s: %s\n", checkpoint_path.c_str(), e.what());
    return 4;
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "error: scene %s cannot be built: %s\n", options.scene_path.c_str(),
                 e.what());
    return 2;
  }
  if (series.empty()) series = proto::time_series_header();

  const proto::RunDef& limits = scene.run;
  const auto start = Clock::now();
  const double start_cpu = cpu_seconds();
  const std::uint64_t first_step = run->simulation().step_index();
  Progress progress(options.quiet);
  double last_checkpoint = 0;
  std::string failure;
  bool budget_exhausted = false;
  StopReason stop = StopReason::none;

  auto save_checkpoint = [&] {
    std::ostringstream bytes;
    run->save(bytes);
    write_file_atomically(checkpoint_path, bytes.str());
    write_file_atomically(series_path, series);
  };

  try {
    while (stop == StopReason::none) {
      stop = run->advance(1024, [&](const RunSample& s) { series += proto::time_series_row(s); });
      const double elapsed = seconds_since(start);
      progress.update(*run, limits.shear_strain, elapsed);
      if (elapsed - last_checkpoint > 60) {  // a long run survives a crash of the machine
        save_checkpoint();
        last_checkpoint = elapsed;
      }
      if (stop == StopReason::none && limits.max_wall_seconds > 0 &&
          elapsed > limits.max_wall_seconds) {
        budget_exhausted = true;
        break;
      }
    }
  } catch (const SimulationError& e) {
    failure = e.what();
  }
  progress.finish();

  proto::RunOutcome outcome;
  outcome.wall_seconds = seconds_since(start);
  outcome.cpu_seconds = cpu_seconds() - start_cpu;
  const std::uint64_t steps = run->simulation().step_index() - first_step;
  const double grains = static_cast<double>(run->simulation().grains().flowing);
  outcome.particle_steps_per_second =
      outcome.wall_seconds > 0 ? static_cast<double>(steps) * grains / outcome.wall_seconds : 0.0;
  outcome.status = !failure.empty() ? "failed" : budget_exhausted ? "stopped" : "completed";
  outcome.stop_reason = !failure.empty()   ? "failed"
                        : budget_exhausted ? "max_wall_seconds"
                                           : proto::stop_reason_name(stop);
  outcome.error = failure;
  const nlohmann::json summary = proto::summary_json(scene, *run, outcome);
  const Observables observed = run->observables();

  try {
    // A failed run keeps its last good checkpoint; its series and summary still land.
    if (failure.empty())
      save_checkpoint();
    else
      write_file_atomically(series_path, series);
    write_json(out / "summary.json", summary);
    if (observed.has_bulk)
      write_file_atomically(out / "profiles.csv", proto::profiles_csv(observed));
    if (observed.has_network)
      write_file_atomically(out / "angular.csv", proto::angular_csv(observed));
    // A run stopped by the guard may hold non-finite grains: no snapshot of those.
    if (run->simulation().state_is_finite())
      write_file_atomically(out / "snapshot.vtk", proto::vtk_snapshot(run->simulation()));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 4;
  }

  if (!failure.empty()) {
    std::fprintf(stderr, "error: %s\n", failure.c_str());
    return 3;
  }
  print_result(scene, *run, outcome.status.c_str(), outcome.wall_seconds,
               outcome.particle_steps_per_second, out);
  return budget_exhausted ? 5 : 0;
}

}  // namespace shearcell::client
