// shearcelld-worker: the worker process of the process and slurm executors. It drives one
// run with the daemon's own RunDriver (run_driver.h), writing the run's files in its
// directory, and talks to the daemon over the worker socket (worker_wire.h): it says hello
// with the run's secret, takes the run and the driver's timing from the assign, receives
// control changes, pause, cancel, stop and snapshot requests, and sends the status, events,
// logs, series rows, progress and snapshots. What it sends with a sequence number is kept
// until the daemon acknowledges it, and sent again when the daemon comes back after a
// restart, so that nothing is lost while it is away. SIGTERM (Slurm's scancel, preemption,
// the end of the job's time) checkpoints the run and lets it go, resumable.
//
// Usage: shearcelld-worker --connect ENDPOINT --run ID --run-dir DIR --secret-file FILE
//                          [--attempt N] [--daemon-timeout S] [--orphan-seconds S]
#include <signal.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <deque>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>
#include <thread>
#include <zmq.hpp>

#include "run_driver.h"
#include "shearcell/proto/columns.h"
#include "shearcell/proto/curve_keys.h"
#include "shearcell/proto/run.h"
#include "shearcell/session/run_sink.h"
#include "worker_wire.h"

namespace shearcell::server {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

std::atomic<bool> g_signalled{false};
extern "C" void on_signal(int) { g_signalled = true; }

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

/// Messages to the daemon; those with a sequence number are kept until acknowledged.
class Outbox {
 public:
  struct Entry {
    std::uint64_t seq = 0;  // 0: not kept
    std::string type;
    json body;
  };
  /// Queues a message; its sequence number (0 when not kept).
  std::uint64_t post(const std::string& type, json body, bool sequenced) {
    std::lock_guard lock(mutex_);
    Entry e{sequenced ? next_seq_++ : 0, type, std::move(body)};
    if (e.seq) e.body["seq"] = e.seq;
    const std::uint64_t seq = e.seq;
    unsent_.push_back(std::move(e));
    return seq;
  }
  std::deque<Entry> take() {
    std::lock_guard lock(mutex_);
    std::deque<Entry> out;
    out.swap(unsent_);
    for (const Entry& e : out)
      if (e.seq) unacked_.push_back(e);
    return out;
  }
  void acked(std::uint64_t seq) {
    std::lock_guard lock(mutex_);
    acked_ = std::max(acked_, seq);
    while (!unacked_.empty() && unacked_.front().seq <= acked_) unacked_.pop_front();
  }
  /// After a reconnection: everything not acknowledged goes again, first.
  void resend() {
    std::lock_guard lock(mutex_);
    std::deque<Entry> again;
    for (Entry& e : unacked_)
      if (e.seq > acked_) again.push_back(std::move(e));
    unacked_.clear();
    for (Entry& e : unsent_) again.push_back(std::move(e));
    unsent_.swap(again);
  }
  std::uint64_t acked() const {
    std::lock_guard lock(mutex_);
    return acked_;
  }
  bool all_acked() const {
    std::lock_guard lock(mutex_);
    return unsent_.empty() && unacked_.empty();
  }

