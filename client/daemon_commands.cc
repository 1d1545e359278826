// Each subcommand is one function of its options and a DaemonClient: parse and check what the
// user typed (exit 2 before anything is sent), one or a few requests, then print. Human output
// goes to stdout, progress and notes to stderr, so that `RUN=$(shearcell submit s.json)` and
// `shearcell list -o json | jq` work.
#include "cli_output.h"
#include "daemon_commands.h"

#include <unistd.h>

#include <CLI/CLI.hpp>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <set>
#include <sstream>
#include <system_error>
#include <vector>
#include <zmq.hpp>

#include "interrupt.h"
#include "run_view.h"
#include "shearcell/proto/run.h"
#include "shearcell/proto/json_reader.h"
#include "shearcell/proto/scene.h"

namespace shearcell::client {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

namespace {

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

void print_json(const json& document) { std::printf("%s\n", document.dump(2).c_str()); }

/// The run of a submit_reply/v1 ({run, created}), or a bare run document.
json run_of_reply(const json& body) {
  if (body.is_object() && body.contains("run") && body["run"].is_object()) return body["run"];
  return body;
}

json get_run(DaemonClient& client, const std::string& id) {
  return client.request("get/v1", id, json::object()).body;
}

/// The run id as given, checked for its form so that a typo is a clear "not found".
const std::string& checked_run_id(const std::string& id) {
  static const std::string hex = "0123456789abcdef";
  bool ok = id.size() == 14 && id.rfind("r-", 0) == 0;
  for (std::size_t i = 2; ok && i < id.size(); ++i) ok = hex.find(id[i]) != std::string::npos;
  if (!ok) {
    throw CommandError(kExitNotFound,
                       "not found: no run " + id + " (run ids look like r-0123456789ab)");
  }
  return id;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Shared pieces

void set_at_path(json& document, const std::string& path, const json& value) {
  if (path.empty() || path.front() == '.' || path.back() == '.' ||
      path.find("..") != std::string::npos) {
    throw CommandError(kExitBadArguments, "--set: bad key path \"" + path + "\"");
  }
  json* at = &document;
  std::size_t start = 0;
  while (true) {
    const std::size_t dot = path.find('.', start);
    const std::string key =
        path.substr(start, dot == std::string::npos ? std::string::npos : dot - start);
    if (dot == std::string::npos) {
      (*at)[key] = value;
      return;
    }
    json& next = (*at)[key];
    if (next.is_null()) next = json::object();
    if (!next.is_object()) {
      throw CommandError(kExitBadArguments,
                         "--set " + path + ": " + path.substr(0, dot) + " is not an object");
    }
    at = &next;
    start = dot + 1;
  }
}

json load_scene_with_overrides(const std::string& path, const std::vector<std::string>& overrides) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw CommandError(kExitIo, "cannot read scene " + path);
  std::stringstream text;
  text << in.rdbuf();
  if (in.bad()) throw CommandError(kExitIo, "cannot read scene " + path);
  json scene;
  try {
    scene = proto::parse_json_text(text.str());
  } catch (const proto::JsonTextError& e) {
    throw CommandError(kExitBadArguments, "scene " + path + ": " + e.what());
  }
  if (!scene.is_object()) {
    throw CommandError(kExitBadArguments, "scene " + path + ": expected a JSON object");
  }
  for (const std::string& item : overrides) {
    const std::size_t eq = item.find('=');
    if (eq == std::string::npos || eq == 0) {
      throw CommandError(
          kExitBadArguments,
          "--set: expected KEY.PATH=VALUE (e.g. material.friction=0.3), got \"" + item + "\"");
    }
    const std::string value_text = item.substr(eq + 1);
    json value;
    try {
      value = proto::parse_json_text(value_text);
    } catch (const proto::JsonTextError& e) {
      // A bare word is a string (preparation.kind=dense); a number too large is an error.
      if (!e.key_path().empty() || value_text.find_first_not_of("+-.0123456789eE") == std::string::npos)
        throw CommandError(kExitBadArguments, "--set " + item.substr(0, eq) + ": " + e.what());
      value = value_text;
    }
    const std::string key = item.substr(0, eq);
    set_at_path(scene, key, value);
    // The drives of the moving wall exclude each other: the one set wins (as in a sweep).
    static const char* const kDrives[] = {"wall_velocity", "inertial_number", "shear_stress",
                                          "stress_ratio"};
    for (const char* drive : kDrives) {
      if (key != std::string("control.") + drive) continue;
      for (const char* other : kDrives)
        if (other != drive && scene["control"].contains(other)) scene["control"].erase(other);
    }
  }
  try {
    (void)proto::parse_scene(scene);  // the daemon checks again; this names the key sooner
  } catch (const proto::SceneError& e) {
    throw CommandError(kExitBadArguments, "scene " + path + ": " + e.what());
  }
  return scene;
}

std::map<std::string, std::string> parse_labels(const std::vector<std::string>& pairs,
                                                const std::string& option) {
  std::map<std::string, std::string> labels;
  for (const std::string& item : pairs) {
    const std::size_t eq = item.find('=');
    if (eq == std::string::npos) {
      throw CommandError(
          kExitBadArguments,
          option + ": expected KEY=VALUE (e.g. project=rheology), got \"" + item + "\"");
    }
    labels[item.substr(0, eq)] = item.substr(eq + 1);
  }
  try {
    proto::check_labels(labels);
  } catch (const proto::ProtoError& e) {
    throw CommandError(kExitBadArguments, option + ": " + e.what());
  }
  return labels;
}

namespace {

/// The progress line of submit --wait.
class ProgressLine {
 public:
  explicit ProgressLine(bool quiet) : quiet_(quiet), tty_(::isatty(STDERR_FILENO) != 0) {}
  ~ProgressLine() { finish(); }
  void show(const std::string& text, bool force = false) {
    if (quiet_) return;
    const double now = seconds_since(start_);
    if (!force && now - last_ < (tty_ ? 0.25 : 10.0)) return;
    last_ = now;
    if (tty_) {
      std::fprintf(stderr, "\r%-100s", text.substr(0, 100).c_str());
      drawn_ = true;
    } else {
      std::fprintf(stderr, "%s\n", text.c_str());
    }
    std::fflush(stderr);
  }
  void finish() {
    if (drawn_) std::fprintf(stderr, "\n");
    drawn_ = false;
  }

