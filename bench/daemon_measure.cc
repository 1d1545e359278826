// What the daemon costs and how fast it answers, measured end to end on the real binaries (a
// measurement, not a test: it prints numbers and asserts nothing). It starts shearcelld on
// free loopback ports with a temporary data root, as the integration tests do, and prints
// medians over --repeats repetitions of:
//
//   control   examples/standard.json (1000 grains) once shearing: PATCH the pressure and
//             follow r/<run>/ on a SUB socket. Steps from the run's step when the PATCH
//             answered (the last obs/v1 received by then; status.step, refreshed once a
//             second, for comparison) to the step of control/v1; wall time from the request
//             to its reply and to control/v1; steps until the wall pressure P_w of obs/v1,
//             averaged over windows of --settle-samples samples (0.2 of strain: P_w of 1000
//             grains fluctuates by some 15 %), first comes and then stays within 10 % of the
//             new P over the --settle-strain followed.
//   stream    --stream-runs tiny runs (100 grains, a sample every 0.001 of strain, cheap
//             samples) at once, a worker each: obs/v1 messages per second received by one
//             SUB socket (all runs) and by one SSE stream per run (from event 1), against
//             what the publisher handed to PUB (/metrics), and the shares of every message
//             delivered and the drops the daemon counted.
//   cost      examples/standard.json with a shear strain of --cost-strain, by `shearcell
//             simulate` and by the daemon (one worker), alternately: steps per second of each
//             (summary.json: steps / wall_seconds, preparation included; and timed from
//             outside, process start to exit against POST to SUCCEEDED) and their ratio.
//
//   build/bench/daemon_measure [--repeats 3] [--only control|stream|cost]
// (bench/daemon_measure.sh builds what it needs and runs it.)
#include <fcntl.h>
#include <httplib.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>
#include <zmq.hpp>
#include <zmq_addon.hpp>

// The daemon as a child process, without the tests' Google Test layer.
#define SHEARCELL_DAEMON_PROCESS_NO_GTEST
#include "daemon_process.h"

namespace {

using namespace shearcell::daemon_test;

double seconds_between(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double>(b - a).count();
}

double median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

json read_json(const fs::path& path) { return json::parse(read_text(path), nullptr, false); }

[[noreturn]] void fail(const std::string& what) { throw std::runtime_error(what); }

// ---------------------------------------------------------------------------------------------
// Child processes

/// shearcelld on free loopback ports with a data root of its own, stopped with SIGTERM.
class Daemon {
 public:
  Daemon(const std::string& binary, const fs::path& dir, int workers) : dir_(dir) {
    fs::create_directories(dir_);
    const fs::path ports_file = dir_ / "ports.json";
    log_ = dir_ / "daemon.log";
    pid_ = spawn(daemon_command(binary, dir_ / "data", ports_file,
                                {"--workers", std::to_string(workers), "--log-level", "warn"}),
                 log_);
    const std::string error = await_ready(pid_, ports_file, log_, ports_, 30s);
    if (!error.empty()) {
      if (wait_exit(pid_, 0ms) != -1) pid_ = -1;
      fail(error);
    }
  }
  ~Daemon() { stop(pid_); }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  int http_port() const { return ports_.at("http").get<int>(); }
  std::string zmq_endpoint(const std::string& socket) const {
    return zmq_endpoint_of(ports_, socket);
  }
  std::unique_ptr<httplib::Client> client() const {
    auto c = std::make_unique<httplib::Client>("127.0.0.1", http_port());
    c->set_read_timeout(60, 0);
    c->set_write_timeout(60, 0);
    return c;
  }
  fs::path run_dir(const std::string& id) const { return dir_ / "data" / "runs" / id; }

