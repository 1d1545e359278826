#include "shearcell/session/run_session.h"

#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <ctime>
#include <sstream>

#include "shearcell/core/checkpoint.h"
#include "shearcell/proto/observables_output.h"
#include "shearcell/proto/snapshot_vtk.h"

namespace shearcell::session {

namespace {

/// The control block the simulation runs with (a checkpoint's setpoints).
proto::Control control_in_force(const Setpoints& s) {
  proto::Control c;
  c.pressure = s.pressure;
  c.gravity = s.gravity;
  c.inertial_number.reset();
  switch (s.drive) {
    case WallDrive::stress_ratio:
      c.stress_ratio = s.stress_ratio;
      break;
    case WallDrive::shear_stress:
      c.shear_stress = s.shear_stress;
      break;
    case WallDrive::inertial_number:
      c.inertial_number = s.inertial_number;
      break;
    case WallDrive::wall_velocity:
      c.wall_velocity = s.wall_velocity;
      break;
  }
  return c;
}

double thread_cpu_seconds() {
  timespec t{};
  ::clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

}  // namespace

namespace {

std::vector<std::string_view> split_fields(std::string_view line) {
  std::vector<std::string_view> fields;
  std::size_t start = 0;
  while (true) {
    const std::size_t comma = line.find(',', start);
    fields.push_back(line.substr(start, comma == std::string_view::npos ? comma : comma - start));
    if (comma == std::string_view::npos) return fields;
    start = comma + 1;
  }
}

/// For each column of the table, its field in lines under `header` (npos where the file has
/// none: a file written before the column existed, such as wall_velocity).
std::vector<std::size_t> fields_of_columns(std::string_view header) {
  std::vector<std::string_view> names = split_fields(header);
  for (auto& name : names) name = name.substr(0, name.find('['));
  std::vector<std::size_t> fields;
  for (const auto& c : proto::series_columns()) {
    const auto it = std::find(names.begin(), names.end(), std::string_view(c.name));
    fields.push_back(it == names.end() ? std::string_view::npos
                                       : static_cast<std::size_t>(it - names.begin()));
  }
  return fields;
}

}  // namespace

std::vector<proto::SeriesRow> read_series(const std::string& text, std::uint64_t step) {
  std::vector<proto::SeriesRow> rows;
  std::size_t pos = text.find('\n');  // after the header
  if (pos == std::string::npos) return rows;
  std::string_view header(text.data(), pos);
  if (!header.empty() && header.back() == '\r') header.remove_suffix(1);
  std::string current = proto::csv_header(proto::series_columns());
  current.pop_back();
  // An older file's lines are rewritten in this table's shape, its missing columns nan.
  const bool older = header != current;
  const std::vector<std::size_t> fields = older ? fields_of_columns(header) : std::vector<std::size_t>{};
  ++pos;
  std::string rewritten;
  while (pos < text.size()) {
    const std::size_t end = text.find('\n', pos);
    if (end == std::string::npos) break;  // a torn last line
    std::string_view line(text.data() + pos, end - pos);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    pos = end + 1;
    if (older) {
      const std::vector<std::string_view> given = split_fields(line);
      rewritten.clear();
      for (const std::size_t f : fields) {
        if (!rewritten.empty()) rewritten += ',';
        rewritten += f < given.size() ? std::string(given[f]) : std::string("nan");
      }
      line = rewritten;
    }
    const auto row = proto::parse_csv_line(proto::series_columns(), line);
    if (!row) continue;
    if (row->step > step) break;
    rows.push_back(*row);
  }
  return rows;
}

namespace {

/// "none", or "ramp from 0.55 to 0.1 at 0.0001 after a hold of 300" (for the refusal below).
std::string protocol_text(const StressProtocolDef& p) {
  if (p.kind == ProtocolKind::none) return "no S/P protocol";
  std::ostringstream out;
  out << (p.kind == ProtocolKind::ramp ? "a ramp" : "a step") << " of S/P from " << p.from
      << " to " << p.to;
  if (p.kind == ProtocolKind::ramp) out << " at " << p.rate;
  out << " after a hold of " << p.hold;
  return out.str();
}

}  // namespace

RunSession::RunSession(proto::Scene scene, RunSink& sink, SessionOptions options)
    : scene_(std::move(scene)), sink_(sink), options_(std::move(options)) {
  const ShearRunDef def = proto::shear_run_def(scene_);
  start_time_ = options_.start_time;
  if (options_.resume) {
    const auto bytes = sink_.read("checkpoint.bin");
    if (!bytes) throw SessionError("no checkpoint.bin to resume from");
    std::istringstream in(*bytes);
    run_ = ShearRun::load(def, in);
    run_->set_targets(scene_.run.shear_strain, scene_.run.steady_strain, scene_.run.target_error,
                      scene_.run.max_time);
    resumed_ = true;
    const Simulation& sim = run_->simulation();
    if (const auto stored = sink_.read("timeseries.csv"))
      series_ = read_series(*stored, sim.step_index());
    try {
      for (const nlohmann::json& record : sink_.control_records())
        history_.push_back(proto::control_change_from_json(record));
    } catch (const proto::ProtoError& e) {
      throw SessionError(std::string("control history: ") + e.what());
    }
    // The checkpoint keeps the run's S/P protocol: the scene's, or one that a live control
    // change started (recorded in the history). A scene that now names another run.protocol
    // would be ignored without a word, so it is refused.
    const bool live_protocol = std::any_of(history_.begin(), history_.end(), [](const auto& c) {
      return c.control.protocol.has_value();
    });
    if (!live_protocol && !(run_->protocol() == def.protocol))
      throw SessionError(
          "run.protocol: the run was started with " + protocol_text(run_->protocol()) +
          " and a resumed run keeps it, but the scene now asks for " +
          protocol_text(def.protocol) +
          "; start another protocol on a running run with the daemon's live control "
          "(shearcell set --protocol, PATCH control.protocol), or run the scene anew");
    if (start_time_.empty()) {
      if (const auto summary = sink_.read("summary.json")) {
        const auto doc = nlohmann::json::parse(*summary, nullptr, false);
        if (doc.is_object() && doc.contains("provenance"))
          start_time_ = doc["provenance"].value("start_time", std::string());
      }
    }
  } else {
    run_ = std::make_unique<ShearRun>(def);
  }
  if (start_time_.empty()) start_time_ = proto::utc_now_rfc3339();
  started_ = Clock::now();
  cpu_start_ = cpu_seconds();
  first_step_ = run_->simulation().step_index();

  const Simulation& sim = run_->simulation();
  // Changes recorded after the checkpoint was written (and lost with the rest of that
  // part of the run) are dropped: the history says what the trajectory went through.
  while (!history_.empty() && history_.back().step > sim.step_index()) history_.pop_back();
  if (!history_.empty() && runs_with(history_.back().control)) {
    control_ = history_.back().control;
    generation_ = history_.back().generation;
  } else if (resumed_) {
    proto::ControlChange c;
    c.generation = history_.empty() ? 1 : history_.back().generation;
    c.step = sim.step_index();
    c.time = sim.time();
    c.strain = sim.shear_strain();
    c.control = control_in_force(sim.setpoints());
    c.source = {{"via", "checkpoint"}};
    record(std::move(c));
  } else {
    proto::ControlChange c;
    c.control = proto::control_of(scene_);
    c.source = {{"via", "scene"}};
    record(std::move(c));
  }
}

bool RunSession::runs_with(const proto::Control& c) const {
  const Setpoints& s = run_->simulation().setpoints();
  if (s.pressure != c.pressure || s.gravity != c.gravity) return false;
  if (s.drive != drive_of(c)) return false;
  switch (s.drive) {
    case WallDrive::stress_ratio:
      // Under the run's S/P protocol the setpoint moves on with time: the control document
      // (the protocol's starting S/P) is still the one in force.
      return s.stress_ratio == *c.stress_ratio || run_->protocol_active();
    case WallDrive::shear_stress:
      return s.shear_stress == *c.shear_stress;
    case WallDrive::wall_velocity:
      return s.wall_velocity == *c.wall_velocity;
    case WallDrive::inertial_number:
      return c.inertial_number && s.inertial_number == *c.inertial_number;
  }
  return false;
}

const proto::ControlChange& RunSession::apply_control(const proto::Control& c,
                                                      std::uint64_t generation,
                                                      nlohmann::json source, bool restart) {
  Simulation& sim = run_->simulation();
  // A live change ends the run's S/P protocol (its document is in force from now on), unless
  // it holds one: a new control.protocol starts at this step, the one in force (a patch that
  // left it as it was) goes on on its clock.
  if (!history_.empty()) {
    const bool going_on = c.protocol && control_.protocol == c.protocol && run_->protocol_active();
    if (c.protocol && !going_on) {
      run_->start_protocol(*c.protocol);
    } else if (!c.protocol) {
      run_->end_protocol();
    }
  }
  sim.set_pressure(c.pressure);  // first: an inertial number's V and S = (S/P) P depend on P
  switch (drive_of(c)) {
    case WallDrive::stress_ratio:
      sim.set_stress_ratio(*c.stress_ratio);
      break;
    case WallDrive::shear_stress:
      sim.set_shear_stress(*c.shear_stress);
      break;
    case WallDrive::wall_velocity:
      sim.set_wall_velocity(*c.wall_velocity);
      break;
    case WallDrive::inertial_number:
      if (c.inertial_number) sim.set_inertial_number(*c.inertial_number);
      break;
  }
  sim.set_gravity(c.gravity);
  if (restart) run_->restart_statistics("control change, generation " + std::to_string(generation));
  proto::ControlChange change;
  change.generation = generation;
  change.step = sim.step_index();
  change.time = sim.time();
  change.strain = sim.shear_strain();
  change.control = c;
  change.source = std::move(source);
  record(std::move(change));
  return history_.back();
}

void RunSession::record(proto::ControlChange change) {
  change.wall_time = proto::utc_now_rfc3339();
  // A fresh run starts a new history (a directory may hold an earlier run's log).
  if (history_.empty() && !resumed_) {
    sink_.clear_control();
  }
  // In force and in the history first: the change took effect whether or not its record
  // could be written (save_control() writes it once the sink takes it).
  unsaved_control_.push_back(proto::control_change_to_json(change));
  control_ = change.control;
  generation_ = change.generation;
  history_.push_back(std::move(change));
  save_control();
}

void RunSession::save_control() {
  while (!unsaved_control_.empty()) {
    sink_.append_control(unsaved_control_.front());
    unsaved_control_.erase(unsaved_control_.begin());
  }
}

StopReason RunSession::advance(std::uint64_t steps,
                               const std::function<void(const RunSample&)>& on_sample) {
  return run_->advance(steps, [&](const RunSample& s) {
    {
      std::lock_guard lock(series_mutex_);
      series_.push_back(proto::series_row(s));
    }
    if (on_sample) on_sample(s);
  });
}

std::string RunSession::series() const {
  std::lock_guard lock(series_mutex_);
  return proto::csv_text(proto::series_columns(), series_);
}

std::vector<proto::SeriesRow> RunSession::series_rows(std::uint64_t since_step) const {
  std::lock_guard lock(series_mutex_);
  const auto first = std::find_if(series_.begin(), series_.end(),
                                  [&](const proto::SeriesRow& r) { return r.step >= since_step; });
  return {first, series_.end()};
}

void RunSession::checkpoint() {
  sink_.write("timeseries.csv", series());  // first: see trim_series
  std::ostringstream bytes;
  run_->save(bytes);
  sink_.write("checkpoint.bin", bytes.str());
}

double RunSession::elapsed_seconds() const {
  return std::chrono::duration<double>(Clock::now() - started_).count();
}

bool RunSession::over_wall_budget() const {
  return scene_.run.max_wall_seconds > 0 && elapsed_seconds() > scene_.run.max_wall_seconds;
}

double RunSession::cpu_seconds() const {
  return options_.thread_cpu_clock ? thread_cpu_seconds()
                                   : static_cast<double>(std::clock()) / CLOCKS_PER_SEC;
}

proto::RunOutcome RunSession::outcome(std::string status, std::string stop_reason,
                                      std::string error) const {
  proto::RunOutcome o;
  o.status = std::move(status);
  o.stop_reason = std::move(stop_reason);
  o.error = std::move(error);
  o.wall_seconds = elapsed_seconds();
  o.cpu_seconds = cpu_seconds() - cpu_start_;
  const Simulation& sim = run_->simulation();
  const double steps = static_cast<double>(sim.step_index() - first_step_);
  const double grains = static_cast<double>(sim.grains().flowing);
  o.particle_steps_per_second = o.wall_seconds > 0 ? steps * grains / o.wall_seconds : 0.0;
  o.start_time = start_time_;
  o.end_time = proto::utc_now_rfc3339();
  o.control = control_;
  o.control_history = history_;
  return o;
}

nlohmann::json RunSession::finish(const proto::RunOutcome& outcome) {
  const bool resumable = outcome.status == "completed" || outcome.status == "stopped" ||
                         outcome.status == "interrupted";
  if (resumable)
    checkpoint();
  else
    sink_.write("timeseries.csv", series());
  const Observables observed = run_->observables();
  if (observed.has_bulk) sink_.write("profiles.csv", proto::profiles_csv(observed));
  if (observed.has_network) sink_.write("angular.csv", proto::angular_csv(observed));
  // A run stopped by the blow-up guard may hold non-finite grains: no snapshot of those.
  if (run_->simulation().state_is_finite()) {
    sink_.write("snapshot.vtk", proto::vtk_snapshot(run_->simulation()));
    sink_.write("snapshot.vtu", proto::vtu_snapshot(run_->simulation()));
  }
  const nlohmann::json summary = proto::summary_json(scene_, *run_, outcome);
  sink_.write("summary.json", summary.dump(2) + "\n");
  return summary;
}

}  // namespace shearcell::session
