// The daemon subcommands of `shearcell` end to end: each test starts the real shearcelld on
// free loopback ports (--http-port 0 --zmq-*-port 0 --ports-file) with a scratch data root
// and drives it through the binary, as a user or a script does, checking outputs and exit
// codes (0 ok, 2 bad arguments or scene, 3 run failed, 6 unreachable, 7 protocol, 8 not
// found, 9 refused). The protocol-version and silent-daemon cases use a fake ROUTER in this
// process. Scenes are tiny (100 grains: a strain of 0.5 takes about a second).
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cstdlib>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <regex>
#include <string>
#include <thread>
#include <vector>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "cli_process.h"
#include "daemon_process.h"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;
using shearcell::daemon_test::read_text;
using shearcell::testing::CliResult;

json tiny_scene(double strain = 0.5) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}}}};
}

fs::path write_json_file(const fs::path& path, const json& document) {
  std::ofstream(path) << document.dump(2);
  return path;
}

/// A TCP port on loopback that nobody listens on (bound, then closed).
int unused_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  address.sin_port = 0;
  ::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof address);
  socklen_t length = sizeof address;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length);
  ::close(fd);
  return ntohs(address.sin_port);
}

/// shearcelld as a child process on free loopback ports (daemon_process.h's Daemon) with a
/// scratch data root, stopped with SIGTERM; the `shearcell` binary pointed at its control socket.
class Daemon {
 public:
  explicit Daemon(std::vector<std::string> extra = {})
      : dir_{shearcell::daemon_test::scratch("cli")},
        process_(dir_.path, dir_.path / "data", std::move(extra)) {
    process_.start();
    if (!::testing::Test::HasFatalFailure()) server_ = process_.zmq_endpoint("control");
  }
  ~Daemon() {
    process_.terminate();  // SIGKILL by process_ if it does not exit
  }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  const std::string& server() const { return server_; }
  const fs::path& dir() const { return dir_.path; }

  /// `shearcell ARGS --server THIS`.
  CliResult cli(const std::string& arguments) const {
    return shearcell::testing::run_cli(arguments + " --server " + server_);
  }

 private:
  /// Removed once process_ (declared after it) has stopped.
  struct ScratchDir {
    fs::path path;
    ~ScratchDir() {
      std::error_code ec;
      fs::remove_all(path, ec);
    }
  };
  ScratchDir dir_;
  shearcell::daemon_test::Daemon process_;
  std::string server_;
};

std::string first_run_id(const std::string& output) {
  static const std::regex id(R"(r-[0-9a-f]{12})");
  std::smatch m;
  return std::regex_search(output, m, id) ? std::string(m[0]) : std::string();
}

/// Polls `get -o json` until `done` holds.
json wait_for(const Daemon& d, const std::string& id, const std::function<bool(const json&)>& done,
              std::chrono::milliseconds timeout = 30s) {
  const auto deadline = Clock::now() + timeout;
  json run;
  while (Clock::now() < deadline) {
    const CliResult r = d.cli("get " + id + " -o json");
    if (r.exit_code == 0) {
      run = json::parse(r.output, nullptr, false);
      if (run.is_object() && done(run)) return run;
    }
    std::this_thread::sleep_for(100ms);
  }
  ADD_FAILURE() << "timed out waiting on " << id << ": " << run.dump().substr(0, 600);
  return run;
}

bool shearing(const json& run) {
  return run["status"]["state"] == "RUNNING" && run["status"]["phase"] == "shear" &&
         run["status"]["strain"].get<double>() > 0.05;
}

/// A fake daemon: a ROUTER that answers every request with `reply(header, body)` (no reply
/// when it returns nullopt).
class FakeDaemon {
 public:
  using Answer = std::function<std::optional<std::pair<json, json>>(const json&, const json&)>;
  explicit FakeDaemon(Answer answer) : answer_(std::move(answer)) {
    router_.set(zmq::sockopt::linger, 0);
    router_.bind("tcp://127.0.0.1:*");
    endpoint_ = router_.get(zmq::sockopt::last_endpoint);
    thread_ = std::thread([this] { serve(); });
  }
  ~FakeDaemon() {
    stop_ = true;
    thread_.join();
  }
  const std::string& endpoint() const { return endpoint_; }
  int requests() const { return requests_; }

 private:
  void serve() {
    while (!stop_) {
      zmq::pollitem_t item{router_.handle(), 0, ZMQ_POLLIN, 0};
      if (zmq::poll(&item, 1, std::chrono::milliseconds(50)) <= 0) continue;
      std::vector<zmq::message_t> frames;
      (void)zmq::recv_multipart(router_, std::back_inserter(frames));
      ++requests_;
      if (frames.size() != 3) continue;
      const auto reply =
          answer_(json::parse(frames[1].to_string_view()), json::parse(frames[2].to_string_view()));
      if (!reply) continue;
      std::array<zmq::message_t, 3> out{zmq::message_t(frames[0].data(), frames[0].size()),
                                        zmq::message_t(reply->first.dump()),
                                        zmq::message_t(reply->second.dump())};
      zmq::send_multipart(router_, out);
    }
  }

  zmq::context_t context_;
  zmq::socket_t router_{context_, zmq::socket_type::router};
  std::string endpoint_;
  Answer answer_;
  std::atomic<bool> stop_{false};
  std::atomic<int> requests_{0};
  std::thread thread_;
};

json reply_header(const std::string& protocol, const std::string& type, const json& request) {
  return {{"protocol", protocol},  {"type", type},
          {"run", nullptr},        {"seq", request["seq"]},
          {"generation", nullptr}, {"step", nullptr},
          {"sim_time", nullptr},   {"wall_time", "2025-06-02T09:15:42Z"}};
}

