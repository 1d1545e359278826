// The daemon's runs: a pool of worker threads that each drive one ShearRun at a time
// (core/shear_run.h), with the runs beyond the pool waiting as PENDING in submission order.
// Every operation of the REST and ZeroMQ APIs is a method here, so both transports behave
// the same. Control changes (P, V or I_g, g) go into a per-run mailbox and take effect at the
// worker's next slice boundary (between two time steps, EngineConfig::slice_seconds apart at
// most): the worker applies them, restarts the statistics, appends the change
// with its step to control.log and publishes a "control" event. Runs are durable through the
// RunStore: a worker checkpoints every `checkpoint_every_seconds` and at pause/shutdown;
// start() resumes the runs that were RUNNING from their last checkpoint.
//
// A full disk: a worker whose write fails for lack of space (StorageFullError) stops
// advancing, shows the run PAUSED with the condition StorageFull (path, OS error), retries the
// write every storage_retry_seconds and takes the run up again where it stopped once the
// write succeeds, so the trajectory and the outputs are those of an uninterrupted run. While
// the store cannot take the status either, get() and list() show the worker's status from
// memory. storage_problem() says what fails, for /readyz.
//
// Errors are proto::ProtoError with the shared codes (not_found, conflict,
// precondition_failed, payload_too_large, invalid_argument, unavailable).
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "event_bus.h"
#include "executor.h"
#include "run_driver.h"
#include "run_store.h"
#include "shearcell/core/observables.h"
#include "shearcell/proto/columns.h"
#include "shearcell/proto/run.h"
#include "storage_health.h"

namespace zmq {
class context_t;
}

namespace shearcell::server {

class WorkerHub;

struct EngineConfig {
  std::size_t workers = 1;               ///< simulation threads (default: the cores)
  int max_grains = 200000;               ///< larger scenes are refused (payload_too_large)
  std::size_t max_queued = 1000;         ///< PENDING runs beyond this are refused (unavailable)
  double checkpoint_every_seconds = 30;  ///< wall clock between checkpoints of a running run
  double status_every_seconds = 1;       ///< wall clock between status updates (store, stream)
  std::uint64_t steps_per_slice = 1024;  ///< most steps between looks at the mailbox and flags
  /// A slice is shortened to last about this long (wall clock), so that a large run still
  /// sees control changes, pause/cancel and snapshot requests promptly. 0: always
  /// steps_per_slice. Slicing never changes the trajectory.
  double slice_seconds = 0.25;
  /// How long pause(), cancel() and snapshot() wait for the worker of a running run to act.
  double wait_seconds = 5;
  /// How often a write that failed for lack of space is tried again (the run waits meanwhile).
  double storage_retry_seconds = 1;
  /// Where runs execute: threads of this process (the default), worker processes, or Slurm
  /// jobs (executor.h).
  ExecutorConfig executor;
};

struct EngineMetrics {
  std::map<proto::RunState, std::size_t> runs_by_state;
  std::size_t queue_length = 0;
  double steps_per_second = 0;  ///< sum over running runs
  struct Progress {
    std::string run;
    double strain = 0, target_strain = 0, steps_per_second = 0;
  };
  std::vector<Progress> running;  ///< at most `workers` entries: bounded label cardinality
  /// Runs that reached SUCCEEDED, FAILED or CANCELLED since this engine started.
  std::map<proto::RunState, std::uint64_t> finished;
};

class RunEngine {
 public:
  RunEngine(RunStore& store, EventBus& bus, EngineConfig config);
  ~RunEngine();  ///< shutdown()
  RunEngine(const RunEngine&) = delete;
  RunEngine& operator=(const RunEngine&) = delete;

  /// Recovers the store's runs and starts the workers: RUNNING runs (interrupted) become
  /// PENDING and are queued first, then the PENDING ones, each in creation order; a run
  /// resumes from its checkpoint.bin (a run without one starts again from scratch). Runs
  /// submitted before start() are picked up here. Idempotent; no restart after shutdown().
  void start();
  /// Stops accepting work, checkpoints every running run (it stays RUNNING in the store, so
  /// the next start() resumes it), joins the workers. Idempotent.
  void shutdown();

