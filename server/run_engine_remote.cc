// The engine's side of a run held by a worker process (the process and slurm executors):
// a RemoteLink stands where a RunDriver stands for the threads executor. It starts the
// worker through the Launcher, forwards the API's requests (HeldRun) over the worker
// socket, and does with the worker's messages what a LocalHost does with a driver's calls:
// the status into the store, the events onto the bus, the logs into log.jsonl. The worker
// writes the run's files itself, in the run's directory (a shared filesystem for Slurm).
//
// A worker that dies (a segfault, the OOM killer, kill -9) or goes silent is started again,
// up to max_attempts, and resumes from the run's checkpoint; one its executor cancelled
// (scancel) leaves the run CANCELLED. A daemon that stops leaves Slurm jobs running (its
// next start reattaches to them) and stops worker processes at a checkpoint.
#include <spdlog/spdlog.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "executor.h"
#include "run_engine.h"
#include "shearcell/proto/columns.h"
#include "shearcell/session/resource_estimate.h"
#include "shearcell/session/run_session.h"
#include "worker_hub.h"

namespace shearcell::server {

namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;
using proto::RunState;

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

/// A remote run's series as the API reads it: the rows its worker sent.
class RemoteSeries : public LiveSeries {
 public:
  /// The rows of a "rows" message (proto::rows_json's document).
  void take(const json& series, bool reset) {
    std::vector<proto::SeriesRow> rows = proto::rows_from_json(proto::series_columns(), series);
    std::lock_guard lock(mutex_);
    if (reset) rows_.clear();
    for (proto::SeriesRow& r : rows)
      if (rows_.empty() || r.step > rows_.back().step) rows_.push_back(std::move(r));
  }
  std::string csv() const override {
    std::lock_guard lock(mutex_);
    return proto::csv_text(proto::series_columns(), rows_);
  }
  std::vector<proto::SeriesRow> rows(std::uint64_t since_step) const override {
    std::lock_guard lock(mutex_);
    const auto first = std::find_if(rows_.begin(), rows_.end(),
                                    [&](const proto::SeriesRow& r) { return r.step >= since_step; });
    return {first, rows_.end()};
  }

 private:
  mutable std::mutex mutex_;
  std::vector<proto::SeriesRow> rows_;
};

std::optional<std::string> read_text(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return std::nullopt;
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

}  // namespace

class RunEngine::RemoteLink {
 public:
  RemoteLink(RunEngine& engine, std::string id, Active& active, bool reattach)
      : engine_(engine), id_(std::move(id)), active_(active), reattach_(reattach) {}

  void drive() {
    try {
      drive_link();
    } catch (const std::exception& e) {
      fail(std::string("internal error of the worker link: ") + e.what());
    }
    engine_.hub_->close(id_);
    release();
    settle_worker();
  }

 private:
  void drive_link() {
    const auto doc = engine_.store_.get(id_);
    if (!doc) return;
    doc_ = *doc;
    if (doc_.status.state != RunState::pending && doc_.status.state != RunState::running) return;
    executor_ = doc_.status.executor;
    const std::filesystem::path dir = engine_.store_.directory(id_);
    secret_file_ = dir / wire::kSecretFile;
    if (reattach_) {
      if (const auto secret = read_text(secret_file_)) {
        secret_ = *secret;
      } else {  // cannot authenticate it: that worker is stopped, a new one started
        engine_.launcher_->kill(executor_);
        reattach_ = false;
      }
    }
    if (secret_.empty()) new_secret();
    channel_ = engine_.hub_->open(id_, secret_);
    {
      std::lock_guard lock(active_.mutex);
      active_.series = series_;
      active_.target_strain = doc_.spec.scene.run.shear_strain;
    }
    if (reattach_) {
      log("info", "reattaching to the worker of " + where() + " after a daemon restart");
      started_ = Clock::now();
    } else if (!launch()) {
      return;
    }
    loop();
  }

