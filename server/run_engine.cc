// The engine's bookkeeping and its workers.
//
// Who owns a run at any moment is decided under mutex_: it is queued (in queue_), held by a
// worker (in active_, which the worker enters when it pops the id), or idle (PAUSED,
// terminal, or left RUNNING by a shutdown). API calls on a held run only set flags or post to
// its mailbox (Active); the worker reads them at its next slice boundary and does the state
// change itself, so the run's status has a single writer. API calls on a queued or idle run
// change the store directly. run.json is changed by both sides (the API: metadata.generation
// and spec.control; the worker: status), always as a read-modify-write under doc_mutex_
// (modify()), so neither overwrites the other's part.
//
// Store writes are throttled where they repeat: a status update costs a few fsyncs, so it is
// written every status_every_seconds (and at once on a state, phase, condition or setpoint
// change); checkpoints every checkpoint_every_seconds. The time series is kept in memory
// (Active::series, served live by file()) and written with each checkpoint, before it: a
// crash between the two leaves rows past the checkpoint, which a resume cuts off.
//
// A write that fails for lack of space goes through Worker::durably(): the worker stays on
// the run without advancing it (so nothing computed is lost and the trajectory is the same),
// serves pause, cancel, delete, shutdown and snapshots every 50 ms, and retries the write
// every storage_retry_seconds; see wait_for_space().
#include "run_engine.h"

#include <spdlog/spdlog.h>
#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <limits>
#include <sstream>

#include "shearcell/core/checkpoint.h"
#include "shearcell/core/shear_run.h"
#include "shearcell/proto/columns.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/physical_limits.h"
#include "shearcell/proto/provenance.h"
#include "shearcell/proto/run_outputs.h"
#include "shearcell/proto/snapshot_vtk.h"
#include "shearcell/session/run_session.h"

namespace shearcell::server {

namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;
using proto::ErrorCode;
using proto::ProtoError;
using proto::RunState;

using proto::utc_now_rfc3339;

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

json finite_or_null(double v) { return std::isfinite(v) ? json(v) : json(); }

bool is_request_id(const std::string& s) {
  if (s.empty() || s.size() > 128) return false;
  return std::all_of(s.begin(), s.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '.' || c == ':' ||
           c == '-';
  });
}

[[noreturn]] void not_found(const std::string& id) {
  throw ProtoError(ErrorCode::not_found, "run " + id + " not found");
}

std::string format_number(double v) {
  char text[32];
  std::snprintf(text, sizeof text, "%.4g", v);
  return text;
}

/// The text of snapshot.vtk or snapshot.vtu (`file`) of these grains.
std::string snapshot_file_text(const Simulation& sim, const std::string& file) {
  return file == "snapshot.vtu" ? proto::vtu_snapshot(sim) : proto::vtk_snapshot(sim);
}

/// The grains' columns, and with `file` that file's text too.
Snapshot snapshot_of(const Simulation& sim, std::uint64_t generation,
                     const std::string& file = {}) {
  const GrainState& g = sim.grains();
  Snapshot s;
  if (!file.empty()) s.file_text = snapshot_file_text(sim, file);
  s.step = sim.step_index();
  s.generation = generation;
  s.time = sim.time();
  s.length = sim.length();
  s.height = sim.walls().height;
  s.names = {"x", "y", "vx", "vy", "omega", "r"};
  s.columns = {g.x, g.y, g.vx, g.vy, g.omega, g.radius};
  s.flowing = g.flowing;
  s.kind.resize(g.size());
  for (std::size_t i = 0; i < g.size(); ++i)
    s.kind[i] = g.kind(i);
  return s;
}

proto::Condition steady_condition(const ShearRun& run, const proto::Condition* previous) {
  proto::Condition c;
  c.type = "SteadyState";
  const SteadyStateMonitor& monitor = run.monitor();
  if (run.simulation().phase() != Phase::shear) {
    c.status = "Unknown";
    c.reason = "NotShearing";
    c.message = "preparing: the monitor starts with the shear phase";
  } else if (monitor.verdict() == SteadyVerdict::steady) {
    c.status = "True";
    c.since_strain = monitor.steady_since();
    c.reason = "Stationary";
    c.message =
        "height, friction, solid_fraction and kinetic_energy steady since strain " +
        format_number(*monitor.steady_since()) + "; no change detected (false alarms at most " +
        format_number(monitor.config().false_alarm_rate) + " per 100 strain)";
  } else if (monitor.verdict() == SteadyVerdict::transient) {
    c.status = "False";
    std::string names;
    for (const std::string& n : monitor.drifting_series()) names += (names.empty() ? "" : ", ") + n;
    const auto& change = monitor.last_change();
    if (change && monitor.detection_start() == change->change_strain) {
      c.reason = "ChangeDetected";
      c.message = "a change of " + change->series + " detected at strain " +
                  format_number(change->alarm_strain) + " (began near " +
                  format_number(change->change_strain) + "); warming up again: " +
                  (names.empty() ? std::string("too few samples") : names);
    } else {
      c.reason = "WarmingUp";
      c.message = "not yet steady: " + (names.empty() ? std::string("too few samples") : names);
    }
  } else {
    c.status = "Unknown";
    c.reason = "TooFewSamples";
    c.message = "too few samples since strain " + format_number(monitor.detection_start()) +
                " (shear start, a setpoint change or a detected change, after the burn-in)";
  }
  c.last_transition_time =
      previous && previous->status == c.status && !previous->last_transition_time.empty()
          ? previous->last_transition_time
          : utc_now_rfc3339();
  return c;
}

proto::Condition* find_condition(proto::RunStatus& s, const std::string& type) {
  for (proto::Condition& c : s.conditions)
    if (c.type == type) return &c;
  return nullptr;
}

void set_condition(proto::RunStatus& s, proto::Condition c) {
  if (proto::Condition* old = find_condition(s, c.type))
    *old = std::move(c);
  else
    s.conditions.push_back(std::move(c));
}

/// A write that failed for lack of space, from the store or through the session's sink.
struct NoSpace {
  std::string path, os_error, message;
};

std::optional<NoSpace> no_space_of(const std::exception& e) {
  if (const auto* full = dynamic_cast<const StorageFullError*>(&e))
    return NoSpace{full->path(), full->os_error(), full->what()};
  if (const auto* full = dynamic_cast<const session::SinkFullError*>(&e))
    return NoSpace{full->path(), full->os_error(), full->what()};
  return std::nullopt;
}

std::string quoted(const std::string& s) { return json(s).dump(); }

constexpr const char* kStorageFull = "StorageFull";

/// StorageFull True while `full` fails, False (space again) without it.
proto::Condition storage_condition(const NoSpace* full, const proto::Condition* previous,
                                   double retry_seconds) {
  proto::Condition c;
  c.type = kStorageFull;
  if (full) {
    c.status = "True";
    c.reason = "NoSpace";
    c.message = full->message + "; the run waits PAUSED and resumes by itself once the write "
                "succeeds (retried every " + format_number(retry_seconds) + " s)";
    c.path = full->path;
    c.os_error = full->os_error;
  } else {
    c.status = "False";
    c.reason = "SpaceAvailable";
    c.message = "the run's writes succeed again; it took up where it waited";
  }
  c.last_transition_time =
      previous && previous->status == c.status && !previous->last_transition_time.empty()
          ? previous->last_transition_time
          : utc_now_rfc3339();
  return c;
}

