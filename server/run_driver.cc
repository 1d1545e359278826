// RunDriver: one held run driven slice by slice (run_driver.h). The same code runs in the
// daemon and in a worker process; the host is the only difference.
//
// A write that fails for lack of space goes through durably(): the driver stays on the run
// without advancing it (so nothing computed is lost and the trajectory is the same), serves
// pause, cancel, delete, shutdown and snapshots every 50 ms, and retries the write every
// storage_retry_seconds; see wait_for_space().
#include "run_driver.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <map>
#include <thread>

#include "run_store.h"
#include "shearcell/core/shear_run.h"
#include "shearcell/proto/columns.h"
#include "shearcell/proto/observables_output.h"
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

std::string format_number(double v) {
  char text[32];
  std::snprintf(text, sizeof text, "%.4g", v);
  return text;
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

/// The Flowing condition (core/flow_condition.h): True while the wall's inertial number over
/// the criterion's window is at or above its threshold, False (Jammed) below it.
proto::Condition flowing_condition(const ShearRun& run, const proto::Condition* previous) {
  proto::Condition c;
  c.type = "Flowing";
  const FlowCondition& flow = run.flow();
  const FlowConditionDef& def = flow.def();
  const std::string criterion = "I_w = (V/H) sqrt(m/P) over " + format_number(def.window) +
                                " sqrt(m/P) against " + format_number(def.jammed_inertial_number);
  if (run.simulation().phase() != Phase::shear) {
    c.status = "Unknown";
    c.reason = "NotShearing";
    c.message = "preparing: the wall's motion is judged while shearing";
  } else if (flow.state() == FlowState::unknown) {
    c.status = "Unknown";
    c.reason = "WindowFilling";
    c.message = "less than one window of shear yet (" + criterion + ")";
  } else {
    if (!flow.transitions().empty()) c.since_strain = flow.transitions().back().strain;
    if (flow.state() == FlowState::flowing) {
      c.status = "True";
      c.reason = "WallMoving";
      c.message = criterion + ": I_w = " + format_number(flow.wall_inertial_number());
    } else {
      c.status = "False";
      c.reason = "Jammed";
      const double creep = flow.creep_inertial_number();
      c.message = criterion + ": I_w = " + format_number(flow.wall_inertial_number()) +
                  ", creep (mean I_w while jammed) " +
                  (std::isfinite(creep) ? format_number(creep) : std::string("not yet known"));
    }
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


/// StorageFull True while `full` fails, False (space again) without it.
proto::Condition storage_condition(const NoSpace* full, const proto::Condition* previous,
                                   double retry_seconds) {
  proto::Condition c;
  c.type = kStorageFullCondition;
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

/// The session's series as the API reads it while the run is held.
class SessionSeries : public LiveSeries {
 public:
  explicit SessionSeries(std::shared_ptr<const session::RunSession> session)
      : session_(std::move(session)) {}
  std::string csv() const override { return session_->series(); }
  std::vector<proto::SeriesRow> rows(std::uint64_t since_step) const override {
    return session_->series_rows(since_step);
  }

 private:
  std::shared_ptr<const session::RunSession> session_;
};

}  // namespace

/// The text of snapshot.vtk or snapshot.vtu (`file`) of these grains.
std::string snapshot_file_text(const Simulation& sim, const std::string& file) {
  return file == "snapshot.vtu" ? proto::vtu_snapshot(sim) : proto::vtk_snapshot(sim);
}

/// The grains' columns, and with `file` that file's text too.
Snapshot snapshot_of(const Simulation& sim, std::uint64_t generation, const std::string& file) {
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


json profile_json(const Observables& o, bool steady) {
  json j = {{"from_strain", o.from_strain},
            {"to_strain", o.to_strain},
            {"samples", o.samples},
            {"averaged_over", steady ? "steady" : "provisional"}};
  j.update(proto::columns_json(proto::profile_columns(), o.profile));  // profiles.csv's columns
  return j;
}

// Worker: one run driven from start (or resume) to the moment it is let go. The run itself,
// its files and its control history are the session's; the worker adds the mailbox and the
// flags, the status and the events.

class RunDriver::Impl {
 public:
  Impl(RunHost& host, DriverConfig config, std::string id, HeldRun& active)
      : host_(host), config_(config), id_(std::move(id)), active_(active) {}

  void drive() {
    try {
      drive_run();
    } catch (const LetGo& let_go) {
      if (let_go.why == LetGo::cancel) cancel_while_waiting();
    }
  }

  void drive_run() {
    try {
      const auto doc = host_.load();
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
    // The daemon's log line first: whoever sees the run PAUSED can find why in the log.
    spdlog::warn(
        "msg=\"no space left: run paused until its write succeeds\" run={} path={} error={} "
        "retry_seconds={}",
        id_, quoted(full.path), quoted(full.os_error), config_.storage_retry_seconds);
    show_waiting(full, state_before);
    log("warning", "no space left: " + full.message + "; paused until the write succeeds");
    set_waiting(true);
    struct Leave {  // however the wait ends
      Impl& worker;
      ~Leave() {
        worker.set_waiting(false);
        worker.host_.space_again();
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
        set_condition(status_, storage_condition(nullptr, find_condition(status_, kStorageFullCondition),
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
    set_condition(status_, storage_condition(&full, find_condition(status_, kStorageFullCondition),
                                             config_.storage_retry_seconds));
    host_.waiting_for_space(status_, full.path, full.os_error);
    try {
      write_status();  // publishes the state event when stored
      return;
    } catch (const std::exception&) {
      // The store cannot take it either (or the run is gone): shown from memory.
    }
    proto::Run shown = doc_;
    shown.status = status_;
    host_.publish_state(shown);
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
    if (host_.stopping()) throw LetGo{LetGo::stop};  // stays as stored: resumed at next start
    if (cancel && !terminal_) throw LetGo{LetGo::cancel};
  }

  /// Tells pause() and cancel() waiting on released_ that this worker waits for space.
  void set_waiting(bool waiting) {
    {
      std::lock_guard lock(active_.mutex);
      active_.waiting_for_space = waiting;
    }
    host_.notify_waiting(waiting);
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
    options.resume = host_.has_checkpoint();
    options.start_time = status_.start_time;
    options.thread_cpu_clock = true;  // several runs share this process
    session_ = std::make_shared<session::RunSession>(doc_.spec.scene, host_.sink(), options);
    std::lock_guard lock(active_.mutex);
    active_.series = std::make_shared<SessionSeries>(session_);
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
    const bool stopping = host_.stopping();
    std::optional<HeldRun::Mail> mail;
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
    // Every shear sample, the time samples of a stress-controlled wall too (their bulk
    // columns null): the rows of the observables page, so a gap is filled from it.
    if (s.phase != Phase::shear) return;
    publish(EventKind::obs, proto::obs_json(proto::series_row(s)), s.step, s.time);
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
    if (!c || steady_condition(run(), c).status != c->status) return true;
    const proto::Condition* f = find_condition(status_, "Flowing");
    return !f || flowing_condition(run(), f).status != f->status;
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
    set_condition(status_, flowing_condition(run(), find_condition(status_, "Flowing")));
    status_.observables = sim.phase() == Phase::shear && run().recorder().samples() > 0
                              ? proto::observables_to_json(run().observables())
                              : json();
    status_.statistics =
        sim.phase() == Phase::shear
            ? json{{"steady_state", proto::steady_state_json(run().monitor(), sim.shear_strain(),
                                                             run().last_restart())},
                   {"precision", proto::precision_json(run().precision())},
                   {"flow", proto::flow_json(run().flow())},
                   {"protocol", proto::protocol_json(run())},
                   {"shear_time", run().shear_time()}}
            : json();
  }

  void write_status(bool publish = true) {
    if (session_) fill_status();
    last_status_ = Clock::now();
    status_step_ = status_.step;
    const auto stored = host_.store_status(status_, publish);
    if (!stored) return;
    doc_ = *stored;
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
    host_.publish(std::move(e));
  }

  void log(const std::string& level, const std::string& message) {
    host_.log(doc_, level, message);
  }

  RunHost& host_;
  const DriverConfig config_;
  const std::string id_;
  HeldRun& active_;

  proto::Run doc_;           // the run as last stored
  proto::RunStatus status_;  // written by this worker alone while it holds the run
  std::shared_ptr<session::RunSession> session_;
  Clock::time_point last_status_, last_checkpoint_;
  std::uint64_t status_step_ = 0, slice_ = 64;
  double next_profile_strain_ = 0;
  bool terminal_ = false;  // SUCCEEDED, CANCELLED or FAILED decided: only its writes are left
};

json snapshot_to_json(const Snapshot& s) {
  return {{"step", s.step},     {"generation", s.generation}, {"time", s.time},
          {"length", s.length}, {"height", s.height},         {"names", s.names},
          {"columns", s.columns}, {"kind", s.kind},           {"file_text", s.file_text},
          {"flowing", s.flowing}};
}

Snapshot snapshot_from_json(const json& j) {
  Snapshot s;
  s.step = j.at("step").get<std::uint64_t>();
  s.generation = j.at("generation").get<std::uint64_t>();
  s.time = j.at("time").get<double>();
  s.length = j.at("length").get<double>();
  s.height = j.at("height").get<double>();
  s.names = j.at("names").get<std::vector<std::string>>();
  s.columns = j.at("columns").get<std::vector<std::vector<double>>>();
  s.kind = j.at("kind").get<std::vector<int>>();
  s.file_text = j.at("file_text").get<std::string>();
  s.flowing = j.at("flowing").get<std::size_t>();
  return s;
}

json driver_config_to_json(const DriverConfig& c) {
  return {{"checkpoint_every_seconds", c.checkpoint_every_seconds},
          {"status_every_seconds", c.status_every_seconds},
          {"steps_per_slice", c.steps_per_slice},
          {"slice_seconds", c.slice_seconds},
          {"storage_retry_seconds", c.storage_retry_seconds}};
}

DriverConfig driver_config_from_json(const json& j) {
  DriverConfig c;
  c.checkpoint_every_seconds = j.at("checkpoint_every_seconds").get<double>();
  c.status_every_seconds = j.at("status_every_seconds").get<double>();
  c.steps_per_slice = j.at("steps_per_slice").get<std::uint64_t>();
  c.slice_seconds = j.at("slice_seconds").get<double>();
  c.storage_retry_seconds = j.at("storage_retry_seconds").get<double>();
  return c;
}

RunDriver::RunDriver(RunHost& host, DriverConfig config, std::string id, HeldRun& held)
    : impl_(std::make_unique<Impl>(host, config, std::move(id), held)) {}
RunDriver::~RunDriver() = default;
void RunDriver::drive() { impl_->drive(); }
void RunDriver::release() { impl_->release(); }

}  // namespace shearcell::server