class DaemonCli : public ::testing::Test {
 protected:
  void SetUp() override {
    daemon_ = std::make_unique<Daemon>();
    ASSERT_FALSE(daemon_->server().empty());
    scratch_ = shearcell::testing::scratch_directory(
        std::string("cli_") + ::testing::UnitTest::GetInstance()->current_test_info()->name());
  }
  void TearDown() override {
    daemon_.reset();
    std::error_code ec;
    fs::remove_all(scratch_, ec);
  }
  const Daemon& daemon() const { return *daemon_; }
  fs::path scene_file(const json& scene, const std::string& name = "scene.json") const {
    return write_json_file(scratch_ / name, scene);
  }

  std::unique_ptr<Daemon> daemon_;
  fs::path scratch_;
};

// ---------------------------------------------------------------------------------------------

TEST_F(DaemonCli, SubmitWaitRunsATinySceneToSucceededAndPrintsItsResult) {
  const CliResult r =
      daemon().cli("submit " + scene_file(tiny_scene()).string() + " --wait --label suite=wait");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string id = first_run_id(r.output);
  ASSERT_FALSE(id.empty()) << r.output;
  EXPECT_NE(r.output.find(id + " (unnamed): SUCCEEDED"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("bulk: I = "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("mu* = "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("nu = "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("steady state: "), std::string::npos) << r.output;

  // The same run in list and get, as tables and as JSON.
  const CliResult table = daemon().cli("list --label suite=wait");
  ASSERT_EQ(table.exit_code, 0) << table.output;
  EXPECT_EQ(table.output.rfind("ID ", 0), 0u) << table.output;
  for (const char* column : {"STATE", "STRAIN", "STEPS/S", "MU*", "NU", "STEADY SINCE"}) {
    EXPECT_NE(table.output.find(column), std::string::npos) << column << "\n" << table.output;
  }
  EXPECT_NE(table.output.find(id + "  SUCCEEDED"), std::string::npos) << table.output;
  const CliResult listed = daemon().cli("list --state succeeded --label suite=wait -o json");
  ASSERT_EQ(listed.exit_code, 0) << listed.output;
  const json runs = json::parse(listed.output)["runs"];
  ASSERT_EQ(runs.size(), 1u);
  EXPECT_EQ(runs[0]["metadata"]["id"], id);
  EXPECT_EQ(runs[0]["metadata"]["labels"]["suite"], "wait");
  EXPECT_EQ(json::parse(daemon().cli("list --state running -o json").output)["runs"].size(), 0u);

  const CliResult got = daemon().cli("get " + id + " -o json");
  ASSERT_EQ(got.exit_code, 0) << got.output;
  const json run = json::parse(got.output);
  EXPECT_EQ(run["format"], "shearcell/run/v1");
  EXPECT_EQ(run["status"]["state"], "SUCCEEDED");
  EXPECT_GE(run["status"]["strain"].get<double>(), 0.5);
  const CliResult wide = daemon().cli("get " + id + " -o wide");
  ASSERT_EQ(wide.exit_code, 0) << wide.output;
  EXPECT_NE(wide.output.find("suite=wait"), std::string::npos) << wide.output;
}

TEST_F(DaemonCli, SubmitOverridesAndRequestIdsAreHonoured) {
  const fs::path scene = scene_file(tiny_scene());
  const CliResult r = daemon().cli("submit " + scene.string() +
                                   " --set material.friction=0.3 --set name=override"
                                   " --request-id cli-test-1 -o json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const json run = json::parse(r.output);
  EXPECT_EQ(run["spec"]["scene"]["material"]["friction"], 0.3);
  EXPECT_EQ(run["spec"]["scene"]["name"], "override");
  EXPECT_EQ(run["metadata"]["request_id"], "cli-test-1");
  // The same request id again: the same run, nothing new created.
  const CliResult again = daemon().cli("submit " + scene.string() + " --request-id cli-test-1");
  ASSERT_EQ(again.exit_code, 0) << again.output;
  EXPECT_EQ(first_run_id(again.output), run["metadata"]["id"]);
  EXPECT_EQ(json::parse(daemon().cli("list -o json").output)["runs"].size(), 1u);
}

TEST_F(DaemonCli, WatchJsonPrintsParseableLinesInSequenceOrderUntilTheRunEnds) {
  // Long enough (strain 20, a few seconds) that watch always connects while it shears.
  const CliResult submitted = daemon().cli("submit " + scene_file(tiny_scene(20.0)).string());
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string id = first_run_id(submitted.output);
  ASSERT_FALSE(id.empty());
  const CliResult r = daemon().cli("watch " + id + " --output json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::istringstream lines(r.output);
  std::string line;
  std::map<std::string, std::uint64_t> last_seq;
  std::size_t count = 0, obs = 0;
  json last_state;
  while (std::getline(lines, line)) {
    const json m = json::parse(line, nullptr, false);
    ASSERT_TRUE(m.is_object()) << "not JSON: " << line;
    ASSERT_TRUE(m.contains("topic") && m.contains("header") && m.contains("body")) << line;
    const std::string topic = m["topic"];
    EXPECT_EQ(topic.rfind("r/" + id + "/", 0), 0u) << topic;
    EXPECT_EQ(m["header"]["run"], id);
    EXPECT_EQ(m["header"]["protocol"], "shearcell/1.0");
    const std::uint64_t seq = m["header"]["seq"];
    if (last_seq.count(topic)) {
      EXPECT_GT(seq, last_seq[topic]) << topic << ": " << line;
    }
    last_seq[topic] = seq;
    if (m["header"]["type"] == "state/v1") last_state = m["body"];
    obs += m["header"]["type"] == "obs/v1";
    ++count;
  }
  EXPECT_GE(count, 3u) << r.output;
  EXPECT_GE(obs, 1u) << r.output;  // the run shears to 20 after watch starts
  ASSERT_TRUE(last_state.is_object()) << r.output;
  EXPECT_EQ(last_state["status"]["state"], "SUCCEEDED");  // it exits when the run is terminal
}

// Under stress control watch shows the Flowing / Jammed condition with I_w, the wall's
// velocity, the applied S/P and the protocol (issue 18): a tiny run on a scene ramp of S/P
// 0.1 -> 0.35 (after a long hold), watched at once piped (one line per sample), on a terminal (script(1) gives it
// a pty: the redrawn frame) and as JSON (the messages, which carry the same values).
TEST_F(DaemonCli, WatchShowsTheFlowConditionWallVelocityAndProtocolUnderStressControl) {
  json scene = tiny_scene(5000);
  scene["control"] = {{"stress_ratio", 0.1}};
  scene["run"]["protocol"] = {
      {"kind", "ramp"}, {"from", 0.1}, {"to", 0.35}, {"rate", 0.05}, {"hold", 150}};
  // The ramp ends at 155 sqrt(m/P): a few seconds, so that every watcher sees it shear.
  scene["run"]["max_time"] = 160;
  scene["run"]["sample_every_time"] = 0.5;
  scene["run"]["sample_every_strain"] = 0.5;
  scene["run"]["flow"] = {{"window", 2}};
  const CliResult submitted = daemon().cli("submit " + scene_file(scene).string());
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string id = first_run_id(submitted.output);
  ASSERT_FALSE(id.empty());
  const std::string watch = std::string(SHEARCELL_CLI) + " watch " + id + " --server " +
                            daemon().server();
  const fs::path piped = scratch_ / "piped.txt", tty = scratch_ / "tty.txt",
                 json_lines = scratch_ / "json.txt";
  const CliResult all = shearcell::testing::run_shell(
      "(" + watch + " > " + piped.string() + " 2>&1 & " + watch + " -o json > " +
      json_lines.string() + " 2>&1 & script -qec 'stty cols 200; " + watch + "' /dev/null > " +
      tty.string() + " 2>&1; wait) 2>&1");
  ASSERT_EQ(all.exit_code, 0) << all.output << read_text(tty);

  // Piped: every shear sample's line has V, S/P, the condition and the protocol; S/P follows
  // the ramp from 0.1 to 0.35.
  const std::string lines = read_text(piped);
  static const std::regex sample(
      R"(  V (-?[0-9.e+-]+)  S/P ([0-9.]+)  (Flowing \(I_w [^)]*\)|Jammed \(I_w [^)]*\)|unknown \(\w+\)|-)  protocol ramp 0.1 -> 0.35 at 0.05 per sqrt\(m/P\), hold 150: mu_start ([-0-9.]+)( \(\+- [0-9.e-]+\))?, mu_stop ([-0-9.]+))");
  std::size_t samples = 0, known = 0;
  double first_ratio = -1, last_ratio = -1;
  std::istringstream in(lines);
  for (std::string line; std::getline(in, line);) {
    if (line.rfind(id + "  RUNNING  shear", 0) != 0) continue;
    std::smatch m;
    ASSERT_TRUE(std::regex_search(line, m, sample)) << line;
    ++samples;
    known += m[3].str() != "-" && m[3].str().rfind("unknown", 0) != 0;
    last_ratio = std::stod(m[2]);
    if (first_ratio < 0) first_ratio = last_ratio;
  }
  EXPECT_GE(samples, 8u) << lines;
  EXPECT_GT(known, 0u) << lines;
  EXPECT_NEAR(first_ratio, 0.1, 0.03) << lines;
  EXPECT_NEAR(last_ratio, 0.35, 1e-6) << lines;
  EXPECT_NE(lines.find(id + " (unnamed): "), std::string::npos) << lines;  // the result at the end
  // The result says how the wall ended, how long it sheared and what the ramp measured.
  EXPECT_TRUE(std::regex_search(
      lines,
      std::regex(R"(\n  flow: (Flowing|Jammed) \(I_w [0-9.e+-]+\), shear time 1[56][0-9] of 160\n)")))
      << lines;
  EXPECT_TRUE(std::regex_search(
      lines,
      std::regex(R"(\n  protocol: ramp 0.1 -> 0.35 at 0.05 per sqrt\(m/P\), hold 150: mu_start )")))
      << lines;

  // The terminal's frame: the condition line, the protocol line and the V and S/P rows.
  const std::string frame = read_text(tty);
  EXPECT_TRUE(std::regex_search(frame, std::regex(R"(flow: (Flowing|Jammed) \(I_w [0-9.e+-]+)")))
      << frame;
  EXPECT_TRUE(std::regex_search(frame, std::regex(R"(wall V = -?[0-9.e+-]+ d/T  S/P applied = 0\.35)")))
      << frame;
  EXPECT_TRUE(std::regex_search(
      frame, std::regex(R"(protocol: ramp 0.1 (→|->) 0.35 at 0.05 per sqrt\(m/P\), hold 150: mu_start )")))
      << frame;
  EXPECT_NE(frame.find("V [d/T]"), std::string::npos) << frame;
  // The progress runs to run.max_time as well as to run.shear_strain: the first reached ends it.
  EXPECT_TRUE(std::regex_search(frame, std::regex(R"(strain [0-9.]+ / 5000, time [0-9]+ / 160 )")))
      << frame;

  // JSON: the messages themselves, with the Flowing condition, the protocol block and the
  // obs columns of stress control.
  std::istringstream messages(read_text(json_lines));
  bool flowing_condition = false, protocol_block = false, obs_columns = false;
  for (std::string line; std::getline(messages, line);) {
    const json m = json::parse(line, nullptr, false);
    ASSERT_TRUE(m.is_object()) << line;
    if (m["header"]["type"] == "state/v1") {
      for (const json& c : m["body"]["status"].value("conditions", json::array()))
        flowing_condition |= c["type"] == "Flowing" && c["status"] != "Unknown";
      const json statistics = m["body"]["status"].value("statistics", json());
      protocol_block |= statistics.is_object() && statistics["protocol"].is_object() &&
                        statistics["protocol"]["kind"] == "ramp" &&
                        statistics["protocol"].contains("mu_start");
    } else if (m["header"]["type"] == "obs/v1") {
      obs_columns |= m["body"]["wall_velocity"].is_number() &&
                     m["body"]["stress_ratio"].is_number() && m["body"].contains("flow");
    }
  }
  EXPECT_TRUE(flowing_condition);
  EXPECT_TRUE(protocol_block);
  EXPECT_TRUE(obs_columns);
}

// Ctrl-C on watch leaves it (the run goes on) with exit 130, in both output modes, as the
// README says.
TEST_F(DaemonCli, WatchExits130OnCtrlC) {
  const CliResult submitted = daemon().cli("submit " + scene_file(tiny_scene(5000)).string());
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string id = first_run_id(submitted.output);
  wait_for(daemon(), id, shearing);
  for (const char* output : {"table", "json"}) {
    SCOPED_TRACE(output);
    // timeout sends SIGINT after 2 s and, with --preserve-status, exits as watch did.
    const std::string command = std::string("timeout --preserve-status -s INT 2 ") +
                                SHEARCELL_CLI + " watch " + id + " -o " + output +
                                " --server " + daemon().server() + " > /dev/null 2>&1";
    const int status = std::system(command.c_str());
    ASSERT_TRUE(WIFEXITED(status));
    EXPECT_EQ(WEXITSTATUS(status), 130);
  }
  EXPECT_EQ(daemon().cli("cancel " + id).exit_code, 0);
}

// With --output json a daemon command reports its errors as JSON as well.
TEST_F(DaemonCli, ErrorsAreJsonWithOutputJson) {
  const CliResult missing = daemon().cli("get r-000000000000 -o json");
  EXPECT_EQ(missing.exit_code, 8) << missing.output;
  const json error = json::parse(missing.output);
  EXPECT_EQ(error["error"]["exit_code"], 8);
  EXPECT_NE(error["error"]["message"].get<std::string>().find("r-000000000000"), std::string::npos);
  const CliResult bad =
      daemon().cli("set r-000000000000 --velocity 1 --inertial-number 0.1 --output=json");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_EQ(json::parse(bad.output)["error"]["exit_code"], 2);
}

// `shearcell set` switches a live run between velocity and stress control (issue 18): the
// drive given replaces the one in force, at a step; two drives at once, or bad values, exit 2
// naming the key.
TEST_F(DaemonCli, SetSwitchesBetweenVelocityAndStressControl) {
  const CliResult submitted = daemon().cli("submit " + scene_file(tiny_scene(5000)).string());
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string id = first_run_id(submitted.output);
  wait_for(daemon(), id, shearing);

  const CliResult to_stress = daemon().cli("set " + id + " --stress-ratio 0.4 -o json");
  ASSERT_EQ(to_stress.exit_code, 0) << to_stress.output;
  const json stressed = json::parse(to_stress.output);
  EXPECT_EQ(stressed["control"]["stress_ratio"], 0.4);
  EXPECT_FALSE(stressed["control"].contains("inertial_number"));
  EXPECT_GT(stressed["step"].get<std::uint64_t>(), 0u);
  const CliResult by_stress = daemon().cli("set " + id + " --shear-stress 0.3 -o json");
  ASSERT_EQ(by_stress.exit_code, 0) << by_stress.output;
  EXPECT_EQ(json::parse(by_stress.output)["control"]["shear_stress"], 0.3);
  EXPECT_FALSE(json::parse(by_stress.output)["control"].contains("stress_ratio"));

  for (const auto& [arguments, key] : std::vector<std::pair<std::string, std::string>>{
           {"--stress-ratio -0.5", "control.stress_ratio"},
           {"--stress-ratio 12", "control.stress_ratio"},
           {"--shear-stress -1", "control.shear_stress"},
           {"--shear-stress 25", "control.shear_stress"}}) {
    const CliResult bad = daemon().cli("set " + id + " " + arguments);
    EXPECT_EQ(bad.exit_code, 2) << arguments << ": " << bad.output;
    EXPECT_NE(bad.output.find(key), std::string::npos) << bad.output;
  }
  EXPECT_EQ(daemon().cli("set " + id + " --stress-ratio 0.4 --wall-velocity 1").exit_code, 2);
  EXPECT_EQ(daemon().cli("set " + id + " --shear-stress 0.4 --inertial-number 0.1").exit_code, 2);

  // An S/P ramp from the step it takes effect (control.protocol), then none ends it.
  const CliResult ramp = daemon().cli("set " + id + " --protocol ramp:0.1:0.3:0.01:2 -o json");
  ASSERT_EQ(ramp.exit_code, 0) << ramp.output;
  const json ramped = json::parse(ramp.output)["control"];
  EXPECT_EQ(ramped["protocol"],
            (json{{"kind", "ramp"}, {"from", 0.1}, {"to", 0.3}, {"rate", 0.01}, {"hold", 2.0}}));
  EXPECT_EQ(ramped["stress_ratio"], 0.1);
  EXPECT_FALSE(ramped.contains("shear_stress"));
  for (const auto& [arguments, key] : std::vector<std::pair<std::string, std::string>>{
           {"--protocol sweep:0.1:0.3", "--protocol sweep:0.1:0.3: the kind is ramp or step"},
           {"--protocol ramp:0.1", "FROM and TO are needed"},
           {"--protocol ramp:0.1:x", "to \"x\" is not a number"},
           {"--protocol ramp:0.1:0.3:5", "control.protocol.rate"},
           {"--protocol ramp:0.1:0.3 --stress-ratio 0.2", "--protocol"}}) {
    const CliResult bad = daemon().cli("set " + id + " " + arguments);
    EXPECT_EQ(bad.exit_code, 2) << arguments << ": " << bad.output;
    EXPECT_NE(bad.output.find(key), std::string::npos) << bad.output;
  }
  const CliResult ended = daemon().cli("set " + id + " --protocol none -o json");
  ASSERT_EQ(ended.exit_code, 0) << ended.output;
  EXPECT_FALSE(json::parse(ended.output)["control"].contains("protocol"));
  EXPECT_EQ(json::parse(ended.output)["control"]["stress_ratio"], 0.1);

  const CliResult back = daemon().cli("set " + id + " --wall-velocity 1.5 -o json");
  ASSERT_EQ(back.exit_code, 0) << back.output;
  EXPECT_EQ(json::parse(back.output)["control"]["wall_velocity"], 1.5);
  EXPECT_FALSE(json::parse(back.output)["control"].contains("shear_stress"));
  const CliResult got = daemon().cli("get " + id + " -o json");
  ASSERT_EQ(got.exit_code, 0) << got.output;
  EXPECT_EQ(json::parse(got.output)["spec"]["control"]["wall_velocity"], 1.5);
  EXPECT_EQ(daemon().cli("cancel " + id).exit_code, 0);
}

TEST_F(DaemonCli, SetPauseResumeCancelFetchDelete) {
  const CliResult submitted = daemon().cli("submit " + scene_file(tiny_scene(5000)).string());
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string id = first_run_id(submitted.output);
  wait_for(daemon(), id, shearing);

  const CliResult set = daemon().cli("set " + id + " --pressure 1.5");
  ASSERT_EQ(set.exit_code, 0) << set.output;
  EXPECT_NE(set.output.find("generation 2 took effect at step "), std::string::npos) << set.output;
  const CliResult set_json = daemon().cli("set " + id + " --inertial-number 0.05 -o json");
  ASSERT_EQ(set_json.exit_code, 0) << set_json.output;
  const json applied = json::parse(set_json.output);
  EXPECT_EQ(applied["generation"], 3);
  EXPECT_GT(applied["step"].get<std::uint64_t>(), 0u);
  EXPECT_EQ(applied["control"]["pressure"], 1.5);
  EXPECT_EQ(applied["control"]["inertial_number"], 0.05);

  const CliResult stale = daemon().cli("set " + id + " --pressure 2 --if-generation 1");
  EXPECT_EQ(stale.exit_code, 9) << stale.output;
  EXPECT_NE(stale.output.find("refused (precondition failed)"), std::string::npos) << stale.output;
  const CliResult bad = daemon().cli("set " + id + " --pressure -1");
  EXPECT_EQ(bad.exit_code, 2) << bad.output;
  EXPECT_NE(bad.output.find("control.pressure"), std::string::npos) << bad.output;
  EXPECT_EQ(daemon().cli("set " + id).exit_code, 2);
  EXPECT_EQ(daemon().cli("set " + id + " --velocity 1 --inertial-number 0.1").exit_code, 2);

  const CliResult paused = daemon().cli("pause " + id);
  ASSERT_EQ(paused.exit_code, 0) << paused.output;
  EXPECT_EQ(paused.output, id + ": PAUSED\n");
  const CliResult later = daemon().cli("set " + id + " --pressure 1");
  ASSERT_EQ(later.exit_code, 0) << later.output;
  EXPECT_NE(later.output.find("takes effect when the run next runs"), std::string::npos)
      << later.output;
  const CliResult resumed = daemon().cli("resume " + id + " -o json");
  ASSERT_EQ(resumed.exit_code, 0) << resumed.output;
  const std::string state = json::parse(resumed.output)["status"]["state"];
  EXPECT_TRUE(state == "PENDING" || state == "RUNNING") << state;
  wait_for(daemon(), id, shearing);

  // The results so far, in the offline runner's files.
  const fs::path out = scratch_ / "fetched";
  const CliResult fetched = daemon().cli("fetch " + id + " --out " + out.string());
  ASSERT_EQ(fetched.exit_code, 0) << fetched.output;
  EXPECT_EQ(json::parse(read_text(out / "run.json"))["metadata"]["id"], id);
  const json summary = json::parse(read_text(out / "summary.json"));
  EXPECT_EQ(summary["scene"]["grains"]["count"], 100);
  EXPECT_TRUE(summary["steady_state"]["verdict"].is_string());
  std::ifstream series(out / "timeseries.csv");
  std::string header, row;
  std::getline(series, header);
  EXPECT_EQ(header.rfind("step,time[T],phase,shear_strain,height[d]", 0), 0u) << header;
  int rows = 0;
  while (std::getline(series, row)) ++rows;
  EXPECT_GE(rows, 2);
  std::ifstream profiles(out / "profiles.csv");
  std::getline(profiles, header);
  EXPECT_EQ(header.rfind("y[d],solid_fraction,velocity_x[d/T]", 0), 0u) << header;
  std::ifstream vtk(out / "snapshot.vtk");
  std::getline(vtk, header);
  EXPECT_EQ(header, "# vtk DataFile Version 3.0");
  // The snapshot reads back: `render` draws it.
  const CliResult drawn = shearcell::testing::run_cli("render " + (out / "snapshot.vtk").string() +
                                                      " --out " + (out / "s.svg").string());
  EXPECT_EQ(drawn.exit_code, 0) << drawn.output;

  const CliResult cancelled = daemon().cli("cancel " + id);
  ASSERT_EQ(cancelled.exit_code, 0) << cancelled.output;
  EXPECT_EQ(cancelled.output, id + ": CANCELLED\n");
  const CliResult refused = daemon().cli("resume " + id);
  EXPECT_EQ(refused.exit_code, 9) << refused.output;
  EXPECT_NE(refused.output.find("refused (conflict)"), std::string::npos) << refused.output;
  EXPECT_EQ(daemon().cli("set " + id + " --pressure 2").exit_code, 9);

  // The cancelled run's summary says which setpoints were in force at the end, and every
  // change with the request that made it; the scene stays as submitted (P = 1).
  const fs::path final_out = scratch_ / "cancelled";
  ASSERT_EQ(daemon().cli("fetch " + id + " --out " + final_out.string()).exit_code, 0);
  const json final_summary = json::parse(read_text(final_out / "summary.json"));
  EXPECT_EQ(final_summary["status"], "cancelled");
  EXPECT_EQ(final_summary["scene"]["control"]["pressure"], 1.0);
  EXPECT_EQ(final_summary["control"]["in_effect"]["pressure"], 1.0);
  EXPECT_EQ(final_summary["control"]["in_effect"]["inertial_number"], 0.05);
  const json& history = final_summary["control"]["history"];
  ASSERT_EQ(history.size(), 4u) << history.dump(1);
  EXPECT_EQ(history[0]["source"]["via"], "scene");
  EXPECT_EQ(history[1]["control"]["pressure"], 1.5);
  EXPECT_EQ(history[1]["source"]["via"], "zmq");
  EXPECT_EQ(history[1]["source"]["patch"]["pressure"], 1.5);
  EXPECT_EQ(history[2]["control"]["inertial_number"], 0.05);
  EXPECT_EQ(history[3]["generation"], 4);
  EXPECT_LE(history[2]["step"].get<std::uint64_t>(), history[3]["step"].get<std::uint64_t>());
  EXPECT_FALSE(final_summary["provenance"]["software"]["git_commit"].get<std::string>().empty());

  const CliResult deleted = daemon().cli("delete " + id);
  ASSERT_EQ(deleted.exit_code, 0) << deleted.output;
  EXPECT_EQ(deleted.output, id + " deleted\n");
  const CliResult gone = daemon().cli("get " + id);
  EXPECT_EQ(gone.exit_code, 8) << gone.output;
  EXPECT_NE(gone.output.find("not found"), std::string::npos) << gone.output;
}

// The daemon drives the offline runner's ShearRun and serves its files byte for byte, so a
// fetched run is the offline run: same trajectory, same observables, same text.
TEST_F(DaemonCli, FetchOfAFinishedRunGivesTheOfflineRunnersFiles) {
  json scene = tiny_scene(1.0);
  scene["observables"] = {{"profiles", true}, {"network", true}};
  const fs::path file = scene_file(scene);
  const CliResult submitted = daemon().cli("submit " + file.string() + " --wait");
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string id = first_run_id(submitted.output);
  const fs::path fetched = scratch_ / "fetched", offline = scratch_ / "offline";
  const CliResult f = daemon().cli("fetch " + id + " --out " + fetched.string());
  ASSERT_EQ(f.exit_code, 0) << f.output;
  EXPECT_EQ(f.output.find("note:"), std::string::npos) << "nothing derived: " << f.output;
  const CliResult o =
      shearcell::testing::run_cli("simulate " + file.string() + " --out " + offline.string());
  ASSERT_EQ(o.exit_code, 0) << o.output;
  for (const char* name :
       {"timeseries.csv", "profiles.csv", "angular.csv", "snapshot.vtk", "snapshot.vtu"}) {
    SCOPED_TRACE(name);
    ASSERT_TRUE(fs::exists(fetched / name));
    const std::string from_daemon = read_text(fetched / name);
    EXPECT_GT(from_daemon.size(), 100u);
    EXPECT_TRUE(from_daemon == read_text(offline / name));  // not EXPECT_EQ: kilobytes of text
  }
  // The summaries differ only in their clocks (cost, start and end times, when the scene's
  // setpoints took effect); the provenance names the same build and host.
  json daemon_summary = json::parse(read_text(fetched / "summary.json"));
  json offline_summary = json::parse(read_text(offline / "summary.json"));
  for (json* s : {&daemon_summary, &offline_summary}) {
    for (const char* clock : {"wall_seconds", "cpu_seconds", "particle_steps_per_second"})
      s->erase(clock);
    ASSERT_TRUE((*s)["provenance"].is_object());
    (*s)["provenance"].erase("start_time");
    (*s)["provenance"].erase("end_time");
    for (json& change : (*s)["control"]["history"]) change.erase("wall_time");
  }
  EXPECT_EQ(daemon_summary, offline_summary);
  EXPECT_EQ(daemon_summary["control"]["history"].size(), 1u);
  // The snapshot has the walls and the contact network: `render` draws them.
  const std::string vtk = read_text(fetched / "snapshot.vtk");
  EXPECT_NE(vtk.find("\nLINES "), std::string::npos);
  const CliResult drawn = shearcell::testing::run_cli(
      "render " + (fetched / "snapshot.vtk").string() + " --out " + (fetched / "s.png").string());
  EXPECT_EQ(drawn.exit_code, 0) << drawn.output;
}

TEST_F(DaemonCli, LogsShowTheHistoryAndFollowStreamsUntilTheRunEnds) {
  const CliResult submitted = daemon().cli("submit " + scene_file(tiny_scene(3.0)).string());
  ASSERT_EQ(submitted.exit_code, 0) << submitted.output;
  const std::string id = first_run_id(submitted.output);
  const CliResult r = daemon().cli("logs " + id + " --follow -o json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto records = [](const std::string& output) {
    std::vector<json> out;
    std::istringstream lines(output);
    std::string line;
    while (std::getline(lines, line)) {
      const json m = json::parse(line, nullptr, false);
      if (m.is_object()) out.push_back(m);  // not a note on stderr
    }
    return out;
  };
  const std::vector<json> followed = records(r.output);
  ASSERT_FALSE(followed.empty()) << r.output;
  EXPECT_NE(followed.back()["message"].get<std::string>().find("finished"), std::string::npos)
      << r.output;
  std::uint64_t last_step = 0;
  for (const json& m : followed) {
    EXPECT_TRUE(m["message"].is_string()) << m;
    EXPECT_GE(m["step"].get<std::uint64_t>(), last_step) << "in order: " << m;
    last_step = m["step"];
  }
  EXPECT_EQ(json::parse(daemon().cli("get " + id + " -o json").output)["status"]["state"],
            "SUCCEEDED");
  // Afterwards, the same messages from the daemon's history, each once.
  const std::vector<json> history = records(daemon().cli("logs " + id + " -o json").output);
  ASSERT_EQ(history.size(), followed.size()) << r.output;
  for (std::size_t i = 0; i < history.size(); ++i) {
    EXPECT_EQ(history[i]["message"], followed[i]["message"]);
    EXPECT_EQ(history[i]["step"], followed[i]["step"]);
  }
  const CliResult tail = daemon().cli("logs " + id + " --tail 1");
  ASSERT_EQ(tail.exit_code, 0) << tail.output;
  EXPECT_NE(tail.output.find("finished"), std::string::npos) << tail.output;
  EXPECT_EQ(std::count(tail.output.begin(), tail.output.end(), '\n'), 1) << tail.output;
}

TEST_F(DaemonCli, ExitCodesForNotFoundBadScenesAndBadArguments) {
  for (const char* command : {"get", "pause", "resume", "cancel", "delete", "watch", "fetch"}) {
    const std::string extra = std::string(command) == "fetch" ? " --out " + scratch_.string() : "";
    const CliResult r = daemon().cli(std::string(command) + " r-000000000000" + extra);
    EXPECT_EQ(r.exit_code, 8) << command << ": " << r.output;
    EXPECT_NE(r.output.find("no run r-000000000000"), std::string::npos)
        << command << ": " << r.output;
  }
  EXPECT_EQ(daemon().cli("get not-a-run").exit_code, 8);

  json bad = tiny_scene();
  bad["material"] = {{"restitution", 1.5}};
  const CliResult scene = daemon().cli("submit " + scene_file(bad).string());
  EXPECT_EQ(scene.exit_code, 2) << scene.output;
  EXPECT_NE(scene.output.find("material.restitution"), std::string::npos) << scene.output;
  const CliResult typo =
      daemon().cli("submit " + scene_file(tiny_scene()).string() + " --set grains.cuont=10");
  EXPECT_EQ(typo.exit_code, 2) << typo.output;
  EXPECT_NE(typo.output.find("grains.cuont"), std::string::npos) << typo.output;
  std::ofstream(scratch_ / "broken.json") << "{\"grains\": ";
  const CliResult broken = daemon().cli("submit " + (scratch_ / "broken.json").string());
  EXPECT_EQ(broken.exit_code, 2) << broken.output;
  EXPECT_NE(broken.output.find("malformed JSON"), std::string::npos) << broken.output;
  EXPECT_EQ(daemon().cli("submit " + (scratch_ / "missing.json").string()).exit_code, 2);
  EXPECT_EQ(
      daemon().cli("submit " + scene_file(tiny_scene()).string() + " --label Bad=x").exit_code, 2);
  EXPECT_EQ(daemon().cli("list --state finished").exit_code, 2);
  EXPECT_EQ(daemon().cli("list --output yaml").exit_code, 2);
  EXPECT_EQ(shearcell::testing::run_cli("get r-000000000000 --server http://localhost").exit_code,
            2);
  EXPECT_EQ(json::parse(daemon().cli("list -o json").output)["runs"].size(), 0u);  // nothing sent
  EXPECT_EQ(shearcell::testing::run_cli("submit --help").exit_code, 0);
}

TEST_F(DaemonCli, SweepRunsTheGridAndTabulatesOneRowPerPoint) {
  const json sweep = {{"name", "cli-test"},
                      {"base", tiny_scene()},
                      {"set", {{"run.sample_every_strain", 0.05}}},
                      {"grid", {{"control.inertial_number", {0.05, 0.1, 0.2}}}}};
  const fs::path file = write_json_file(scratch_ / "sweep.json", sweep);
  const fs::path out = scratch_ / "results";
  const CliResult r = daemon().cli("sweep " + file.string() + " --out " + out.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream csv(out / "results.csv");
  std::string header, line;
  std::getline(csv, header);
  EXPECT_EQ(header.rfind("index,run,control.inertial_number,state,strain,steady_since,"
                         "inertial_number,inertial_number_error,friction,friction_error,"
                         "solid_fraction,solid_fraction_error",
                         0),
            0u)
      << header;
  std::vector<std::string> rows;
  while (std::getline(csv, line)) rows.push_back(line);
  ASSERT_EQ(rows.size(), 3u);
  for (std::size_t i = 0; i < rows.size(); ++i) {
    EXPECT_EQ(rows[i].rfind(std::to_string(i) + ",r-", 0), 0u) << rows[i];
    EXPECT_NE(rows[i].find(",SUCCEEDED,"), std::string::npos) << rows[i];
  }
  const std::string md = read_text(out / "results.md");
  EXPECT_NE(md.find("| 2 | r-"), std::string::npos) << md;
  EXPECT_NE(md.find("mu_min = "), std::string::npos) << md;  // I was swept: the fits
  EXPECT_NE(md.find("nu_max = "), std::string::npos) << md;
  // Labelled runs, one per point.
  const json listed = json::parse(daemon().cli("list --label sweep=cli-test -o json").output);
  ASSERT_EQ(listed["runs"].size(), 3u);
  EXPECT_EQ(listed["runs"][1]["metadata"]["labels"]["sweep-index"], "1");
  EXPECT_EQ(listed["runs"][1]["spec"]["scene"]["control"]["inertial_number"], 0.1);
  // The same sweep again submits nothing new.
  const CliResult again = daemon().cli("sweep " + file.string() + " --out " + out.string());
  ASSERT_EQ(again.exit_code, 0) << again.output;
  EXPECT_NE(again.output.find("3 runs (0 new, 3 submitted before)"), std::string::npos)
      << again.output;
  json bad = sweep;
  bad["grid"] = {{"material.restitution", {0.5, 1.5}}};
  const CliResult refused = daemon().cli(
      "sweep " + write_json_file(scratch_ / "bad.json", bad).string() + " --out " + out.string());
  EXPECT_EQ(refused.exit_code, 2) << refused.output;
  EXPECT_NE(refused.output.find("point 1 (material.restitution=1.5): material.restitution"),
            std::string::npos)
      << refused.output;
}

TEST(DaemonCliUnreachable, NobodyListeningExitsSixNamingTheEndpoint) {
  const std::string server = "tcp://127.0.0.1:" + std::to_string(unused_port());
  const auto start = Clock::now();
  const CliResult r = shearcell::testing::run_cli("list --server " + server);
  EXPECT_EQ(r.exit_code, 6) << r.output;
  EXPECT_NE(r.output.find("cannot reach shearcelld at " + server + ": connection refused"),
            std::string::npos)
      << r.output;
  EXPECT_LT(Clock::now() - start, 8s);  // refused is seen early, not after the whole timeout
  // The environment variable is read too.
  const CliResult from_env = [&] {
    ::setenv("SHEARCELL_SERVER", server.c_str(), 1);
    CliResult result = shearcell::testing::run_cli("get r-000000000000");
    ::unsetenv("SHEARCELL_SERVER");
    return result;
  }();
  EXPECT_EQ(from_env.exit_code, 6) << from_env.output;
  EXPECT_NE(from_env.output.find(server), std::string::npos) << from_env.output;
}

TEST(DaemonCliUnreachable, SilentDaemonTimesOutAfterRetries) {
  FakeDaemon silent([](const json&, const json&) { return std::nullopt; });
  const CliResult r =
      shearcell::testing::run_cli("list --timeout 0.3 --retries 1 --server " + silent.endpoint());
  EXPECT_EQ(r.exit_code, 6) << r.output;
  EXPECT_NE(r.output.find("cannot reach shearcelld at " + silent.endpoint()), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("within 0.3 s"), std::string::npos) << r.output;
}

TEST(DaemonCliProtocol, AnotherMajorVersionExitsSeven) {
  FakeDaemon newer([](const json& header, const json&) -> std::optional<std::pair<json, json>> {
    return std::pair{reply_header("shearcell/2.0", "error/v1", header),
                     json{{"type", "https://shearcell.dev/problems/unsupported_version"},
                          {"title", "Unsupported version"},
                          {"status", 400},
                          {"detail",
                           "hello.protocols: this daemon speaks shearcell/2.0, offered "
                           "[\"shearcell/1.0\"]"},
                          {"code", "UNSUPPORTED_VERSION"}}};
  });
  const CliResult r = shearcell::testing::run_cli("list --server " + newer.endpoint());
  EXPECT_EQ(r.exit_code, 7) << r.output;
  EXPECT_NE(r.output.find("shearcelld speaks protocol shearcell/2.0, this client shearcell/1.0"),
            std::string::npos)
      << r.output;

  // A daemon that answers hello with a reply of another major version is refused too.
  FakeDaemon odd([](const json& header, const json&) -> std::optional<std::pair<json, json>> {
    return std::pair{reply_header("shearcell/3.1", "hello_reply/v1", header),
                     json{{"protocol", "shearcell/3.1"}}};
  });
  const CliResult o = shearcell::testing::run_cli("get r-000000000000 --server " + odd.endpoint());
  EXPECT_EQ(o.exit_code, 7) << o.output;
  EXPECT_NE(o.output.find("speaks protocol shearcell/3.1"), std::string::npos) << o.output;
}

TEST(DaemonCliToken, WithoutTheTokenTheDaemonRefuses) {
  Daemon d({"--token", "s3cret"});
  ASSERT_FALSE(d.server().empty());
  const CliResult r = d.cli("list");
  EXPECT_EQ(r.exit_code, 9) << r.output;
  EXPECT_NE(r.output.find("refused (unauthenticated)"), std::string::npos) << r.output;
  const CliResult wrong = d.cli("list --token nope");
  EXPECT_EQ(wrong.exit_code, 9) << wrong.output;
  EXPECT_EQ(d.cli("list --token s3cret").exit_code, 0);
  ::setenv("SHEARCELL_TOKEN", "s3cret", 1);
  const CliResult env = d.cli("list");
  ::unsetenv("SHEARCELL_TOKEN");
  EXPECT_EQ(env.exit_code, 0) << env.output;
}

}  // namespace
