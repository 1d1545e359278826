// shearcelld under abuse (issue #4): a kill -9 in the middle of a run, subscribers that do not
// keep up, and a volley of bad requests on every surface. Each test starts the real daemon on
// free loopback ports (daemon_process.h) and asserts what the protocol promises
// (proto/DAEMON.md): a crashed run resumes from its checkpoint with the observables it had
// served up to it intact; publishing never waits for a consumer, so a stalled SSE client and
// a ZeroMQ subscriber that never reads leave the run's rate as it was; every bad request gets
// its documented error code and leaves the runs as they were.
//
// The scenes are tiny (100 or 400 grains) so the binary stays well under a minute.
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#include <algorithm>
#include <cstring>
#include <map>
#include <memory>
#include <mutex>
#include <random>
#include <regex>
#include <source_location>

#include "daemon_process.h"

namespace {

using namespace shearcell::daemon_test;

// ---------------------------------------------------------------------------------------------
// Scenes

/// 100 grains, about a second per 0.5 of strain on one core.
json tiny_scene(double strain) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}}}};
}

/// 400 grains sampled often while shearing: a busy stream (an obs/v1 message per sample).
json chatty_scene(double strain, double sample_every_strain) {
  return {{"grains", {{"count", 400}}},
          {"cell", {{"length", 20}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}, {"sample_every_strain", sample_every_strain}}}};
}

// ---------------------------------------------------------------------------------------------
// Helpers

/// The observables of a run as CSV lines (header dropped), in step order.
std::vector<std::string> observable_rows(httplib::Client& c, const std::string& id) {
  const auto r = c.Get(("/v1/runs/" + id + "/observables?format=csv").c_str());
  EXPECT_TRUE(r && r->status == 200) << describe(r);
  std::vector<std::string> rows;
  if (!r || r->status != 200) return rows;
  std::istringstream lines(r->body);
  std::string line;
  std::getline(lines, line);  // header
  while (std::getline(lines, line)) {
    if (!line.empty()) rows.push_back(line);
  }
  return rows;
}

std::uint64_t step_of(const std::string& row) { return std::stoull(row.substr(0, row.find(','))); }

/// The step of "resumed from checkpoint at step N" on the run's log topic (replayed from
/// event 1 by the new daemon), waiting for the worker to say it; empty if it never does.
std::optional<std::uint64_t> resumed_step(const Daemon& d, const std::string& id,
                                          std::chrono::milliseconds timeout = 15s) {
  static const std::regex pattern("resumed from checkpoint at step ([0-9]+)");
  const auto deadline = Clock::now() + timeout;
  while (Clock::now() < deadline) {
    for (const SseEvent& e : read_events(d, id, 0, 500, 1s)) {
      if (e.event != "log") continue;
      const std::string message = e.data["body"]["message"].get<std::string>();
      std::smatch m;
      if (std::regex_search(message, m, pattern)) return std::stoull(m[1]);
    }
    std::this_thread::sleep_for(50ms);
  }
  return std::nullopt;
}

/// The run's summary.json, from the data root (written when it ends).
json summary_of(const Daemon& d, const std::string& id) {
  return json::parse(read_text(d.data_root() / "runs" / id / "summary.json"), nullptr, false);
}

/// Steps per second of a finished run over its whole life (preparation included): steps /
/// wall_seconds of its summary.
double steps_per_second(const Daemon& d, const std::string& id) {
  const json s = summary_of(d, id);
  EXPECT_TRUE(s.is_object() && s.contains("steps") && s.contains("wall_seconds")) << s.dump();
  if (!s.is_object()) return 0;
  const double wall = s.value("wall_seconds", 0.0);
  return wall > 0 ? s.value("steps", 0.0) / wall : 0.0;
}

/// A number of the Prometheus text (the first line that starts with `series`), or -1.
double metric(httplib::Client& c, const std::string& series) {
  const auto r = c.Get("/metrics");
  if (!r || r->status != 200) return -1;
  std::istringstream lines(r->body);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.rfind(series + " ", 0) == 0) return std::stod(line.substr(series.size() + 1));
  }
  return -1;
}