constexpr const char* kServedFiles[] = {"timeseries.csv", "profiles.csv", "angular.csv",
                                        "summary.json", "snapshot.vtk", "snapshot.vtu"};

}  // namespace

json profile_json(const Observables& o, bool steady) {
  json j = {{"from_strain", o.from_strain},
            {"to_strain", o.to_strain},
            {"samples", o.samples},
            {"averaged_over", steady ? "steady" : "provisional"}};
  j.update(proto::columns_json(proto::profile_columns(), o.profile));  // profiles.csv's columns
  return j;
}

// ---------------------------------------------------------------------------------------------
// Shared state of a held run

struct RunEngine::SnapshotRequest {
  std::mutex mutex;
  std::condition_variable done_cv;
  bool done = false;
  std::string file;  // also wants Snapshot::file_text of this file (snapshot.vtk or .vtu)
  std::optional<Snapshot> result;  // empty: the worker let go first (use the checkpoint)

  void fulfil(std::optional<Snapshot> s) {
    {
      std::lock_guard lock(mutex);
      result = std::move(s);
      done = true;
    }
    done_cv.notify_all();
  }
};

struct RunEngine::Active {
  std::mutex mutex;
  // Requests of the API.
  struct Mail {
    proto::Control control;
    std::uint64_t generation = 0;
    json source;  // the request that asked for it (proto::ControlChange::source)
  };
  std::optional<Mail> mailbox;  // latest only
  bool pause = false, cancel = false;
  bool abandon = false;  // remove(): let go at once, writing nothing more
  std::vector<std::shared_ptr<SnapshotRequest>> snapshots;
  // The worker's side.
  bool leaving = false;   // decided to let go (pause, cancel, shutdown, end): flags are moot
  bool released = false;  // let go: no more requests are served
  bool waiting_for_space = false;  // in Worker::wait_for_space()
  double strain = 0, target_strain = 0, steps_per_second = 0;
  // The run's session, for its live time series (RunSession::series() is thread-safe).
  std::shared_ptr<const session::RunSession> session;
  std::optional<json> profile;  // the last profile/v1 body published
};

// ---------------------------------------------------------------------------------------------
// The run store as a session's sink: the run's directory, its control.log.

class StoreSink : public session::RunSink {
 public:
  StoreSink(RunStore& store, std::string id) : store_(store), id_(std::move(id)) {}
  std::optional<std::string> read(const std::string& name) const override {
    return store_.read_file(id_, name);
  }
  void write(const std::string& name, const std::string& content) override {
    try {
      store_.write_file(id_, name, content);
    } catch (const StorageFullError& e) {
      throw session::SinkFullError(e.what(), e.path(), e.os_error());
    } catch (const StoreError& e) {
      throw session::SinkError(e.what());
    }
  }
  void append_control(const json& record) override {
    try {
      store_.append_control(id_, record);
    } catch (const StorageFullError& e) {
      throw session::SinkFullError(e.what(), e.path(), e.os_error());
    } catch (const StoreError& e) {
      throw session::SinkError(e.what());
    }
  }
  std::vector<json> control_records() const override { return store_.control_log(id_); }
  void clear_control() override {
    try {
      store_.clear_control(id_);
    } catch (const StoreError& e) {
      throw session::SinkError(e.what());
    }
  }

 private:
  RunStore& store_;
  const std::string id_;
};

// ---------------------------------------------------------------------------------------------
// Worker: one run driven from start (or resume) to the moment it is let go. The run itself,
// its files and its control history are the session's; the worker adds the mailbox and the
// flags, the status and the events.

class RunEngine::Worker {
 public:
  Worker(RunEngine& engine, const std::string& id, Active& active)
      : engine_(engine),
        store_(engine.store_),
        config_(engine.config_),
        id_(id),
        active_(active),
        sink_(engine.store_, id) {}

  void drive() {
    try {
      drive_run();
    } catch (const LetGo& let_go) {
      if (let_go.why == LetGo::cancel) cancel_while_waiting();
    }
  }

  void drive_run() {
    try {
      const auto doc = store_.get(id_);
      if (!doc) return;  // removed while queued
      doc_ = *doc;
      if (doc_.status.state != RunState::pending && doc_.status.state != RunState::running) return;
      status_ = doc_.status;
      try {
        durably([&] { build(); });
      } catch (const std::exception& e) {
        fail(std::string("cannot start the run: ") + e.what());
        return;
      }
      start();
      loop();
    } catch (const SimulationError& e) {
      fail_quietly(e.what());
    } catch (const std::exception& e) {
      fail_quietly(std::string("internal error: ") + e.what());
    }
  }

  /// Lets the run go: no request is served after this; waiting snapshots get the state now.
  void release() {
    std::vector<std::shared_ptr<SnapshotRequest>> waiting;
    {
      std::lock_guard lock(active_.mutex);
      active_.leaving = active_.released = true;
      waiting.swap(active_.snapshots);
    }
    if (!session_) {
      for (const auto& request : waiting) request->fulfil(std::nullopt);
      return;
    }
    answer(waiting);
  }

 private:
  /// Thrown out of a wait for space when the run is to be let go at once (not a
  /// std::exception, so that no error handler on the way takes it for a failure).
  struct LetGo {
    enum Why { abandon, stop, cancel } why;
  };

  ShearRun& run() { return session_->run(); }

  /// Runs `write` (a write of the run's files, records or status). When it fails for lack of
  /// space, waits for space (wait_for_space) and returns once it succeeded; other errors
  /// propagate. Throws LetGo when the run is removed, cancelled or the daemon stops meanwhile.
  void durably(const std::function<void()>& write) {
    try {
      write();
    } catch (const std::exception& e) {
      const std::optional<NoSpace> full = no_space_of(e);
      if (!full) throw;
      wait_for_space(write, *full);
    }
  }