 private:
  fs::path dir_, log_;
  pid_t pid_ = -1;
  json ports_;
};

// ---------------------------------------------------------------------------------------------
// HTTP

json checked(const httplib::Result& r, int expected, const std::string& what) {
  if (!r) fail(what + ": no response (" + httplib::to_string(r.error()) + ")");
  if (r->status != expected) {
    fail(what + ": HTTP " + std::to_string(r->status) + " " + r->body.substr(0, 400));
  }
  return r->body.empty() ? json() : json::parse(r->body);
}

std::string submit(httplib::Client& c, const json& scene) {
  return checked(c.Post("/v1/runs", json{{"scene", scene}}.dump(), "application/json"), 201,
                 "POST /v1/runs")["metadata"]["id"];
}

json get_run(httplib::Client& c, const std::string& id) {
  return checked(c.Get("/v1/runs/" + id), 200, "GET /v1/runs/" + id);
}

json wait_for(httplib::Client& c, const std::string& id,
              const std::function<bool(const json&)>& done, std::chrono::seconds timeout) {
  const auto deadline = Clock::now() + timeout;
  while (true) {
    const json run = get_run(c, id);
    if (done(run)) return run;
    const std::string state = run["status"]["state"];
    if (state == "FAILED" || state == "CANCELLED") fail("run " + id + " is " + state);
    if (Clock::now() > deadline) fail("timed out waiting on run " + id);
    std::this_thread::sleep_for(20ms);
  }
}

json wait_succeeded(httplib::Client& c, const std::string& id) {
  return wait_for(
      c, id, [](const json& r) { return r["status"]["state"] == "SUCCEEDED"; }, 600s);
}

/// Sum of the Prometheus samples whose series name is `name` (any labels) and whose labels
/// do not contain `exclude` (empty: none excluded).
double metric_sum(httplib::Client& c, const std::string& name, const std::string& exclude = "") {
  const auto r = c.Get("/metrics");
  if (!r || r->status != 200) fail("GET /metrics failed");
  double sum = 0;
  std::istringstream lines(r->body);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.empty() || line[0] == '#') continue;
    const std::size_t space = line.rfind(' ');
    const std::string series = line.substr(0, space);
    const std::string bare = series.substr(0, series.find('{'));
    if (bare != name) continue;
    if (!exclude.empty() && series.find(exclude) != std::string::npos) continue;
    sum += std::stod(line.substr(space + 1));
  }
  return sum;
}

/// The value of one Prometheus series, written exactly as /metrics does; 0 when absent.
double metric_value(httplib::Client& c, const std::string& series) {
  const auto r = c.Get("/metrics");
  if (!r || r->status != 200) fail("GET /metrics failed");
  std::istringstream lines(r->body);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.rfind(series + " ", 0) == 0) return std::stod(line.substr(series.size() + 1));
  }
  return 0;
}

// ---------------------------------------------------------------------------------------------
// Stream readers

struct Received {
  Clock::time_point at;
  std::string topic;
  json header, body;
};

/// A SUB socket read as fast as it goes on a thread of its own; every message timestamped.
class Subscriber {
 public:
  Subscriber(const std::string& endpoint, const std::vector<std::string>& prefixes,
             bool keep_bodies)
      : socket_(context_, zmq::socket_type::sub), keep_bodies_(keep_bodies) {
    socket_.set(zmq::sockopt::linger, 0);
    socket_.set(zmq::sockopt::rcvhwm, 0);  // no limit on our side
    for (const std::string& p : prefixes) socket_.set(zmq::sockopt::subscribe, p);
    socket_.connect(endpoint);
    thread_ = std::thread([this] { loop(); });
    std::this_thread::sleep_for(300ms);  // the subscription reaches the publisher
  }
  ~Subscriber() { stop(); }
  void stop() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
  }
  std::vector<Received> messages() const {
    std::lock_guard lock(mutex_);
    return messages_;
  }
  std::size_t count() const {
    std::lock_guard lock(mutex_);
    return messages_.size();
  }

 private:
  void loop() {
    while (!stop_) {
      zmq::pollitem_t item{socket_.handle(), 0, ZMQ_POLLIN, 0};
      if (zmq::poll(&item, 1, std::chrono::milliseconds(50)) <= 0) continue;
      std::vector<zmq::message_t> frames;
      (void)zmq::recv_multipart(socket_, std::back_inserter(frames));
      const auto now = Clock::now();
      if (frames.size() != 3) continue;
      Received m{now, frames[0].to_string(), json(), json()};
      if (keep_bodies_ || m.topic.find("/state/") != std::string::npos) {
        m.header = json::parse(frames[1].to_string_view(), nullptr, false);
        m.body = json::parse(frames[2].to_string_view(), nullptr, false);
      }
      std::lock_guard lock(mutex_);
      messages_.push_back(std::move(m));
    }
  }
  zmq::context_t context_;
  zmq::socket_t socket_;
  const bool keep_bodies_;
  std::atomic<bool> stop_{false};
  mutable std::mutex mutex_;
  std::vector<Received> messages_;
  std::thread thread_;
};