  /// Validates and stores a new run (PENDING) and queues it. With a request id already seen,
  /// returns that run and false. `scene` is a scene document (proto/scene.schema.json).
  /// Errors: invalid_argument (scene, naming the key; labels; request_id),
  /// payload_too_large (grains.count > max_grains), unavailable (after shutdown()).
  std::pair<proto::Run, bool> submit(const nlohmann::json& scene,
                                     const std::map<std::string, std::string>& labels,
                                     const std::string& request_id);
  std::optional<proto::Run> get(const std::string& id) const;
  ListPage list(const ListQuery& query) const;

  /// Merges `patch` into spec.control (proto::merge_control) and bumps the generation; with
  /// `if_match`, refuses (precondition_failed) unless it equals the current generation.
  /// `source` says which request asked for it ({"via": "rest", "request", "peer"} or
  /// {"via": "zmq", "request", "seq"}); the patch is added to it, and it is kept as
  /// spec.control_source and in the control history when the change takes effect.
  /// Terminal runs refuse (conflict). A patch that changes nothing keeps the generation.
  /// Publishes a state event; the step where it takes effect comes later as a control event
  /// (a PENDING or PAUSED run takes it when a worker starts it).
  proto::Run patch_control(const std::string& id, const nlohmann::json& patch,
                           std::optional<std::uint64_t> if_match,
                           nlohmann::json source = nlohmann::json::object());
  /// RUNNING/PENDING -> PAUSED (a running run is checkpointed at its next slice boundary; the
  /// call waits up to wait_seconds for that and returns the run as stored then). PAUSED: no
  /// change. Terminal: conflict.
  proto::Run pause(const std::string& id);
  /// PAUSED -> PENDING (queued; a worker resumes it from its checkpoint). PENDING, RUNNING: no
  /// change (a pause not yet acted on is withdrawn). Terminal: conflict.
  proto::Run resume(const std::string& id);
  /// PENDING/RUNNING/PAUSED -> CANCELLED (a running run at its next slice boundary, waited for
  /// as by pause; its checkpoint is kept, summary.json says "cancelled"). CANCELLED: no
  /// change; SUCCEEDED/FAILED: conflict.
  proto::Run cancel(const std::string& id);
  /// Deletes the run in any state, at once: it is gone from get() and list() when this
  /// returns, its directory deleted in the background (RunStore::remove). A worker holding it
  /// lets it go at its next slice boundary without writing anything more. Forgets its events.
  void remove(const std::string& id);

  /// A file of the run, as the offline runner writes it (proto/OUTPUTS.md): timeseries.csv
  /// (of a running run: live, from memory), profiles.csv, angular.csv, summary.json (written
  /// when the run ends), snapshot.vtk and snapshot.vtu (written when it ends; before that, the grains as they
  /// are now, as snapshot() takes them); empty while absent. Another name: invalid_argument;
  /// unknown run: not_found.
  std::optional<std::string> file(const std::string& id, const std::string& name);
  /// The rows of the run's time series from `since_step` on: live from its session while a
  /// worker holds it, else read back from its stored timeseries.csv with the column table.
  /// not_found for an unknown run.
  std::vector<proto::SeriesRow> series_rows(const std::string& id, std::uint64_t since_step);
  /// The names file() serves, in a fixed order.
  static std::vector<std::string> served_files();
  /// Those of served_files() that file() would return now (not_found for an unknown run).
  std::vector<std::string> available_files(const std::string& id) const;
  /// The run's latest grains: taken by its worker at the next slice boundary when running
  /// (waiting up to wait_seconds), else from its checkpoint. not_found when the run has none
  /// yet (PENDING, never started).
  Snapshot snapshot(const std::string& id);
  /// The control log: every accepted change with the step where it took effect.
  std::vector<nlohmann::json> control_log(const std::string& id) const;
  /// The run's log messages so far (log.jsonl: what log/v1 streamed, with the step and wall
  /// time of each), oldest first.
  std::vector<nlohmann::json> logs(const std::string& id) const;

  /// The latest time-averaged profiles (a profile/v1 body): the last one published while the
  /// run goes on, else derived from its checkpoint. Empty before any shear sample, without
  /// observables.profiles, or when the run has no checkpoint. not_found for an unknown run.
  std::optional<nlohmann::json> latest_profile(const std::string& id);

  EngineMetrics metrics() const;
  bool ready() const;  ///< started and not shutting down
  /// Empty while every write succeeds; else which write fails for lack of space and why (a
  /// run waiting for space, or an API request refused for it; the latter cleared once a
  /// probe write in the data root succeeds, tried at most every storage_retry_seconds).
  std::optional<std::string> storage_problem();
  /// Some write fails for lack of space now (no probe: what the writers last reported).
  bool storage_failing() const { return health_.any(); }