  /// `write` failed for lack of space (`full`). The run does not advance: it is shown PAUSED
  /// (a terminal or paused state as it is) with StorageFull True, from memory while the store cannot
  /// take it; pause, cancel, delete, shutdown and snapshots are served every 50 ms, and
  /// `write` is tried again every storage_retry_seconds. Once it succeeds the state before is
  /// taken up again with StorageFull False, and the caller goes on where it was, so nothing is
  /// lost and the trajectory is that of an uninterrupted run.
  void wait_for_space(const std::function<void()>& write, const NoSpace& full) {
    const RunState state_before = status_.state;
    const auto started = Clock::now();
    show_waiting(full, state_before);
    spdlog::warn(
        "msg=\"no space left: run paused until its write succeeds\" run={} path={} error={} "
        "retry_seconds={}",
        id_, quoted(full.path), quoted(full.os_error), config_.storage_retry_seconds);
    log("warning", "no space left: " + full.message + "; paused until the write succeeds");
    set_waiting(true);
    struct Leave {  // however the wait ends
      Worker& worker;
      ~Leave() {
        worker.set_waiting(false);
        worker.engine_.clear_unsaved_status(worker.id_);
        worker.engine_.health_.clear("run " + worker.id_);
      }
    } leave{*this};
    const auto retry = std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(std::max(config_.storage_retry_seconds, 0.01)));
    auto next_try = Clock::now() + retry;
    for (;;) {
      const auto nap = std::min<Clock::duration>(std::chrono::milliseconds(50),
                                                 std::max(next_try - Clock::now(), Clock::duration(0)));
      std::this_thread::sleep_for(nap);
      serve_while_waiting();
      if (Clock::now() < next_try) continue;
      next_try = Clock::now() + retry;
      try {
        write();
        status_.state = state_before;
        set_condition(status_, storage_condition(nullptr, find_condition(status_, kStorageFull),
                                                 config_.storage_retry_seconds));
        write_status();
        break;
      } catch (const std::exception& e) {
        const std::optional<NoSpace> again = no_space_of(e);
        if (!again) {
          status_.state = state_before;
          throw;
        }
        show_waiting(*again, state_before);
      }
    }
    const double waited = seconds_since(started);
    spdlog::info("msg=\"space available again: run resumed\" run={} waited_seconds={:.2f}", id_,
                 waited);
    log("info", "space available again after " + format_number(waited) +
                    " s: the write succeeded, the run goes on");
  }

  /// The status while waiting for space: in memory for get() and list(), in the store too if
  /// it takes so small a write, and on the stream.
  void show_waiting(const NoSpace& full, RunState state_before) {
    if (state_before == RunState::running || state_before == RunState::pending)
      status_.state = RunState::paused;  // also one that cannot even start for lack of space
    if (session_) fill_status();
    status_.steps_per_second = 0;
    set_condition(status_, storage_condition(&full, find_condition(status_, kStorageFull),
                                             config_.storage_retry_seconds));
    engine_.health_.report("run " + id_, full.path, full.os_error);
    engine_.set_unsaved_status(id_, status_);
    engine_.note_state(id_, status_.state);
    try {
      write_status();  // publishes the state event when stored
      return;
    } catch (const std::exception&) {
      // The store cannot take it either (or the run is gone): shown from memory.
    }
    proto::Run shown = doc_;
    shown.status = status_;
    engine_.publish_state(shown);
  }

  /// What a waiting worker serves: snapshots; delete, shutdown and cancel end the wait.
  void serve_while_waiting() {
    bool abandon, cancel;
    std::vector<std::shared_ptr<SnapshotRequest>> snapshots;
    {
      std::lock_guard lock(active_.mutex);
      abandon = active_.abandon;
      cancel = active_.cancel;
      snapshots.swap(active_.snapshots);
    }
    if (session_)
      answer(snapshots);
    else
      for (const auto& request : snapshots) request->fulfil(std::nullopt);
    if (abandon) throw LetGo{LetGo::abandon};
    if (engine_.stopping_) throw LetGo{LetGo::stop};  // stays as stored: resumed at next start
    if (cancel && !terminal_) throw LetGo{LetGo::cancel};
  }

  /// Tells pause() and cancel() waiting on released_ that this worker waits for space.
  void set_waiting(bool waiting) {
    {
      std::lock_guard lock(active_.mutex);
      active_.waiting_for_space = waiting;
    }
    if (!waiting) return;
    { std::lock_guard lock(engine_.mutex_); }  // so that no waiter misses the notification
    engine_.released_.notify_all();
  }

  /// A cancel that came while the run waited for space.
  void cancel_while_waiting() {
    try {
      finish_cancelled();
    } catch (const LetGo&) {
      // Removed, or the daemon stops: the cancel is stored once space returns, or not at all.
    } catch (const std::exception& e) {
      log("error", std::string("cancel not stored: ") + e.what());
    }
  }

  /// Serves snapshot requests with the grains as they are now (each file's text made once,
  /// and only when a request asks for it).
  void answer(const std::vector<std::shared_ptr<SnapshotRequest>>& requests) {
    if (requests.empty()) return;
    const Simulation& sim = run().simulation();
    const Snapshot now = snapshot_of(sim, status_.observed_generation);
    std::map<std::string, std::string> texts;
    for (const auto& request : requests) {
      Snapshot answer = now;
      if (!request->file.empty()) {
        auto text = texts.find(request->file);
        if (text == texts.end())
          text = texts.emplace(request->file, snapshot_file_text(sim, request->file)).first;
        answer.file_text = text->second;
      }
      request->fulfil(std::move(answer));
    }
  }

  void build() {
    if (status_.start_time.empty()) status_.start_time = utc_now_rfc3339();
    session::SessionOptions options;
    std::error_code ec;
    options.resume = std::filesystem::exists(store_.directory(id_) / "checkpoint.bin", ec);
    options.start_time = status_.start_time;
    options.thread_cpu_clock = true;  // several runs share this process
    session_ = std::make_shared<session::RunSession>(doc_.spec.scene, sink_, options);
    std::lock_guard lock(active_.mutex);
    active_.session = session_;
    active_.target_strain = session_->scene().run.shear_strain;
    active_.strain = run().simulation().shear_strain();
  }

  void start() {
    last_status_ = last_checkpoint_ = Clock::now();
    status_step_ = run().simulation().step_index();
    slice_ = std::min<std::uint64_t>(config_.steps_per_slice, 64);  // then sized by the rate
    const double block = session_->scene().steady_state.block_strain;
    next_profile_strain_ = (std::floor(run().simulation().shear_strain() / block) + 1) * block;

    status_.state = RunState::running;
    status_.error.clear();
    status_.end_time.clear();
    status_.provenance = proto::provenance_json();
    if (!session_->resumed()) status_.observed_generation = 0;

    // Setpoints: spec.control at metadata.generation, unless the simulation has them already
    // (a fresh run has its scene's, a checkpoint those in force when it was written). Either
    // branch writes the RUNNING status once.
    const Simulation& sim = run().simulation();
    if (!session_->runs_with(doc_.spec.control)) {
      apply_control(doc_.spec.control, doc_.metadata.generation,
                    doc_.spec.control_source.is_object() ? doc_.spec.control_source
                                                         : json{{"via", "scene"}},
                    /*restart=*/session_->resumed());
    } else {
      status_.observed_generation = doc_.metadata.generation;
      if (!session_->resumed()) publish_control(session_->control_history().back());
      durably([&] { write_status(); });
    }
    log("info", session_->resumed()
                    ? "resumed from checkpoint at step " + std::to_string(sim.step_index()) +
                          " (strain " + format_number(sim.shear_strain()) + ")"
                    : "started");
  }

  void loop() {
    while (boundary()) {
      const auto slice_start = Clock::now();
      const std::uint64_t step_before = run().simulation().step_index();
      const StopReason stop = session_->advance(slice_, [&](const RunSample& s) { on_sample(s); });
      const double elapsed = seconds_since(slice_start);
      const std::uint64_t steps = run().simulation().step_index() - step_before;
      const double rate = elapsed > 0 ? static_cast<double>(steps) / elapsed : 0.0;
      if (config_.slice_seconds > 0 && steps > 0) {
        const double wanted = rate * config_.slice_seconds;
        slice_ = std::clamp<std::uint64_t>(static_cast<std::uint64_t>(wanted), 1,
                                           std::max<std::uint64_t>(config_.steps_per_slice, 1));
      } else {
        slice_ = std::max<std::uint64_t>(config_.steps_per_slice, 1);
      }
      {
        std::lock_guard lock(active_.mutex);
        active_.strain = run().simulation().shear_strain();
        active_.steps_per_second = rate;
      }
      if (stop != StopReason::none) {
        succeed("completed", proto::stop_reason_name(stop));
        return;
      }
      if (session_->over_wall_budget()) {
        succeed("stopped", "max_wall_seconds");  // as the offline runner: stopped, not failed
        return;
      }
      maybe_publish_profile();
      if (seconds_since(last_status_) >= config_.status_every_seconds || status_changed()) {
        try {
          durably([&] { write_status(); });
        } catch (const StoreError& e) {
          log("warning", std::string("status not written: ") + e.what());
        }
      }
      if (seconds_since(last_checkpoint_) >= config_.checkpoint_every_seconds) {
        try {
          durably([&] { checkpoint(); });
        } catch (const session::SinkError& e) {
          log("warning", std::string("checkpoint not written: ") + e.what());
        }
      }
    }
  }

  /// Looks at the mailbox and the flags; false when the run is let go.
  bool boundary() {
    bool cancel, pause, abandon;
    const bool stopping = engine_.stopping_.load();
    std::optional<Active::Mail> mail;
    std::vector<std::shared_ptr<SnapshotRequest>> snapshots;
    {
      std::lock_guard lock(active_.mutex);
      cancel = active_.cancel;
      pause = active_.pause;
      abandon = active_.abandon;
      mail.swap(active_.mailbox);
      snapshots.swap(active_.snapshots);
      if (cancel || pause || stopping || abandon) active_.leaving = true;
    }
    answer(snapshots);
    if (abandon) return false;  // removed: nothing more to write
    if (cancel) {
      finish_cancelled();
      return false;
    }
    if (mail && mail->generation > status_.observed_generation)
      apply_control(mail->control, mail->generation, mail->source, /*restart=*/true);
    if (pause) {
      durably([&] { checkpoint(); });
      status_.state = RunState::paused;
      durably([&] { write_status(); });
      log("info", "paused at step " + std::to_string(run().simulation().step_index()));
      return false;
    }
    if (stopping) {
      // No waiting for space here: without this checkpoint the run resumes from its last one.
      try {
        checkpoint();
        write_status(/*publish=*/false);  // stays RUNNING: the next start() resumes it
        log("info", "checkpointed at step " + std::to_string(run().simulation().step_index()) +
                        " for shutdown");
      } catch (const std::exception& e) {
        if (!no_space_of(e)) throw;
        log("warning", std::string("not checkpointed for shutdown: ") + e.what() +
                           "; the run resumes from its last checkpoint");
      }
      return false;
    }
    return true;
  }

  void on_sample(const RunSample& s) {
    if (s.phase != Phase::shear || !s.instant) return;
    json body = proto::instant_to_json(*s.instant);
    body["wall_pressure"] = finite_or_null(s.wall_pressure);
    body["wall_shear_stress"] = finite_or_null(s.wall_shear_stress);
    body["steady"] = proto::verdict_name(s.verdict);
    publish(EventKind::obs, std::move(body), s.step, s.time);
  }

  void apply_control(const proto::Control& c, std::uint64_t generation, json source,
                     bool restart) {
    try {
      session_->apply_control(c, generation, std::move(source), restart);
    } catch (const session::SinkFullError&) {
      // In force and in the history already; only its record waits for space (below).
    }
    if (!session_->control_saved()) durably([&] { session_->save_control(); });
    const proto::ControlChange& change = session_->control_history().back();
    status_.observed_generation = generation;
    publish_control(change);
    durably([&] { write_status(); });
    log("info", "setpoints of generation " + std::to_string(generation) + " in force from step " +
                    std::to_string(change.step));
  }

  /// The control event of a change that took effect (control.log has it already).
  void publish_control(const proto::ControlChange& change) {
    json body = proto::control_change_to_json(change);
    body.erase("wall_time");
    publish(EventKind::control, std::move(body), change.step, change.time);
  }

  void maybe_publish_profile() {
    const Simulation& sim = run().simulation();
    if (sim.phase() != Phase::shear || !session_->scene().observables.profiles ||
        sim.shear_strain() < next_profile_strain_)
      return;
    const double block = session_->scene().steady_state.block_strain;
    next_profile_strain_ = (std::floor(sim.shear_strain() / block) + 1) * block;
    publish_profile();
  }

  void publish_profile() {
    if (run().recorder().samples() == 0) return;
    bool steady = false;
    const Observables o = run().observables(&steady);
    if (!o.has_bulk) return;
    json body = profile_json(o, steady);
    {
      std::lock_guard lock(active_.mutex);
      active_.profile = body;
    }
    const Simulation& sim = run().simulation();
    publish(EventKind::profile, std::move(body), sim.step_index(), sim.time());
  }

  /// The phase or the steady-state condition changed since the last status written.
  bool status_changed() {
    const Simulation& sim = run().simulation();
    if ((sim.phase() == Phase::shear ? "shear" : "compression") != status_.phase) return true;
    const proto::Condition* c = find_condition(status_, "SteadyState");
    return !c || steady_condition(run(), c).status != c->status;
  }

  void fill_status() {
    const Simulation& sim = run().simulation();
    if (std::isfinite(sim.time())) status_.time = sim.time();
    if (std::isfinite(sim.shear_strain())) status_.strain = sim.shear_strain();
    status_.step = sim.step_index();
    status_.phase = sim.phase() == Phase::shear ? "shear" : "compression";
    const double since = seconds_since(last_status_);
    if (status_.step > status_step_ && since > 0)
      status_.steps_per_second = static_cast<double>(status_.step - status_step_) / since;
    if (proto::is_terminal(status_.state) || status_.state == RunState::paused)
      status_.steps_per_second = 0;
    set_condition(status_, steady_condition(run(), find_condition(status_, "SteadyState")));
    status_.observables = sim.phase() == Phase::shear && run().recorder().samples() > 0
                              ? proto::observables_to_json(run().observables())
                              : json();
    status_.statistics =
        sim.phase() == Phase::shear
            ? json{{"steady_state", proto::steady_state_json(run().monitor(), sim.shear_strain(),
                                                             run().last_restart())},
                   {"precision", proto::precision_json(run().precision())}}
            : json();
  }

  void write_status(bool publish = true) {
    if (session_) fill_status();
    last_status_ = Clock::now();
    status_step_ = status_.step;
    const auto stored = engine_.modify(id_, [&](proto::Run& r) { r.status = status_; });
    if (!stored) return;
    doc_ = *stored;
    if (publish) engine_.publish_state(doc_);
  }

  void checkpoint() {
    session_->checkpoint();
    last_checkpoint_ = Clock::now();
  }

  /// SUCCEEDED; `status` and `stop_reason` as summary.json says them.
  void succeed(const std::string& status, const std::string& stop_reason) {
    {
      std::lock_guard lock(active_.mutex);
      active_.leaving = true;
    }
    terminal_ = true;  // a cancel while its files wait for space comes too late
    status_.end_time = utc_now_rfc3339();
    proto::RunOutcome o = session_->outcome(status, stop_reason);
    o.end_time = status_.end_time;
    durably([&] { session_->finish(o); });  // the summary last: with it the run is complete
    publish_profile();
    status_.state = RunState::succeeded;
    durably([&] { write_status(); });
    const Simulation& sim = run().simulation();
    log("info", "finished (" + stop_reason + ") at step " + std::to_string(sim.step_index()) +
                    ", strain " + format_number(sim.shear_strain()));
  }

  void finish_cancelled() {
    terminal_ = true;
    status_.state = RunState::cancelled;  // shown so while its files wait for space
    status_.end_time = utc_now_rfc3339();
    if (session_) {
      try {  // the checkpoint is kept as it is; the series and a summary say how far it got
        proto::RunOutcome o = session_->outcome("cancelled", "cancelled");
        o.end_time = status_.end_time;
        durably([&] { session_->finish(o); });
      } catch (const session::SinkError& e) {
        log("warning", std::string("cancelled run's files not written: ") + e.what());
      }
    }
    durably([&] { write_status(); });
    log("info", "cancelled at step " +
                    std::to_string(session_ ? run().simulation().step_index() : status_.step));
  }

  /// FAILED with `message`; a failed run keeps its last good checkpoint.
  void fail(const std::string& message) {
    {
      std::lock_guard lock(active_.mutex);
      active_.leaving = true;
    }
    terminal_ = true;
    status_.end_time = utc_now_rfc3339();
    if (session_) {
      try {
        proto::RunOutcome o = session_->outcome("failed", "failed", message);
        o.end_time = status_.end_time;
        session_->finish(o);
      } catch (const std::exception&) {
        // The status below still says why it failed.
      }
    }
    status_.state = RunState::failed;
    status_.error = message;
    durably([&] { write_status(); });
    log("error", message);
  }

  void fail_quietly(const std::string& message) {
    try {
      fail(message);
    } catch (const std::exception&) {
      // The store itself fails: nothing more to write it to.
    }
  }

  void publish(EventKind kind, json body, std::uint64_t step, double time) {
    StreamEvent e;
    e.kind = kind;
    e.run = id_;
    e.generation = status_.observed_generation;
    e.step = step;
    e.sim_time = time;
    e.body = std::move(body);
    engine_.bus_.publish(std::move(e));
  }

  void log(const std::string& level, const std::string& message) {
    engine_.publish_log(doc_, level, message, "worker");
  }

  RunEngine& engine_;
  RunStore& store_;
  const EngineConfig& config_;
  const std::string id_;
  Active& active_;
  StoreSink sink_;

  proto::Run doc_;           // the run as last stored
  proto::RunStatus status_;  // written by this worker alone while it holds the run
  std::shared_ptr<session::RunSession> session_;
  Clock::time_point last_status_, last_checkpoint_;
  std::uint64_t status_step_ = 0, slice_ = 64;
  double next_profile_strain_ = 0;
  bool terminal_ = false;  // SUCCEEDED, CANCELLED or FAILED decided: only its writes are left
};