 private:
  bool quiet_, tty_, drawn_ = false;
  Clock::time_point start_ = Clock::now();
  double last_ = -1e9;
};

std::string progress_text(const std::string& id, const json& run, const json& state,
                          const json& last_obs, const RunEta& eta) {
  const json& status = state.contains("status") ? state["status"] : json();
  std::string text = id + "  " + string_at(status, "state");
  const std::string phase = string_at(status, "phase");
  if (phase == "shear") {
    // To run.shear_strain or run.max_time, whichever comes first (RunProgress).
    const RunProgress progress = RunProgress::of(run, status, number_at(last_obs, "strain"));
    text += "  " + progress.text();
    if (progress.target_strain || progress.timed())
      text += " (" + number_text(100 * progress.fraction(), "%.0f") + "%)";
    if (last_obs.is_object()) {
      text += "  mu* " + number_text(number_at(last_obs, "friction"), "%.3f");
      text += "  nu " + number_text(number_at(last_obs, "solid_fraction"), "%.3f");
    }
    const json steady = steady_condition(status);
    const std::string s = steady.is_null() ? "" : steady.value("status", "");
    text += s == "True" ? "  steady" : s == "False" ? "  transient" : "";
    if (const auto left = eta.seconds_left(progress)) text += "  ETA " + duration_text(*left);
  } else if (!phase.empty()) {
    text += "  preparing (" + phase + "), step " + number_text(number_at(status, "step"), "%.0f");
  }
  return text;
}

}  // namespace

json wait_for_run(DaemonClient& client, const std::string& id, bool until_steady, bool quiet) {
  install_interrupt_handler();
  RunFollower follower(client, id);
  follower.start();
  const json run = get_run(client, id);
  ProgressLine progress(quiet);
  RunEta eta;
  const auto start = Clock::now();
  json last_obs;
  while (true) {
    const json& status = follower.state().contains("status") ? follower.state()["status"] : json();
    const std::string state = string_at(status, "state");
    if (string_at(status, "phase") == "shear")
      eta.observe(RunProgress::of(run, status, number_at(last_obs, "strain")),
                  seconds_since(start));
    const bool done = is_terminal_state(state) ||
                      (until_steady && steady_condition(status).value("status", "") == "True");
    progress.show(progress_text(id, run, follower.state(), last_obs, eta), done);
    if (done) break;
    const Followed f = follower.next(250ms);
    if (interrupted()) {
      progress.finish();
      throw CommandError(130, "interrupted: stopped waiting; " + id +
                                  " goes on (follow it with `shearcell watch " + id + "`)");
    }
    if (f.event == FollowEvent::message && f.message.type() == "obs/v1") last_obs = f.message.body;
  }
  progress.finish();
  return get_run(client, id);
}

// ---------------------------------------------------------------------------------------------
// The subcommands

struct DaemonCommands::Impl {
  ConnectionOptions connection;

