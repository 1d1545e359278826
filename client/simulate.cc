#include "cli_output.h"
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

#include "daemon_commands.h"
#include "interrupt.h"
#include "run_view.h"
#include "shearcell/core/checkpoint.h"
#include "shearcell/core/shear_run.h"
#include "shearcell/proto/run_outputs.h"
#include "shearcell/proto/scene.h"
#include "shearcell/session/run_session.h"

namespace shearcell::client {

namespace {

namespace fs = std::filesystem;

class Progress {
 public:
  explicit Progress(bool quiet) : quiet_(quiet), tty_(::isatty(STDERR_FILENO) != 0) {}
  /// The run ends at `target_strain` or, when `max_time` > 0, at that shear time, whichever
  /// comes first (a jammed wall under stress control shears no strain, its time goes on).
  void update(const ShearRun& run, double target_strain, double max_time, double elapsed) {
    if (quiet_ || elapsed - last_ < 1.0) return;
    last_ = elapsed;
    const Simulation& sim = run.simulation();
    char line[256];
    if (sim.phase() == Phase::compression) {
      std::snprintf(line, sizeof line, "preparing: t = %.1f  H = %.2f d  P_w = %.3f  nu = %.3f",
                    sim.time(), sim.walls().height, sim.wall_pressure(), sim.solid_fraction());
    } else {
      RunProgress progress;
      progress.strain = sim.shear_strain();
      if (target_strain > 0) progress.target_strain = target_strain;
      progress.time = run.shear_time();
      if (max_time > 0) progress.max_time = max_time;
      eta_.observe(progress, elapsed);
      std::string flow;
      if (sim.setpoints().stress_controlled())
        flow = std::string("  ") + flow_state_name(run.flow().state());
      std::snprintf(line, sizeof line,
                    "shearing: %s (%3.0f%%)  H = %.2f d  nu = %.3f  %s%s  ETA %s",
                    progress.text().c_str(), 100 * progress.fraction(), sim.walls().height,
                    sim.solid_fraction(), proto::verdict_name(run.monitor().verdict()),
                    flow.c_str(), duration_text(eta_.seconds_left(progress).value_or(-1)).c_str());
    }
    std::fprintf(stderr, tty_ ? "\r%-90s" : "%s\n", line);
  }
  void finish() {
    if (!quiet_ && tty_) std::fprintf(stderr, "\n");
  }

 private:
  bool quiet_, tty_;
  double last_ = -1e9;
  RunEta eta_;
};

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
  if (sim.setpoints().stress_controlled()) {
    // The wall's condition at the end, how long it sheared, and the thresholds of a protocol.
    const auto known = [](double v) { return std::isfinite(v) ? std::optional(v) : std::nullopt; };
    std::printf("  flow: %s (I_w %s), shear time %.0f", flow_state_name(run.flow().state()),
                number_text(known(run.flow().wall_inertial_number()), "%.3g").c_str(),
                run.shear_time());
    if (scene.run.max_time > 0) std::printf(" of %g", scene.run.max_time);
    std::printf("\n");
    if (run.protocol().kind != ProtocolKind::none) {
      const FlowThresholds t = run.thresholds();
      std::printf("  protocol: mu_start %s, mu_stop %s\n",
                  number_text(known(t.mu_start), "%.4g").c_str(),
                  number_text(known(t.mu_stop), "%.4g").c_str());
    }
  }
  std::printf(
      "  wrote %s/{summary.json,timeseries.csv,profiles.csv,angular.csv,snapshot.vtk,snapshot.vtu,"
      "checkpoint.bin,control.log}\n",
      out.c_str());
}

}  // namespace