// ---------------------------------------------------------------------------------------------
// RunEngine

RunEngine::RunEngine(RunStore& store, EventBus& bus, EngineConfig config)
    : store_(store), bus_(bus), config_(config) {}

RunEngine::~RunEngine() { shutdown(); }

void RunEngine::start() {
  std::lock_guard lock(mutex_);
  if (started_ || stopping_) return;
  const std::vector<proto::Run> runs = store_.all();
  {
    std::lock_guard states(states_mutex_);
    for (const proto::Run& r : runs) states_[r.metadata.id] = r.status.state;
  }
  // RUNNING first (they were interrupted: PENDING again until a worker resumes them from their
  // checkpoint, proto/DAEMON.md), then PENDING, each in creation order.
  // A run paused by a full disk (StorageFull True) waits for space again, as it did.
  const auto waits_for_space = [](const proto::Run& r) {
    for (const proto::Condition& c : r.status.conditions)
      if (c.type == kStorageFull && c.status == "True") return r.status.state == RunState::paused;
    return false;
  };
  for (const proto::Run& r : runs) {
    if (r.status.state != RunState::running && !waits_for_space(r)) continue;
    const auto requeued = modify(r.metadata.id, [](proto::Run& run) {
      run.status.state = RunState::pending;
      run.status.steps_per_second = 0;
    });
    if (!requeued) continue;
    queue_.push_back(r.metadata.id);
    publish_state(*requeued);
  }
  for (const proto::Run& r : runs)
    if (r.status.state == RunState::pending) queue_.push_back(r.metadata.id);
  started_ = true;
  const std::size_t count = std::max<std::size_t>(config_.workers, 1);
  for (std::size_t k = 0; k < count; ++k) workers_.emplace_back([this] { worker_loop(); });
}