  struct Submit {
    std::string scene_path, until = "done", output = "table", request_id;
    std::vector<std::string> sets, labels;
    bool wait = false, quiet = false;
  } submit;
  struct List {
    std::string state, output = "table";
    std::vector<std::string> labels;
    std::size_t limit = 0;
  } list;
  struct Get {
    std::vector<std::string> ids;
    std::string output = "table";
  } get;
  struct Set {
    std::string id, output = "table";
    std::optional<double> pressure, velocity, inertial_number, shear_stress, stress_ratio, gravity;
    std::optional<std::string> protocol;  // KIND:FROM:TO[:RATE[:HOLD]] or none
    std::optional<std::uint64_t> if_generation;
    bool no_wait = false;
  } set;
  struct Action {
    std::string id, output = "table";
  } pause, resume, cancel, remove;
  struct Logs {
    std::string id, output = "table";
    bool follow = false;
    std::optional<std::uint64_t> tail;
  } logs;
  WatchOptions watch;
  FetchOptions fetch;
  SweepOptions sweep;

  CLI::App *submit_cmd, *list_cmd, *get_cmd, *set_cmd, *watch_cmd, *pause_cmd, *resume_cmd,
      *cancel_cmd, *delete_cmd, *logs_cmd, *fetch_cmd, *sweep_cmd;

  int do_submit(DaemonClient& c);
  int do_list(DaemonClient& c);
  int do_get(DaemonClient& c);
  int do_set(DaemonClient& c);
  int do_action(DaemonClient& c, const std::string& type, const Action& a);
  int do_logs(DaemonClient& c);
};

namespace {

void add_output_option(CLI::App* cmd, std::string& output, bool wide = false) {
  std::vector<std::string> choices = {"table", "json"};
  if (wide) choices.insert(choices.begin() + 1, "wide");
  cmd->add_option("--output,-o", output,
                  wide ? "table (default), wide (more columns) or json"
                       : "table (for people, default) or json (for scripts)")
      ->check(CLI::IsMember(choices))
      ->capture_default_str();
}

void add_run_argument(CLI::App* cmd, std::string& id) {
  cmd->add_option("run", id, "Run id (r-0123456789ab)")->required();
}

}  // namespace

DaemonCommands::DaemonCommands(CLI::App& app) : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  const std::string group = "Daemon connection";
  app.add_option("--server", s.connection.server,
                 "shearcelld's ZeroMQ control endpoint (tcp://HOST:PORT)")
      ->envname("SHEARCELL_SERVER")
      ->capture_default_str()
      ->group(group);
  app.add_option("--token", s.connection.token,
                 "Access token, when the daemon has one (it must, beyond loopback)")
      ->envname("SHEARCELL_TOKEN")
      ->group(group);
  app.add_option("--server-key", s.connection.server_key,
                 "The daemon's CURVE public key (Z85, or a file: its .pub of `shearcell "
                 "keygen`); with --client-key, ZeroMQ is encrypted and authenticated")
      ->envname("SHEARCELL_SERVER_KEY")
      ->group(group);
  app.add_option("--client-key", s.connection.client_key_file,
                 "This client's CURVE keypair file (`shearcell keygen`), whose public key the "
                 "daemon lists in --curve-authorized-keys")
      ->envname("SHEARCELL_CLIENT_KEY")
      ->group(group);
  app.add_option("--timeout", s.connection.timeout_seconds, "Seconds to wait for each reply")
      ->capture_default_str()
      ->group(group);
  app.add_option("--retries", s.connection.retries,
                 "Further attempts of a request that may safely be repeated")
      ->capture_default_str()
      ->group(group);

  const auto make = [&](const char* name, const char* help) {
    CLI::App* cmd = app.add_subcommand(name, help);
    cmd->fallthrough();  // the connection options may follow the subcommand
    return cmd;
  };

  s.submit_cmd = make("submit", "Submit a scene to shearcelld; prints the run id");
  s.submit_cmd->add_option("scene", s.submit.scene_path, "Scene file (JSON, shearcell/scene/v1)")
      ->required()
      ->check(CLI::ExistingFile);
  s.submit_cmd->add_option("--set", s.submit.sets,
                           "Override a scene key, KEY.PATH=VALUE (e.g. material.friction=0.3); "
                           "repeatable");
  s.submit_cmd->add_option("--label,-l", s.submit.labels, "Label KEY=VALUE; repeatable");
  s.submit_cmd->add_flag("--wait,-w", s.submit.wait,
                         "Follow the run until it ends (or --until steady), then print its result");
  s.submit_cmd
      ->add_option("--until", s.submit.until,
                   "With --wait: done (SUCCEEDED, FAILED or CANCELLED) or steady")
      ->check(CLI::IsMember({"done", "steady"}))
      ->capture_default_str();
  s.submit_cmd->add_option("--request-id", s.submit.request_id,
                           "Idempotency key: submitting again with it returns the same run "
                           "(default: a fresh one per invocation, reused on retries)");
  s.submit_cmd->add_flag("--quiet,-q", s.submit.quiet, "With --wait: no progress line");
  add_output_option(s.submit_cmd, s.submit.output);