 private:
  using Active = HeldRun;  // per-run state shared with its driver (mailbox, flags, progress)
  class LocalHost;         // the engine as a driver's host (run_engine.cc)
  friend class LocalHost;
  class RemoteLink;        // a run held by a worker process (run_engine_remote.cc)
  friend class RemoteLink;
  void run_remote(const std::string& id, Active& active, bool reattach);
  /// The worker socket and the launcher of the process and slurm executors (start()).
  void start_executor(const std::vector<proto::Run>& runs);
  DriverConfig driver_config() const;
  void worker_loop();
  /// snapshot(), and with `file` (snapshot.vtk or snapshot.vtu) that file's text as well.
  Snapshot latest_grains(const std::string& id, const std::string& file);
  void run_one(const std::string& id, Active& active);
  /// Runs `drive` (a worker holding the run) between forgetting the run's stored series and
  /// storing the series its worker let go with (RunStore::put_series), unless it was removed.
  void keep_series_while(const std::string& id, Active& active, const std::function<void()>& drive);
  /// Read-modify-write of a stored run under doc_mutex_ (API and workers both change run.json:
  /// the API metadata and spec, the worker its status). Empty when the run is gone.
  std::optional<proto::Run> modify(const std::string& id,
                                   const std::function<void(proto::Run&)>& change);
  void publish_state(const proto::Run& run);
  void publish_log(const proto::Run& run, const std::string& level, const std::string& message,
                   const std::string& source);
  void note_state(const std::string& id, proto::RunState state);
  /// The worker's status of a run whose stored status is behind (a full disk), shown by get()
  /// and list() until the worker can store it.
  void set_unsaved_status(const std::string& id, const proto::RunStatus& status);
  void clear_unsaved_status(const std::string& id);
  void apply_unsaved_status(proto::Run& run) const;
  /// Runs a store write of an API request; StorageFullError becomes `unavailable` (503).
  template <class Write>
  decltype(auto) api_write(Write&& write);
  /// Waits (mutex_ held by `lock`) until no worker holds `id`, at most `timeout` (or forever).
  bool wait_released(std::unique_lock<std::mutex>& lock, const std::string& id,
                     std::optional<std::chrono::duration<double>> timeout);
  bool queued_locked(const std::string& id) const;
  void unqueue_locked(const std::string& id);
  /// Sets `flag` (pause or cancel) for the run's worker and waits until it lets go; the run
  /// as it then is, or empty when no worker holds it.
  std::optional<proto::Run> stop_worker(std::unique_lock<std::mutex>& lock, const std::string& id,
                                        bool Active::*flag);

  RunStore& store_;
  EventBus& bus_;
  const EngineConfig config_;
  // Lock order: mutex_, then doc_mutex_, then an Active's mutex; the bus and states_mutex_
  // are leaves. A worker never takes mutex_ while it holds another of them.
  mutable std::mutex mutex_;  // queue_, active_, started_
  std::mutex doc_mutex_;      // serialises read-modify-write of run.json
  mutable std::mutex states_mutex_;
  mutable std::mutex unsaved_mutex_;  // unsaved_status_; a leaf
  std::map<std::string, proto::RunStatus> unsaved_status_;
  StorageHealth health_;
  std::mutex probe_mutex_;
  std::chrono::steady_clock::time_point last_probe_{};
  std::condition_variable work_;      // queue_ grew, or stopping
  std::condition_variable released_;  // a worker let a run go
  std::deque<std::string> queue_;
  std::map<std::string, std::shared_ptr<Active>> active_;
  std::map<std::string, proto::RunState> states_;  // cache of every stored run's state
  std::map<proto::RunState, std::uint64_t> finished_;  // ends seen since start (states_mutex_)
  std::vector<std::thread> workers_;
  std::atomic<bool> stopping_{false};
  bool started_ = false;
  // The process and slurm executors (empty for threads).
  std::unique_ptr<zmq::context_t> zmq_;
  std::unique_ptr<WorkerHub> hub_;
  std::unique_ptr<Launcher> launcher_;
  std::set<std::string> reattach_;  // queued runs whose worker still runs (mutex_)
};

}  // namespace shearcell::server