void RunEngine::shutdown() {
  std::vector<std::thread> workers;
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
    workers.swap(workers_);
  }
  work_.notify_all();
  released_.notify_all();
  for (std::thread& t : workers)
    if (t.joinable()) t.join();
}

bool RunEngine::ready() const {
  std::lock_guard lock(mutex_);
  return started_ && !stopping_;
}

void RunEngine::worker_loop() {
  for (;;) {
    std::string id;
    std::shared_ptr<Active> active;
    {
      std::unique_lock lock(mutex_);
      work_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      id = queue_.front();
      queue_.pop_front();
      active = std::make_shared<Active>();
      active_[id] = active;
    }
    run_one(id, *active);
    clear_unsaved_status(id);  // the worker stored it, or let go without (remove, shutdown)
    bool removed;
    {
      std::lock_guard lock(mutex_);
      active_.erase(id);
      std::lock_guard flags(active->mutex);
      removed = active->abandon;
    }
    released_.notify_all();
    if (removed) {
      // Events it published after remove() forgot them.
      bus_.forget(id);
      std::lock_guard states(states_mutex_);
      states_.erase(id);
    }
  }
}

void RunEngine::run_one(const std::string& id, Active& active) {
  Worker worker(*this, id, active);
  worker.drive();
  worker.release();
}

std::optional<proto::Run> RunEngine::modify(const std::string& id,
                                            const std::function<void(proto::Run&)>& change) {
  std::lock_guard lock(doc_mutex_);
  auto run = store_.get(id);
  if (!run) return std::nullopt;
  change(*run);
  store_.update(*run);
  note_state(id, run->status.state);
  return run;
}