/// An event-stream client that reads one byte every 100 ms through a small receive buffer:
/// the daemon's writes to it stall almost at once.
class SlowSseClient {
 public:
  SlowSseClient(int port, const std::string& id) {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    const int small = 1024;
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &small, sizeof small);  // before connect
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_port = htons(static_cast<std::uint16_t>(port));
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = ::connect(fd_, reinterpret_cast<const sockaddr*>(&address), sizeof address) == 0;
    const std::string request = "GET /v1/runs/" + id +
                                "/events HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                "Accept: text/event-stream\r\n\r\n";
    if (connected_) connected_ = ::send(fd_, request.data(), request.size(), 0) > 0;
    reader_ = std::thread([this] {
      char byte = 0;
      while (!stop_) {
        if (::recv(fd_, &byte, 1, 0) != 1) break;  // the daemon let it go, or stop()
        {
          std::lock_guard lock(mutex_);
          received_ += byte;
        }
        std::this_thread::sleep_for(100ms);
      }
    });
  }
  ~SlowSseClient() { stop(); }
  void stop() {
    if (fd_ < 0) return;
    stop_ = true;
    ::shutdown(fd_, SHUT_RDWR);
    if (reader_.joinable()) reader_.join();
    ::close(fd_);
    fd_ = -1;
  }
  bool connected() const { return connected_; }
  std::string received() const {
    std::lock_guard lock(mutex_);
    return received_;
  }

 private:
  int fd_ = -1;
  bool connected_ = false;
  std::atomic<bool> stop_{false};
  mutable std::mutex mutex_;
  std::string received_;
  std::thread reader_;
};

// ---------------------------------------------------------------------------------------------
// kill -9 in the middle of a run

TEST(DaemonRobustness, KilledMidRunResumesWithItsObservablesIntact) {
  const fs::path dir = scratch("crash");
  Daemon d(dir, dir / "data");  // checkpoints every 0.5 s
  d.start();
  auto c = std::make_unique<httplib::Client>(d.client());
  // About 4 s of shear: a strain of 1 takes some 40 000 steps of 100 grains.
  const std::string id = submit(*c, {{"scene", tiny_scene(60)}})["metadata"]["id"];

  // The time series is written to the run directory just before each checkpoint: once it
  // holds 40 shear samples, a checkpoint well into the shear is on disk; one more interval,
  // and the one after it too.
  const fs::path stored = d.data_root() / "runs" / id / "timeseries.csv";
  const auto stored_shear_rows = [&] {
    const std::string text = read_text(stored);
    std::size_t n = 0;
    for (std::size_t at = text.find(",shear,"); at != std::string::npos;
         at = text.find(",shear,", at + 1)) {
      ++n;
    }
    return n;
  };
  const auto deadline = Clock::now() + 30s;
  while (stored_shear_rows() < 40 && Clock::now() < deadline) std::this_thread::sleep_for(20ms);
  ASSERT_GE(stored_shear_rows(), 40u) << read_text(d.log());
  std::this_thread::sleep_for(600ms);
  const std::vector<std::string> before = observable_rows(*c, id);
  ASSERT_EQ(state_of(get_run(*c, id)), "RUNNING");
  ASSERT_GE(before.size(), 40u);

  d.kill9();
  d.start();
  c = std::make_unique<httplib::Client>(d.client());

  // The worker says where it resumed: a checkpoint past the start of the shear, not step 0.
  const std::optional<std::uint64_t> checkpoint = resumed_step(d, id);
  ASSERT_TRUE(checkpoint) << "no \"resumed from checkpoint\" on the log topic\n"
                          << read_text(d.log());
  EXPECT_GT(*checkpoint, step_of(before.front()));
  const std::size_t kept = static_cast<std::size_t>(
      std::count_if(before.begin(), before.end(),
                    [&](const std::string& r) { return step_of(r) <= *checkpoint; }));
  ASSERT_GE(kept, 40u) << "checkpoint at step " << *checkpoint;

  // Every row served before the kill up to the checkpoint is served again, byte for byte, in
  // the same place, both right after the restart and once the run is done; the rows after it
  // are recomputed, never duplicated.
  const auto expect_intact = [&](const std::vector<std::string>& after, const char* when) {
    ASSERT_GE(after.size(), kept) << when;
    for (std::size_t i = 0; i < kept; ++i) {
      EXPECT_EQ(after[i], before[i]) << when << ", row " << i;
    }
    for (std::size_t i = 1; i < after.size(); ++i) {
      EXPECT_GT(step_of(after[i]), step_of(after[i - 1])) << when << ", row " << i;
    }
  };
  expect_intact(observable_rows(*c, id), "after the restart");
  EXPECT_GE(get_run(*c, id)["status"]["step"].get<std::uint64_t>(), *checkpoint);

  const json done = wait_state(*c, id, "SUCCEEDED", 60s);
  EXPECT_GE(done["status"]["strain"].get<double>(), 60.0);
  const std::vector<std::string> final_rows = observable_rows(*c, id);
  expect_intact(final_rows, "at the end");
  EXPECT_GT(final_rows.size(), before.size());
  EXPECT_EQ(summary_of(d, id)["status"], "completed");

  EXPECT_EQ(d.terminate(), 0) << read_text(d.log());
  std::error_code ec;
  fs::remove_all(dir, ec);
}

