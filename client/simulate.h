// `shearcell simulate SCENE --out DIR`: runs a scene in-process, no server involved.
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <vector>

namespace shearcell::client {

struct SimulateOptions {
  std::string scene_path;
  std::string out_dir;
  bool quiet = false;
  bool resume = false;  ///< continue from DIR/checkpoint.bin
  std::vector<std::string> overrides;  ///< --set KEY.PATH=VALUE, as on `submit`
  std::string output = "table";  ///< table: the result for people; json: summary.json on stdout
  /// --index N: scene_path is a sweep file and point N of it runs (a Slurm array task,
  /// sweep.cc).
  std::optional<std::size_t> index;
};

/// Exit codes: 0 done, 2 bad scene or arguments, 3 the simulation failed (blow-up),
/// 4 I/O error, 5 stopped by the wall-clock budget before the requested strain, 130
/// interrupted by SIGINT or SIGTERM (the outputs so far written, resumable with --resume).
int run_simulate(const SimulateOptions& options);

/// `shearcell simulate SWEEP.json --index N --out DIR` (sweep.cc): writes DIR/scene.json (the
/// point's scene) and DIR/point.json (which point of which sweep), then runs that scene as
/// run_simulate does, into DIR. The same exit codes; 2 for an index out of range.
int run_sweep_point(const SimulateOptions& options);

}  // namespace shearcell::client
