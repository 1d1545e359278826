#include "executor.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>

extern char** environ;

namespace shearcell::server {

namespace {

std::string errno_text(int e) { return std::strerror(e); }

std::vector<char*> c_argv(const std::vector<std::string>& argv) {
  std::vector<char*> out;
  for (const std::string& a : argv) out.push_back(const_cast<char*>(a.c_str()));
  out.push_back(nullptr);
  return out;
}

std::string signal_text(int sig) {
  const char* name = ::strsignal(sig);
  return "signal " + std::to_string(sig) + (name ? std::string(" (") + name + ")" : "");
}

std::string trim(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ')) s.pop_back();
  return s;
}

/// The command line of process `pid` (NUL-separated words), empty when it does not exist.
std::string cmdline_of(std::int64_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/cmdline", std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// ---------------------------------------------------------------------------------------------

class ProcessLauncher : public Launcher {
 public:
  explicit ProcessLauncher(ExecutorConfig config) : config_(std::move(config)) {}
  std::string kind() const override { return "process"; }

  void launch(const LaunchRequest& r, proto::ExecutorStatus& executor) override {
    std::vector<std::string> argv = {config_.worker_binary.string(),
                                           "--connect", r.endpoint,
                                           "--run", r.run,
                                           "--run-dir", r.run_dir.string(),
                                           "--secret-file", r.secret_file.string(),
                                           "--attempt", std::to_string(r.attempt)};
    if (!r.server_key_file.empty()) {
      argv.push_back("--server-key");
      argv.push_back(r.server_key_file.string());
    }
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    const std::string log = (r.run_dir / "worker.log").string();
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_APPEND,
                                     0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    posix_spawnattr_t attr;
    posix_spawnattr_init(&attr);
    // Its own process group: a Ctrl-C of the daemon's terminal is not the worker's to take.
    // The daemon blocks SIGTERM in every thread (it takes it with sigwait): the worker must
    // not inherit that, or a stop could never reach it.
    sigset_t none;
    sigemptyset(&none);
    posix_spawnattr_setsigmask(&attr, &none);
    posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETPGROUP | POSIX_SPAWN_SETSIGMASK);
    posix_spawnattr_setpgroup(&attr, 0);
    pid_t pid = 0;
    auto args = c_argv(argv);
    const int rc = ::posix_spawn(&pid, args[0], &actions, &attr, args.data(), environ);
    posix_spawn_file_actions_destroy(&actions);
    posix_spawnattr_destroy(&attr);
    if (rc != 0)
      throw std::runtime_error("cannot start the worker " + argv[0] + ": " + errno_text(rc));
    executor.pid = pid;
    executor.job_id.clear();
  }

  WorkerState poll(const std::string& run, const proto::ExecutorStatus& executor) override {
    WorkerState s;
    if (executor.pid <= 0) return s;
    int status = 0;
    const pid_t got = ::waitpid(static_cast<pid_t>(executor.pid), &status, WNOHANG);
    if (got == executor.pid) {
      s.detail = WIFSIGNALED(status) ? signal_text(WTERMSIG(status))
                                     : "exit code " + std::to_string(WEXITSTATUS(status));
      return s;
    }
    if (got == 0) {
      s.phase = WorkerState::Phase::running;
      return s;
    }
    // Not our child (a worker started by the daemon before a restart): alive while a process
    // with that pid runs the worker of this run.
    const std::string cmdline = cmdline_of(executor.pid);
    if (cmdline.find(config_.worker_binary.filename().string()) != std::string::npos &&
        cmdline.find(std::string("--run") + '\0' + run + '\0') != std::string::npos) {
      s.phase = WorkerState::Phase::running;
      return s;
    }
    s.detail = "the worker process " + std::to_string(executor.pid) + " is gone";
    return s;
  }

  void kill(const proto::ExecutorStatus& executor) override {
    if (executor.pid > 0) ::kill(static_cast<pid_t>(executor.pid), SIGKILL);
  }

 private:
  ExecutorConfig config_;
};

// ---------------------------------------------------------------------------------------------

class SlurmLauncher : public Launcher {
 public:
  explicit SlurmLauncher(ExecutorConfig config) : config_(std::move(config)) {
    const std::filesystem::path sbatch = config_.sbatch;
    dir_ = sbatch.has_parent_path() ? sbatch.parent_path() : std::filesystem::path();
  }
  std::string kind() const override { return "slurm"; }

  void launch(const LaunchRequest& r, proto::ExecutorStatus& executor) override {
    // The job script, kept in the run's directory so that what ran can be read after.
    std::ostringstream script;
    script << "#!/bin/sh\n"
           << "# The worker of shearcell run " << r.run << ", attempt " << r.attempt
           << " (written by shearcelld).\n"
           << "exec " << quote(config_.worker_binary.string()) << " --connect "
           << quote(r.endpoint) << " --run " << r.run << " --run-dir "
           << quote(r.run_dir.string()) << " --secret-file " << quote(r.secret_file.string())
           << " --attempt " << r.attempt
           << (r.server_key_file.empty() ? std::string()
                                         : " --server-key " + quote(r.server_key_file.string()))
           << "\n";
    const std::filesystem::path path = r.run_dir / "job.sh";
    {
      std::ofstream out(path);
      out << script.str();
      if (!out) throw std::runtime_error("cannot write " + path.string());
    }
    std::vector<std::string> argv = {config_.sbatch, "--parsable",
                                     "--job-name=" + r.run,
                                     "--cpus-per-task=" + std::to_string(std::max(r.threads, 1)),
                                     "--output=" + (r.run_dir / "slurm-%j.out").string(),
                                     "--chdir=" + r.run_dir.string(),
                                     // Preempted or its node lost: Slurm starts it again, and
                                     // the worker resumes from the checkpoint.
                                     "--requeue"};
    if (r.memory_mb > 0) argv.push_back("--mem=" + std::to_string(r.memory_mb) + "M");
    if (r.time_minutes > 0) argv.push_back("--time=" + std::to_string(r.time_minutes));
    const std::string& partition = r.partition.empty() ? config_.slurm_partition : r.partition;
    const std::string& account = r.account.empty() ? config_.slurm_account : r.account;
    if (!partition.empty()) argv.push_back("--partition=" + partition);
    if (!account.empty()) argv.push_back("--account=" + account);
    argv.push_back(path.string());
    const CommandResult result = run_command(argv);
    if (result.status != 0)
      throw std::runtime_error("sbatch failed (" + std::to_string(result.status) +
                               "): " + trim(result.err.empty() ? result.out : result.err));
    std::string id = trim(result.out);
    if (const auto semicolon = id.find(';'); semicolon != std::string::npos) id.resize(semicolon);
    if (id.empty() || id.find_first_not_of("0123456789") != std::string::npos)
      throw std::runtime_error("sbatch answered no job id: " + trim(result.out));
    executor.job_id = id;
    executor.pid = 0;
  }