void RunEngine::note_state(const std::string& id, RunState state) {
  std::lock_guard lock(states_mutex_);
  states_[id] = state;
}

void RunEngine::publish_state(const proto::Run& run) {
  StreamEvent e;
  e.kind = EventKind::state;
  e.run = run.metadata.id;
  e.generation = run.metadata.generation;
  e.step = run.status.step;
  e.sim_time = run.status.time;
  e.body = {{"status", proto::status_to_json(run.status)},
            {"control", proto::control_to_json(run.spec.control)}};
  bus_.publish(std::move(e));
}

void RunEngine::publish_log(const proto::Run& run, const std::string& level,
                            const std::string& message, const std::string& source) {
  StreamEvent e;
  e.kind = EventKind::log;
  e.run = run.metadata.id;
  e.generation =
      run.status.observed_generation > 0 ? run.status.observed_generation : run.metadata.generation;
  e.step = run.status.step;
  e.sim_time = run.status.time;
  e.body = {{"level", level}, {"source", source}, {"message", message}};
  // Kept in log.jsonl too, so that `shearcell logs` shows a run's history after the fact.
  try {
    store_.append_log(e.run, {{"wall_time", utc_now_rfc3339()},
                              {"generation", e.generation},
                              {"step", e.step},
                              {"sim_time", e.sim_time},
                              {"level", level},
                              {"source", source},
                              {"message", message}});
  } catch (const StoreError&) {
    // The run was removed meanwhile, or the disk fails: the live message still goes out.
  }
  bus_.publish(std::move(e));
}

bool RunEngine::wait_released(std::unique_lock<std::mutex>& lock, const std::string& id,
                              std::optional<std::chrono::duration<double>> timeout) {
  const auto gone = [&] { return active_.find(id) == active_.end(); };
  if (!timeout) {
    released_.wait(lock, gone);
    return true;
  }
  return released_.wait_for(lock, *timeout, gone);
}

bool RunEngine::queued_locked(const std::string& id) const {
  return std::find(queue_.begin(), queue_.end(), id) != queue_.end();
}

void RunEngine::unqueue_locked(const std::string& id) {
  queue_.erase(std::remove(queue_.begin(), queue_.end(), id), queue_.end());
}

template <class Write>
decltype(auto) RunEngine::api_write(Write&& write) {
  try {
    return write();
  } catch (const StorageFullError& e) {
    health_.report("api", e.path(), e.os_error());
    spdlog::warn("msg=\"no space left: request refused\" path={} error={}", quoted(e.path()),
                 quoted(e.os_error()));
    throw ProtoError(ErrorCode::unavailable, std::string("no space left on the data root: ") +
                                                 e.what() + "; try again once space is freed");
  }
}

std::pair<proto::Run, bool> RunEngine::submit(const json& scene_json,
                                              const std::map<std::string, std::string>& labels,
                                              const std::string& request_id) {
  if (stopping_) throw ProtoError(ErrorCode::unavailable, "the daemon is shutting down");
  proto::Scene scene;
  try {
    scene = proto::parse_scene(scene_json);
  } catch (const proto::SceneError& e) {
    throw ProtoError(ErrorCode::invalid_argument, e.what());
  }
  const int grains = scene.simulation.grains.count;
  if (grains > config_.max_grains) {
    throw ProtoError(ErrorCode::payload_too_large,
                     "grains.count: at most " + std::to_string(config_.max_grains) +
                         " grains per run on this daemon, got " + std::to_string(grains));
  }
  proto::check_labels(labels);
  if (!request_id.empty() && !is_request_id(request_id)) {
    throw ProtoError(ErrorCode::invalid_argument,
                     "request_id: must be 1 to 128 characters of [A-Za-z0-9_.:-]");
  }

  proto::Run run;
  run.metadata.labels = labels;
  run.metadata.request_id = request_id;
  run.metadata.generation = 1;
  run.spec.control = proto::control_of(scene);
  run.spec.scene = std::move(scene);
  run.status.state = RunState::pending;
  run.status.phase = "compression";
  run.status.observed_generation = 0;
  proto::Condition steady;
  steady.type = "SteadyState";
  steady.status = "Unknown";
  steady.reason = "NotShearing";
  steady.message = "the run has not started";
  steady.last_transition_time = utc_now_rfc3339();
  run.status.conditions.push_back(std::move(steady));

  std::pair<proto::Run, bool> result;
  {
    std::lock_guard lock(mutex_);
    if (queue_.size() >= config_.max_queued) {
      throw ProtoError(ErrorCode::unavailable,
                       "the run queue is full: " + std::to_string(queue_.size()) +
                           " runs are waiting for a worker (--max-queued " +
                           std::to_string(config_.max_queued) + "); retry later");
    }
    run.metadata.id = store_.new_id();
    result = api_write([&] { return store_.create(run); });
    if (!result.second) return result;  // idempotent: the run of this request id
    note_state(result.first.metadata.id, RunState::pending);
    if (started_ && !stopping_) queue_.push_back(result.first.metadata.id);
  }
  work_.notify_one();
  publish_state(result.first);
  return result;
}

std::optional<proto::Run> RunEngine::get(const std::string& id) const {
  if (!is_valid_run_id(id)) return std::nullopt;
  std::optional<proto::Run> run = store_.get(id);
  if (run) apply_unsaved_status(*run);
  return run;
}

ListPage RunEngine::list(const ListQuery& query) const {
  ListPage page;
  try {
    page = store_.list(query);
  } catch (const StoreArgumentError& e) {
    throw ProtoError(ErrorCode::invalid_argument, e.what());
  }
  for (proto::Run& run : page.runs) apply_unsaved_status(run);
  // The store filtered by the stored state; a run whose state it could not store yet is
  // listed under the state it has (only where the stored one matched the query, though).
  if (query.state)
    std::erase_if(page.runs, [&](const proto::Run& r) { return r.status.state != *query.state; });
  return page;
}

void RunEngine::set_unsaved_status(const std::string& id, const proto::RunStatus& status) {
  std::lock_guard lock(unsaved_mutex_);
  unsaved_status_[id] = status;
}

void RunEngine::clear_unsaved_status(const std::string& id) {
  std::lock_guard lock(unsaved_mutex_);
  unsaved_status_.erase(id);
}

void RunEngine::apply_unsaved_status(proto::Run& run) const {
  std::lock_guard lock(unsaved_mutex_);
  if (const auto it = unsaved_status_.find(run.metadata.id); it != unsaved_status_.end())
    run.status = it->second;
}

std::optional<std::string> RunEngine::storage_problem() {
  if (health_.failure("api")) {
    // The API's writes are not retried: a small probe write says when space returned.
    std::lock_guard lock(probe_mutex_);
    const auto now = std::chrono::steady_clock::now();
    if (now - last_probe_ >= std::chrono::duration<double>(config_.storage_retry_seconds)) {
      last_probe_ = now;
      try {
        store_.probe_space();
        health_.clear("api");
      } catch (const StorageFullError& e) {
        health_.report("api", e.path(), e.os_error());
      } catch (const StoreError&) {
        // Not a lack of space: not this report's business.
      }
    }
  }
  return health_.problem();
}