  void new_secret() {
    secret_ = wire::new_secret();
    const std::string tmp = secret_file_.string() + ".new";
    {
      std::ofstream out(tmp, std::ios::trunc);
      out << secret_;
      if (!out) throw std::runtime_error("cannot write " + tmp);
    }
    ::chmod(tmp.c_str(), 0600);
    std::filesystem::rename(tmp, secret_file_);
  }

  /// Starts a worker (attempt + 1); false when it cannot be (the run FAILED).
  bool launch() {
    const ExecutorConfig& xc = engine_.config_.executor;
    if (executor_.attempt >= xc.max_attempts) {
      fail("the run's worker was lost " + std::to_string(executor_.attempt) + " times (last: " +
           last_loss_ + "); giving up after --max-attempts " + std::to_string(xc.max_attempts));
      return false;
    }
    LaunchRequest r;
    r.run = id_;
    r.run_dir = engine_.store_.directory(id_);
    r.secret_file = secret_file_;
    r.endpoint = engine_.hub_->endpoint();
    if (!engine_.config_.executor.curve_public.empty())
      r.server_key_file = engine_.store_.root() / "worker-curve.pub";
    r.attempt = executor_.attempt + 1;
    r.threads = doc_.spec.scene.simulation.numerics.threads;
    const auto& labels = doc_.metadata.labels;
    if (const auto it = labels.find("slurm/partition"); it != labels.end()) r.partition = it->second;
    if (const auto it = labels.find("slurm/account"); it != labels.end()) r.account = it->second;
    // The sweep's cost model (session/resource_estimate.h): an upper bound of what it needs.
    const session::ResourceEstimate estimate = session::estimate_resources(doc_.spec.scene);
    r.memory_mb = static_cast<std::int64_t>((estimate.memory_bytes + (1u << 20) - 1) >> 20);
    r.time_minutes = static_cast<std::int64_t>(std::ceil(estimate.seconds / 60.0));
    proto::ExecutorStatus next = executor_;
    next.kind = engine_.launcher_->kind();
    next.attempt = r.attempt;
    next.host.clear();
    try {
      engine_.launcher_->launch(r, next);
    } catch (const std::exception& e) {
      fail(std::string("cannot start the run's worker: ") + e.what());
      return false;
    }
    executor_ = next;
    connected_ = released_ = false;
    started_ = Clock::now();
    store_executor();
    log("info", "worker started: " + where() + ", attempt " + std::to_string(r.attempt));
    return true;
  }

