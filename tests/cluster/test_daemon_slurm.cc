// The slurm executor end to end (issue 15), on the localhost Slurm cluster of the fixture
// (slurm-up.sh): every run an sbatch job running shearcelld-worker. What it must keep: the
// outputs of the threads executor, live control through the job, scancel as CANCELLED, a
// worker killed inside its job resumed from its checkpoint in a new job with the same
// trajectory, and a daemon killed while its jobs run reattached to them (no job started twice,
// no sample lost). Skipped (ctest: Skipped) where no cluster answers, except under CI=true
// as root, where the fixture must have brought one up.
#include <signal.h>

#include <map>
#include <set>

#include "../client/run_shell.h"
#include "../server/executor_reference.h"

namespace shearcell::daemon_test {
namespace {

/// stdout of a shell command line.
std::string shell(const std::string& command) {
  return shearcell::testing::run_shell(command).output;
}

/// The cluster answers (sinfo shows a node that can take work).
bool cluster_up() {
  const std::string nodes = shell("sinfo -h -o %t 2>/dev/null");
  return nodes.find("idle") != std::string::npos || nodes.find("mix") != std::string::npos ||
         nodes.find("alloc") != std::string::npos;
}

#define REQUIRE_CLUSTER()                                                                  \
  do {                                                                                     \
    if (!cluster_up()) {                                                                   \
      const char* ci = std::getenv("CI");                                                  \
      if (ci && std::string(ci) == "true" && ::geteuid() == 0)                              \
        FAIL() << "CI as root: tests/cluster/slurm-up.sh should have brought Slurm up";     \
      GTEST_SKIP() << "no Slurm cluster answers sinfo (tests/cluster/slurm-up.sh as root)"; \
    }                                                                                      \
  } while (0)

json tiny_scene(double strain, std::uint64_t seed = 1) { return tiny_run_scene(strain, seed); }

/// Ends every job of a test's runs when the test ends, so that a failed test leaves no job
/// holding the node's CPUs for the tests after it (a daemon that stops leaves its jobs on, by
/// design); on a failure it prints what Slurm saw, for the CI log. Jobs are named after runs.
class ClusterScope {
 public:
  explicit ClusterScope(fs::path data_root) : runs_(std::move(data_root) / "runs") {}
  ~ClusterScope() {
    if (::testing::Test::HasFailure())
      std::cerr << "--- squeue\n" << shell("squeue -l 2>&1") << "--- sinfo\n"
                << shell("sinfo -N -l 2>&1") << "--- slurmctld.log\n"
                << shell("tail -n 40 /tmp/shearcell-slurm/log/slurmctld.log 2>&1");
    std::error_code ec;
    for (const auto& run : fs::directory_iterator(runs_, ec))
      shell("scancel -n " + run.path().filename().string() + " 2>/dev/null");
  }