int run_simulate(const SimulateOptions& options) {
  proto::Scene scene;
  try {
    scene = proto::parse_scene(load_scene_with_overrides(options.scene_path, options.overrides));
  } catch (const CommandError& e) {
    print_error(e.what(), e.exit_code());
    return e.exit_code();
  } catch (const proto::SceneError& e) {
    print_error(text_of("scene %s: %s", options.scene_path.c_str(), e.what()), 2);
    return 2;
  }
  const fs::path out(options.out_dir);
  std::unique_ptr<session::DirectorySink> sink;
  std::unique_ptr<session::RunSession> session;
  try {
    sink = std::make_unique<session::DirectorySink>(out);
    session::SessionOptions how;
    how.resume = options.resume;
    session = std::make_unique<session::RunSession>(scene, *sink, how);
  } catch (const session::SessionError& e) {
    print_error(text_of("--resume: %s in %s", e.what(), out.c_str()), 2);
    return 2;
  } catch (const session::SinkError& e) {
    print_error(e.what(), 4);
    return 4;
  } catch (const CheckpointError& e) {
    print_error(text_of("%s: %s", (out / "checkpoint.bin").c_str(), e.what()), 4);
    return 4;
  } catch (const std::invalid_argument& e) {
    print_error(text_of("scene %s cannot be built: %s", options.scene_path.c_str(),
                 e.what()), 2);
    return 2;
  }
  ShearRun& run = session->run();
  // A resumed run whose scene (or --set) now asks for other setpoints: they take effect here.
  const proto::Control wanted = proto::control_of(scene);
  if (!session->runs_with(wanted)) {
    std::vector<std::string> keys;  // the --set items that name a control key
    for (const std::string& item : options.overrides)
      if (item.rfind("control.", 0) == 0) keys.push_back(item);
    nlohmann::json source = {{"via", keys.empty() ? "scene" : "set"}};
    if (!keys.empty()) source["keys"] = keys;
    session->apply_control(wanted, session->generation() + 1, std::move(source),
                           /*restart=*/session->resumed());
  }

  // SIGINT/SIGTERM: the current slice ends, the outputs so far are written (status
  // "interrupted", resumable with --resume), exit 130.
  install_interrupt_handler();
  Progress progress(options.quiet);
  double last_checkpoint = 0;
  std::string failure;
  bool budget_exhausted = false, stopped_by_signal = false;
  StopReason stop = StopReason::none;
  try {
    while (stop == StopReason::none) {
      stop = session->advance(1024);
      const double elapsed = session->elapsed_seconds();
      progress.update(run, scene.run.shear_strain, scene.run.max_time, elapsed);
      if (stop != StopReason::none) break;
      if (interrupted()) {
        stopped_by_signal = true;
        break;
      }
      if (elapsed - last_checkpoint > 60) {  // a long run survives a crash of the machine
        session->checkpoint();
        last_checkpoint = elapsed;
      }
      if (session->over_wall_budget()) {
        budget_exhausted = true;
        break;
      }
    }
  } catch (const SimulationError& e) {
    failure = e.what();
  } catch (const session::SinkError& e) {
    progress.finish();
    print_error(e.what(), 4);
    return 4;
  }
  progress.finish();

  const proto::RunOutcome outcome =
      !failure.empty()    ? session->outcome("failed", "failed", failure)
      : stopped_by_signal ? session->outcome("interrupted", "interrupted")
      : budget_exhausted  ? session->outcome("stopped", "max_wall_seconds")
                          : session->outcome("completed", proto::stop_reason_name(stop));
  nlohmann::json summary;
  try {
    summary = session->finish(outcome);
  } catch (const session::SinkError& e) {
    print_error(e.what(), 4);
    return 4;
  }

  if (options.output == "json") std::printf("%s\n", summary.dump(2).c_str());
  if (!failure.empty()) {
    print_error(std::string(failure), 3);
    return 3;
  }
  if (options.output == "json") return stopped_by_signal ? kExitInterrupted : budget_exhausted ? 5 : 0;
  print_result(scene, run, outcome.status.c_str(), outcome.wall_seconds,
               outcome.particle_steps_per_second, out);
  if (stopped_by_signal) {
    std::fflush(stdout);
    std::fprintf(stderr, "interrupted: %s holds the run so far; the same command with --resume "
                 "continues it\n", out.c_str());
    return kExitInterrupted;
  }
  return budget_exhausted ? 5 : 0;
}

}  // namespace shearcell::client