// ---------------------------------------------------------------------------------------------
// Slow consumers

TEST(DaemonRobustness, SlowSubscribersDoNotSlowTheRun) {
  const fs::path dir = scratch("slow");
  Daemon d(dir, dir / "data");
  d.set_workers(1);  // one run at a time, on one core
  d.start();
  httplib::Client c = d.client();
  // 6000 obs/v1 messages: more than an SSE stream's queue (1024 events) and the socket
  // buffers below it hold, so the stalled client below overflows for certain.
  const json scene = chatty_scene(1.5, 0.00025);

  // Runs the scene; its rate over its whole life (summary.json: steps / wall_seconds), and
  // over the shear alone, when the stream is busy (polled: the first step seen shearing to
  // the end).
  struct Rates {
    double whole = 0, shear = 0;
  };
  const auto run_scene = [&](const std::function<void(const std::string&)>& started) {
    const std::string id = submit(c, {{"scene", scene}})["metadata"]["id"];
    if (started) started(id);
    std::optional<std::pair<Clock::time_point, std::uint64_t>> shear_start;
    Clock::time_point end;
    const auto deadline = Clock::now() + 60s;
    while (Clock::now() < deadline) {
      const json run = get_run(c, id);
      const auto now = Clock::now();
      if (!run.is_object()) break;
      if (!shear_start && run["status"]["phase"] == "shear" && state_of(run) == "RUNNING") {
        shear_start = {now, run["status"]["step"].get<std::uint64_t>()};
      }
      if (state_of(run) == "SUCCEEDED") {
        end = now;
        break;
      }
      EXPECT_EQ(state_of(run) == "FAILED" || state_of(run) == "CANCELLED", false) << run.dump();
      std::this_thread::sleep_for(20ms);
    }
    Rates rates;
    rates.whole = steps_per_second(d, id);
    const json summary = summary_of(d, id);
    if (shear_start && summary.is_object() && end > shear_start->first) {
      rates.shear = (summary.value("steps", 0.0) - static_cast<double>(shear_start->second)) /
                    std::chrono::duration<double>(end - shear_start->first).count();
    }
    return rates;
  };
  const auto alone = [&] { return run_scene({}); };
  const auto with_slow_subscribers = [&] {
    zmq::context_t context;
    zmq::socket_t sub(context, zmq::socket_type::sub);
    sub.set(zmq::sockopt::rcvhwm, 1);
    sub.set(zmq::sockopt::rcvbuf, 1024);
    sub.set(zmq::sockopt::linger, 0);
    sub.set(zmq::sockopt::subscribe, "");
    sub.connect(d.zmq_endpoint("data"));  // and never read
    std::this_thread::sleep_for(300ms);
    const std::string obs = "shearcell_zmq_messages_total{type=\"obs/v1\"}";
    const std::string sse_dropped = "shearcell_events_dropped_total{consumer=\"sse\"}";
    const double published_before = std::max(metric(c, obs), 0.0);
    const double dropped_before = metric(c, sse_dropped);
    std::unique_ptr<SlowSseClient> sse;
    const Rates rates = run_scene([&](const std::string& id) {
      sse = std::make_unique<SlowSseClient>(d.http_port(), id);
      EXPECT_TRUE(sse->connected());
    });
    const double published = metric(c, obs) - published_before;
    const double dropped = metric(c, sse_dropped) - dropped_before;
    const std::string got = sse->received();
    sse->stop();
    std::printf(
        "  with subscribers: %.0f obs/v1 published, the SSE client read %zu bytes, "
        "its stream dropped %.0f events\n",
        published, got.size(), dropped);
    EXPECT_EQ(got.rfind("HTTP/1.1 200", 0), 0u) << got;
    EXPECT_GE(published, 5000);  // the stream was busy
    EXPECT_GT(dropped, 0);       // and the SSE client really fell behind
    return rates;
  };

  // The machine is shared: up to three pairs, the best ratio counts (a daemon that waits on
  // its subscribers fails every pair).
  double best = 0;
  for (int attempt = 1; attempt <= 3 && best <= 0.8; ++attempt) {
    const Rates base = alone();
    const Rates slowed = with_slow_subscribers();
    const double ratio = base.whole > 0 ? slowed.whole / base.whole : 0;
    std::printf(
        "  attempt %d: alone %.0f steps/s (shear %.0f), with slow subscribers %.0f "
        "steps/s (shear %.0f), ratio %.3f (shear %.3f)\n",
        attempt, base.whole, base.shear, slowed.whole, slowed.shear, ratio,
        base.shear > 0 ? slowed.shear / base.shear : 0.0);
    best = std::max(best, ratio);
  }
  EXPECT_GT(best, 0.8);
  const auto live = c.Get("/livez");  // and the daemon still answers
  ASSERT_TRUE(live && live->status == 200) << describe(live);

  EXPECT_EQ(d.terminate(), 0) << read_text(d.log());
  std::error_code ec;
  fs::remove_all(dir, ec);
}