proto::Run RunEngine::patch_control(const std::string& id, const json& patch,
                                    std::optional<std::uint64_t> if_match, json source) {
  if (!source.is_object()) source = json::object();
  std::optional<proto::Run> updated;
  {
    std::lock_guard lock(mutex_);
    std::lock_guard doc(doc_mutex_);
    auto run = get(id);
    if (!run) not_found(id);
    if (proto::is_terminal(run->status.state)) {
      throw ProtoError(ErrorCode::conflict, "run " + id + " is " +
                                                std::string(proto::state_name(run->status.state)) +
                                                ": its setpoints can no longer change");
    }
    if (if_match && *if_match != run->metadata.generation) {
      throw ProtoError(ErrorCode::precondition_failed,
                       "run " + id + " is at generation " +
                           std::to_string(run->metadata.generation) + ", If-Match asked for " +
                           std::to_string(*if_match));
    }
    const proto::Control control = proto::merge_control(run->spec.control, patch);
    if (const auto v = proto::control_limit_violation(run->spec.scene, control))
      throw ProtoError(ErrorCode::invalid_argument, v->message);
    if (control == run->spec.control) return *run;  // nothing changes: no new generation
    run->spec.control = control;
    source["patch"] = patch;
    run->spec.control_source = source;
    ++run->metadata.generation;
    api_write([&] { store_.update(*run); });
    if (const auto it = active_.find(id); it != active_.end()) {
      std::lock_guard mail(it->second->mutex);
      it->second->mailbox = Active::Mail{control, run->metadata.generation, source};
    }
    updated = std::move(run);
  }
  publish_state(*updated);
  return *updated;
}

namespace {

// A terminal run can be neither paused nor cancelled again (409).
void refuse_if_terminal(const proto::Run& run, const char* verb) {
  if (!proto::is_terminal(run.status.state)) return;
  throw ProtoError(ErrorCode::conflict, "run " + run.metadata.id + " is " +
                                            std::string(proto::state_name(run.status.state)) +
                                            ": it cannot be " + verb);
}

}  // namespace

std::optional<proto::Run> RunEngine::stop_worker(std::unique_lock<std::mutex>& lock,
                                                 const std::string& id, bool Active::*flag) {
  const auto it = active_.find(id);
  if (it == active_.end()) return std::nullopt;
  const std::shared_ptr<Active> active = it->second;
  {
    std::lock_guard flags(active->mutex);
    (*active).*flag = true;
  }
  // A worker waiting for space keeps the run: a pause is noted (the run stays PAUSED when
  // space returns), a cancel is shown once the worker took it up.
  const auto acted = [&] {
    if (active_.find(id) == active_.end()) return true;
    {
      std::lock_guard flags(active->mutex);
      if (!active->waiting_for_space) return false;
    }
    if (flag == &Active::pause) return true;
    std::lock_guard unsaved(unsaved_mutex_);
    const auto shown = unsaved_status_.find(id);
    return shown != unsaved_status_.end() && proto::is_terminal(shown->second.state);
  };
  released_.wait_for(lock, std::chrono::duration<double>(config_.wait_seconds), acted);
  lock.unlock();
  auto run = get(id);
  if (!run) not_found(id);
  return run;
}

proto::Run RunEngine::pause(const std::string& id) {
  std::unique_lock lock(mutex_);
  auto run = get(id);
  if (!run) not_found(id);
  // A held run shown PAUSED waits for space: the pause still goes to its worker.
  if (run->status.state == RunState::paused && !active_.count(id)) return *run;
  refuse_if_terminal(*run, "paused");
  if (auto stopped = stop_worker(lock, id, &Active::pause)) return *stopped;
  unqueue_locked(id);
  auto updated = api_write([&] {
    return modify(id, [](proto::Run& r) {
      r.status.state = RunState::paused;
      r.status.steps_per_second = 0;
    });
  });
  if (!updated) not_found(id);
  lock.unlock();
  publish_state(*updated);
  return *updated;
}

proto::Run RunEngine::resume(const std::string& id) {
  std::unique_lock lock(mutex_);
  if (const auto it = active_.find(id); it != active_.end()) {
    bool leaving;
    {
      std::lock_guard flags(it->second->mutex);
      leaving = it->second->leaving;
      if (!leaving) it->second->pause = false;  // a pause not acted on yet is withdrawn
    }
    if (!leaving) {
      // Its worker goes on with it (one waiting for space shows it PAUSED until then).
      auto run = get(id);
      if (!run) not_found(id);
      return *run;
    }
    wait_released(lock, id, std::chrono::duration<double>(config_.wait_seconds));
  }
  auto run = get(id);
  if (!run) not_found(id);
  if (run->status.state == RunState::pending || run->status.state == RunState::running) return *run;
  if (run->status.state != RunState::paused) {
    throw ProtoError(ErrorCode::conflict, "run " + id + " is " +
                                              std::string(proto::state_name(run->status.state)) +
                                              ": only a PAUSED run can be resumed");
  }
  auto updated =
      api_write([&] { return modify(id, [](proto::Run& r) { r.status.state = RunState::pending; }); });
  if (!updated) not_found(id);
  if (started_ && !stopping_ && !queued_locked(id)) queue_.push_back(id);
  lock.unlock();
  work_.notify_one();
  publish_state(*updated);
  return *updated;
}

proto::Run RunEngine::cancel(const std::string& id) {
  std::unique_lock lock(mutex_);
  auto run = get(id);
  if (!run) not_found(id);
  if (run->status.state == RunState::cancelled) return *run;
  refuse_if_terminal(*run, "cancelled");
  if (auto stopped = stop_worker(lock, id, &Active::cancel)) return *stopped;
  unqueue_locked(id);
  auto updated = api_write([&] {
    return modify(id, [](proto::Run& r) {
      r.status.state = RunState::cancelled;
      r.status.steps_per_second = 0;
      r.status.end_time = utc_now_rfc3339();
    });
  });
  if (!updated) not_found(id);
  lock.unlock();
  publish_state(*updated);
  return *updated;
}

void RunEngine::remove(const std::string& id) {
  std::unique_lock lock(mutex_);
  if (!get(id)) not_found(id);
  // Its worker (if any) lets go at its next slice boundary, or at once when waiting for
  // space, writing nothing more: its writes meanwhile fail harmlessly (the run is gone) or
  // land in the directory already moved to trash/. Nothing here waits for it.
  if (const auto it = active_.find(id); it != active_.end()) {
    std::lock_guard flags(it->second->mutex);
    it->second->abandon = true;
  }
  unqueue_locked(id);
  {
    std::lock_guard doc(doc_mutex_);
    if (!store_.remove(id)) not_found(id);
  }
  clear_unsaved_status(id);
  {
    std::lock_guard states(states_mutex_);
    states_.erase(id);
  }
  lock.unlock();
  bus_.forget(id);
}

