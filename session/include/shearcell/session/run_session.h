// A run session: one plane-shear run's execution and outputs, whoever drives it. It owns the
// ShearRun, the time series, the setpoints in force and their history, the checkpoints and
// resume, the outcome and the final files, and writes them through a RunSink. `shearcell
// simulate` drives one to its end in a directory; the daemon's worker drives one between its
// mailbox, status and events (server/run_engine.cc), writing to the run store. What a run
// writes is therefore the same text in both (proto/OUTPUTS.md).
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <mutex>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "shearcell/core/shear_run.h"
#include "shearcell/proto/columns.h"
#include "shearcell/proto/run.h"
#include "shearcell/proto/run_outputs.h"
#include "shearcell/proto/scene.h"
#include "shearcell/session/run_sink.h"

namespace shearcell::session {

/// A session cannot start: nothing to resume, or a control history that does not read.
class SessionError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct SessionOptions {
  /// Continue the run whose checkpoint.bin the sink holds (SessionError if none).
  bool resume = false;
  /// The run's first start (RFC 3339 UTC); empty: a resumed run's earlier summary says it,
  /// else now.
  std::string start_time;
  /// CPU time of the calling thread only (the daemon drives several runs in one process)
  /// instead of the whole process (`simulate`, whose thread team it then includes).
  bool thread_cpu_clock = false;
};

class RunSession {
 public:
  /// A fresh run of `scene`, or with options.resume the stored one: its time series kept up
  /// to the checkpoint's step (a resume from an older checkpoint drops the rows the lost part
  /// wrote), its control history read back, the scene's stop criteria taken. A fresh run
  /// records the scene's control as generation 1 at step 0. Throws SessionError,
  /// CheckpointError (a bad checkpoint), std::invalid_argument (a scene that cannot be built),
  /// SinkError.
  RunSession(proto::Scene scene, RunSink& sink, SessionOptions options = {});

  const proto::Scene& scene() const { return scene_; }
  ShearRun& run() { return *run_; }
  const ShearRun& run() const { return *run_; }
  bool resumed() const { return resumed_; }

  /// The setpoints in force, their generation, and every change so far (oldest first).
  const proto::Control& control() const { return control_; }
  std::uint64_t generation() const { return generation_; }
  const std::vector<proto::ControlChange>& control_history() const { return history_; }
  /// True when the simulation already runs with `c`. Re-applying an inertial number while
  /// shearing is not idempotent (V follows the current H), hence a comparison.
  bool runs_with(const proto::Control& c) const;
  /// Puts `c` in force now as generation `generation`: P first (an inertial number's V
  /// depends on it), then V or I_g, then g; with `restart`, the statistics restart (so that
  /// averages belong to one set of setpoints). Appends the change to the history (the sink's
  /// control log) and returns it.
  const proto::ControlChange& apply_control(const proto::Control& c, std::uint64_t generation,
                                            nlohmann::json source, bool restart = true);

  /// Writes the control records that a failed append left unwritten (SinkError again while
  /// the sink still refuses them). apply_control() throws after the change took effect; a
  /// driver calls this until it succeeds before it advances or checkpoints.
  void save_control();
  bool control_saved() const { return unsaved_control_.empty(); }

  /// Advances at most `steps` steps; each sample becomes a row of timeseries.csv, then goes to
  /// `on_sample`. Returns why the run is done (none: not yet). SimulationError propagates.
  StopReason advance(std::uint64_t steps,
                     const std::function<void(const RunSample&)>& on_sample = {});
  /// timeseries.csv so far, and its rows from `since_step` on (typed, as the column table
  /// proto/columns.h has them). Safe to call from another thread while advance() runs.
  std::string series() const;
  std::vector<proto::SeriesRow> series_rows(std::uint64_t since_step = 0) const;

  /// timeseries.csv, then checkpoint.bin: a resume finds a series at least as long as its
  /// checkpoint (and trims it). Throws SinkError.
  void checkpoint();
  /// This session's wall clock is past scene.run.max_wall_seconds (when that is set).
  bool over_wall_budget() const;
  /// Seconds since this session started (construction).
  double elapsed_seconds() const;

  /// How the run stands, for its summary: `status` and `stop_reason` as summary.json says
  /// them, this session's clocks and cost, start and end times, the control and its history.
  proto::RunOutcome outcome(std::string status, std::string stop_reason,
                            std::string error = {}) const;
  /// Writes the final files for outcome.status and returns summary.json's document; the
  /// summary goes last, so a run with its summary is complete.
  ///   completed, stopped, interrupted: checkpoint (series and checkpoint.bin), profiles.csv,
  ///     angular.csv, snapshot.vtk, summary.json;
  ///   cancelled: the series (the last checkpoint is kept as it was), the same others;
  ///   failed: the series (the last good checkpoint kept), the others, no snapshot of grains
  ///     that are not finite.
  /// Throws SinkError.
  nlohmann::json finish(const proto::RunOutcome& outcome);

 private:
  using Clock = std::chrono::steady_clock;
  void record(proto::ControlChange change);
  double cpu_seconds() const;

  proto::Scene scene_;
  RunSink& sink_;
  SessionOptions options_;
  std::unique_ptr<ShearRun> run_;
  bool resumed_ = false;
  proto::Control control_;
  std::uint64_t generation_ = 1;
  std::vector<proto::ControlChange> history_;
  std::vector<nlohmann::json> unsaved_control_;  // records the sink refused, oldest first
  mutable std::mutex series_mutex_;
  std::vector<proto::SeriesRow> series_;
  std::string start_time_;
  Clock::time_point started_;
  double cpu_start_ = 0;
  std::uint64_t first_step_ = 0;
};

/// The rows of a stored timeseries.csv up to `step` (a resume from an older checkpoint drops
/// the rows the lost part of the run wrote); a torn last line, and lines that are not rows of
/// the current table (series of an older format), are dropped.
std::vector<proto::SeriesRow> read_series(const std::string& text, std::uint64_t step);

}  // namespace shearcell::session
