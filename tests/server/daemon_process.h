// The helpers of the daemon's integration tests: shearcelld as a child process on free
// loopback ports (--http-port 0 ... and --ports-file, read back once written), stopped with
// SIGTERM or killed with SIGKILL to stage a crash; HTTP(S) requests with httplib::Client, the
// event stream parsed into SseEvents, ZeroMQ requests on a DEALER and published messages on a
// SUB. For test_daemon.cc, test_daemon_robustness.cc, tests/client/test_daemon_cli.cc and
// bench/daemon_measure.cc.
//
// Two layers. The first, without Google Test, starts and stops the process: spawn(),
// wait_exit(), stop(), daemon_command() and await_ready() (which reports failure as a message);
// bench/daemon_measure.cc defines SHEARCELL_DAEMON_PROCESS_NO_GTEST before including this
// header and gets that layer alone. The second, for tests, is the Daemon class (start()
// asserts) and the request helpers; a target that uses it defines SHEARCELLD (the daemon's
// path) and SHEARCELL_PROTO_DIR.
#pragma once

#include <fcntl.h>
#include <httplib.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#ifndef SHEARCELL_DAEMON_PROCESS_NO_GTEST
#include <gtest/gtest.h>

#include <array>
#include <functional>
#include <iterator>
#include <source_location>
#include <zmq.hpp>
#include <zmq_addon.hpp>
#endif

