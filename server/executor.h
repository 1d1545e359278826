// How a run's worker process is started and watched: on this machine (process) or as a
// Slurm job (slurm). The daemon's worker link (run_engine_remote.cc) talks to the worker;
// a Launcher only starts it, says whether it still exists, and stops it.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "shearcell/proto/run.h"

namespace shearcell::server {

struct ExecutorConfig {
  std::string kind = "threads";           ///< threads, process or slurm (--executor)
  std::filesystem::path worker_binary;    ///< shearcelld-worker; default: beside shearcelld
  std::string worker_endpoint;            ///< the worker socket; default tcp://<bind>:0, kept
  double worker_timeout_seconds = 30;     ///< a silent worker is lost after this long
  std::uint64_t max_attempts = 3;         ///< workers started per run before it FAILS
  std::string slurm_partition, slurm_account;  ///< sbatch --partition, --account when set
  /// sbatch's command (tests put a wrapper first); squeue, scancel and scontrol beside it.
  std::string sbatch = "sbatch";
  /// The daemon's CURVE keypair (Z85) when it has one (--curve-secret-key): the worker socket
  /// is then encrypted, and each worker is given the public key.
  std::string curve_public, curve_secret;
};

/// What starting a worker needs.
struct LaunchRequest {
  std::string run;
  std::filesystem::path run_dir, secret_file;
  std::string endpoint;
  /// The daemon's CURVE public key file for the worker (empty: the socket is not encrypted).
  std::filesystem::path server_key_file;
  std::uint64_t attempt = 1;
  int threads = 1;            ///< numerics.threads: CPUs of the job
  std::int64_t memory_mb = 0;  ///< the job's memory limit
  std::int64_t time_minutes = 0;  ///< the job's time limit
  /// This run's sbatch --partition and --account (its labels slurm/partition and
  /// slurm/account); empty: the daemon's --slurm-partition and --slurm-account.
  std::string partition, account;
};

/// Whether a started worker still exists, as its executor sees it.
struct WorkerState {
  enum class Phase { waiting, running, gone } phase = Phase::gone;
  bool cancelled = false;  ///< gone because someone cancelled it (scancel)
  std::string detail;      ///< "exit code 0", "signal 11 (Segmentation fault)", "PREEMPTED"...
};

class Launcher {
 public:
  virtual ~Launcher() = default;
  virtual std::string kind() const = 0;
  /// Starts a worker; fills executor.job_id or executor.pid. Throws std::runtime_error
  /// naming what failed (sbatch's message, the binary that cannot be run).
  virtual void launch(const LaunchRequest& request, proto::ExecutorStatus& executor) = 0;
  virtual WorkerState poll(const std::string& run, const proto::ExecutorStatus& executor) = 0;
  /// Stops it for good (SIGKILL, scancel).
  virtual void kill(const proto::ExecutorStatus& executor) = 0;
};

/// A launcher of `config.kind` (process or slurm).
std::unique_ptr<Launcher> make_launcher(const ExecutorConfig& config);

/// Runs `argv` (no shell), waits, returns its exit status and what it wrote to stdout and
/// stderr. Throws std::runtime_error when it cannot be started.
struct CommandResult {
  int status = -1;  ///< exit code, or 128 + signal
  std::string out, err;
};
CommandResult run_command(const std::vector<std::string>& argv);

}  // namespace shearcell::server