/// One run's /events, read as fast as it goes until the daemon ends the stream.
class SseReader {
 public:
  SseReader(int port, const std::string& id) {
    thread_ = std::thread([this, port, id] {
      httplib::Client c("127.0.0.1", port);
      c.set_read_timeout(60, 0);
      std::string buffer;
      // From event 1 on (replayed), so that the events published before this connection
      // count too.
      const httplib::Headers from_start = {{"Last-Event-ID", "0"}};
      (void)c.Get("/v1/runs/" + id + "/events", from_start, [&](const char* data, std::size_t n) {
        buffer.append(data, n);
        std::size_t end;
        while ((end = buffer.find("\n\n")) != std::string::npos) {
          const std::size_t at =
              buffer.compare(0, 7, "event: ") == 0 ? 0 : buffer.find("\nevent: ") + 1;
          if (at < end) {
            ++events_;
            if (buffer.compare(at, 11, "event: obs\n") == 0) {
              const auto now = Clock::now();
              if (obs_ == 0) first_obs_ = now;
              last_obs_ = now;
              ++obs_;
            }
          }
          buffer.erase(0, end + 2);
        }
        return !stop_;
      });
      done_ = true;
    });
  }
  ~SseReader() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
  }
  /// Waits for the daemon to end the stream (the run is over), at most `timeout`.
  void wait(std::chrono::seconds timeout) {
    const auto deadline = Clock::now() + timeout;
    while (!done_ && Clock::now() < deadline) std::this_thread::sleep_for(20ms);
    stop_ = true;
    if (thread_.joinable()) thread_.join();
  }
  std::size_t events() const { return events_; }  ///< of every kind
  std::size_t obs() const { return obs_; }
  Clock::time_point first_obs() const { return first_obs_; }
  Clock::time_point last_obs() const { return last_obs_; }

 private:
  std::atomic<bool> stop_{false}, done_{false};
  std::atomic<std::size_t> events_{0}, obs_{0};
  Clock::time_point first_obs_{}, last_obs_{};
  std::thread thread_;
};

// ---------------------------------------------------------------------------------------------
// Scenes

json standard_scene(const fs::path& examples) {
  json scene = read_json(examples / "standard.json");
  if (!scene.is_object()) fail("cannot read " + (examples / "standard.json").string());
  return scene;
}

/// Cheap samples (no profiles, no contact network), so that the runs publish fast.
json tiny_chatty_scene(double strain, double sample_every_strain) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"observables", {{"profiles", false}, {"network", false}}},
          {"run", {{"shear_strain", strain}, {"sample_every_strain", sample_every_strain}}}};
}

// ---------------------------------------------------------------------------------------------
// Measurements

struct Options {
  std::string shearcelld = SHEARCELLD;
  std::string shearcell = SHEARCELL;
  std::string examples = SHEARCELL_EXAMPLES_DIR;
  int repeats = 3;
  std::string only;
  int settle_samples = 20;
  double settle_strain = 3.0;
  int stream_runs = 4;
  double stream_strain = 4.0;
  double stream_sample_strain = 0.001;
  double cost_strain = 1.0;
  bool keep = false;
  bool trace = false;
};

struct Row {
  std::string quantity, unit;
  std::vector<double> values;
};

void print_table(const std::string& title, const std::vector<Row>& rows) {
  std::printf("\n%s\n", title.c_str());
  std::printf("  %-58s %12s  %-9s %s\n", "quantity", "median", "unit", "all");
  for (const Row& r : rows) {
    std::string all;
    for (double v : r.values) {
      char buf[32];
      std::snprintf(buf, sizeof buf, "%s%.4g", all.empty() ? "" : " ", v);
      all += buf;
    }
    std::printf("  %-58s %12.4g  %-9s %s\n", r.quantity.c_str(), median(r.values), r.unit.c_str(),
                all.c_str());
  }
  std::fflush(stdout);
}