  s.list_cmd = make("list", "List runs: id, state, strain, steps/s, I, mu*, nu, steady since");
  s.list_cmd->alias("ls");
  s.list_cmd->add_option("--state", s.list.state,
                         "Only runs in this state (pending, running, paused, succeeded, failed, "
                         "cancelled)");
  s.list_cmd->add_option("--label,-l", s.list.labels, "Only runs with label KEY=VALUE; repeatable");
  s.list_cmd->add_option("--limit", s.list.limit, "At most this many runs (0: all)");
  add_output_option(s.list_cmd, s.list.output, true);

  s.get_cmd = make("get", "Show runs as a table (or their resource with -o json)");
  s.get_cmd->add_option("run", s.get.ids, "Run ids")->required();
  add_output_option(s.get_cmd, s.get.output, true);

  s.set_cmd =
      make("set", "Change a run's setpoints on the fly; prints the step where it took effect");
  add_run_argument(s.set_cmd, s.set.id);
  s.set_cmd->add_option("--pressure,-P", s.set.pressure, "Confining pressure (m/T^2), > 0");
  // The four drives of the moving wall, one at a time: velocity control (V or I) or stress
  // control (S or S/P); the change of drive is a control change like any other.
  CLI::Option* velocity = s.set_cmd->add_option("--wall-velocity,--velocity,-V", s.set.velocity,
                                                "Wall velocity (d/T): velocity control");
  CLI::Option* inertial = s.set_cmd->add_option("--inertial-number,-I", s.set.inertial_number,
                                                "Target inertial number, in [1e-6, 1]: velocity "
                                                "control");
  CLI::Option* stress = s.set_cmd->add_option(
      "--shear-stress", s.set.shear_stress,
      "Shear stress S on the moving wall (m/T^2), >= 0: stress control, the wall keeps its "
      "velocity and moves under M dV/dt = L (S - S_w)");
  CLI::Option* ratio = s.set_cmd->add_option(
      "--stress-ratio", s.set.stress_ratio,
      "Stress ratio S/P on the moving wall, in [0, 10]: stress control with S = (S/P) P");
  CLI::Option* protocol = s.set_cmd->add_option(
      "--protocol", s.set.protocol,
      "Start an S/P protocol at the step the change takes effect: ramp:FROM:TO[:RATE[:HOLD]] "
      "(S/P held at FROM for HOLD sqrt(m/P), default 0, then moved to TO at RATE per "
      "sqrt(m/P), default 0.001) or step:FROM:TO[:RATE[:HOLD]] (to TO at once after the "
      "hold); none ends the one in force (control.protocol, proto/DAEMON.md)");
  const std::vector<CLI::Option*> drives = {velocity, inertial, stress, ratio, protocol};
  for (CLI::Option* a : drives)
    for (CLI::Option* b : drives)
      if (a != b) a->excludes(b);
  s.set_cmd->add_option("--gravity,-g", s.set.gravity, "Gravity (d/T^2), >= 0");
  s.set_cmd->add_option("--if-generation", s.set.if_generation,
                        "Refuse unless the run's generation is this one (optimistic locking)");
  s.set_cmd->add_flag("--no-wait", s.set.no_wait,
                      "Return once accepted, without waiting for the step where it applies");
  add_output_option(s.set_cmd, s.set.output);

  s.watch_cmd =
      make("watch", "Follow a run live: strain, ETA, mu*, nu, I, H, verdict (Ctrl-C exits)");
  add_run_argument(s.watch_cmd, s.watch.run);
  s.watch_cmd
      ->add_option("--output,-o", s.watch.output,
                   "table (live view, default) or json (one line per message, in order; "
                   "ends when the run does)")
      ->check(CLI::IsMember({"table", "json"}))
      ->capture_default_str();

  const auto action = [&](const char* name, const char* help, Impl::Action& a) {
    CLI::App* cmd = make(name, help);
    add_run_argument(cmd, a.id);
    add_output_option(cmd, a.output);
    return cmd;
  };
  s.pause_cmd = action("pause", "Pause a run at its next step boundary (checkpointed)", s.pause);
  s.resume_cmd = action("resume", "Resume a paused run from its checkpoint", s.resume);
  s.cancel_cmd = action("cancel", "Cancel a run (its files are kept)", s.cancel);
  s.delete_cmd =
      action("delete", "Delete a run and its files (a live run is cancelled first)", s.remove);
  s.delete_cmd->alias("rm");

  s.logs_cmd = make("logs", "Print a run's log messages, oldest first (kept by the daemon)");
  add_run_argument(s.logs_cmd, s.logs.id);
  s.logs_cmd->add_flag("--follow,-f", s.logs.follow,
                       "Then keep streaming new ones until the run ends (Ctrl-C exits)");
  s.logs_cmd->add_option("--tail", s.logs.tail, "Only the last N messages");
  add_output_option(s.logs_cmd, s.logs.output);

