// The process executor end to end (issue 15): every run in a shearcelld-worker process of its
// own, talking to the daemon over the worker socket. What it must keep: the very outputs of
// the threads executor (the same driver runs in the worker), the API unchanged (live control,
// pause, resume, cancel, snapshots), and the run through the death of its worker (kill -9, a
// segfault: it resumes from its checkpoint with the same trajectory) and of the daemon (the
// workers go on and the restarted daemon reattaches to them, no run started twice).
#include <signal.h>

#include <map>

#include "executor_reference.h"

namespace shearcell::daemon_test {
namespace {

json tiny_scene(double strain) { return tiny_run_scene(strain); }

std::vector<std::string> process_flags(const std::vector<std::string>& more = {}) {
  std::vector<std::string> flags = {"--executor", "process", "--worker-timeout-seconds", "5"};
  flags.insert(flags.end(), more.begin(), more.end());
  return flags;
}

bool process_alive(std::int64_t pid) { return pid > 0 && ::kill(static_cast<pid_t>(pid), 0) == 0; }

std::int64_t worker_pid(httplib::Client& c, const std::string& id) {
  const json run = wait_for(c, id, [](const json& r) {
    return r["status"].contains("executor") && r["status"]["executor"].contains("pid") &&
           r["status"]["executor"].contains("host");
  });
  return run["status"]["executor"].value("pid", std::int64_t{0});
}

/// Waits until the run's directory holds a checkpoint taken well into the shear.
void wait_for_shear_checkpoint(httplib::Client& c, const Daemon& d, const std::string& id,
                               double strain) {
  wait_shearing(c, id, strain);
  const fs::path checkpoint = d.data_root() / "runs" / id / "checkpoint.bin";
  const auto deadline = Clock::now() + 20s;
  // Checkpoints come every 0.5 s (Daemon's --checkpoint-seconds): two intervals on.
  while (!fs::exists(checkpoint) && Clock::now() < deadline) std::this_thread::sleep_for(20ms);
  std::this_thread::sleep_for(1100ms);
}

TEST(ProcessExecutor, GivesTheOutputsOfTheThreadsExecutor) {
  const json scene = tiny_scene(3);
  const auto reference = threads_reference({scene})[0];

  const fs::path dir = scratch("process_same");
  Daemon d(dir, dir / "data", process_flags());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  const json done = wait_state(c, id, "SUCCEEDED", 60s);
  const json& executor = done["status"]["executor"];
  EXPECT_EQ(executor["kind"], "process");
  EXPECT_EQ(executor["attempt"], 1);
  EXPECT_GT(executor.value("pid", 0), 0);
  EXPECT_FALSE(executor.value("host", "").empty());
  // The worker wrote them in the run's directory; the daemon serves them as its own.
  EXPECT_EQ(trajectory_files(d.data_root(), id), reference);
  const auto served = c.Get(("/v1/runs/" + id + "/files/timeseries.csv").c_str());
  ASSERT_TRUE(served);
  EXPECT_EQ(served->body, reference.at("timeseries.csv"));
  // The secret that admits the worker is readable by the daemon's user alone.
  const auto perms = fs::status(d.data_root() / "runs" / id / ".worker-secret").permissions();
  EXPECT_EQ(perms & (fs::perms::group_all | fs::perms::others_all), fs::perms::none);
  EXPECT_EQ(d.terminate(), 0);  // a SIGKILL would leave the worker waiting for its last ack
}

TEST(ProcessExecutor, AKilledWorkerResumesFromItsCheckpointWithTheSameTrajectory) {
  const json scene = tiny_scene(40);  // some 10 s of shear: time to kill it midway
  const auto reference = threads_reference({scene})[0];

  const fs::path dir = scratch("process_kill");
  Daemon d(dir, dir / "data", process_flags());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
  const std::int64_t pid = worker_pid(c, id);
  wait_for_shear_checkpoint(c, d, id, 2);
  ASSERT_EQ(state_of(get_run(c, id)), "RUNNING");
  ASSERT_EQ(::kill(static_cast<pid_t>(pid), SIGKILL), 0);

  const json done = wait_state(c, id, "SUCCEEDED", 60s);
  EXPECT_EQ(done["status"]["executor"]["attempt"], 2) << "one worker lost, one more started";
  EXPECT_NE(done["status"]["executor"]["pid"].get<std::int64_t>(), pid);
  EXPECT_EQ(trajectory_files(d.data_root(), id), reference)
      << "a resume from the checkpoint is the uninterrupted trajectory, byte for byte";
  const std::string log = read_text(d.log());
  EXPECT_NE(log.find("signal 9"), std::string::npos) << log;
  EXPECT_EQ(d.terminate(), 0);  // a SIGKILL would leave the worker waiting for its last ack
}

TEST(ProcessExecutor, ASegfaultingRunLeavesTheOthersAndTheDaemonAliveAndFailsAfterItsAttempts) {
  const fs::path dir = scratch("process_segv");
  Daemon d(dir, dir / "data", process_flags({"--max-attempts", "2"}));
  d.start();
  auto c = d.client();
  const std::string doomed = submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"];
  const std::string other = submit(c, {{"scene", tiny_scene(8)}})["metadata"]["id"];
  // Each of its workers segfaults (SIGSEGV, as a bug in its code would raise), twice.
  std::int64_t last = 0;
  for (int attempt = 1; attempt <= 2; ++attempt) {
    const json run = wait_for(c, doomed, [&](const json& r) {
      const json& x = r["status"].value("executor", json::object());
      return x.value("attempt", 0) == attempt && x.contains("host") &&
             x.value("pid", std::int64_t{0}) != last;
    });
    last = run["status"]["executor"]["pid"].get<std::int64_t>();
    ASSERT_EQ(::kill(static_cast<pid_t>(last), SIGSEGV), 0);
  }
  const json failed = wait_state(c, doomed, "FAILED", 30s);
  EXPECT_NE(failed["status"].value("error", "").find("signal 11"), std::string::npos)
      << failed["status"].dump();
  EXPECT_EQ(failed["status"]["executor"]["attempt"], 2);
  // The other run and the daemon never noticed.
  EXPECT_EQ(state_of(wait_state(c, other, "SUCCEEDED", 60s)), "SUCCEEDED");
  EXPECT_EQ(c.Get("/livez")->status, 200);
}

TEST(ProcessExecutor, ServesControlPauseResumeCancelAndSnapshotsThroughTheWorker) {
  const fs::path dir = scratch("process_api");
  Daemon d(dir, dir / "data", process_flags());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"];
  const std::string path = "/v1/runs/" + id;
  wait_shearing(c, id, 0.2);

  // A live setpoint change takes effect at a step of the worker's, recorded in control.log.
  const auto patched =
      c.Patch(path.c_str(), R"({"pressure": 1.5})", "application/merge-patch+json");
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

  // The grains as they are now, from the worker.
  const auto snapshot = c.Get((path + "/snapshot").c_str());
  ASSERT_TRUE(snapshot);
  EXPECT_EQ(snapshot->status, 200) << snapshot->body;
  EXPECT_EQ(body_of(snapshot)["body"]["count"], 100) << snapshot->body.substr(0, 300);

  // Pause: the worker checkpoints and exits; resume: a new worker resumes from there.
  const std::int64_t first = worker_pid(c, id);
  const auto paused = c.Post((path + ":pause").c_str());
  ASSERT_TRUE(paused);
  EXPECT_EQ(state_of(body_of(paused)), "PAUSED") << paused->body;
  const std::uint64_t paused_step = get_run(c, id)["status"]["step"];
  const auto exited = Clock::now() + 10s;
  while (process_alive(first) && Clock::now() < exited) std::this_thread::sleep_for(20ms);
  EXPECT_FALSE(process_alive(first)) << "a paused run holds no process";
  ASSERT_TRUE(c.Post((path + ":resume").c_str()));
  const json resumed = wait_for(c, id, [&](const json& r) {
    return state_of(r) == "RUNNING" && r["status"]["step"].get<std::uint64_t>() > paused_step;
  });
  EXPECT_EQ(resumed["status"]["executor"]["attempt"], 2);

  const auto cancelled = c.Post((path + ":cancel").c_str());
  ASSERT_TRUE(cancelled);
  EXPECT_EQ(state_of(body_of(cancelled)), "CANCELLED") << cancelled->body;
  const json summary = json::parse(read_text(d.data_root() / "runs" / id / "summary.json"));
  EXPECT_EQ(summary["status"], "cancelled");
}

TEST(ProcessExecutor, ADaemonKilledMidRunReattachesToItsWorkersWithoutStartingThemTwice) {
  const json scene = tiny_scene(25);
  const auto reference = threads_reference({scene})[0];

  const fs::path dir = scratch("process_reattach");
  Daemon d(dir, dir / "data", process_flags());
  d.start();
  auto c = std::make_unique<httplib::Client>(d.client());
  const std::string id = submit(*c, {{"scene", scene}})["metadata"]["id"];
  const std::int64_t pid = worker_pid(*c, id);
  wait_shearing(*c, id, 1);
  d.kill9();
  ASSERT_TRUE(process_alive(pid)) << "the worker outlives the daemon";
  std::this_thread::sleep_for(1s);  // it computes and keeps what it cannot send
  d.start();
  c = std::make_unique<httplib::Client>(d.client());

  const json done = wait_state(*c, id, "SUCCEEDED", 60s);
  EXPECT_EQ(done["status"]["executor"]["attempt"], 1) << "reattached, not started again";
  EXPECT_EQ(done["status"]["executor"]["pid"], pid);
  EXPECT_EQ(trajectory_files(d.data_root(), id), reference);
  // Every sample reached the restarted daemon's series too.
  const auto served = c->Get(("/v1/runs/" + id + "/files/timeseries.csv").c_str());
  ASSERT_TRUE(served);
  EXPECT_EQ(served->body, reference.at("timeseries.csv"));
  EXPECT_NE(read_text(d.log()).find("reattaching"), std::string::npos) << read_text(d.log());
}

TEST(ProcessExecutor, RefusesAWorkerWithTheWrongSecret) {
  const fs::path dir = scratch("process_secret");
  Daemon d(dir, dir / "data", process_flags());
  d.start();
  auto c = d.client();
  const std::string id = submit(c, {{"scene", tiny_scene(5000)}})["metadata"]["id"];
  wait_shearing(c, id, 0.1);
  std::string endpoint = read_text(d.data_root() / "worker-endpoint");
  while (!endpoint.empty() && endpoint.back() == '\n') endpoint.pop_back();

  zmq::context_t context(1);
  zmq::socket_t impostor(context, zmq::socket_type::dealer);
  impostor.set(zmq::sockopt::linger, 0);
  impostor.set(zmq::sockopt::rcvtimeo, 5000);
  impostor.connect(endpoint);
  const std::string hello =
      json{{"run", id}, {"secret", std::string(64, '0')}, {"attempt", 9}, {"running", true}}.dump();
  impostor.send(zmq::buffer(std::string("hello")), zmq::send_flags::sndmore);
  impostor.send(zmq::buffer(hello));
  zmq::message_t type, body;
  ASSERT_TRUE(impostor.recv(type));
  ASSERT_TRUE(impostor.recv(body));
  EXPECT_EQ(type.to_string(), "refused");
  // It got nothing of the run, and the run goes on with its own worker.
  EXPECT_EQ(json::parse(body.to_string()).value("reason", "").find("wrong secret"), 0u);
  EXPECT_EQ(state_of(get_run(c, id)), "RUNNING");
  EXPECT_NE(read_text(d.log()).find("wrong secret"), std::string::npos);
  ASSERT_TRUE(c.Post(("/v1/runs/" + id + ":cancel").c_str()));
}

}  // namespace
}  // namespace shearcell::daemon_test