// ---------------------------------------------------------------------------------------------
// Bad input

/// The error/v1 reply's problem document (null if the reply is not an error/v1).
json error_body(const std::vector<zmq::message_t>& reply) {
  if (reply.size() != 2) return nullptr;
  const json header = json::parse(reply[0].to_string_view(), nullptr, false);
  if (!header.is_object() || header["type"] != "error/v1") return nullptr;
  return json::parse(reply[1].to_string_view(), nullptr, false);
}

/// Sends raw frames and returns the reply (empty on timeout).
std::vector<zmq::message_t> ask_raw(zmq::socket_t& dealer, std::vector<std::string> frames,
                                    std::chrono::milliseconds timeout = 15s) {
  std::vector<zmq::message_t> out;
  for (const std::string& f : frames) out.emplace_back(f.data(), f.size());
  zmq::send_multipart(dealer, out);
  std::vector<zmq::message_t> reply;
  zmq::pollitem_t item{dealer.handle(), 0, ZMQ_POLLIN, 0};
  if (zmq::poll(&item, 1, timeout) <= 0) return reply;
  (void)zmq::recv_multipart(dealer, std::back_inserter(reply));
  return reply;
}

TEST(DaemonRobustness, BadInputLeavesEveryRunUnharmed) {
  const fs::path dir = scratch("bad_input");
  constexpr std::size_t kMaxBody = 64 * 1024;
  Daemon d(dir, dir / "data", {"--max-body-bytes", std::to_string(kMaxBody)});
  d.start();
  httplib::Client c = d.client();

  const std::string finished = submit(c, {{"scene", tiny_scene(0.5)}})["metadata"]["id"];
  wait_state(c, finished, "SUCCEEDED");
  const std::vector<std::string> finished_rows = observable_rows(c, finished);
  // Runs until its wall-clock budget is spent (SUCCEEDED, stop_reason max_wall_seconds): long
  // enough for the volley below however fast the machine.
  json busy = tiny_scene(1e5);
  busy["run"]["max_wall_seconds"] = 12;
  const std::string id = submit(c, {{"scene", busy}})["metadata"]["id"];
  wait_shearing(c, id, 0.2);
  const std::uint64_t step_before = get_run(c, id)["status"]["step"];
  const std::string path = "/v1/runs/" + id;

  // --- REST: creation. Nothing here may create a run.
  const auto post = [&](const std::string& body) {
    return c.Post("/v1/runs", body, "application/json");
  };
  expect_problem(post(R"({"scene": {"grains": )"), 400, "INVALID_ARGUMENT");
  expect_problem(post(""), 400, "INVALID_ARGUMENT");
  expect_problem(post(json{{"scene", tiny_scene(1)}, {"bogus", 1}}.dump()), 400, "INVALID_ARGUMENT",
                 "bogus");
  json scene = tiny_scene(1);
  scene["grains"]["colour"] = "red";
  expect_problem(post(json{{"scene", scene}}.dump()), 400, "INVALID_ARGUMENT", "grains.colour");
  scene = tiny_scene(1);
  scene["sceen"] = 1;
  expect_problem(post(scene.dump()), 400, "INVALID_ARGUMENT", "sceen");  // a bare scene
  scene = tiny_scene(1);
  scene["grains"]["count"] = "many";
  expect_problem(post(json{{"scene", scene}}.dump()), 400, "INVALID_ARGUMENT", "grains.count");
  scene = tiny_scene(1);
  scene["control"] = {{"pressure", "high"}};
  expect_problem(post(json{{"scene", scene}}.dump()), 400, "INVALID_ARGUMENT", "control.pressure");
  expect_problem(post(json{{"scene", tiny_scene(1)}, {"labels", {"a", "b"}}}.dump()), 400,
                 "INVALID_ARGUMENT", "labels");
  expect_problem(post(json{{"scene", tiny_scene(1)}, {"request_id", 7}}.dump()), 400,
                 "INVALID_ARGUMENT", "request_id");
  expect_problem(post(json{{"scene", "tiny"}}.dump()), 400, "INVALID_ARGUMENT", "scene");
  expect_problem(post("[1, 2, 3]"), 400, "INVALID_ARGUMENT");
  // A number beyond a double, and values no physics bears: 400 naming the key, never 500.
  expect_problem(post(R"({"scene": {"run": {"shear_strain": 1e999}}})"), 400, "INVALID_ARGUMENT",
                 "scene.run.shear_strain");
  expect_problem(post(R"({"scene": {"control": {"pressure": -1e999}}})"), 400, "INVALID_ARGUMENT",
                 "beyond the range of a double");
  expect_problem(post(std::string(100, '[') + std::string(100, ']')), 400, "INVALID_ARGUMENT",
                 "nested deeper");
  for (const auto& [key, value] : std::vector<std::pair<std::string, json>>{
           {"material.kappa", 1e308},
           {"material.restitution", 1e-320},
           {"numerics.time_step", 1.0},
           {"observables.bin_width", 1e-320},
           {"steady_state.block_strain", 1e-320}}) {
    scene = tiny_scene(1);
    scene[json::json_pointer("/" + key.substr(0, key.find('.')) + "/" +
                             key.substr(key.find('.') + 1))] = value;
    expect_problem(post(json{{"scene", scene}}.dump()), 400, "INVALID_ARGUMENT", key);
  }
  const std::string huge =
      json{{"scene", tiny_scene(1)}, {"labels", {{"pad", std::string(4 * kMaxBody, 'x')}}}}.dump();
  expect_problem(post(huge), 413, "PAYLOAD_TOO_LARGE");

  // --- REST: unknown run ids on every route (well-formed and not).
  for (const std::string missing : {"r-000000000000", "r-zzz", "nothing"}) {
    const std::string p = "/v1/runs/" + missing;
    SCOPED_TRACE(p);
    expect_problem(c.Get(p.c_str()), 404, "NOT_FOUND");
    expect_problem(c.Patch(p.c_str(), R"({"pressure": 2})", "application/merge-patch+json"), 404,
                   "NOT_FOUND");
    expect_problem(c.Delete(p.c_str()), 404, "NOT_FOUND");
    for (const char* action : {":pause", ":resume", ":cancel"}) {
      expect_problem(c.Post((p + action).c_str()), 404, "NOT_FOUND");
    }
    for (const char* sub : {"/observables", "/profiles/latest", "/snapshot", "/events"}) {
      expect_problem(c.Get((p + sub).c_str()), 404, "NOT_FOUND");
    }
  }

  // --- REST: bad patches of the running run. None may bump its generation.
  const auto patch = [&](const std::string& body) {
    return c.Patch(path.c_str(), body, "application/merge-patch+json");
  };
  expect_problem(patch(R"({"presure": 2})"), 400, "INVALID_ARGUMENT", "presure");
  expect_problem(patch(R"({"pressure": -1})"), 400, "INVALID_ARGUMENT", "control.pressure");
  expect_problem(patch(R"({"pressure": "high"})"), 400, "INVALID_ARGUMENT", "control.pressure");
  expect_problem(patch(R"({"pressure": null})"), 400, "INVALID_ARGUMENT", "pressure");
  expect_problem(patch(R"({"pressure": )"), 400, "INVALID_ARGUMENT");
  expect_problem(patch(R"({"pressure": 1e999})"), 400, "INVALID_ARGUMENT", "body.pressure");
  // The stiffness k_n = kappa P is fixed by the scene: P may not take kappa below 10.
  expect_problem(patch(R"({"pressure": 1e308})"), 400, "INVALID_ARGUMENT", "control.pressure");
  expect_problem(patch(R"({"pressure": 1e4})"), 400, "INVALID_ARGUMENT", "kappa");
  expect_problem(patch(R"({"pressure": 1e-320})"), 400, "INVALID_ARGUMENT", "control.pressure");
  expect_problem(patch(R"({"wall_velocity": 1e308})"), 400, "INVALID_ARGUMENT",
                 "control.wall_velocity");
  expect_problem(patch(R"({"wall_velocity": 0})"), 400, "INVALID_ARGUMENT", "pause the run");
  expect_problem(patch(R"({"inertial_number": 2})"), 400, "INVALID_ARGUMENT",
                 "control.inertial_number");
  expect_problem(patch(R"({"gravity": 1e300})"), 400, "INVALID_ARGUMENT", "control.gravity");
  expect_problem(patch("[]"), 400, "INVALID_ARGUMENT");
  expect_problem(patch(R"({"pad": ")" + std::string(2 * kMaxBody, 'x') + "\"}"), 413,
                 "PAYLOAD_TOO_LARGE");
  expect_problem(c.Patch(path.c_str(), {{"If-Match", "\"7\""}}, R"({"pressure": 2})",
                         "application/merge-patch+json"),
                 412, "PRECONDITION_FAILED");

  // --- REST: bytes that are not HTTP at all, on a raw connection; the server survives.
  {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_port = htons(static_cast<std::uint16_t>(d.http_port()));
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT_EQ(::connect(fd, reinterpret_cast<const sockaddr*>(&address), sizeof address), 0);
    const std::string garbage = "\x16\x03\x01\x02\x00 NOT HTTP \r\n\r\n";
    EXPECT_GT(::send(fd, garbage.data(), garbage.size(), MSG_NOSIGNAL), 0);
    char buffer[256];
    timeval timeout{5, 0};
    ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);
    const ssize_t n = ::recv(fd, buffer, sizeof buffer, 0);
    if (n > 0) {
      EXPECT_EQ(std::string(buffer, static_cast<std::size_t>(n)).rfind("HTTP/1.1 4", 0), 0u);
    }
    ::close(fd);
  }

  // --- ZeroMQ: the control socket.
  zmq::context_t context;
  zmq::socket_t dealer(context, zmq::socket_type::dealer);
  dealer.set(zmq::sockopt::linger, 0);
  dealer.connect(d.zmq_endpoint("control"));
  ASSERT_EQ(frame_json(ask(dealer, request_header("hello/v1", 1), hello_body())[0])["type"],
            "hello_reply/v1");
  const auto expect_error = [](const std::vector<zmq::message_t>& reply, const std::string& code,
                               const std::string& detail_part = "",
                               std::source_location where = std::source_location::current()) {
    const ::testing::ScopedTrace trace(where.file_name(), static_cast<int>(where.line()), code);
    const json problem = error_body(reply);
    ASSERT_TRUE(problem.is_object()) << "no error/v1 (" << reply.size() << " frames)";
    EXPECT_EQ(problem["code"], code) << problem.dump();
    if (!detail_part.empty()) {
      EXPECT_NE(problem["detail"].get<std::string>().find(detail_part), std::string::npos)
          << problem.dump();
    }
  };
  // Another protocol major version, on a read and on a change.
  auto reply = ask(dealer, request_header("get_state/v1", 2, id, "shearcell/2.0"), json::object());
  expect_error(reply, "UNSUPPORTED_VERSION", "protocol");
  EXPECT_EQ(error_body(reply)["status"], 400);
  EXPECT_EQ(error_body(reply)["instance"], "get_state/v1#2");
  expect_error(ask(dealer, request_header("patch/v1", 3, id, "shearcell/2.0"),
                   {{"control", {{"pressure", 3}}}, {"if_generation", nullptr}}),
               "UNSUPPORTED_VERSION");
  expect_error(ask(dealer, request_header("patch/v1", 4, id, "shearcell/0.9"),
                   {{"control", {{"pressure", 3}}}, {"if_generation", nullptr}}),
               "UNSUPPORTED_VERSION");
  // Garbage frames: one frame of random bytes, two, three; JSON that is not an envelope.
  std::mt19937 random(42);
  std::string noise(300, '\0');
  for (char& ch : noise) ch = static_cast<char>(random() & 0xff);
  expect_error(ask_raw(dealer, {noise}), "INVALID_ARGUMENT");
  expect_error(ask_raw(dealer, {noise, noise}), "INVALID_ARGUMENT");
  expect_error(ask_raw(dealer, {noise, noise, noise}), "INVALID_ARGUMENT");
  expect_error(ask_raw(dealer, {"{}", ""}), "INVALID_ARGUMENT", "protocol");
  expect_error(ask_raw(dealer, {"[1, 2]", "{}"}), "INVALID_ARGUMENT");
  expect_error(ask_raw(dealer, {request_header("get_state/v1", 5, id).dump(), noise}),
               "INVALID_ARGUMENT", "body");
  expect_error(ask_raw(dealer, {R"({"protocol": "shearcell/1.0", "type": "get_state/v1"})", "{}"}),
               "INVALID_ARGUMENT", "seq");
  expect_error(ask(dealer, request_header("explode/v1", 6, id), json::object()),
               "INVALID_ARGUMENT");
  // Bad patches.
  expect_error(ask(dealer, request_header("patch/v1", 7, id),
                   {{"control", {{"pressure", -1}}}, {"if_generation", nullptr}}),
               "INVALID_ARGUMENT", "control.pressure");
  expect_error(ask(dealer, request_header("patch/v1", 8, id),
                   {{"control", {{"presure", 1}}}, {"if_generation", nullptr}}),
               "INVALID_ARGUMENT", "presure");
  expect_error(ask(dealer, request_header("patch/v1", 9, id), {{"control", "pressure=2"}}),
               "INVALID_ARGUMENT", "control");
  expect_error(ask_raw(dealer, {request_header("patch/v1", 9, id).dump(),
                                R"({"control": {"pressure": 1e999}, "if_generation": null})"}),
               "INVALID_ARGUMENT", "body.control.pressure");
  expect_error(ask(dealer, request_header("patch/v1", 9, id),
                   {{"control", {{"wall_velocity", 1e308}}}, {"if_generation", nullptr}}),
               "INVALID_ARGUMENT", "control.wall_velocity");
  // Unknown runs.
  std::uint64_t seq = 10;
  for (const char* type : {"get_state/v1", "patch/v1", "pause/v1", "resume/v1", "cancel/v1"}) {
    const json body = std::string(type) == "patch/v1"
                          ? json{{"control", {{"pressure", 2}}}, {"if_generation", nullptr}}
                          : json::object();
    expect_error(ask(dealer, request_header(type, seq++, "r-000000000000"), body), "NOT_FOUND");
  }
  // The connection is still good.
  ASSERT_EQ(frame_json(ask(dealer, request_header("hello/v1", 20), hello_body())[0])["type"],
            "hello_reply/v1");

  // The snapshot socket: garbage, another major version, an unknown run.
  zmq::socket_t snapshots(context, zmq::socket_type::dealer);
  snapshots.set(zmq::sockopt::linger, 0);
  snapshots.connect(d.zmq_endpoint("snapshot"));
  expect_error(ask_raw(snapshots, {noise}), "INVALID_ARGUMENT");
  expect_error(
      ask(snapshots, request_header("get_snapshot/v1", 1, id, "shearcell/3.1"), json::object()),
      "UNSUPPORTED_VERSION");
  expect_error(
      ask(snapshots, request_header("get_snapshot/v1", 2, "r-000000000000"), json::object()),
      "NOT_FOUND");

  // A message over max_message_bytes: ZeroMQ drops that connection; others are served.
  {
    zmq::socket_t big(context, zmq::socket_type::dealer);
    big.set(zmq::sockopt::linger, 0);
    big.connect(d.zmq_endpoint("control"));
    const auto r = ask_raw(big,
                           {request_header("get_state/v1", 1, id).dump(),
                            R"({"pad": ")" + std::string(2 * kMaxBody, 'x') + "\"}"},
                           1500ms);
    EXPECT_TRUE(r.empty()) << "an oversized message was answered: " << r.size() << " "
                           << (r.size() > 1 ? r[1].to_string()
                               : r.empty()  ? ""
                                            : r[0].to_string());
  }
  ASSERT_EQ(frame_json(ask(dealer, request_header("hello/v1", 21), hello_body())[0])["type"],
            "hello_reply/v1");

  // --- Bytes that are not UTF-8, where an error's detail or instance would echo them: the
  // problem document must still be JSON (and the daemon still alive).
  expect_problem(post("{\"scene\": \xff\xfe}"), 400, "INVALID_ARGUMENT");
  expect_problem(c.Get("/v1/runs?state=%FF"), 400, "INVALID_ARGUMENT", "state");
  expect_problem(c.Get("/v1/runs?label_selector=a%3D%FF"), 400, "INVALID_ARGUMENT");
  expect_problem(c.Get("/v1/runs?page_token=%FF"), 400, "INVALID_ARGUMENT");
  expect_problem(c.Get((path + "/observables?since_step=%FF").c_str()), 400, "INVALID_ARGUMENT",
                 "since_step");
  expect_problem(c.Get((path + "/observables?format=%FF").c_str()), 400, "INVALID_ARGUMENT",
                 "format");
  expect_problem(c.Get("/v1/runs/r-%FF"), 404, "NOT_FOUND");
  expect_problem(c.Get("/v1/runs/r-%FF/events"), 404, "NOT_FOUND");
  expect_problem(
      c.Post("/v1/runs", {{"Idempotency-Key", "\xff"}}, tiny_scene(1).dump(), "application/json"),
      400, "INVALID_ARGUMENT", "request_id");
  expect_problem(c.Patch(path.c_str(), {{"If-Match", "\"\xff\""}}, R"({"pressure": 2})",
                         "application/merge-patch+json"),
                 400, "INVALID_ARGUMENT", "If-Match");
  expect_problem(c.Get((path + "/events").c_str(), {{"Last-Event-ID", "\xff"}}), 400,
                 "INVALID_ARGUMENT", "Last-Event-ID");

  const auto alive = c.Get("/livez");
  ASSERT_TRUE(alive && alive->status == 200) << "shearcelld died:\n" << read_text(d.log());

  // --- Afterwards: the running run was never touched and goes on to its end; the finished
  // one is as it was; the daemon lists exactly the two runs created.
  const json now = get_run(c, id);
  EXPECT_EQ(now["metadata"]["generation"], 1);
  EXPECT_EQ(now["spec"]["control"]["pressure"], 1.0);
  EXPECT_EQ(state_of(now), "RUNNING");
  wait_for(c, id, [&](const json& r) {
    return r["status"]["step"].get<std::uint64_t>() > now["status"]["step"].get<std::uint64_t>();
  });
  EXPECT_GT(now["status"]["step"].get<std::uint64_t>(), step_before);
  const json end = wait_state(c, id, "SUCCEEDED", 60s);
  EXPECT_EQ(end["metadata"]["generation"], 1);
  EXPECT_EQ(summary_of(d, id)["stop_reason"], "max_wall_seconds");
  EXPECT_EQ(state_of(get_run(c, finished)), "SUCCEEDED");
  EXPECT_EQ(observable_rows(c, finished), finished_rows);

  const auto listed = c.Get("/v1/runs");
  ASSERT_TRUE(listed && listed->status == 200) << describe(listed);
  std::vector<std::string> ids;
  const json page = body_of(listed);
  for (const json& r : page["runs"]) ids.push_back(r["metadata"]["id"]);
  EXPECT_EQ(ids, (std::vector<std::string>{finished, id}));
  EXPECT_EQ(
      fs::exists(d.data_root() / "runs")
          ? std::distance(fs::directory_iterator(d.data_root() / "runs"), fs::directory_iterator())
          : 0,
      2);

  EXPECT_EQ(d.terminate(), 0) << read_text(d.log());
  std::error_code ec;
  fs::remove_all(dir, ec);
}

// Binding 0.0.0.0 without a token (exit 2) is DaemonConfig.ExposedAddressWithoutTokenExits2 in
// test_daemon.cc.

}  // namespace
