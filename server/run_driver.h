// The driver of one held run: its session advanced slice by slice between looks at the
// requests of the API (a mailbox of setpoints, pause, cancel, delete, snapshots), its status
// and its events. The same driver runs in the daemon (the threads executor) and in a worker
// process (process and slurm executors, worker_main.cc); what differs is its RunHost: the
// daemon's store and event bus directly, or the worker socket to them (worker_link.h).
#pragma once

#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "event_bus.h"
#include "shearcell/proto/columns.h"
#include "shearcell/proto/run.h"
#include "shearcell/session/run_sink.h"

namespace shearcell::server {

/// The latest grain columns of a run, as the snapshot stream and GET /snapshot send them.
struct Snapshot {
  std::uint64_t step = 0, generation = 0;    ///< generation: of the setpoints in use
  double time = 0, length = 0, height = 0;   ///< length: the cell's L; height: H (d)
  std::vector<std::string> names;            ///< x, y, vx, vy, omega, r
  std::vector<std::vector<double>> columns;  ///< one per name, flowing grains then walls
  std::vector<int> kind;                     ///< 0 flowing, 1 fixed wall, 2 moving wall
  /// The text of snapshot.vtk or snapshot.vtu of these grains, with contacts: only the one
  /// file() asks for
  std::string file_text;
  /// Rows [0, flowing) are the flowing grains (snapshot/v1 sends only those).
  std::size_t flowing = 0;
};

}  // namespace shearcell::server
namespace shearcell {
class Simulation;
struct Observables;
}  // namespace shearcell
namespace shearcell::server {

/// The grains of `sim` as a Snapshot, and with `file` (snapshot.vtk or .vtu) that file's text.
Snapshot snapshot_of(const Simulation& sim, std::uint64_t generation, const std::string& file = {});
/// The profile/v1 body of time-averaged observables (proto/messages/profile.schema.json):
/// the columns of profiles.csv as arrays, null where not finite.
nlohmann::json profile_json(const Observables& observables, bool steady);
/// The condition a full disk sets on a run's status.
inline constexpr const char* kStorageFullCondition = "StorageFull";

/// Snapshot as JSON and back (the worker socket carries it; doubles round-trip exactly).
nlohmann::json snapshot_to_json(const Snapshot& s);
Snapshot snapshot_from_json(const nlohmann::json& j);

/// One snapshot() waiting for the driver.
struct SnapshotRequest {
  std::mutex mutex;
  std::condition_variable done_cv;
  bool done = false;
  std::string file;  ///< also wants Snapshot::file_text of this file (snapshot.vtk or .vtu)
  std::optional<Snapshot> result;  ///< empty: the driver let go first (use the checkpoint)

  void fulfil(std::optional<Snapshot> s) {
    {
      std::lock_guard lock(mutex);
      result = std::move(s);
      done = true;
    }
    done_cv.notify_all();
  }
};

/// A held run's time series, live (ahead of its stored timeseries.csv). Thread-safe.
class LiveSeries {
 public:
  virtual ~LiveSeries() = default;
  virtual std::string csv() const = 0;  ///< timeseries.csv as it would be written now
  virtual std::vector<proto::SeriesRow> rows(std::uint64_t since_step) const = 0;
};

/// What the API and a run's driver share while the run is held: requests one way, progress
/// the other. Guarded by `mutex`.
struct HeldRun {
  std::mutex mutex;
  // Requests of the API.
  struct Mail {
    proto::Control control;
    std::uint64_t generation = 0;
    nlohmann::json source;  ///< the request that asked for it (proto::ControlChange::source)
  };
  std::optional<Mail> mailbox;  ///< latest only
  bool pause = false, cancel = false;
  bool abandon = false;  ///< remove(): let go at once, writing nothing more
  std::vector<std::shared_ptr<SnapshotRequest>> snapshots;
  // The driver's side.
  bool leaving = false;   ///< decided to let go (pause, cancel, shutdown, end): flags are moot
  bool released = false;  ///< let go: no more requests are served
  bool waiting_for_space = false;  ///< in RunDriver's wait for space
  double strain = 0, target_strain = 0, steps_per_second = 0;
  std::shared_ptr<const LiveSeries> series;
  std::optional<nlohmann::json> profile;  ///< the last profile/v1 body published
};

/// The timing of a driver (EngineConfig's fields of the same names).
struct DriverConfig {
  double checkpoint_every_seconds = 30;
  double status_every_seconds = 1;
  std::uint64_t steps_per_slice = 1024;
  double slice_seconds = 0.25;
  double storage_retry_seconds = 1;
};
nlohmann::json driver_config_to_json(const DriverConfig& c);
DriverConfig driver_config_from_json(const nlohmann::json& j);

/// Where a driver's run lives: the run document and its files, the status and events.
class RunHost {
 public:
  virtual ~RunHost() = default;
  /// The run as stored; empty when it is gone.
  virtual std::optional<proto::Run> load() = 0;
  virtual bool has_checkpoint() = 0;
  virtual session::RunSink& sink() = 0;
  /// Stores `status` as the run's and, with `publish`, sends its state event. The run as
  /// stored; empty when it is gone. Throws StorageFullError (or SinkFullError) for lack of
  /// space, StoreError.
  virtual std::optional<proto::Run> store_status(const proto::RunStatus& status,
                                                 bool publish) = 0;
  /// The state event of `run` as it is shown without being stored (a full disk).
  virtual void publish_state(const proto::Run& run) = 0;
  virtual void publish(StreamEvent event) = 0;
  /// A log message of the run (log/v1, kept in log.jsonl).
  virtual void log(const proto::Run& run, const std::string& level,
                   const std::string& message) = 0;
  /// The host stops (daemon shutdown, or a worker process told to stop): let go, resumable.
  virtual bool stopping() const = 0;
  /// A write failed for lack of space: `shown` is the status to show meanwhile.
  virtual void waiting_for_space(const proto::RunStatus& shown, const std::string& path,
                                 const std::string& os_error) = 0;
  /// The wait for space ended (however).
  virtual void space_again() = 0;
  /// HeldRun::waiting_for_space changed (pause() and cancel() wait on it).
  virtual void notify_waiting(bool waiting) = 0;
};

/// Drives the held run `id` from its start (or resume) to the moment it is let go.
class RunDriver {
 public:
  RunDriver(RunHost& host, DriverConfig config, std::string id, HeldRun& held);
  ~RunDriver();
  RunDriver(const RunDriver&) = delete;
  RunDriver& operator=(const RunDriver&) = delete;
  void drive();
  /// Lets the run go: no request is served after this; waiting snapshots get the state now.
  void release();

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace shearcell::server