 private:
  mutable std::mutex mutex_;
  std::deque<Entry> unsent_, unacked_;
  std::uint64_t next_seq_ = 1, acked_ = 0;
};

/// The daemon as a driver's host, across the worker socket; the files are the run
/// directory's.
class RemoteHost : public RunHost {
 public:
  RemoteHost(Outbox& out, const std::filesystem::path& dir, std::atomic<bool>& stopping)
      : out_(out), dir_(dir), sink_(dir), stopping_(stopping) {}
  void set_run(proto::Run run) {
    std::lock_guard lock(mutex_);
    doc_ = std::move(run);
  }
  std::optional<proto::Run> load() override {
    std::lock_guard lock(mutex_);
    return doc_;
  }
  bool has_checkpoint() override {
    std::error_code ec;
    return std::filesystem::exists(dir_ / "checkpoint.bin", ec);
  }
  session::RunSink& sink() override { return sink_; }
  /// The sequence number of the last status sent.
  std::uint64_t last_status_seq() const { return last_status_seq_; }
  std::optional<proto::Run> store_status(const proto::RunStatus& status, bool publish) override {
    last_status_seq_ =
        out_.post("status", {{"status", proto::status_to_json(status)}, {"publish", publish}}, true);
    std::lock_guard lock(mutex_);
    doc_.status = status;
    return doc_;
  }
  void publish_state(const proto::Run& run) override {
    out_.post("shown", {{"status", proto::status_to_json(run.status)}}, true);
  }
  void publish(StreamEvent e) override {
    out_.post("event",
              {{"event", {{"kind", kind_name(e.kind)},
                          {"generation", e.generation},
                          {"step", e.step},
                          {"time", std::isfinite(e.sim_time) ? json(e.sim_time) : json()},
                          {"body", std::move(e.body)}}}},
              true);
  }
  void log(const proto::Run& run, const std::string& level, const std::string& message) override {
    out_.post("log",
              {{"level", level},
               {"message", message},
               {"generation", run.status.observed_generation},
               {"step", run.status.step},
               {"time", run.status.time}},
              true);
  }
  bool stopping() const override { return stopping_ || g_signalled; }
  void waiting_for_space(const proto::RunStatus& shown, const std::string& path,
                         const std::string& os_error) override {
    out_.post("space",
              {{"waiting", true},
               {"status", proto::status_to_json(shown)},
               {"path", path},
               {"os_error", os_error}},
              true);
  }
  void space_again() override { out_.post("space", {{"waiting", false}}, true); }
  void notify_waiting(bool waiting) override {
    out_.post("waiting", {{"waiting", waiting}}, true);
  }