/// Control latency: alternately P -> 1.5 and back to 1 on one running standard run.
void measure_control(const Options& o, const fs::path& work) {
  Daemon d(o.shearcelld, work / "control", 1);
  auto c = d.client();
  json scene = standard_scene(o.examples);
  scene["run"]["shear_strain"] = 1e6;          // cancelled at the end
  scene["run"]["sample_every_strain"] = 0.01;  // P_w resolved every 0.01 of strain
  const std::string id = submit(*c, scene);
  Subscriber sub(d.zmq_endpoint("data"), {"r/" + id + "/"}, true);
  std::fprintf(stderr, "control: preparing the standard scene (run %s)...\n", id.c_str());
  wait_for(
      *c, id,
      [](const json& r) {
        return r["status"]["state"] == "RUNNING" && r["status"]["phase"] == "shear" &&
               r["status"]["strain"].get<double>() > 0.5;
      },
      600s);

  Row from_obs{"steps: last obs/v1 before the PATCH reply -> control/v1", "steps", {}};
  Row from_status{"steps: status.step of the PATCH reply -> control/v1", "steps", {}};
  Row reply_ms{"wall: PATCH request -> its reply", "ms", {}};
  Row effect_ms{"wall: PATCH request -> control/v1 received", "ms", {}};
  Row enter_steps{"steps: control/v1 -> mean P_w first within 10 % of new P", "steps", {}};
  Row settle_steps{"steps: control/v1 -> mean P_w stays within 10 % of new P", "steps", {}};
  Row settle_strain{"strain: the same", "strain", {}};
  Row noise{"std of instantaneous P_w / P once settled (2nd half)", "-", {}};
  int unsettled = 0;
  double pressure = 1.0;
  for (int rep = 0; rep < o.repeats; ++rep) {
    pressure = pressure == 1.0 ? 1.5 : 1.0;
    const json before = get_run(*c, id);
    const std::uint64_t generation = before["metadata"]["generation"].get<std::uint64_t>() + 1;
    const double strain_at_patch = before["status"]["strain"];
    const auto sent = Clock::now();
    const json reply = checked(c->Patch("/v1/runs/" + id, json{{"pressure", pressure}}.dump(),
                                        "application/merge-patch+json"),
                               200, "PATCH");
    const auto answered = Clock::now();
    if (reply["metadata"]["generation"] != generation) fail("unexpected generation");

    // control/v1 of this generation, then obs/v1 over settle_strain of shear after it.
    std::optional<Received> control;
    std::vector<std::pair<std::uint64_t, double>> pressures;  // (step, P_w) after the change
    std::uint64_t last_obs_before_reply = 0;                  // 0: none received before the reply
    const auto deadline = Clock::now() + 300s;
    while (Clock::now() < deadline) {
      const std::vector<Received> got = sub.messages();
      control.reset();
      pressures.clear();
      last_obs_before_reply = 0;
      double strain_now = 0;
      for (const Received& m : got) {
        const std::string type = m.header.value("type", "");
        if (type == "obs/v1" && m.at <= answered) {
          last_obs_before_reply = m.header["step"].get<std::uint64_t>();
        }
        if (type == "control/v1" && m.body["generation"] == generation) control = m;
        if (type == "obs/v1" && control && m.header["generation"] == generation) {
          const json& pw = m.body["wall_pressure"];
          if (pw.is_number()) pressures.emplace_back(m.header["step"], pw.get<double>());
          strain_now = m.body.value("strain", 0.0);
        }
      }
      if (control && strain_now >= strain_at_patch + o.settle_strain) break;
      std::this_thread::sleep_for(50ms);
    }
    if (!control) fail("no control/v1 of generation " + std::to_string(generation));
    const std::uint64_t effect = control->body["step"];
    if (last_obs_before_reply > 0) {
      from_obs.values.push_back(static_cast<double>(effect) -
                                static_cast<double>(last_obs_before_reply));
    }
    from_status.values.push_back(static_cast<double>(effect) -
                                 reply["status"]["step"].get<double>());
    reply_ms.values.push_back(1e3 * seconds_between(sent, answered));
    effect_ms.values.push_back(1e3 * seconds_between(sent, control->at));

    // Windows of settle_samples consecutive samples after the change, by their first sample:
    // the first whose mean is within 10 % of the new P, and the first from which every later
    // window's mean is (to the end of the followed strain).
    const std::size_t k = static_cast<std::size_t>(std::max(o.settle_samples, 1));
    constexpr std::size_t kNone = static_cast<std::size_t>(-1);
    std::size_t first_within = kNone, stays_within = kNone;
    for (std::size_t j = 0; j + k <= pressures.size(); ++j) {
      double mean = 0;
      for (std::size_t i = j; i < j + k; ++i) mean += pressures[i].second;
      mean /= static_cast<double>(k);
      const bool within = std::abs(mean - pressure) <= 0.1 * pressure;
      if (within && first_within == kNone) first_within = j;
      if (!within) {
        stays_within = kNone;
      } else if (stays_within == kNone) {
        stays_within = j;
      }
    }
    if (o.trace) {
      for (const auto& [step, pw] : pressures) {
        std::fprintf(stderr, "  P=%.2f step %llu (+%llu) P_w %.3f\n", pressure,
                     static_cast<unsigned long long>(step),
                     static_cast<unsigned long long>(step - effect), pw);
      }
    }
    // Strain per step now, from the samples (0.01 of strain apart).
    const double steps_per_strain =
        pressures.size() >= 2
            ? static_cast<double>(pressures.back().first - pressures.front().first) /
                  (0.01 * static_cast<double>(pressures.size() - 1))
            : std::nan("");
    if (first_within != kNone) {
      const double steps = static_cast<double>(pressures[first_within].first - effect);
      enter_steps.values.push_back(steps);
    }
    if (stays_within != kNone) {
      const double steps = static_cast<double>(pressures[stays_within].first - effect);
      settle_steps.values.push_back(steps);
      settle_strain.values.push_back(steps / steps_per_strain);
    } else {
      ++unsettled;
    }
    // The noise the criterion has to live with: P_w / P over the second half.
    if (pressures.size() >= 4) {
      double sum = 0, sum2 = 0;
      const std::size_t from = pressures.size() / 2;
      for (std::size_t i = from; i < pressures.size(); ++i) {
        const double x = pressures[i].second / pressure;
        sum += x;
        sum2 += x * x;
      }
      const double n = static_cast<double>(pressures.size() - from);
      noise.values.push_back(std::sqrt(std::max(sum2 / n - (sum / n) * (sum / n), 0.0)));
    }
    std::fprintf(stderr, "control: %d/%d P -> %.1f, effect at step %llu\n", rep + 1, o.repeats,
                 pressure, static_cast<unsigned long long>(effect));
  }
  (void)c->Post("/v1/runs/" + id + ":cancel");
  sub.stop();
  print_table("Control latency (standard scene, 1 worker; P alternately 1 -> 1.5 -> 1 ...)",
              {from_obs, from_status, reply_ms, effect_ms, enter_steps, settle_steps, settle_strain,
               noise});
  std::printf(
      "  P_w from obs/v1 every 0.01 of strain, mean of windows of %d samples, followed over a "
      "strain of %.3g after each change; %d of %d changes never stayed within 10 %%\n",
      o.settle_samples, o.settle_strain, unsettled, o.repeats);
}