std::vector<std::string> RunEngine::served_files() {
  return {std::begin(kServedFiles), std::end(kServedFiles)};
}

std::optional<std::string> RunEngine::file(const std::string& id, const std::string& name) {
  if (std::find(std::begin(kServedFiles), std::end(kServedFiles), name) == std::end(kServedFiles)) {
    std::string names;
    for (const char* served : kServedFiles)
      names += (names.empty() ? "" : ", ") + std::string(served);
    throw ProtoError(ErrorCode::invalid_argument,
                     "file: expected one of " + names + ", got \"" + name + "\"");
  }
  std::shared_ptr<Active> active;
  std::optional<proto::Run> run;
  {
    std::lock_guard lock(mutex_);
    run = get(id);
    if (!run) not_found(id);
    if (const auto it = active_.find(id); it != active_.end()) active = it->second;
  }
  if (active && name == "timeseries.csv") {
    std::shared_ptr<const session::RunSession> session;
    {
      std::lock_guard lock(active->mutex);
      session = active->session;
    }
    if (session) return session->series();  // live, ahead of the stored file
  }
  if (name == "snapshot.vtk" || name == "snapshot.vtu") {
    // Written when the run ends (SUCCEEDED, CANCELLED); otherwise the grains as they are now.
    if (!active && proto::is_terminal(run->status.state)) {
      if (auto stored = store_.read_file(id, name)) return stored;
    }
    try {
      return latest_grains(id, name).file_text;
    } catch (const ProtoError& e) {
      if (e.code() == ErrorCode::not_found) return std::nullopt;  // not started yet
      throw;
    }
  }
  return store_.read_file(id, name);
}

std::vector<proto::SeriesRow> RunEngine::series_rows(const std::string& id,
                                                     std::uint64_t since_step) {
  std::shared_ptr<Active> active;
  {
    std::lock_guard lock(mutex_);
    if (!get(id)) not_found(id);
    if (const auto it = active_.find(id); it != active_.end()) active = it->second;
  }
  std::shared_ptr<const session::RunSession> session;
  if (active) {
    std::lock_guard lock(active->mutex);
    session = active->session;
  }
  if (session) return session->series_rows(since_step);
  std::vector<proto::SeriesRow> rows =
      session::read_series(store_.read_file(id, "timeseries.csv").value_or(""),
                           std::numeric_limits<std::uint64_t>::max());
  rows.erase(rows.begin(), std::find_if(rows.begin(), rows.end(), [&](const proto::SeriesRow& r) {
               return r.step >= since_step;
             }));
  return rows;
}

std::vector<std::string> RunEngine::available_files(const std::string& id) const {
  bool active = false;
  {
    std::lock_guard lock(mutex_);
    if (!get(id)) not_found(id);
    active = active_.count(id) > 0;
  }
  const std::filesystem::path dir = store_.directory(id);
  const auto stored = [&](const char* name) {
    std::error_code ec;
    return std::filesystem::exists(dir / name, ec);
  };
  std::vector<std::string> out;
  for (const char* name : kServedFiles) {
    const std::string n = name;
    const bool snapshot = n == "snapshot.vtk" || n == "snapshot.vtu";
    const bool live = active && (n == "timeseries.csv" || snapshot);
    const bool from_checkpoint = snapshot && stored("checkpoint.bin");
    if (live || from_checkpoint || stored(name)) out.push_back(n);
  }
  return out;
}

Snapshot RunEngine::snapshot(const std::string& id) { return latest_grains(id, {}); }

Snapshot RunEngine::latest_grains(const std::string& id, const std::string& file) {
  std::shared_ptr<SnapshotRequest> request;
  {
    std::lock_guard lock(mutex_);
    if (!get(id)) not_found(id);
    if (const auto it = active_.find(id); it != active_.end()) {
      std::lock_guard flags(it->second->mutex);
      if (!it->second->released) {
        request = std::make_shared<SnapshotRequest>();
        request->file = file;
        it->second->snapshots.push_back(request);
      }
    }
  }
  if (request) {
    std::unique_lock lock(request->mutex);
    request->done_cv.wait_for(lock, std::chrono::duration<double>(config_.wait_seconds),
                              [&] { return request->done; });
    if (request->result) return *request->result;
    // Not answered in time (or the worker let go first): the last checkpoint then.
  }
  const auto bytes = store_.read_file(id, "checkpoint.bin");
  if (!bytes) throw ProtoError(ErrorCode::not_found, "run " + id + " has no grains to show yet");
  const auto run = get(id);
  if (!run) not_found(id);
  try {
    std::istringstream in(*bytes);
    const auto sim = Simulation::load(in);  // the checkpoint begins with the simulation
    return snapshot_of(*sim, run->status.observed_generation, file);
  } catch (const CheckpointError& e) {
    throw ProtoError(ErrorCode::internal, "run " + id + ": checkpoint.bin: " + e.what());
  }
}

std::optional<json> RunEngine::latest_profile(const std::string& id) {
  std::optional<proto::Run> run;
  {
    std::lock_guard lock(mutex_);
    run = get(id);
    if (!run) not_found(id);
    if (const auto it = active_.find(id); it != active_.end()) {
      std::lock_guard flags(it->second->mutex);
      if (it->second->profile) return it->second->profile;
    }
  }
  if (!run->spec.scene.observables.profiles) return std::nullopt;
  const auto bytes = store_.read_file(id, "checkpoint.bin");
  if (!bytes) return std::nullopt;
  try {
    std::istringstream in(*bytes);
    const auto loaded = ShearRun::load(proto::shear_run_def(run->spec.scene), in);
    if (loaded->recorder().samples() == 0) return std::nullopt;
    bool steady = false;
    const Observables o = loaded->observables(&steady);
    if (!o.has_bulk) return std::nullopt;
    return profile_json(o, steady);
  } catch (const CheckpointError& e) {
    throw ProtoError(ErrorCode::internal, "run " + id + ": checkpoint.bin: " + e.what());
  }
}

std::vector<json> RunEngine::control_log(const std::string& id) const {
  if (!get(id)) not_found(id);
  return store_.control_log(id);
}

std::vector<json> RunEngine::logs(const std::string& id) const {
  if (!get(id)) not_found(id);
  return store_.log(id);
}

EngineMetrics RunEngine::metrics() const {
  EngineMetrics m;
  for (RunState s : {RunState::pending, RunState::running, RunState::paused, RunState::succeeded,
                     RunState::failed, RunState::cancelled})
    m.runs_by_state[s] = 0;
  {
    std::lock_guard lock(states_mutex_);
    for (const auto& [id, state] : states_) ++m.runs_by_state[state];
  }
  std::lock_guard lock(mutex_);
  m.queue_length = queue_.size();
  for (const auto& [id, active] : active_) {
    std::lock_guard flags(active->mutex);
    m.running.push_back({id, active->strain, active->target_strain, active->steps_per_second});
    m.steps_per_second += active->steps_per_second;
  }
  return m;
}

}  // namespace shearcell::server