namespace shearcell::daemon_test {

namespace fs = std::filesystem;
using json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

// ---------------------------------------------------------------------------------------------
// The daemon as a child process (no Google Test)

inline fs::path scratch(const std::string& name) {
  static std::atomic<int> counter{0};
  const fs::path dir =
      fs::temp_directory_path() / ("shearcelld_test_" + name + "_" + std::to_string(::getpid()) +
                                   "_" + std::to_string(counter++));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

/// A scratch() directory removed (recursively, errors ignored) when it goes out of scope.
/// Declared before the Daemon that writes into it, it is destroyed after the daemon is
/// killed, so no run is still writing while it is removed.
class ScratchDir {
 public:
  explicit ScratchDir(const std::string& name) : path_(scratch(name)) {}
  ~ScratchDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  ScratchDir(const ScratchDir&) = delete;
  ScratchDir& operator=(const ScratchDir&) = delete;
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

inline std::string read_text(const fs::path& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

/// Waits for `pid` up to `timeout`, looking every `poll`; its exit code, 128 + signal, or -1
/// when still running.
inline int wait_exit(pid_t pid, std::chrono::milliseconds timeout,
                     std::chrono::milliseconds poll = 20ms) {
  const auto deadline = Clock::now() + timeout;
  while (true) {
    int status = 0;
    const pid_t r = ::waitpid(pid, &status, WNOHANG);
    if (r == pid) {
      if (WIFEXITED(status)) return WEXITSTATUS(status);
      if (WIFSIGNALED(status)) return 128 + WTERMSIG(status);
      return -1;
    }
    if (Clock::now() > deadline) return -1;
    std::this_thread::sleep_for(poll);
  }
}

/// Runs `args` (args[0] the binary's path) as a child with stdout and stderr in `log`.
inline pid_t spawn(const std::vector<std::string>& args, const fs::path& log) {
  std::vector<char*> argv;
  for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  const pid_t pid = ::fork();
  if (pid == 0) {
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ::dup2(fd, 1);
    ::dup2(fd, 2);
    ::execv(argv[0], argv.data());
    _exit(127);
  }
  return pid;
}

/// SIGTERM, then SIGKILL if it has not exited within `grace`; the exit code.
inline int stop(pid_t pid, std::chrono::milliseconds grace = 20s) {
  if (pid <= 0) return -1;
  ::kill(pid, SIGTERM);
  int code = wait_exit(pid, grace);
  if (code == -1) {
    ::kill(pid, SIGKILL);
    code = wait_exit(pid, 5s);
  }
  return code;
}

/// `binary --data-root DATA_ROOT` on free loopback ports (every port 0), the ports written to
/// `ports_file`, then `extra`.
inline std::vector<std::string> daemon_command(const std::string& binary, const fs::path& data_root,
                                               const fs::path& ports_file,
                                               const std::vector<std::string>& extra = {}) {
  std::vector<std::string> args = {binary,
                                   "--data-root",
                                   data_root.string(),
                                   "--http-port",
                                   "0",
                                   "--zmq-control-port",
                                   "0",
                                   "--zmq-data-port",
                                   "0",
                                   "--zmq-snapshot-port",
                                   "0",
                                   "--ports-file",
                                   ports_file.string()};
  args.insert(args.end(), extra.begin(), extra.end());
  return args;
}

/// An HTTP client of the daemon on loopback `port`; with `ca_file`, HTTPS that verifies the
/// daemon's certificate against that CA (and that it names 127.0.0.1).
inline httplib::Client http_client(int port, const fs::path& ca_file = {}) {
  if (ca_file.empty()) return httplib::Client("127.0.0.1", port);
  httplib::Client c("https://127.0.0.1:" + std::to_string(port));
  c.set_ca_cert_path(ca_file.string());
  c.enable_server_certificate_verification(true);
  return c;
}

/// Waits until the daemon `pid` has written `ports_file` (read into `ports`) and, with
/// `http_ready`, its /readyz answers 200 (over HTTPS verified by `ca_file` when given). An
/// empty string once ready; otherwise what went wrong (the daemon exited, or `timeout`
/// passed), with its log.
inline std::string await_ready(pid_t pid, const fs::path& ports_file, const fs::path& log,
                               json& ports, std::chrono::milliseconds timeout = 20s,
                               bool http_ready = true, const fs::path& ca_file = {}) {
  const auto deadline = Clock::now() + timeout;
  while (!fs::exists(ports_file)) {
    if (wait_exit(pid, 0ms) != -1) return "shearcelld exited:\n" + read_text(log);
    if (Clock::now() > deadline) return "shearcelld wrote no ports file:\n" + read_text(log);
    std::this_thread::sleep_for(10ms);
  }
  ports = json::parse(read_text(ports_file));
  while (http_ready) {
    httplib::Client c = http_client(ports.at("http").get<int>(), ca_file);
    const auto r = c.Get("/readyz");
    if (r && r->status == 200) break;
    if (Clock::now() > deadline) return "shearcelld never ready:\n" + read_text(log);
    std::this_thread::sleep_for(10ms);
  }
  return "";
}

/// The ZeroMQ endpoint of `socket` ("control", "data", "snapshot") in a ports file's document.
inline std::string zmq_endpoint_of(const json& ports, const std::string& socket) {
  return "tcp://127.0.0.1:" + std::to_string(ports.at("zmq_" + socket).get<int>());
}

#ifndef SHEARCELL_DAEMON_PROCESS_NO_GTEST

// ---------------------------------------------------------------------------------------------
// The daemon in a test

class Daemon {
 public:
  Daemon(fs::path dir, fs::path data_root, std::vector<std::string> extra = {})
      : dir_(std::move(dir)), data_root_(std::move(data_root)), extra_(std::move(extra)) {}
  ~Daemon() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      wait_exit(pid_, 5s);
    }
  }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  /// Simulation threads of the next start() (2 unless set).
  void set_workers(int workers) { workers_ = workers; }
  /// The daemon serves HTTPS (--tls-cert in `extra`): client() and start() verify its
  /// certificate against this CA.
  void set_tls_ca(fs::path ca_file) { tls_ca_ = std::move(ca_file); }

  /// Starts it and waits until the ports file appears and /readyz answers 200.
  void start() {
    ++starts_;
    const fs::path ports_file = dir_ / ("ports-" + std::to_string(starts_) + ".json");
    log_ = dir_ / ("daemon-" + std::to_string(starts_) + ".log");
    std::vector<std::string> extra = {"--workers",
                                      std::to_string(workers_),
                                      "--checkpoint-seconds",
                                      "0.5",
                                      "--proto-dir",
                                      SHEARCELL_PROTO_DIR};
    extra.insert(extra.end(), extra_.begin(), extra_.end());
    pid_ = spawn(daemon_command(SHEARCELLD, data_root_, ports_file, extra), log_);
    const std::string error = await_ready(pid_, ports_file, log_, ports_, 20s, true, tls_ca_);
    ASSERT_EQ(error, "");
  }

  /// SIGTERM and the exit code (-1 if it does not exit in time).
  int terminate() {
    if (pid_ <= 0) return -1;
    ::kill(pid_, SIGTERM);
    const int code = wait_exit(pid_, 20s);
    if (code != -1) pid_ = -1;
    return code;
  }
  void kill9() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGKILL);
    wait_exit(pid_, 10s);
    pid_ = -1;
  }