 private:
  Outbox& out_;
  std::filesystem::path dir_;
  session::DirectorySink sink_;
  std::atomic<bool>& stopping_;
  std::mutex mutex_;
  proto::Run doc_;
  std::atomic<std::uint64_t> last_status_seq_{0};
};

struct Options {
  std::string endpoint, run, run_dir, secret_file;
  std::string server_key;  // the daemon's CURVE public key file: the socket is encrypted
  std::uint64_t attempt = 1;
  // No word from the daemon this long: say hello again (it restarted). Well above the
  // heartbeat's 0.5 s, so that a daemon merely busy is not sent everything again.
  double daemon_timeout = 10;
  double orphan_seconds = 600;  // ... and this long: checkpoint and exit
};

int worker_main(const Options& o) {
  std::string secret;
  {
    std::ifstream in(o.secret_file);
    std::getline(in, secret);
    if (secret.empty()) {
      spdlog::error("msg=\"cannot read the run's secret\" file={}", o.secret_file);
      return 2;
    }
  }
  char host_name[256] = {};
  ::gethostname(host_name, sizeof host_name - 1);

  zmq::context_t context(1);
  zmq::socket_t socket(context, zmq::socket_type::dealer);
  socket.set(zmq::sockopt::routing_id,
             o.run + "." + std::to_string(o.attempt) + "." + std::to_string(::getpid()));
  socket.set(zmq::sockopt::sndhwm, 0);
  socket.set(zmq::sockopt::rcvhwm, 0);
  socket.set(zmq::sockopt::linger, 2000);
  socket.set(zmq::sockopt::reconnect_ivl, 200);
  socket.set(zmq::sockopt::reconnect_ivl_max, 2000);
  if (!o.server_key.empty()) {
    const proto::CurveKeypair mine = proto::generate_curve_keypair();  // this worker's own
    socket.set(zmq::sockopt::curve_serverkey,
               proto::read_public_key(o.server_key, "--server-key"));
    socket.set(zmq::sockopt::curve_publickey, mine.public_key);
    socket.set(zmq::sockopt::curve_secretkey, mine.secret_key);
  }
  socket.connect(o.endpoint);

  Outbox out;
  std::atomic<bool> stopping{false};
  RemoteHost host(out, o.run_dir, stopping);
  HeldRun held;
  std::thread driver_thread;
  std::atomic<bool> driver_done{false};
  bool assigned = false, released_posted = false, rows_reset = true;
  std::uint64_t last_row_step = 0;
  std::string last_profile;
  std::vector<std::pair<std::uint64_t, std::shared_ptr<SnapshotRequest>>> snapshots;
  auto heard = Clock::now(), last_hello = Clock::now(), next_beat = Clock::now();
  auto released_at = Clock::now();
  const auto started = Clock::now();

  const auto hello = [&] {
    wire::send(socket, "hello",
               {{"run", o.run},
                {"secret", secret},
                {"attempt", o.attempt},
                {"pid", ::getpid()},
                {"host", host_name},
                {"running", assigned},
                {"acked", out.acked()}});
    last_hello = Clock::now();
  };
  hello();

  for (;;) {
    zmq::pollitem_t item{socket.handle(), 0, ZMQ_POLLIN, 0};
    zmq::poll(&item, 1, std::chrono::milliseconds(20));
    while (item.revents & ZMQ_POLLIN) {
      zmq::message_t type, body;
      if (!socket.recv(type, zmq::recv_flags::dontwait)) break;
      if (!type.more() || !socket.recv(body, zmq::recv_flags::none)) continue;
      const auto m = wire::parse(type, body);
      if (!m) continue;
      heard = Clock::now();
      const json& b = m->body;
      if (m->type == "assign" && !assigned) {
        proto::Run run = proto::run_from_json(b.at("run"));
        const DriverConfig config = driver_config_from_json(b.at("config"));
        host.set_run(std::move(run));
        assigned = true;
        driver_thread = std::thread([&, config] {
          RunDriver driver(host, config, o.run, held);
          driver.drive();
          driver.release();
          driver_done = true;
        });
      } else if (m->type == "welcome") {
        out.acked(b.value("acked", std::uint64_t{0}));
        out.resend();
        rows_reset = true;
        spdlog::info("msg=\"daemon reconnected\" run={} acked={}", o.run, out.acked());
      } else if (m->type == "heartbeat") {
        out.acked(b.value("acked", std::uint64_t{0}));
      } else if (m->type == "control") {
        std::lock_guard lock(held.mutex);
        held.mailbox = HeldRun::Mail{proto::control_from_json(b.at("control")),
                                     b.at("generation").get<std::uint64_t>(), b.at("source")};
      } else if (m->type == "pause" || m->type == "cancel" || m->type == "abandon") {
        std::lock_guard lock(held.mutex);
        (m->type == "pause" ? held.pause : m->type == "cancel" ? held.cancel : held.abandon) = true;
      } else if (m->type == "stop") {
        stopping = true;
      } else if (m->type == "snapshot") {
        auto request = std::make_shared<SnapshotRequest>();
        request->file = b.value("file", "");
        {
          std::lock_guard lock(held.mutex);
          if (held.released) {
            request->fulfil(std::nullopt);
          } else {
            held.snapshots.push_back(request);
          }
        }
        snapshots.emplace_back(b.value("request", std::uint64_t{0}), request);
      } else if (m->type == "who" || m->type == "unknown") {
        if (seconds_since(last_hello) > (m->type == "who" ? 0.2 : 1.0)) hello();
      } else if (m->type == "refused") {
        spdlog::error("msg=\"the daemon refused this worker\" run={} reason=\"{}\"", o.run,
                      b.value("reason", ""));
        {
          std::lock_guard lock(held.mutex);
          held.abandon = true;
        }
        if (driver_thread.joinable()) driver_thread.join();
        return 3;
      }
    }

    for (const Outbox::Entry& e : out.take()) wire::send(socket, e.type, e.body);

    // Answered snapshots.
    for (auto it = snapshots.begin(); it != snapshots.end();) {
      std::unique_lock lock(it->second->mutex);
      if (!it->second->done) {
        ++it;
        continue;
      }
      const json s = it->second->result ? snapshot_to_json(*it->second->result) : json();
      lock.unlock();
      wire::send(socket, "snapshot", {{"request", it->first}, {"snapshot", s}});
      it = snapshots.erase(it);
    }

    if (Clock::now() >= next_beat) {
      next_beat = Clock::now() + std::chrono::milliseconds(500);
      wire::send(socket, "heartbeat", json::object());
      std::shared_ptr<const LiveSeries> series;
      json progress;
      {
        std::lock_guard lock(held.mutex);
        series = held.series;
        progress = {{"strain", held.strain},
                    {"target_strain", held.target_strain},
                    {"steps_per_second", held.steps_per_second}};
        if (held.profile) {
          std::string text = held.profile->dump();
          if (text != last_profile) {
            progress["profile"] = *held.profile;
            last_profile = std::move(text);
          }
        }
      }
      wire::send(socket, "progress", progress);
      if (series) {
        const auto rows = series->rows(rows_reset ? 0 : last_row_step + 1);
        if (!rows.empty() || rows_reset) {
          wire::send(socket, "rows",
                     {{"reset", rows_reset}, {"series", proto::rows_json(proto::series_columns(), rows)}});
          if (!rows.empty()) last_row_step = rows.back().step;
          rows_reset = false;
        }
      }
    }

    const double silent = seconds_since(heard);
    if (!assigned && seconds_since(started) > 120) {
      spdlog::error("msg=\"no run assigned by the daemon in 120 s\" run={} endpoint={}", o.run,
                    o.endpoint);
      return 4;
    }
    if (silent > o.daemon_timeout && seconds_since(last_hello) > 1.0) hello();
    if (silent > o.orphan_seconds && !stopping) {
      spdlog::warn("msg=\"no daemon for {} s: checkpointing and stopping\" run={}",
                   static_cast<int>(silent), o.run);
      stopping = true;
    }
    if (driver_done && !released_posted) {
      driver_thread.join();
      out.post("released", {{"stopped", stopping || g_signalled}}, true);
      released_posted = true;
      released_at = Clock::now();
    }
    if (released_posted && out.all_acked() && snapshots.empty()) return 0;
    // The run's last status is the daemon's: what is left (a log line) is not worth holding
    // the job's resources for a daemon that went away meanwhile.
    if (released_posted && out.acked() >= host.last_status_seq() &&
        seconds_since(released_at) > 5)
      return 0;
    if (released_posted && silent > o.orphan_seconds) return 5;  // the daemon never came back
  }
}

}  // namespace
}  // namespace shearcell::server