/// Stream throughput: stream_runs tiny runs at once (a worker each), every message counted.
/// Rates are of obs/v1 over the span from the first to the last one received, when every
/// run shears at once; shares count every message type (heartbeats left out).
void measure_stream(const Options& o, const fs::path& work) {
  Row published_rate{"publisher: obs/v1 handed to PUB per second", "msg/s", {}};
  Row sub_rate{"SUB socket: obs/v1 received per second", "msg/s", {}};
  Row sse_rate{"SSE streams: obs events delivered per second (all streams)", "msg/s", {}};
  Row sub_share{"SUB received / handed to PUB (every type)", "ratio", {}};
  Row sse_share{"SSE delivered / events the bus published for the runs", "ratio", {}};
  Row pub_dropped{"publisher queue: events dropped", "events", {}};
  Row sse_dropped{"SSE queues: events dropped", "events", {}};
  for (int rep = 0; rep < o.repeats; ++rep) {
    Daemon d(o.shearcelld, work / ("stream-" + std::to_string(rep)), o.stream_runs);
    auto c = d.client();
    Subscriber sub(d.zmq_endpoint("data"), {"r/"}, false);
    std::vector<std::string> ids;
    std::vector<std::unique_ptr<SseReader>> streams;
    for (int i = 0; i < o.stream_runs; ++i) {
      ids.push_back(submit(*c, tiny_chatty_scene(o.stream_strain, o.stream_sample_strain)));
      streams.push_back(std::make_unique<SseReader>(d.http_port(), ids.back()));
    }
    for (const std::string& id : ids) wait_succeeded(*c, id);
    for (auto& s : streams) s->wait(30s);
    std::this_thread::sleep_for(300ms);  // the publisher's last messages
    sub.stop();
    // A fresh daemon: its counters are this repetition's.
    const double handed = metric_sum(*c, "shearcell_zmq_messages_total", "heartbeat");
    const double handed_obs = metric_value(*c, "shearcell_zmq_messages_total{type=\"obs/v1\"}");
    const double dropped_pub = metric_sum(*c, "shearcell_events_dropped_total", "consumer=\"sse\"");
    const double dropped_sse = metric_sum(*c, "shearcell_events_dropped_total", "consumer=\"zmq\"");

    const std::vector<Received> got = sub.messages();
    std::size_t sub_obs = 0;
    Clock::time_point sub_first{}, sub_last{};
    for (const Received& m : got) {
      if (m.topic.size() < 5 || m.topic.compare(m.topic.size() - 5, 5, "/obs/") != 0) continue;
      if (sub_obs++ == 0) sub_first = m.at;
      sub_last = m.at;
    }
    std::size_t sse_events = 0, sse_obs = 0;
    Clock::time_point sse_first = Clock::time_point::max(), sse_last{};
    for (const auto& s : streams) {
      sse_events += s->events();
      sse_obs += s->obs();
      if (s->obs() == 0) continue;
      sse_first = std::min(sse_first, s->first_obs());
      sse_last = std::max(sse_last, s->last_obs());
    }
    const double sub_span = sub_obs > 1 ? seconds_between(sub_first, sub_last) : 0;
    const double sse_span = sse_obs > 1 ? seconds_between(sse_first, sse_last) : 0;
    if (sub_span > 0) {
      sub_rate.values.push_back(static_cast<double>(sub_obs) / sub_span);
      published_rate.values.push_back(handed_obs / sub_span);
    }
    if (sse_span > 0) sse_rate.values.push_back(static_cast<double>(sse_obs) / sse_span);
    if (handed > 0) sub_share.values.push_back(static_cast<double>(got.size()) / handed);
    const double bus_events = handed + dropped_pub;
    if (bus_events > 0) sse_share.values.push_back(static_cast<double>(sse_events) / bus_events);
    pub_dropped.values.push_back(dropped_pub);
    sse_dropped.values.push_back(dropped_sse);
    std::fprintf(stderr,
                 "stream: %d/%d: SUB %zu messages (%zu obs/v1 in %.2f s), SSE %zu events (%zu "
                 "obs in %.2f s), handed to PUB %.0f\n",
                 rep + 1, o.repeats, got.size(), sub_obs, sub_span, sse_events, sse_obs, sse_span,
                 handed);
  }
  char title[200];
  std::snprintf(title, sizeof title,
                "Stream throughput (%d runs of 100 grains at once, one worker each, a sample every "
                "%.3g of strain up to %.3g)",
                o.stream_runs, o.stream_sample_strain, o.stream_strain);
  print_table(title,
              {published_rate, sub_rate, sse_rate, sub_share, sse_share, pub_dropped, sse_dropped});
}

