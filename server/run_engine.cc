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

#include <zmq.hpp>

#include <spdlog/spdlog.h>
#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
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
#include "worker_hub.h"

namespace shearcell::server {

namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;
using proto::ErrorCode;
using proto::ProtoError;
using proto::RunState;

using proto::utc_now_rfc3339;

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

std::string quoted(const std::string& s) { return json(s).dump(); }

constexpr const char* kServedFiles[] = {"timeseries.csv", "profiles.csv", "angular.csv",
                                        "summary.json", "snapshot.vtk", "snapshot.vtu"};

}  // namespace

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
      if (c.type == kStorageFullCondition && c.status == "True") return r.status.state == RunState::paused;
    return false;
  };
  start_executor(runs);
  // Runs whose worker process or Slurm job outlived the daemon: reattached, first.
  if (launcher_) {
    for (const proto::Run& r : runs) {
      const proto::ExecutorStatus& x = r.status.executor;
      if ((r.status.state != RunState::running && r.status.state != RunState::pending) ||
          x.kind != launcher_->kind() || (x.pid <= 0 && x.job_id.empty()))
        continue;
      if (launcher_->poll(r.metadata.id, x).phase == WorkerState::Phase::gone) continue;
      queue_.push_back(r.metadata.id);
      reattach_.insert(r.metadata.id);
    }
  }
  for (const proto::Run& r : runs) {
    if (reattach_.count(r.metadata.id)) continue;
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
    if (r.status.state == RunState::pending && !reattach_.count(r.metadata.id))
      queue_.push_back(r.metadata.id);
  started_ = true;
  const std::size_t count = std::max<std::size_t>(config_.workers, 1);
  for (std::size_t k = 0; k < count; ++k) workers_.emplace_back([this] { worker_loop(); });
}

void RunEngine::start_executor(const std::vector<proto::Run>& runs) {
  const ExecutorConfig& xc = config_.executor;
  if (xc.kind == "threads" || xc.kind.empty()) return;
  launcher_ = make_launcher(xc);
  if (!launcher_)
    throw std::invalid_argument("executor: expected threads, process or slurm, got \"" + xc.kind + "\"");
  zmq_ = std::make_unique<zmq::context_t>(1);
  // The endpoint is kept in the data root, so that workers that outlive the daemon find the
  // next one at the same address.
  const std::filesystem::path kept = store_.root() / "worker-endpoint";
  std::string endpoint = xc.worker_endpoint;
  if (endpoint.empty()) {
    std::ifstream in(kept);
    std::getline(in, endpoint);
  }
  if (endpoint.empty()) endpoint = "tcp://127.0.0.1:0";
  try {
    hub_ = std::make_unique<WorkerHub>(*zmq_, endpoint, xc.curve_secret);
  } catch (const zmq::error_t& e) {
    if (!xc.worker_endpoint.empty()) throw;
    spdlog::warn("msg=\"worker endpoint taken: workers of the last daemon cannot reattach\" "
                 "endpoint={} error=\"{}\"", endpoint, e.what());
    hub_ = std::make_unique<WorkerHub>(*zmq_, "tcp://127.0.0.1:0", xc.curve_secret);
  }
  write_file_durably(kept, hub_->endpoint() + "\n");
  // The workers' copy of the daemon's public key (a shared filesystem reaches Slurm nodes).
  const std::filesystem::path key = store_.root() / "worker-curve.pub";
  if (!xc.curve_public.empty())
    write_file_durably(key, xc.curve_public + "\n");
  else
    std::filesystem::remove(key);
  hub_->set_known([this](const std::string& run) {
    std::lock_guard lock(states_mutex_);
    const auto it = states_.find(run);
    return it != states_.end() && !proto::is_terminal(it->second);
  });
  spdlog::info("msg=\"executor ready\" executor={} worker_endpoint={} curve={} runs={}",
               xc.kind, hub_->endpoint(), !xc.curve_secret.empty(), runs.size());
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
    keep_series_while(id, *active, [&] { run_one(id, *active); });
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
      // A state it noted after remove() dropped the run's (its events the bus drops itself:
      // EventBus::forget).
      std::lock_guard states(states_mutex_);
      states_.erase(id);
    }
  }
}

void RunEngine::keep_series_while(const std::string& id, Active& active,
                                  const std::function<void()>& drive) {
  // Taken up by a worker, the run's series is its worker's (live) until let go; the stored
  // one is forgotten first, so that the index never serves a series older than the run's.
  try {
    store_.clear_series(id);
  } catch (const StoreError& e) {
    spdlog::warn("msg=\"cannot clear the stored series\" run={} error=\"{}\"", id, e.what());
  }
  drive();
  std::shared_ptr<const LiveSeries> series;
  {
    std::lock_guard lock(active.mutex);
    if (active.abandon) return;  // removed
    series = active.series;
  }
  if (!series) return;  // never started (its files are those of before, read from them)
  try {
    store_.put_series(id, series->rows(0));
  } catch (const StoreError& e) {
    // Full or failing index: the pages fall back to timeseries.csv, which the run wrote.
    spdlog::warn("msg=\"cannot store the series\" run={} error=\"{}\"", id, e.what());
  }
}

