// The subcommands that talk to shearcelld (issue #5): submit, list, get, set, watch, pause,
// resume, cancel, delete, logs, fetch and sweep, with the global connection options
// (--server / SHEARCELL_SERVER, --token / SHEARCELL_TOKEN, --server-key / SHEARCELL_SERVER_KEY
// and --client-key / SHEARCELL_CLIENT_KEY for CURVE, --timeout, --retries). Human
// output by default, `--output json` for scripts; exit codes in daemon_client.h.
#pragma once

#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "daemon_client.h"

namespace CLI {
class App;
}

namespace shearcell::client {

class DaemonCommands {
 public:
  /// Registers the global options and the subcommands on `app`.
  explicit DaemonCommands(CLI::App& app);
  ~DaemonCommands();
  DaemonCommands(const DaemonCommands&) = delete;
  DaemonCommands& operator=(const DaemonCommands&) = delete;

  /// After parsing: the exit code of the daemon subcommand that was chosen, or nullopt when
  /// the command line chose another one (simulate, render, scene).
  std::optional<int> run();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The pieces other subcommands share (daemon_commands.cc).

/// Reads a scene file, applies `--set key.path=value` overrides (the value as JSON when it
/// parses, else as a string) and validates it with the scene reader. Throws CommandError: 2
/// naming the key (or the file's JSON error), 4 when the file cannot be read.
nlohmann::json load_scene_with_overrides(const std::string& path,
                                         const std::vector<std::string>& overrides);
/// Sets `value` at a dotted path inside `document`, creating objects on the way; throws
/// CommandError(2) when a prefix is not an object.
void set_at_path(nlohmann::json& document, const std::string& path, const nlohmann::json& value);
/// "k=v" options as labels, checked as the daemon does (CommandError 2 naming the label).
std::map<std::string, std::string> parse_labels(const std::vector<std::string>& pairs,
                                                const std::string& option = "--label");

/// Follows a run until it is terminal or, with `until_steady`, steady; a progress line on
/// stderr (redrawn in place on a terminal) unless `quiet`. Returns the run resource at the
/// end (get/v1). Ctrl-C: CommandError(130) saying that the run goes on.
nlohmann::json wait_for_run(DaemonClient& client, const std::string& id, bool until_steady,
                            bool quiet);

struct WatchOptions {
  std::string run;
  std::string output = "table";  ///< table (live view) or json (one line per message)
  double refresh_seconds = 0.5;  ///< least time between redraws
};
/// `shearcell watch RUN` (watch.cc).
int run_watch(DaemonClient& client, const WatchOptions& options);

struct FetchOptions {
  std::string run;
  std::string out_dir;
  std::string output = "table";  ///< table: one line; json: {run, out, files, derived}
};
/// `shearcell fetch RUN --out DIR` (fetch.cc).
int run_fetch(DaemonClient& client, const FetchOptions& options);

struct SweepOptions {
  std::string sweep_path;
  std::string out_dir;  ///< where results.csv and results.md go; default: the sweep's name
  bool no_wait = false;
  std::string output = "table";
  // Headless, no daemon (a Slurm job array, sweep.cc):
  std::string emit_dir;     ///< --emit-slurm-array DIR: write DIR/sweep.sbatch
  bool submit = false;      ///< then sbatch it
  std::string collect_dir;  ///< --collect DIR: tabulate DIR/points/KKK
  std::string partition, account, time_limit, memory;  ///< #SBATCH lines; empty: none/estimated
  int cpus_per_task = 0;                               ///< 0: the largest numerics.threads
};
/// `shearcell sweep SWEEP.json` (sweep.cc).
int run_sweep(DaemonClient& client, const SweepOptions& options);
/// `shearcell sweep SWEEP.json --emit-slurm-array DIR [--submit]` and `--collect DIR`
/// (sweep.cc): no daemon. Throws CommandError.
int run_sweep_headless(const SweepOptions& options);

}  // namespace shearcell::client