 private:
  fs::path runs_;
};

std::vector<std::string> slurm_flags() {
  return {"--executor", "slurm", "--worker-timeout-seconds", "10"};
}

std::string job_of(httplib::Client& c, const std::string& id) {
  const json run = wait_for(
      c, id, [](const json& r) { return r["status"].value("executor", json::object()).contains("job_id"); },
      60s);
  return run["status"]["executor"].value("job_id", "");
}

/// RUNNING and shearing past `strain`; a job may wait in Slurm's queue first.
void shearing_past(httplib::Client& c, const std::string& id, double strain) {
  wait_for(
      c, id,
      [&](const json& r) {
        return state_of(r) == "RUNNING" && r["status"]["phase"] == "shear" &&
               r["status"]["strain"].get<double>() > strain;
      },
      120s);
}

/// Jobs Slurm has queued or running under the run's name.
std::size_t jobs_named(const std::string& id) {
  std::istringstream lines(shell("squeue -h -n " + id + " -o %i 2>/dev/null"));
  std::size_t n = 0;
  for (std::string line; std::getline(lines, line);)
    if (!line.empty()) ++n;
  return n;
}

TEST(SlurmExecutor, AnEightRunSweepSucceedsWithTheOutputsOfTheThreadsExecutor) {
  REQUIRE_CLUSTER();
  std::vector<json> scenes;
  for (std::uint64_t k = 1; k <= 8; ++k) scenes.push_back(tiny_scene(2, k));
  const auto reference = threads_reference(scenes);

  const fs::path dir = scratch("slurm_sweep");
  Daemon d(dir, dir / "data", slurm_flags());
  const ClusterScope scope(d.data_root());
  d.set_workers(8);
  d.start();
  auto c = d.client();
  std::vector<std::string> ids;
  for (const json& s : scenes) ids.push_back(submit(c, {{"scene", s}})["metadata"]["id"]);
  std::set<std::string> jobs;
  for (std::size_t k = 0; k < ids.size(); ++k) {
    const json done = wait_state(c, ids[k], "SUCCEEDED", 180s);
    const json& x = done["status"]["executor"];
    EXPECT_EQ(x["kind"], "slurm");
    EXPECT_EQ(x["attempt"], 1);
    jobs.insert(x.value("job_id", ""));
    EXPECT_EQ(trajectory_files(d.data_root(), ids[k]), reference[k]) << "run " << k;
  }
  EXPECT_EQ(jobs.size(), 8u) << "one job per run";
}

TEST(SlurmExecutor, TakesALivePressureChangeAtAStep) {
  REQUIRE_CLUSTER();
  const fs::path dir = scratch("slurm_control");
  Daemon d(dir, dir / "data", slurm_flags());
  const ClusterScope scope(d.data_root());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"];
  shearing_past(c, id, 0.2);
  const auto patched = c.Patch(("/v1/runs/" + id).c_str(), R"({"pressure": 1.5})",
                               "application/merge-patch+json");
  ASSERT_TRUE(patched);
  ASSERT_EQ(patched->status, 200) << patched->body;
  wait_for(c, id, [](const json& r) { return r["status"]["observed_generation"] == 2; });
  std::vector<json> history;
  {
    std::istringstream lines(read_text(d.data_root() / "runs" / id / "control.log"));
    for (std::string line; std::getline(lines, line);) history.push_back(json::parse(line));
  }
  ASSERT_EQ(history.size(), 2u);
  EXPECT_EQ(history[1]["control"]["pressure"], 1.5);
  EXPECT_GT(history[1]["step"].get<std::uint64_t>(), 0u);
  ASSERT_TRUE(c.Post(("/v1/runs/" + id + ":cancel").c_str()));
  EXPECT_EQ(state_of(wait_state(c, id, "CANCELLED", 30s)), "CANCELLED");
}

TEST(SlurmExecutor, TakesThePartitionOfARunFromItsLabelsAndSaysWhySlurmRefusesIt) {
  REQUIRE_CLUSTER();
  const fs::path dir = scratch("slurm_partition");
  Daemon d(dir, dir / "data", slurm_flags());
  const ClusterScope scope(d.data_root());
  d.start();
  auto c = d.client();
  // The cluster has the partition "debug" alone.
  const std::string good =
      submit(c, {{"scene", tiny_scene(0.5)}, {"labels", {{"slurm/partition", "debug"}}}})
          ["metadata"]["id"];
  const std::string bad =
      submit(c, {{"scene", tiny_scene(0.5)}, {"labels", {{"slurm/partition", "nosuchpart"}}}})
          ["metadata"]["id"];
  EXPECT_EQ(state_of(wait_state(c, good, "SUCCEEDED", 120s)), "SUCCEEDED");
  const json failed = wait_state(c, bad, "FAILED", 60s);
  const std::string error = failed["status"].value("error", "");
  EXPECT_NE(error.find("sbatch failed"), std::string::npos) << error;
  EXPECT_NE(error.find("artition"), std::string::npos) << "names the partition: " << error;
}

TEST(SlurmExecutor, ScancelOfARunningJobLeavesItsRunCancelled) {
  REQUIRE_CLUSTER();
  const fs::path dir = scratch("slurm_scancel");
  Daemon d(dir, dir / "data", slurm_flags());
  const ClusterScope scope(d.data_root());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"];
  const std::string job = job_of(c, id);
  wait_for(c, id, [](const json& r) { return r["status"]["phase"] == "shear"; }, 120s);
  shell("scancel " + job);
  const json cancelled = wait_state(c, id, "CANCELLED", 60s);
  EXPECT_EQ(cancelled["status"]["executor"]["job_id"], job);
  EXPECT_EQ(cancelled["status"]["executor"]["attempt"], 1) << "no new job for a cancelled one";
  // Slurm lists the job COMPLETING until its worker has exited.
  const auto deadline = std::chrono::steady_clock::now() + 60s;
  while (jobs_named(id) != 0 && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(200ms);
  EXPECT_EQ(jobs_named(id), 0u);
}

TEST(SlurmExecutor, AWorkerKilledInItsJobResumesInANewJobWithTheSameTrajectory) {
  REQUIRE_CLUSTER();
  const json scene = tiny_scene(40);  // some 10 s of shear: time to kill it midway
  const auto reference = threads_reference({scene});
  const fs::path dir = scratch("slurm_kill_worker");
  Daemon d(dir, dir / "data", slurm_flags());
  const ClusterScope scope(d.data_root());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  const std::string job = job_of(c, id);
  const json running = wait_for(c, id, [](const json& r) {
    return r["status"]["executor"].contains("pid") && r["status"]["phase"] == "shear" &&
           r["status"]["strain"].get<double>() > 2;
  });
  std::this_thread::sleep_for(1100ms);  // a checkpoint into the shear (every 0.5 s)
  const auto pid = running["status"]["executor"]["pid"].get<std::int64_t>();
  ASSERT_EQ(::kill(static_cast<pid_t>(pid), SIGKILL), 0);
  const json done = wait_state(c, id, "SUCCEEDED", 120s);
  EXPECT_EQ(done["status"]["executor"]["attempt"], 2);
  EXPECT_NE(done["status"]["executor"]["job_id"], job) << "a new job";
  EXPECT_EQ(trajectory_files(d.data_root(), id), reference[0]);
}

TEST(SlurmExecutor, ARequeuedJobRunsAgainUnderItsIdAndResumesWithTheSameTrajectory) {
  REQUIRE_CLUSTER();
  const json scene = tiny_scene(40);
  const auto reference = threads_reference({scene});
  const fs::path dir = scratch("slurm_requeue");
  Daemon d(dir, dir / "data", slurm_flags());
  const ClusterScope scope(d.data_root());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  const std::string job = job_of(c, id);
  shearing_past(c, id, 2);
  // As a preemption would: Slurm stops the job (SIGTERM: the worker checkpoints) and queues
  // it again under the same id.
  std::string requeued = shell("scontrol requeue " + job + " 2>&1");
  for (int k = 0; k < 20 && requeued.find("pending") != std::string::npos; ++k) {
    std::this_thread::sleep_for(500ms);  // Slurm may not yet list it as running
    requeued = shell("scontrol requeue " + job + " 2>&1");
  }
  ASSERT_EQ(requeued, "") << requeued;
  // Slurm holds a requeued job for about two minutes (its EligibleTime) before it runs again.
  const json done = wait_state(c, id, "SUCCEEDED", 300s);
  EXPECT_EQ(done["status"]["executor"]["job_id"], job) << "the same job, run again";
  EXPECT_EQ(done["status"]["executor"]["attempt"], 1) << "not a lost worker";
  EXPECT_EQ(trajectory_files(d.data_root(), id), reference[0]);
  EXPECT_NE(read_text(d.log()).find("requeued"), std::string::npos) << read_text(d.log());
}

TEST(SlurmExecutor, ADaemonKilledWhileJobsRunReattachesWithoutADuplicateJob) {
  REQUIRE_CLUSTER();
  const json scene = tiny_scene(25);
  const auto reference = threads_reference({scene});
  const fs::path dir = scratch("slurm_reattach");
  Daemon d(dir, dir / "data", slurm_flags());
  const ClusterScope scope(d.data_root());
  d.start();
  auto c = std::make_unique<httplib::Client>(d.client());
  const std::string id = submit(*c, {{"scene", scene}})["metadata"]["id"];
  const std::string job = job_of(*c, id);
  shearing_past(*c, id, 1);
  d.kill9();
  std::this_thread::sleep_for(1s);
  EXPECT_EQ(jobs_named(id), 1u) << "the job runs on without its daemon";
  d.start();
  c = std::make_unique<httplib::Client>(d.client());
  const json done = wait_state(*c, id, "SUCCEEDED", 120s);
  EXPECT_EQ(done["status"]["executor"]["job_id"], job) << "reattached to the same job";
  EXPECT_EQ(done["status"]["executor"]["attempt"], 1);
  EXPECT_EQ(trajectory_files(d.data_root(), id), reference[0]);
  const auto served = c->Get(("/v1/runs/" + id + "/files/timeseries.csv").c_str());
  ASSERT_TRUE(served);
  EXPECT_EQ(served->body, reference[0].at("timeseries.csv")) << "no sample lost";
}

}  // namespace
}  // namespace shearcell::daemon_test