  /// A worker process that let go exits once its last message is acknowledged: waited for
  /// (reaped), and killed if it lingers. A Slurm job ends by itself, or goes on after a
  /// daemon shutdown.
  void settle_worker() {
    if (engine_.launcher_->kind() != "process" || executor_.pid <= 0) return;
    if (engine_.stopping_ && !stop_sent_) return;  // it goes on; the next daemon reattaches
    const auto until = Clock::now() + std::chrono::seconds(5);
    while (Clock::now() < until) {
      if (engine_.launcher_->poll(id_, executor_).phase == WorkerState::Phase::gone) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    engine_.launcher_->kill(executor_);
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    engine_.launcher_->poll(id_, executor_);
  }

  std::string where() const {
    if (!executor_.job_id.empty()) return "Slurm job " + executor_.job_id;
    return "process " + std::to_string(executor_.pid);
  }

  void loop() {
    auto next_beat = Clock::now(), next_poll = Clock::now();
    const auto beat = [&] {
      if (Clock::now() < next_beat) return;
      next_beat = Clock::now() + std::chrono::milliseconds(500);
      channel_->send("heartbeat", {{"acked", seq_}});
    };
    while (!released_) {
      // A long batch (status writes queue on the store) must not hold the acks back: the
      // worker takes a silent daemon for a restarted one and sends everything again.
      for (wire::Message& m : channel_->wait(std::chrono::milliseconds(50))) {
        handle(m);
        beat();
      }
      if (released_) break;
      if (abandoned()) return;
      if (engine_.stopping_) {
        if (!stop_for_shutdown()) return;
        continue;
      }
      forward();
      if (Clock::now() >= next_beat) {
        beat();
        retry_unsaved_status();
      }
      if (Clock::now() >= next_poll) {
        next_poll = Clock::now() + std::chrono::seconds(1);
        if (!watch()) return;
      }
    }
    if (stopped_ && !engine_.stopping_) after_external_stop();
  }

  /// Looks at the worker as its executor sees it; false when the link ends here.
  bool watch() {
    const double timeout = engine_.config_.executor.worker_timeout_seconds;
    const WorkerState state = engine_.launcher_->poll(id_, executor_);
    if (state.phase == WorkerState::Phase::gone) {
      // Its last messages may still be on the way.
      for (wire::Message& m : channel_->wait(std::chrono::milliseconds(200))) handle(m);
      if (released_) return true;
      if (state.cancelled) {
        cancel_externally(state.detail);
        return false;
      }
      return lost(state.detail);
    }
    if (state.phase == WorkerState::Phase::waiting) {
      if (connected_) {  // it ran and is queued again: Slurm requeued it (preemption, a node)
        log("info", where() + " requeued by Slurm (" + state.detail +
                        "): waiting for it to run again; it resumes from its checkpoint");
        fail_pending_snapshots();
        connected_ = false;
      }
      started_ = Clock::now();  // queued: the clock of its hello starts when it runs
      return true;
    }
    const double silent = connected_ ? channel_->silent_seconds() : seconds_since(started_);
    if (silent > timeout) {
      engine_.launcher_->kill(executor_);
      return lost((connected_ ? "silent for " : "no hello after ") +
                  std::to_string(static_cast<int>(silent)) + " s");
    }
    return true;
  }

  /// The worker is gone without letting go: started again when attempts remain.
  bool lost(const std::string& detail) {
    last_loss_ = detail;
    log("warning", "worker lost (" + where() + ": " + detail +
                       "); the run resumes from its last checkpoint");
    fail_pending_snapshots();
    if (engine_.stopping_) return false;
    return launch();
  }

  /// The worker checkpointed and let go on a signal nobody in the daemon sent (scancel,
  /// preemption): cancelled when its executor says so, else started again.
  void after_external_stop() {
    // A scancelled job stays COMPLETING (running, to its executor) until its worker has
    // written its checkpoint and exited, which takes seconds on a loaded node: only a job
    // that ends as neither cancelled nor requeued, or one still running after this, is lost.
    const double patience = std::max(60.0, 3 * engine_.config_.executor.worker_timeout_seconds);
    const auto since = Clock::now();
    while (seconds_since(since) < patience && !engine_.stopping_) {
      const WorkerState state = engine_.launcher_->poll(id_, executor_);
      if (state.phase != WorkerState::Phase::running) {
        if (state.cancelled) {
          cancel_externally(state.detail);
          return;
        }
        if (state.phase == WorkerState::Phase::waiting) {  // requeued by Slurm: the same job
          released_ = stopped_ = false;
          connected_ = false;
          started_ = Clock::now();
          log("info", where() + " requeued (" + state.detail + "): waiting for it to run again");
          loop();
          return;
        }
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
    released_ = stopped_ = false;
    if (engine_.stopping_) return;  // the next daemon looks at the job again
    if (engine_.launcher_->poll(id_, executor_).phase == WorkerState::Phase::running)
      engine_.launcher_->kill(executor_);  // never two jobs of one run
    if (lost("stopped by a signal")) loop();
  }

  void cancel_externally(const std::string& detail) {
    const auto stored = engine_.modify(id_, [&](proto::Run& r) {
      if (proto::is_terminal(r.status.state)) return;
      r.status.state = RunState::cancelled;
      r.status.steps_per_second = 0;
      r.status.end_time = proto::utc_now_rfc3339();
      r.status.executor = executor_;
    });
    if (stored) {
      doc_ = *stored;
      engine_.publish_state(doc_);
    }
    log("info", "cancelled outside the daemon (" + where() + ": " + detail +
                    "); the files are those of its last checkpoint");
  }

  /// Daemon shutdown: a worker process checkpoints and stops (the next start resumes it); a
  /// Slurm job goes on (the next start reattaches). False when the link ends now.
  bool stop_for_shutdown() {
    if (engine_.launcher_->kind() == "slurm" || !connected_) return false;
    if (!stop_sent_) {
      channel_->send("stop");
      stop_sent_ = true;
      stop_sent_at_ = Clock::now();
    }
    return seconds_since(stop_sent_at_) < std::max(engine_.config_.wait_seconds * 4, 10.0);
  }

  bool abandoned() {
    bool abandon;
    {
      std::lock_guard lock(active_.mutex);
      abandon = active_.abandon;
    }
    if (!abandon) return false;
    channel_->send("abandon");
    // It lets go at its next slice boundary; a worker that does not is stopped.
    const auto until = Clock::now() + std::chrono::seconds(5);
    while (!released_ && Clock::now() < until)
      for (wire::Message& m : channel_->wait(std::chrono::milliseconds(50)))
        if (m.type == "released") released_ = true;
    if (!released_) engine_.launcher_->kill(executor_);
    return true;
  }

  /// The API's requests to the worker.
  void forward() {
    if (!connected_) {
      forward_unstarted();
      return;
    }
    std::optional<HeldRun::Mail> mail;
    std::vector<std::shared_ptr<SnapshotRequest>> snapshots;
    bool pause, cancel;
    {
      std::lock_guard lock(active_.mutex);
      mail.swap(active_.mailbox);
      snapshots.swap(active_.snapshots);
      pause = active_.pause;
      cancel = active_.cancel;
    }
    if (mail)
      channel_->send("control", {{"control", proto::control_to_json(mail->control)},
                                 {"generation", mail->generation},
                                 {"source", mail->source}});
    for (auto& request : snapshots) {
      const std::uint64_t n = ++snapshot_count_;
      channel_->send("snapshot", {{"request", n}, {"file", request->file}});
      pending_snapshots_[n] = std::move(request);
    }
    if (cancel && !cancel_sent_) {
      channel_->send("cancel");
      cancel_sent_ = true;
    } else if (pause && !pause_sent_) {
      channel_->send("pause");
      pause_sent_ = true;
    }
  }

  /// Pause or cancel of a run whose worker has not connected yet (a job queued by Slurm):
  /// the job is withdrawn and the run stored PAUSED or CANCELLED at once.
  void forward_unstarted() {
    bool pause, cancel;
    {
      std::lock_guard lock(active_.mutex);
      pause = active_.pause;
      cancel = active_.cancel;
    }
    if (!pause && !cancel) return;
    engine_.launcher_->kill(executor_);
    const auto stored = engine_.modify(id_, [&](proto::Run& r) {
      r.status.state = cancel ? RunState::cancelled : RunState::paused;
      r.status.steps_per_second = 0;
      if (cancel) r.status.end_time = proto::utc_now_rfc3339();
      r.status.executor = executor_;
    });
    if (stored) {
      doc_ = *stored;
      engine_.publish_state(doc_);
    }
    log("info", std::string(cancel ? "cancelled" : "paused") + " before its worker started (" +
                    where() + " withdrawn)");
    released_ = true;
  }

  /// True for a message seen before (sent again after a reconnection).
  bool seen(const json& body) {
    const std::uint64_t seq = body.value("seq", std::uint64_t{0});
    if (seq == 0) return false;
    if (seq <= seq_) return true;
    seq_ = seq;
    return false;
  }

  void handle(wire::Message& m) {
    const json& b = m.body;
    if (m.type == "hello") {
      hello(b);
    } else if (m.type == "heartbeat") {
    } else if (m.type == "status") {
      if (!seen(b)) take_status(proto::status_from_json(b.at("status")), b.value("publish", true));
    } else if (m.type == "shown") {
      if (!seen(b)) {
        proto::Run shown = doc_;
        shown.status = proto::status_from_json(b.at("status"));
        shown.status.executor = executor_;
        engine_.publish_state(shown);
      }
    } else if (m.type == "event") {
      if (!seen(b)) publish_event(b.at("event"));
    } else if (m.type == "log") {
      if (!seen(b)) {
        proto::Run run = doc_;
        run.status.observed_generation = b.value("generation", doc_.status.observed_generation);
        run.status.step = b.value("step", doc_.status.step);
        run.status.time = b.value("time", doc_.status.time);
        engine_.publish_log(run, b.at("level").get<std::string>(),
                            b.at("message").get<std::string>(), "worker");
      }
    } else if (m.type == "space") {
      if (!seen(b)) space(b);
    } else if (m.type == "waiting") {
      if (!seen(b)) {
        {
          std::lock_guard lock(active_.mutex);
          active_.waiting_for_space = b.value("waiting", false);
        }
        { std::lock_guard lock(engine_.mutex_); }
        engine_.released_.notify_all();
      }
    } else if (m.type == "rows") {
      series_->take(b.at("series"), b.value("reset", false));
    } else if (m.type == "progress") {
      std::lock_guard lock(active_.mutex);
      active_.strain = b.value("strain", 0.0);
      active_.steps_per_second = b.value("steps_per_second", 0.0);
      if (b.contains("profile")) active_.profile = b.at("profile");
    } else if (m.type == "snapshot") {
      const std::uint64_t n = b.value("request", std::uint64_t{0});
      if (auto it = pending_snapshots_.find(n); it != pending_snapshots_.end()) {
        const json& s = b.at("snapshot");
        it->second->fulfil(s.is_null() ? std::nullopt
                                       : std::optional<Snapshot>(snapshot_from_json(s)));
        pending_snapshots_.erase(it);
      }
    } else if (m.type == "released") {
      if (!seen(b)) {
        released_ = true;
        stopped_ = b.value("stopped", false);
      }
      channel_->send("heartbeat", {{"acked", seq_}});
    }
  }

  void hello(const json& b) {
    executor_.host = b.value("host", "");
    if (const std::int64_t pid = b.value("pid", std::int64_t{0}); pid > 0) executor_.pid = pid;
    const bool running = b.value("running", false);
    if (running) {
      // It drives the run already (this daemon restarted): it sends again what we lack.
      seq_ = std::max<std::uint64_t>(seq_, b.value("acked", std::uint64_t{0}));
      channel_->send("welcome", {{"acked", seq_}});
    } else {
      const auto doc = engine_.store_.get(id_);
      if (!doc) return;  // removed meanwhile: the abandon that follows ends the link
      doc_ = *doc;
      doc_.status.executor = executor_;
      seq_ = 0;
      channel_->send("assign", {{"run", proto::run_to_json(doc_)},
                                {"config", driver_config_to_json(engine_.driver_config())}});
    }
    connected_ = true;
    pause_sent_ = cancel_sent_ = false;  // a new worker has not been told
    store_executor();
    log("info", "worker connected: " + where() + " on " +
                    (executor_.host.empty() ? std::string("?") : executor_.host));
  }

  void take_status(proto::RunStatus status, bool publish) {
    status.executor = executor_;
    try {
      const auto stored = engine_.modify(id_, [&](proto::Run& r) { r.status = status; });
      unsaved_.reset();
      engine_.clear_unsaved_status(id_);
      if (!stored) return;
      doc_ = *stored;
      if (publish) engine_.publish_state(doc_);
    } catch (const StorageFullError& e) {
      // The daemon's own write: shown from memory, written once there is room.
      unsaved_ = status;
      engine_.set_unsaved_status(id_, status);
      engine_.health_.report("run " + id_, e.path(), e.os_error());
      proto::Run shown = doc_;
      shown.status = status;
      engine_.publish_state(shown);
    }
  }

  void retry_unsaved_status() {
    if (!unsaved_) return;
    proto::RunStatus status = *unsaved_;
    take_status(status, true);
    if (!unsaved_) engine_.health_.clear("run " + id_);
  }

  void space(const json& b) {
    if (b.value("waiting", false)) {
      const proto::RunStatus shown = proto::status_from_json(b.at("status"));
      engine_.health_.report("run " + id_, b.value("path", ""), b.value("os_error", ""));
      engine_.set_unsaved_status(id_, shown);
      engine_.note_state(id_, shown.state);
    } else {
      engine_.clear_unsaved_status(id_);
      engine_.health_.clear("run " + id_);
    }
  }

  void publish_event(const json& e) {
    StreamEvent event;
    event.kind = event_kind(e.at("kind").get<std::string>());
    event.run = id_;
    event.generation = e.at("generation").get<std::uint64_t>();
    event.step = e.at("step").get<std::uint64_t>();
    event.sim_time = e.at("time").is_number() ? e.at("time").get<double>() : 0.0;
    event.body = e.at("body");
    engine_.bus_.publish(std::move(event));
  }

  static EventKind event_kind(const std::string& name) {
    for (EventKind k : {EventKind::state, EventKind::obs, EventKind::profile, EventKind::log,
                        EventKind::control, EventKind::snapshot})
      if (name == kind_name(k)) return k;
    throw std::runtime_error("unknown event kind " + name);
  }

  void store_executor() {
    const auto stored = engine_.modify(id_, [&](proto::Run& r) { r.status.executor = executor_; });
    if (stored) doc_ = *stored;
  }

  void fail(const std::string& message) {
    try {
      const auto stored = engine_.modify(id_, [&](proto::Run& r) {
        r.status.state = RunState::failed;
        r.status.error = message;
        r.status.steps_per_second = 0;
        r.status.end_time = proto::utc_now_rfc3339();
        r.status.executor = executor_;
      });
      if (stored) {
        doc_ = *stored;
        engine_.publish_state(doc_);
      }
    } catch (const std::exception&) {
      // The store itself fails: the log below is all that is left.
    }
    log("error", message);
  }

  void fail_pending_snapshots() {
    for (auto& [n, request] : pending_snapshots_) request->fulfil(std::nullopt);
    pending_snapshots_.clear();
  }

  void release() {
    std::vector<std::shared_ptr<SnapshotRequest>> waiting;
    {
      std::lock_guard lock(active_.mutex);
      active_.leaving = active_.released = true;
      waiting.swap(active_.snapshots);
    }
    for (const auto& request : waiting) request->fulfil(std::nullopt);
    fail_pending_snapshots();
  }

  void log(const std::string& level, const std::string& message) {
    spdlog::info("msg=\"{}\" run={}", message, id_);
    engine_.publish_log(doc_, level, message, "daemon");
  }

  RunEngine& engine_;
  const std::string id_;
  Active& active_;
  bool reattach_;
  proto::Run doc_;
  proto::ExecutorStatus executor_;
  std::filesystem::path secret_file_;
  std::string secret_;
  std::shared_ptr<WorkerHub::Channel> channel_;
  std::shared_ptr<RemoteSeries> series_ = std::make_shared<RemoteSeries>();
  std::map<std::uint64_t, std::shared_ptr<SnapshotRequest>> pending_snapshots_;
  std::uint64_t snapshot_count_ = 0, seq_ = 0;
  std::optional<proto::RunStatus> unsaved_;
  std::string last_loss_;
  Clock::time_point started_, stop_sent_at_;
  // connected_: the worker said hello and was given the run (assign or welcome).
  bool connected_ = false, released_ = false, stopped_ = false;
  bool pause_sent_ = false, cancel_sent_ = false, stop_sent_ = false;
};

void RunEngine::run_remote(const std::string& id, Active& active, bool reattach) {
  RemoteLink link(*this, id, active, reattach);
  link.drive();
}

}  // namespace shearcell::server