// ---------------------------------------------------------------------------------------------
// The daemon itself as a driver's host (the threads executor).

class RunEngine::LocalHost : public RunHost {
 public:
  LocalHost(RunEngine& engine, std::string id)
      : engine_(engine), id_(std::move(id)), sink_(engine.store_, id_) {}
  std::optional<proto::Run> load() override { return engine_.store_.get(id_); }
  bool has_checkpoint() override {
    std::error_code ec;
    return std::filesystem::exists(engine_.store_.directory(id_) / "checkpoint.bin", ec);
  }
  session::RunSink& sink() override { return sink_; }
  std::optional<proto::Run> store_status(const proto::RunStatus& status, bool publish) override {
    auto stored = engine_.modify(id_, [&](proto::Run& r) { r.status = status; });
    if (stored && publish) engine_.publish_state(*stored);
    return stored;
  }
  void publish_state(const proto::Run& run) override { engine_.publish_state(run); }
  void publish(StreamEvent event) override { engine_.bus_.publish(std::move(event)); }
  void log(const proto::Run& run, const std::string& level, const std::string& message) override {
    engine_.publish_log(run, level, message, "worker");
  }
  bool stopping() const override { return engine_.stopping_; }
  void waiting_for_space(const proto::RunStatus& shown, const std::string& path,
                         const std::string& os_error) override {
    engine_.health_.report("run " + id_, path, os_error);
    engine_.set_unsaved_status(id_, shown);
    engine_.note_state(id_, shown.state);
  }
  void space_again() override {
    engine_.clear_unsaved_status(id_);
    engine_.health_.clear("run " + id_);
  }
  void notify_waiting(bool waiting) override {
    if (!waiting) return;
    { std::lock_guard lock(engine_.mutex_); }  // so that no waiter misses the notification
    engine_.released_.notify_all();
  }

 private:
  RunEngine& engine_;
  const std::string id_;
  StoreSink sink_;
};

DriverConfig RunEngine::driver_config() const {
  DriverConfig c;
  c.checkpoint_every_seconds = config_.checkpoint_every_seconds;
  c.status_every_seconds = config_.status_every_seconds;
  c.steps_per_slice = config_.steps_per_slice;
  c.slice_seconds = config_.slice_seconds;
  c.storage_retry_seconds = config_.storage_retry_seconds;
  return c;
}

void RunEngine::run_one(const std::string& id, Active& active) {
  if (launcher_) {
    bool reattach;
    {
      std::lock_guard lock(mutex_);
      reattach = reattach_.erase(id) > 0;
    }
    run_remote(id, active, reattach);
    return;
  }
  LocalHost host(*this, id);
  RunDriver driver(host, driver_config(), id, active);
  driver.drive();
  driver.release();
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
  const auto it = states_.find(id);
  // An end counts once, when a known run reaches it (not when start() reads a finished one).
  if (it != states_.end() && !proto::is_terminal(it->second) && proto::is_terminal(state))
    ++finished_[state];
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
  // Live while the run goes on; once it ended its stored file is complete (a worker process
  // may still be sending its last rows when the terminal status is stored).
  if (active && name == "timeseries.csv" && !proto::is_terminal(run->status.state)) {
    std::shared_ptr<const LiveSeries> series;
    {
      std::lock_guard lock(active->mutex);
      series = active->series;
    }
    if (series) return series->csv();  // live, ahead of the stored file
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
    const auto run = get(id);
    if (!run) not_found(id);
    if (const auto it = active_.find(id); it != active_.end())
      if (!proto::is_terminal(run->status.state)) active = it->second;  // see file()
  }
  std::shared_ptr<const LiveSeries> series;
  if (active) {
    std::lock_guard lock(active->mutex);
    series = active->series;
  }
  if (series) return series->rows(since_step);
  if (auto stored = store_.series(id, since_step)) return std::move(*stored);
  // The index holds no series of this run: a run of an older build, one a crash or a kill -9
  // cut off before its worker let it go, or an index rebuilt from the directories. Its file
  // is then the truth: read once and kept in the index, unless a worker stored its series
  // meanwhile (a worker that takes the run up serves its own, and stores it over this one
  // when it lets go).
  std::vector<proto::SeriesRow> rows =
      session::read_series(store_.read_file(id, "timeseries.csv").value_or(""),
                           std::numeric_limits<std::uint64_t>::max());
  try {
    store_.put_series(id, rows, /*replace=*/false);
  } catch (const StoreError& e) {  // served all the same; kept next time
    spdlog::warn("msg=\"cannot keep the series in the index\" run={} error=\"{}\"", id,
                 e.what());
  }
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
    m.finished = finished_;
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