int main(int argc, char** argv) {
  shearcell::server::Options o;
  CLI::App app{"shearcelld-worker: one run of shearcelld, in a process of its own"};
  app.add_option("--connect", o.endpoint, "the daemon's worker socket")->required();
  app.add_option("--run", o.run, "the run id")->required();
  app.add_option("--run-dir", o.run_dir, "the run's directory (its files)")->required();
  app.add_option("--secret-file", o.secret_file, "the run's worker secret")->required();
  app.add_option("--attempt", o.attempt, "which start of a worker for this run");
  app.add_option("--server-key", o.server_key,
                 "the daemon's CURVE public key (file): the worker socket is encrypted");
  app.add_option("--daemon-timeout", o.daemon_timeout, "seconds of silence before a new hello");
  app.add_option("--orphan-seconds", o.orphan_seconds,
                 "seconds without the daemon before checkpointing and stopping");
  CLI11_PARSE(app, argc, argv);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%eZ level=%l %v", spdlog::pattern_time_type::utc);
  struct sigaction sa {};
  sa.sa_handler = shearcell::server::on_signal;
  ::sigaction(SIGTERM, &sa, nullptr);
  ::sigaction(SIGINT, &sa, nullptr);
  try {
    return shearcell::server::worker_main(o);
  } catch (const std::exception& e) {
    spdlog::critical("msg=\"worker failed\" run={} error=\"{}\"", o.run, e.what());
    return 1;
  }
}