  s.fetch_cmd = make("fetch", "Download a run's results as the offline runner writes them");
  add_run_argument(s.fetch_cmd, s.fetch.run);
  s.fetch_cmd->add_option("--out", s.fetch.out_dir, "Output directory")->required();
  add_output_option(s.fetch_cmd, s.fetch.output);

  s.sweep_cmd =
      make("sweep", "Submit a grid of scenes, follow them, tabulate the bulk observables");
  s.sweep_cmd->add_option("sweep", s.sweep.sweep_path, "Sweep file (JSON: base scene and grid)")
      ->required()
      ->check(CLI::ExistingFile);
  s.sweep_cmd->add_option("--out", s.sweep.out_dir,
                          "Directory for results.csv and results.md (default: sweep-<name>)");
  s.sweep_cmd->add_flag("--no-wait", s.sweep.no_wait, "Submit and print the run ids only");
  add_output_option(s.sweep_cmd, s.sweep.output);
  // Headless on a cluster, no daemon: one Slurm array task per point (sweep.cc; README,
  // "Sweeps on a Slurm cluster, without a daemon").
  CLI::Option* emit = s.sweep_cmd->add_option(
      "--emit-slurm-array", s.sweep.emit_dir,
      "No daemon: write DIR/sweep.sbatch, a Slurm job array whose task K runs "
      "`shearcell simulate SWEEP --index K --out DIR/points/KKK`")
      ->type_name("DIR");
  CLI::Option* collect = s.sweep_cmd->add_option(
      "--collect", s.sweep.collect_dir,
      "No daemon: tabulate the points run under DIR (DIR/points/KKK) into --out (default DIR)"
      "/results.{csv,md}, naming the points missing or failed")
      ->type_name("DIR");
  emit->excludes(collect);
  s.sweep_cmd->add_flag("--submit", s.sweep.submit, "--emit-slurm-array: then sbatch it")
      ->needs(emit);
  for (CLI::Option* o : {
           s.sweep_cmd->add_option("--partition", s.sweep.partition,
                                   "--emit-slurm-array: #SBATCH --partition"),
           s.sweep_cmd->add_option("--account", s.sweep.account,
                                   "--emit-slurm-array: #SBATCH --account"),
           s.sweep_cmd->add_option("--time", s.sweep.time_limit,
                                   "--emit-slurm-array: #SBATCH --time per task, e.g. 02:00:00 "
                                   "(default: estimated from the scenes)"),
           s.sweep_cmd->add_option("--mem", s.sweep.memory,
                                   "--emit-slurm-array: #SBATCH --mem per task, e.g. 2G "
                                   "(default: estimated from the scenes)"),
           s.sweep_cmd->add_option("--cpus-per-task", s.sweep.cpus_per_task,
                                   "--emit-slurm-array: CPUs per task (default: the largest "
                                   "numerics.threads)"),
       })
    o->needs(emit);
}

DaemonCommands::~DaemonCommands() = default;

std::optional<int> DaemonCommands::run() {
  Impl& s = *impl_;
  std::function<int(DaemonClient&)> chosen;
  if (*s.submit_cmd) chosen = [&](DaemonClient& c) { return s.do_submit(c); };
  if (*s.list_cmd) chosen = [&](DaemonClient& c) { return s.do_list(c); };
  if (*s.get_cmd) chosen = [&](DaemonClient& c) { return s.do_get(c); };
  if (*s.set_cmd) chosen = [&](DaemonClient& c) { return s.do_set(c); };
  if (*s.watch_cmd) chosen = [&](DaemonClient& c) { return run_watch(c, s.watch); };
  if (*s.pause_cmd) chosen = [&](DaemonClient& c) { return s.do_action(c, "pause/v1", s.pause); };
  if (*s.resume_cmd)
    chosen = [&](DaemonClient& c) { return s.do_action(c, "resume/v1", s.resume); };
  if (*s.cancel_cmd)
    chosen = [&](DaemonClient& c) { return s.do_action(c, "cancel/v1", s.cancel); };
  if (*s.delete_cmd)
    chosen = [&](DaemonClient& c) { return s.do_action(c, "delete/v1", s.remove); };
  if (*s.logs_cmd) chosen = [&](DaemonClient& c) { return s.do_logs(c); };
  if (*s.fetch_cmd) chosen = [&](DaemonClient& c) { return run_fetch(c, s.fetch); };
  if (*s.sweep_cmd) chosen = [&](DaemonClient& c) { return run_sweep(c, s.sweep); };
  if (!chosen) return std::nullopt;
  if (*s.sweep_cmd && (!s.sweep.emit_dir.empty() || !s.sweep.collect_dir.empty())) {
    try {
      return run_sweep_headless(s.sweep);  // no daemon to connect to
    } catch (const CommandError& e) {
      std::fflush(stdout);
      print_error(e.what(), e.exit_code());
      return e.exit_code();
    }
  }
  try {
    DaemonClient client(s.connection);
    return chosen(client);
  } catch (const CommandError& e) {
    std::fflush(stdout);
    print_error(e.what(), e.exit_code());
    return e.exit_code();
  } catch (const zmq::error_t& e) {
    print_error(text_of("cannot reach shearcelld at %s: %s", s.connection.server.c_str(),
                 e.what()), kExitUnreachable);
    return kExitUnreachable;
  } catch (const std::exception& e) {
    print_error(e.what(), kExitFailure);
    return kExitFailure;
  }
}

int DaemonCommands::Impl::do_submit(DaemonClient& c) {
  const json scene = load_scene_with_overrides(submit.scene_path, submit.sets);
  const std::map<std::string, std::string> labels = parse_labels(submit.labels);
  const std::string request_id = submit.request_id.empty() ? new_request_id() : submit.request_id;
  const json body = {{"scene", scene}, {"labels", labels}, {"request_id", request_id}};
  const Message reply = c.request("submit/v1", std::nullopt, body, Retry::idempotent);
  const json run = run_of_reply(reply.body);
  const std::string id = string_at(run, "metadata.id");
  if (reply.body.is_object() && reply.body.contains("created") && reply.body["created"] == false &&
      !submit.request_id.empty()) {
    std::fprintf(stderr, "request id %s was submitted before: that run is %s\n", request_id.c_str(),
                 id.c_str());
  }
  if (!submit.wait) {
    if (submit.output == "json") {
      print_json(run);
    } else {
      std::printf("%s\n", id.c_str());
    }
    return kExitOk;
  }
  if (submit.output != "json") {
    std::printf("%s\n", id.c_str());
    std::fflush(stdout);
  }
  const json done = wait_for_run(c, id, submit.until == "steady", submit.quiet);
  const std::string state = string_at(done, "status.state");
  if (submit.output == "json") {
    print_json(done);
  } else {
    std::printf("%s", run_result_text(done).c_str());
    if (!is_terminal_state(state)) {
      std::printf("  (steady; the run goes on: shearcell watch %s)\n", id.c_str());
    }
  }
  if (state == "FAILED" || state == "CANCELLED") {
    std::fflush(stdout);
    print_error(text_of("run %s %s%s", id.c_str(), state.c_str(),
                 string_at(done, "status.error").empty()
                     ? ""
                     : (": " + string_at(done, "status.error")).c_str()), kExitRunFailed);
    return kExitRunFailed;
  }
  return kExitOk;
}

int DaemonCommands::Impl::do_list(DaemonClient& c) {
  json query = json::object();
  if (!list.state.empty()) {
    const auto state = proto::parse_state(list.state);
    if (!state) {
      throw CommandError(kExitBadArguments,
                         "--state: expected pending, running, paused, succeeded, failed or "
                         "cancelled, got \"" +
                             list.state + "\"");
    }
    query["state"] = std::string(proto::state_name(*state));
  }
  if (!list.labels.empty()) {
    const auto labels = parse_labels(list.labels);
    std::string selector;
    for (const auto& [k, v] : labels) selector += (selector.empty() ? "" : ",") + k + "=" + v;
    query["label_selector"] = selector;
  }
  json runs = json::array();
  std::string token;
  do {
    json body = query;
    body["limit"] = list.limit > 0 ? std::min<std::size_t>(list.limit - runs.size(), 1000) : 1000;
    if (!token.empty()) body["page_token"] = token;
    const Message reply = c.request("list/v1", std::nullopt, body);
    for (const json& r : reply.body.value("runs", json::array())) runs.push_back(r);
    token = reply.body.value("next_page_token", "");
  } while (!token.empty() && (list.limit == 0 || runs.size() < list.limit));

  if (list.output == "json") {
    print_json({{"runs", runs}});
    return kExitOk;
  }
  if (runs.empty()) {
    std::fprintf(stderr, "No runs%s.\n", query.empty() ? "" : " match");
    return kExitOk;
  }
  std::vector<std::vector<std::string>> rows;
  for (const json& r : runs) rows.push_back(run_table_row(r, list.output == "wide"));
  std::printf("%s", render_table(run_table_header(list.output == "wide"), rows).c_str());
  return kExitOk;
}

int DaemonCommands::Impl::do_get(DaemonClient& c) {
  std::vector<json> runs;
  for (const std::string& id : get.ids) runs.push_back(get_run(c, checked_run_id(id)));
  if (get.output == "json") {
    if (runs.size() == 1) {
      print_json(runs.front());
    } else {
      print_json({{"runs", runs}});
    }
    return kExitOk;
  }
  std::vector<std::vector<std::string>> rows;
  for (const json& r : runs) rows.push_back(run_table_row(r, get.output == "wide"));
  std::printf("%s", render_table(run_table_header(get.output == "wide"), rows).c_str());
  return kExitOk;
}

namespace {

/// control.protocol of `shearcell set --protocol`: KIND:FROM:TO[:RATE[:HOLD]] as the object
/// (its ranges are the daemon's to check), none as null.
json protocol_patch(const std::string& text) {
  if (text == "none") return nullptr;
  std::vector<std::string> fields;
  std::size_t start = 0;
  while (true) {
    const std::size_t colon = text.find(':', start);
    fields.push_back(text.substr(start, colon == std::string::npos ? colon : colon - start));
    if (colon == std::string::npos) break;
    start = colon + 1;
  }
  const auto bad = [&](const std::string& why) {
    return CommandError(kExitBadArguments,
                        "--protocol " + text + ": " + why +
                            "; expected ramp:FROM:TO[:RATE[:HOLD]], step:FROM:TO[:RATE[:HOLD]] "
                            "or none");
  };
  if (fields[0] != "ramp" && fields[0] != "step") throw bad("the kind is ramp or step");
  if (fields.size() < 3 || fields.size() > 5) throw bad("FROM and TO are needed");
  json p = {{"kind", fields[0]}};
  static const char* const kKeys[] = {"kind", "from", "to", "rate", "hold"};
  for (std::size_t k = 1; k < fields.size(); ++k) {
    double value = 0;
    const char* begin = fields[k].data();
    const char* end = begin + fields[k].size();
    const auto [at, ec] = std::from_chars(begin, end, value);
    if (ec != std::errc() || at != end || fields[k].empty())
      throw bad(std::string(kKeys[k]) + " \"" + fields[k] + "\" is not a number");
    p[kKeys[k]] = value;
  }
  return p;
}

}  // namespace

int DaemonCommands::Impl::do_set(DaemonClient& c) {
  const std::string& id = checked_run_id(set.id);
  json patch = json::object();
  if (set.pressure) patch["pressure"] = *set.pressure;
  if (set.velocity) patch["wall_velocity"] = *set.velocity;
  if (set.inertial_number) patch["inertial_number"] = *set.inertial_number;
  if (set.shear_stress) patch["shear_stress"] = *set.shear_stress;
  if (set.stress_ratio) patch["stress_ratio"] = *set.stress_ratio;
  if (set.gravity) patch["gravity"] = *set.gravity;
  if (set.protocol) patch["protocol"] = protocol_patch(*set.protocol);
  if (patch.empty()) {
    throw CommandError(kExitBadArguments,
                       "set: give at least one of --pressure, --wall-velocity, --inertial-number, "
                       "--shear-stress, --stress-ratio, --protocol, --gravity");
  }
  install_interrupt_handler();
  // Follow first, so that the control/v1 message announcing the step cannot be missed.
  std::unique_ptr<RunFollower> follower;
  std::uint64_t before = 0;
  if (!set.no_wait) {
    follower = std::make_unique<RunFollower>(c, id);
    const Message state = follower->start();
    before = state.header.value("generation", std::uint64_t{0});
  }
  json body = {{"control", patch}, {"if_generation", nullptr}};
  if (set.if_generation) body["if_generation"] = *set.if_generation;
  const Message reply = c.request("patch/v1", id, body, Retry::never);
  const std::uint64_t generation = reply.header.value("generation", std::uint64_t{0});
  const std::string state = string_at(reply.body, "status.state");
  const json control = reply.body.contains("control") ? reply.body["control"] : json();

  json result = {{"run", id},          {"generation", generation}, {"state", state},
                 {"control", control}, {"step", nullptr},          {"time", nullptr}};
  const auto finish = [&](const std::string& human) {
    if (set.output == "json") {
      print_json(result);
    } else {
      std::printf("%s\n", human.c_str());
    }
    return kExitOk;
  };
  const std::string gen = "generation " + std::to_string(generation);
  if (!set.no_wait && generation == before) {
    return finish(id + ": no change (the setpoints already are " + control.dump() + ", " + gen +
                  ")");
  }
  if (set.no_wait) return finish(id + ": " + gen + " accepted (" + control.dump() + ")");
  if (state != "RUNNING") {
    return finish(id + ": " + gen + " accepted; the run is " + state +
                  ", so it takes effect when the run next runs");
  }
  const auto deadline =
      Clock::now() + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(std::max(c.options().timeout_seconds, 1.0)));
  while (Clock::now() < deadline && !interrupted()) {
    const Followed f = follower->next(100ms);
    if (f.event == FollowEvent::message && f.message.type() == "control/v1" &&
        f.message.body.value("generation", std::uint64_t{0}) >= generation) {
      result["step"] = f.message.body.value("step", json());
      result["time"] = f.message.body.value("time", json());
      result["control"] = f.message.body.value("control", control);
      char buf[160];
      std::snprintf(buf, sizeof buf, "%s: %s took effect at step %llu (t = %.4g)", id.c_str(),
                    gen.c_str(),
                    static_cast<unsigned long long>(f.message.body.value("step", std::uint64_t{0})),
                    f.message.body.value("time", 0.0));
      return finish(buf);
    }
    const json& status = follower->state().value("status", json::object());
    if (f.event == FollowEvent::resynced || f.event == FollowEvent::reconnected) {
      if (status.value("observed_generation", std::uint64_t{0}) >= generation) {
        return finish(id + ": " + gen +
                      " took effect (its step was not seen: the stream lost "
                      "messages; `shearcell get " +
                      id + " -o json` has the run)");
      }
    }
    const std::string now = status.value("state", "");
    if (is_terminal_state(now) || now == "PAUSED") {
      return finish(id + ": " + gen + " accepted; the run became " + now +
                    " before it took effect");
    }
  }
  if (interrupted()) return finish(id + ": " + gen + " accepted (stopped waiting)");
  throw CommandError(kExitUnreachable,
                     id + ": " + gen +
                         " accepted, but no control/v1 message "
                         "announced its step within the timeout (see `shearcell get " +
                         id + "`)");
}