  int http_port() const { return ports_.at("http").get<int>(); }
  std::string zmq_endpoint(const std::string& socket) const {
    return zmq_endpoint_of(ports_, socket);
  }
  httplib::Client client() const {
    httplib::Client c = http_client(http_port(), tls_ca_);
    c.set_read_timeout(30, 0);
    c.set_write_timeout(30, 0);
    return c;
  }
  const fs::path& log() const { return log_; }
  const fs::path& data_root() const { return data_root_; }

 private:
  fs::path dir_, data_root_, log_, tls_ca_;
  std::vector<std::string> extra_;
  pid_t pid_ = -1;
  int starts_ = 0;
  int workers_ = 2;
  json ports_;
};

// ---------------------------------------------------------------------------------------------
// HTTP helpers

inline json body_of(const httplib::Result& r) {
  if (!r || r->body.empty()) return json();
  return json::parse(r->body, nullptr, false);
}

inline std::string describe(const httplib::Result& r) {
  if (!r) return "no response: " + httplib::to_string(r.error());
  return std::to_string(r->status) + " " + r->body.substr(0, 600);
}

inline json submit(httplib::Client& c, const json& body, int expected = 201) {
  const auto r = c.Post("/v1/runs", body.dump(), "application/json");
  EXPECT_TRUE(r && r->status == expected) << describe(r);
  return body_of(r);
}

inline json get_run(httplib::Client& c, const std::string& id) {
  const auto r = c.Get("/v1/runs/" + id);
  EXPECT_TRUE(r && r->status == 200) << describe(r);
  return body_of(r);
}

/// Polls the run until `done` holds (or fails the test after `timeout`).
inline json wait_for(httplib::Client& c, const std::string& id,
                     const std::function<bool(const json&)>& done,
                     std::chrono::milliseconds timeout = 30s) {
  const auto deadline = Clock::now() + timeout;
  json run;
  while (Clock::now() < deadline) {
    run = get_run(c, id);
    if (run.is_object() && done(run)) return run;
    std::this_thread::sleep_for(50ms);
  }
  ADD_FAILURE() << "timed out waiting on " << id << ": " << run.dump().substr(0, 800);
  return run;
}

inline std::string state_of(const json& run) { return run["status"]["state"].get<std::string>(); }

inline json wait_state(httplib::Client& c, const std::string& id, const std::string& state,
                       std::chrono::milliseconds timeout = 30s) {
  return wait_for(
      c, id, [&](const json& r) { return state_of(r) == state; }, timeout);
}

/// RUNNING and shearing, past `strain`.
inline json wait_shearing(httplib::Client& c, const std::string& id, double strain = 0) {
  return wait_for(c, id, [&](const json& r) {
    return state_of(r) == "RUNNING" && r["status"]["phase"] == "shear" &&
           r["status"]["strain"].get<double>() > strain;
  });
}

/// The response is the problem document of `status` and `code`; failures name the caller's line.
inline void expect_problem(const httplib::Result& r, int status, const std::string& code,
                           const std::string& detail_part = "",
                           std::source_location where = std::source_location::current()) {
  const ::testing::ScopedTrace trace(where.file_name(), static_cast<int>(where.line()), code);
  ASSERT_TRUE(r) << describe(r);
  EXPECT_EQ(r->status, status) << r->body;
  EXPECT_EQ(r->get_header_value("Content-Type"), "application/problem+json");
  const json p = body_of(r);
  ASSERT_TRUE(p.is_object()) << r->body;
  EXPECT_EQ(p["code"], code) << r->body;
  EXPECT_EQ(p["status"], status);
  if (!detail_part.empty()) {
    EXPECT_NE(p["detail"].get<std::string>().find(detail_part), std::string::npos) << r->body;
  }
}