/// Daemon against the offline runner, the same scene, one core each.
void measure_cost(const Options& o, const fs::path& work) {
  json scene = standard_scene(o.examples);
  scene["run"]["shear_strain"] = o.cost_strain;
  const fs::path scene_file = work / "cost-scene.json";
  std::ofstream(scene_file) << scene.dump(2) << "\n";

  Row offline{"shearcell simulate: steps / wall_seconds", "steps/s", {}};
  Row daemon{"shearcelld (1 worker): steps / wall_seconds", "steps/s", {}};
  Row ratio{"daemon / offline", "ratio", {}};
  Row offline_outside{"shearcell simulate: steps / process start to exit", "steps/s", {}};
  Row daemon_outside{"shearcelld: steps / POST to SUCCEEDED seen (20 ms polls)", "steps/s", {}};
  Row ratio_outside{"daemon / offline, timed from outside", "ratio", {}};
  Daemon d(o.shearcelld, work / "cost", 1);
  auto c = d.client();
  for (int rep = 0; rep < o.repeats; ++rep) {
    const fs::path out = work / ("offline-" + std::to_string(rep));
    const auto offline_start = Clock::now();
    const pid_t pid =
        spawn({o.shearcell, "simulate", scene_file.string(), "--out", out.string(), "--quiet"},
              work / ("offline-" + std::to_string(rep) + ".log"));
    const int code = wait_exit(pid, 600s, 10ms);  // timed: look often
    const double offline_seconds = seconds_between(offline_start, Clock::now());
    if (code != 0) fail("shearcell simulate exited with " + std::to_string(code));
    const json a = read_json(out / "summary.json");
    const double offline_rate = a["steps"].get<double>() / a["wall_seconds"].get<double>();

    const auto daemon_start = Clock::now();
    const std::string id = submit(*c, scene);
    wait_succeeded(*c, id);
    const double daemon_seconds = seconds_between(daemon_start, Clock::now());
    const json b = read_json(d.run_dir(id) / "summary.json");
    const double daemon_rate = b["steps"].get<double>() / b["wall_seconds"].get<double>();
    offline.values.push_back(offline_rate);
    daemon.values.push_back(daemon_rate);
    ratio.values.push_back(daemon_rate / offline_rate);
    offline_outside.values.push_back(a["steps"].get<double>() / offline_seconds);
    daemon_outside.values.push_back(b["steps"].get<double>() / daemon_seconds);
    ratio_outside.values.push_back(daemon_outside.values.back() / offline_outside.values.back());
    std::fprintf(stderr, "cost: %d/%d: offline %.0f, daemon %.0f steps/s\n", rep + 1, o.repeats,
                 offline_rate, daemon_rate);
  }
  char title[160];
  std::snprintf(title, sizeof title,
                "Daemon cost (standard scene to a shear strain of %.3g, preparation included; "
                "summary.json steps / wall_seconds)",
                o.cost_strain);
  print_table(title, {offline, daemon, ratio, offline_outside, daemon_outside, ratio_outside});
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  CLI::App app{"daemon_measure: control latency, stream throughput and cost of shearcelld"};
  app.add_option("--shearcelld", o.shearcelld, "The daemon")->capture_default_str();
  app.add_option("--shearcell", o.shearcell, "The command line (offline runner)")
      ->capture_default_str();
  app.add_option("--examples", o.examples, "Directory of standard.json")->capture_default_str();
  app.add_option("--repeats", o.repeats, "Repetitions of each measurement")
      ->capture_default_str()
      ->check(CLI::Range(1, 100));
  app.add_option("--only", o.only, "control, stream or cost (default: all)")
      ->check(CLI::IsMember({"control", "stream", "cost"}));
  app.add_option("--settle-samples", o.settle_samples, "Running mean of P_w over this many")
      ->capture_default_str();
  app.add_option("--settle-strain", o.settle_strain, "Strain followed after each change")
      ->capture_default_str();
  app.add_option("--stream-runs", o.stream_runs, "Runs at once for the stream measurement")
      ->capture_default_str();
  app.add_option("--stream-strain", o.stream_strain, "Shear strain of each stream run")
      ->capture_default_str();
  app.add_option("--stream-sample-strain", o.stream_sample_strain,
                 "run.sample_every_strain of the stream runs")
      ->capture_default_str();
  app.add_option("--cost-strain", o.cost_strain, "Shear strain of the cost runs")
      ->capture_default_str();
  app.add_flag("--trace", o.trace, "Print P_w after each control change (stderr)");
  app.add_flag("--keep", o.keep, "Keep the temporary directory (logs, data roots)");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;  // bad arguments exit 2, as the CLI's do
  }

  std::signal(SIGPIPE, SIG_IGN);
  const fs::path work =
      fs::temp_directory_path() / ("daemon_measure_" + std::to_string(::getpid()));
  fs::create_directories(work);
  int code = 0;
  try {
    if (o.only.empty() || o.only == "control") measure_control(o, work);
    if (o.only.empty() || o.only == "stream") measure_stream(o, work);
    if (o.only.empty() || o.only == "cost") measure_cost(o, work);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "daemon_measure: %s\n", e.what());
    code = 1;
  }
  if (o.keep) {
    std::fprintf(stderr, "kept %s\n", work.c_str());
  } else {
    std::error_code ec;
    fs::remove_all(work, ec);
  }
  return code;
}