  WorkerState poll(const std::string&, const proto::ExecutorStatus& executor) override {
    WorkerState s;
    if (executor.job_id.empty()) return s;
    const std::string state = job_state(executor.job_id);
    s.detail = state.empty() ? "job " + executor.job_id + " unknown to Slurm" : state;
    if (state == "PENDING" || state == "CONFIGURING" || state == "REQUEUED" ||
        state == "REQUEUE_HOLD" || state == "REQUEUE_FED" || state == "RESIZING" ||
        state == "SUSPENDED")
      s.phase = WorkerState::Phase::waiting;
    else if (state == "RUNNING" || state == "COMPLETING" || state == "STAGE_OUT" ||
             state == "SIGNALING")
      s.phase = WorkerState::Phase::running;
    s.cancelled = state == "CANCELLED";
    return s;
  }

  void kill(const proto::ExecutorStatus& executor) override {
    if (!executor.job_id.empty()) run_command({tool("scancel"), executor.job_id});
  }

 private:
  std::string tool(const char* name) const { return dir_.empty() ? name : (dir_ / name).string(); }

  /// squeue's state while the job is queued or running; scontrol's after (Slurm forgets a
  /// finished job after MinJobAge, 300 s by default); empty when neither knows it.
  std::string job_state(const std::string& id) const {
    const CommandResult q = run_command({tool("squeue"), "-h", "-j", id, "-o", "%T"});
    if (q.status == 0 && !trim(q.out).empty()) return trim(q.out);
    const CommandResult c = run_command({tool("scontrol"), "-o", "show", "job", id});
    const auto at = c.out.find("JobState=");
    if (c.status != 0 || at == std::string::npos) return {};
    const auto from = at + 9;
    return c.out.substr(from, c.out.find_first_of(" \n", from) - from);
  }

  static std::string quote(const std::string& s) {
    std::string out = "'";
    for (char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
    return out + "'";
  }

  ExecutorConfig config_;
  std::filesystem::path dir_;
};

}  // namespace

std::unique_ptr<Launcher> make_launcher(const ExecutorConfig& config) {
  if (config.kind == "process") return std::make_unique<ProcessLauncher>(config);
  if (config.kind == "slurm") return std::make_unique<SlurmLauncher>(config);
  return nullptr;
}

CommandResult run_command(const std::vector<std::string>& argv) {
  int out_pipe[2], err_pipe[2];
  if (::pipe2(out_pipe, O_CLOEXEC) != 0) throw std::runtime_error("pipe: " + errno_text(errno));
  if (::pipe2(err_pipe, O_CLOEXEC) != 0) {
    ::close(out_pipe[0]);
    ::close(out_pipe[1]);
    throw std::runtime_error("pipe: " + errno_text(errno));
  }
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_adddup2(&actions, out_pipe[1], 1);
  posix_spawn_file_actions_adddup2(&actions, err_pipe[1], 2);
  posix_spawnattr_t attr;
  posix_spawnattr_init(&attr);
  sigset_t none;
  sigemptyset(&none);
  posix_spawnattr_setsigmask(&attr, &none);
  posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETSIGMASK);
  pid_t pid = 0;
  auto args = c_argv(argv);
  const int rc = ::posix_spawnp(&pid, args[0], &actions, &attr, args.data(), environ);
  posix_spawnattr_destroy(&attr);
  posix_spawn_file_actions_destroy(&actions);
  ::close(out_pipe[1]);
  ::close(err_pipe[1]);
  CommandResult result;
  if (rc != 0) {
    ::close(out_pipe[0]);
    ::close(err_pipe[0]);
    throw std::runtime_error("cannot run " + argv[0] + ": " + errno_text(rc));
  }
  pollfd fds[2] = {{out_pipe[0], POLLIN, 0}, {err_pipe[0], POLLIN, 0}};
  std::string* sinks[2] = {&result.out, &result.err};
  int open_fds = 2;
  while (open_fds > 0) {
    if (::poll(fds, 2, -1) < 0) {
      if (errno == EINTR) continue;
      break;
    }
    for (int k = 0; k < 2; ++k) {
      if (fds[k].fd < 0 || !(fds[k].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      char buffer[4096];
      const ssize_t n = ::read(fds[k].fd, buffer, sizeof buffer);
      if (n > 0) {
        sinks[k]->append(buffer, static_cast<std::size_t>(n));
      } else if (n == 0 || errno != EINTR) {
        ::close(fds[k].fd);
        fds[k].fd = -1;
        --open_fds;
      }
    }
  }
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  result.status = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return result;
}

}  // namespace shearcell::server