struct SseEvent {
  std::optional<std::uint64_t> id;
  std::string event;
  json data;
};

/// Reads /events until the server ends the stream, `max_events` arrived, or `timeout`.
inline std::vector<SseEvent> read_events(const Daemon& d, const std::string& id,
                                         std::optional<std::uint64_t> last_event_id,
                                         std::size_t max_events = 100000,
                                         std::chrono::milliseconds timeout = 30s) {
  httplib::Client c = d.client();
  httplib::Headers headers;
  if (last_event_id) headers.emplace("Last-Event-ID", std::to_string(*last_event_id));
  std::vector<SseEvent> events;
  std::string buffer;
  const auto deadline = Clock::now() + timeout;
  const auto r =
      c.Get(("/v1/runs/" + id + "/events").c_str(), headers, [&](const char* data, std::size_t n) {
        buffer.append(data, n);
        std::size_t end;
        while ((end = buffer.find("\n\n")) != std::string::npos) {
          const std::string frame = buffer.substr(0, end);
          buffer.erase(0, end + 2);
          SseEvent e;
          std::istringstream lines(frame);
          std::string line;
          bool any = false;
          while (std::getline(lines, line)) {
            if (line.rfind("id: ", 0) == 0) e.id = std::stoull(line.substr(4));
            if (line.rfind("event: ", 0) == 0) e.event = line.substr(7), any = true;
            if (line.rfind("data: ", 0) == 0) e.data = json::parse(line.substr(6));
          }
          if (any) events.push_back(std::move(e));
        }
        return events.size() < max_events && Clock::now() < deadline;
      });
  (void)r;
  return events;
}

// ---------------------------------------------------------------------------------------------
// ZeroMQ helpers

inline json request_header(const std::string& type, std::uint64_t seq, const json& run = nullptr,
                           const std::string& protocol = "shearcell/1.0") {
  return {{"protocol", protocol},
          {"type", type},
          {"run", run},
          {"seq", seq},
          {"generation", nullptr},
          {"step", nullptr},
          {"sim_time", nullptr},
          {"wall_time", "2025-06-02T09:15:42Z"}};
}

/// Sends [header][body] and returns the reply's frames (empty on timeout).
inline std::vector<zmq::message_t> ask(zmq::socket_t& dealer, const json& header,
                                       const json& body) {
  std::array<zmq::message_t, 2> out{zmq::message_t(header.dump()), zmq::message_t(body.dump())};
  zmq::send_multipart(dealer, out);
  std::vector<zmq::message_t> reply;
  zmq::pollitem_t item{dealer.handle(), 0, ZMQ_POLLIN, 0};
  if (zmq::poll(&item, 1, std::chrono::milliseconds(15000)) <= 0) return reply;
  (void)zmq::recv_multipart(dealer, std::back_inserter(reply));
  return reply;
}

inline json frame_json(const zmq::message_t& m) { return json::parse(m.to_string_view()); }

inline json hello_body(const json& token = nullptr) {
  return {{"client", "test_daemon"}, {"protocols", {"shearcell/1.0"}}, {"token", token}};
}

struct Published {
  std::string topic;
  json header, body;
};

/// Receives published messages for up to `timeout`, until `enough` says so.
inline std::vector<Published> receive(
    zmq::socket_t& sub, std::chrono::milliseconds timeout,
    const std::function<bool(const std::vector<Published>&)>& enough) {
  std::vector<Published> got;
  const auto deadline = Clock::now() + timeout;
  while (Clock::now() < deadline && !enough(got)) {
    zmq::pollitem_t item{sub.handle(), 0, ZMQ_POLLIN, 0};
    if (zmq::poll(&item, 1, std::chrono::milliseconds(100)) <= 0) continue;
    std::vector<zmq::message_t> frames;
    (void)zmq::recv_multipart(sub, std::back_inserter(frames));
    if (frames.size() != 3) {
      ADD_FAILURE() << "published message of " << frames.size() << " frames";
      continue;
    }
    got.push_back({frames[0].to_string(), frame_json(frames[1]), frame_json(frames[2])});
  }
  return got;
}

#endif  // SHEARCELL_DAEMON_PROCESS_NO_GTEST

}  // namespace shearcell::daemon_test