int DaemonCommands::Impl::do_action(DaemonClient& c, const std::string& type, const Action& a) {
  const std::string& id = checked_run_id(a.id);
  // pause, resume and cancel are idempotent (a second one changes nothing); delete is not.
  const Message reply =
      c.request(type, id, json::object(), type == "delete/v1" ? Retry::never : Retry::idempotent);
  if (a.output == "json") {
    print_json(reply.body);
    return kExitOk;
  }
  if (type == "delete/v1") {
    std::printf("%s deleted%s\n", id.c_str(),
                reply.body.value("cancelled", false) ? " (cancelled first)" : "");
  } else {
    std::printf("%s: %s\n", id.c_str(), string_at(reply.body, "status.state").c_str());
  }
  return kExitOk;
}

int DaemonCommands::Impl::do_logs(DaemonClient& c) {
  const std::string& id = checked_run_id(logs.id);
  // One record per line, as get_logs/v1 keeps them: {wall_time, generation, step, sim_time,
  // level, source, message}; a live log/v1 message is put in the same form.
  const auto print = [&](const json& record) {
    if (logs.output == "json") {
      std::printf("%s\n", record.dump().c_str());
    } else {
      std::printf("%s %-7s step %-10s %s: %s\n", record.value("wall_time", "").c_str(),
                  record.value("level", "").c_str(), record.value("step", json()).dump().c_str(),
                  record.value("source", "").c_str(), record.value("message", "").c_str());
    }
    std::fflush(stdout);
  };
  const auto history = [&](std::optional<std::uint64_t> tail) {
    json body = json::object();
    if (tail) body["tail"] = *tail;
    return c.request("get_logs/v1", id, body).body.value("items", json::array());
  };
  if (!logs.follow) {
    for (const json& record : history(logs.tail)) print(record);
    return kExitOk;
  }
  // Subscribe first, then read the history: a message logged in between arrives both ways
  // and is printed once.
  install_interrupt_handler();
  RunFollower follower(c, id);
  const Message state = follower.start();
  std::multiset<std::string> seen;
  const auto key = [](const json& r) {
    return r.value("step", json()).dump() + "|" + r.value("level", "") + "|" +
           r.value("source", "") + "|" + r.value("message", "");
  };
  for (const json& record : history(logs.tail)) {
    seen.insert(key(record));
    print(record);
  }
  const auto live = [&](const Message& m) {
    if (m.type() != "log/v1") return;
    const json record = {{"wall_time", m.header.value("wall_time", "")},
                         {"generation", m.header.value("generation", json())},
                         {"step", m.header.value("step", json())},
                         {"sim_time", m.header.value("sim_time", json())},
                         {"level", m.body.value("level", "")},
                         {"source", m.body.value("source", "")},
                         {"message", m.body.value("message", "")}};
    if (const auto it = seen.find(key(record)); it != seen.end()) {
      seen.erase(it);  // already printed from the history
      return;
    }
    print(record);
  };
  if (is_terminal_state(string_at(state.body, "status.state"))) return kExitOk;
  while (!interrupted()) {
    const Followed f = follower.next(250ms);
    if (f.event == FollowEvent::message) live(f.message);
    if (f.event == FollowEvent::gap && f.topic.find("/log/") != std::string::npos) {
      std::fprintf(stderr, "(%llu log messages lost: `shearcell logs %s` shows them all)\n",
                   static_cast<unsigned long long>(f.lost), id.c_str());
    }
    if (is_terminal_state(string_at(follower.state(), "status.state"))) {
      // The last messages (the end of the run) come right before the final state.
      const auto grace = Clock::now() + 300ms;
      while (Clock::now() < grace) {
        const Followed g = follower.next(50ms);
        if (g.event == FollowEvent::message) live(g.message);
      }
      break;
    }
  }
  return kExitOk;
}

}  // namespace shearcell::client
