// The run engine on tiny scenes (100 grains, L = 10 d: well under a second each): a run from
// submit to SUCCEEDED with its files, idempotent submits, the queue order with more runs than
// workers, live control changes (and their refusals), pause/resume, cancel, remove, a shutdown
// resumed by a new engine bit for bit, failures and refused scenes.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <limits>
#include <sstream>
#include <thread>

#include "event_bus.h"
#include "run_engine.h"
#include "run_store.h"
#include "shearcell/core/shear_run.h"
#include "shearcell/proto/run_outputs.h"
#include "shearcell/proto/scene.h"
#include "shearcell/session/run_session.h"

namespace shearcell::server {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using proto::ErrorCode;
using proto::RunState;

json tiny_scene(double shear_strain = 0.5) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", shear_strain}, {"sample_every_strain", 0.05}}}};
}

/// Timeouts are multiplied by $SHEARCELL_TEST_WAIT_SCALE (sanitizer builds run 20x slower).
double wait_scale() {
  const char* s = std::getenv("SHEARCELL_TEST_WAIT_SCALE");
  return s && std::atof(s) > 0 ? std::atof(s) : 1.0;
}

EngineConfig test_config(std::size_t workers = 1) {
  EngineConfig c;
  c.workers = workers;
  c.status_every_seconds = 0.1;
  c.steps_per_slice = 256;
  c.wait_seconds = 5 * wait_scale();
  return c;
}

/// Polls until `done` holds (true) or `seconds` pass (false).
bool eventually(const std::function<bool()>& done, double seconds = 20) {
  const auto until =
      std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds * wait_scale());
  while (std::chrono::steady_clock::now() < until) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return done();
}

ErrorCode code_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const proto::ProtoError& e) {
    return e.code();
  }
  ADD_FAILURE() << "no ProtoError thrown";
  return ErrorCode::internal;
}

std::string message_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const proto::ProtoError& e) {
    return e.what();
  }
  return {};
}

/// The queue's events up to the first for which `last` holds (a worker publishes a state
/// event just after storing it), then whatever follows within 100 ms.
std::vector<std::shared_ptr<const PublishedEvent>> drain_until(
    EventQueue& q, const std::function<bool(const PublishedEvent&)>& last) {
  std::vector<std::shared_ptr<const PublishedEvent>> out;
  bool seen = false;
  const auto first_wait = std::chrono::milliseconds(static_cast<long>(20000 * wait_scale()));
  while (auto e = q.pop(seen ? std::chrono::milliseconds(100) : first_wait)) {
    out.push_back(*e);
    seen = seen || last(**e);
  }
  EXPECT_TRUE(seen) << "the awaited event never came";
  return out;
}

std::function<bool(const PublishedEvent&)> state_event(const std::string& run,
                                                       const std::string& state) {
  return [=](const PublishedEvent& e) {
    return e.event.kind == EventKind::state && e.event.run == run &&
           e.event.body["status"]["state"] == state;
  };
}

std::uint64_t final_hash(RunStore& store, const std::string& id, const json& scene) {
  const auto bytes = store.read_file(id, "checkpoint.bin");
  if (!bytes) return 0;
  std::istringstream in(*bytes);
  const auto run = ShearRun::load(proto::shear_run_def(proto::parse_scene(scene)), in);
  return run->simulation().state_hash();
}

class RunEngineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::temp_directory_path() /
            ("shearcell_engine_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(root_);
    store_ = std::make_unique<RunStore>(root_);
  }
  void TearDown() override {
    store_.reset();
    fs::remove_all(root_);
  }

  RunState state_of(RunEngine& engine, const std::string& id) {
    const auto run = engine.get(id);
    return run ? run->status.state : RunState::pending;
  }
  bool reaches(RunEngine& engine, const std::string& id, RunState state, double seconds = 20) {
    return eventually([&] { return state_of(engine, id) == state; }, seconds);
  }

  fs::path root_;
  std::unique_ptr<RunStore> store_;
};

TEST_F(RunEngineTest, SubmitRunsToSucceededWithItsFilesAndEvents) {
  EventBus bus;
  const auto events = bus.subscribe(100000);
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  EXPECT_TRUE(engine.ready());

  const auto [run, created] = engine.submit(tiny_scene(), {{"project", "test"}}, "");
  ASSERT_TRUE(created);
  EXPECT_EQ(run.status.state, RunState::pending);
  EXPECT_EQ(run.metadata.generation, 1u);
  EXPECT_EQ(run.spec.control, proto::control_of(proto::parse_scene(tiny_scene())));
  ASSERT_EQ(run.status.conditions.size(), 1u);
  EXPECT_EQ(run.status.conditions[0].type, "SteadyState");
  EXPECT_EQ(run.status.conditions[0].status, "Unknown");
  const std::string id = run.metadata.id;

  ASSERT_TRUE(reaches(engine, id, RunState::succeeded));
  const proto::Run done = *engine.get(id);
  EXPECT_EQ(done.status.phase, "shear");
  EXPECT_GE(done.status.strain, 0.5);
  EXPECT_GT(done.status.step, 0u);
  EXPECT_EQ(done.status.observed_generation, 1u);
  EXPECT_FALSE(done.status.start_time.empty());
  EXPECT_FALSE(done.status.end_time.empty());
  ASSERT_TRUE(done.status.observables.is_object());
  EXPECT_EQ(done.status.observables["format"], "shearcell/observables/v1");
  EXPECT_TRUE(done.status.observables["wall"].is_object());
  EXPECT_TRUE(done.status.observables["bulk"].is_object());

  const auto summary_text = engine.file(id, "summary.json");
  ASSERT_TRUE(summary_text);
  const json summary = json::parse(*summary_text);
  EXPECT_EQ(summary["status"], "completed");
  EXPECT_EQ(summary["stop_reason"], "shear_strain");
  EXPECT_EQ(summary["steps"], done.status.step);
  const auto series = engine.file(id, "timeseries.csv");
  ASSERT_TRUE(series);
  EXPECT_EQ(series->rfind(proto::csv_header(proto::series_columns()), 0), 0u);
  EXPECT_NE(series->find(",shear,"), std::string::npos);
  EXPECT_TRUE(engine.file(id, "profiles.csv"));
  EXPECT_TRUE(engine.file(id, "angular.csv"));
  const auto vtk = engine.file(id, "snapshot.vtk");
  ASSERT_TRUE(vtk);
  EXPECT_EQ(*vtk, store_->read_file(id, "snapshot.vtk")) << "written at the end, served as is";
  EXPECT_EQ(engine.available_files(id), RunEngine::served_files());
  EXPECT_TRUE(store_->read_file(id, "checkpoint.bin"));
  EXPECT_EQ(code_of([&] { engine.file(id, "run.json"); }), ErrorCode::invalid_argument);
  EXPECT_EQ(code_of([&] { engine.file("r-000000000000", "summary.json"); }), ErrorCode::not_found);

  const auto log = engine.control_log(id);
  ASSERT_EQ(log.size(), 1u) << "the first setpoints, at step 0";
  EXPECT_EQ(log[0]["generation"], 1);
  EXPECT_EQ(log[0]["step"], 0);
  // The log messages are kept, in order, the last one the end of the run.
  const auto messages = engine.logs(id);
  ASSERT_GE(messages.size(), 2u);
  EXPECT_NE(messages.back()["message"].get<std::string>().find("finished"), std::string::npos);
  EXPECT_EQ(messages.back()["step"], done.status.step);
  EXPECT_EQ(code_of([&] { engine.logs("r-000000000000"); }), ErrorCode::not_found);

  // The stream: PENDING, RUNNING ... SUCCEEDED on the state topic, obs samples, a profile.
  std::vector<std::string> states;
  std::size_t obs = 0, profiles = 0, logs = 0;
  std::uint64_t last_state_seq = 0;
  for (const auto& e : drain_until(*events, state_event(id, "SUCCEEDED"))) {
    EXPECT_EQ(e->event.run, id);
    if (e->topic == "r/" + id + "/state/") {
      EXPECT_EQ(e->seq, last_state_seq + 1);
      last_state_seq = e->seq;
    }
    switch (e->event.kind) {
      case EventKind::state: {
        const std::string s = e->event.body["status"]["state"];
        if (states.empty() || states.back() != s) states.push_back(s);
        EXPECT_TRUE(e->event.body["control"].is_object());
        proto::status_from_json(e->event.body["status"]);  // a valid status object
        break;
      }
      case EventKind::obs:
        ++obs;
        for (const char* key : {"strain", "height", "kinetic_energy", "solid_fraction", "friction",
                                "coordination", "wall_pressure", "wall_shear_stress", "steady"})
          EXPECT_TRUE(e->event.body.contains(key)) << key;
        break;
      case EventKind::profile:
        ++profiles;
        EXPECT_EQ(e->event.body["y"].size(), e->event.body["friction"].size());
        EXPECT_GT(e->event.body["y"].size(), 0u);
        break;
      case EventKind::log:
        ++logs;
        break;
      default:
        break;
    }
  }
  EXPECT_EQ(states, (std::vector<std::string>{"PENDING", "RUNNING", "SUCCEEDED"}));
  EXPECT_GE(obs, 9u) << "one per shear sample of 0.05 over a strain of 0.5";
  EXPECT_GE(profiles, 1u);
  EXPECT_GE(logs, 2u);

  const EngineMetrics m = engine.metrics();
  EXPECT_EQ(m.runs_by_state.at(RunState::succeeded), 1u);
  EXPECT_EQ(m.runs_by_state.at(RunState::running), 0u);
  EXPECT_EQ(m.queue_length, 0u);
  EXPECT_TRUE(m.running.empty());

  const auto profile = engine.latest_profile(id);
  ASSERT_TRUE(profile);
  EXPECT_EQ((*profile)["samples"], summary["observables"]["samples"]);
}

// A run at rest is served from the typed samples its worker left in the index, never by
// parsing its own timeseries.csv: the pages stay right with the file replaced by garbage. A run
// the index holds no series of (an older build's, one a crash cut off) is read from its file
// once and then kept.
TEST_F(RunEngineTest, ARunAtRestIsServedFromTheIndexNotFromItsCsv) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  const std::string id = engine.submit(tiny_scene(), {}, "").first.metadata.id;
  ASSERT_TRUE(reaches(engine, id, RunState::succeeded));
  ASSERT_TRUE(eventually([&] { return store_->series(id).has_value(); }))
      << "the worker's series is stored when it lets the run go";
  const std::string csv = *store_->read_file(id, "timeseries.csv");
  const auto from_file = session::read_series(csv, std::numeric_limits<std::uint64_t>::max());
  const auto served = engine.series_rows(id, 0);
  ASSERT_EQ(served.size(), from_file.size());
  ASSERT_GT(served.size(), 10u);
  for (std::size_t i = 0; i < served.size(); ++i) {
    EXPECT_EQ(served[i].step, from_file[i].step);
    EXPECT_EQ(served[i].verdict, from_file[i].verdict);
    EXPECT_NEAR(served[i].height, from_file[i].height, 1e-9 * served[i].height);  // %.10g
  }
  const std::uint64_t middle = served[served.size() / 2].step;
  EXPECT_EQ(engine.series_rows(id, middle).front().step, middle);

  store_->write_file(id, "timeseries.csv", "not,a,series\n1,2\n");
  const auto after = engine.series_rows(id, 0);
  ASSERT_EQ(after.size(), served.size()) << "served from the index, not from the file";
  EXPECT_EQ(after.back().height, served.back().height);

  store_->clear_series(id);
  store_->write_file(id, "timeseries.csv", csv);
  const auto recovered = engine.series_rows(id, 0);
  ASSERT_EQ(recovered.size(), served.size()) << "no series in the index: read from the file";
  EXPECT_EQ(recovered.back().step, served.back().step);
  ASSERT_TRUE(store_->series(id)) << "and kept in the index";
  EXPECT_EQ(store_->series(id)->size(), served.size());
}

TEST_F(RunEngineTest, SubmitIsIdempotentUnderARequestId) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config());  // not started: runs stay PENDING
  const auto [first, created] = engine.submit(tiny_scene(), {}, "sweep-1");
  ASSERT_TRUE(created);
  const auto [again, created_again] = engine.submit(tiny_scene(), {}, "sweep-1");
  EXPECT_FALSE(created_again);
  EXPECT_EQ(again.metadata.id, first.metadata.id);
  const auto [other, created_other] = engine.submit(tiny_scene(), {}, "sweep-2");
  EXPECT_TRUE(created_other);
  EXPECT_NE(other.metadata.id, first.metadata.id);
  EXPECT_EQ(engine.list({}).runs.size(), 2u);
  EXPECT_EQ(code_of([&] { engine.submit(tiny_scene(), {}, "bad id!"); }),
            ErrorCode::invalid_argument);
  EXPECT_EQ(code_of([&] {
              engine.submit(tiny_scene(), {{"Bad Key", "v"}}, "");
            }),
            ErrorCode::invalid_argument);

  // Submitted before start(): start() picks them up in creation order.
  engine.start();
  ASSERT_TRUE(reaches(engine, other.metadata.id, RunState::succeeded));
  EXPECT_EQ(state_of(engine, first.metadata.id), RunState::succeeded);
  EXPECT_LE(engine.get(first.metadata.id)->status.end_time,
            engine.get(other.metadata.id)->status.start_time);
}

TEST_F(RunEngineTest, MoreRunsThanWorkersWaitPendingAndFinishInOrder) {
  EventBus bus;
  const auto events = bus.subscribe(100000, {EventKind::state});
  RunEngine engine(*store_, bus, test_config(1));
  engine.start();
  std::vector<std::string> ids;
  ids.push_back(engine.submit(tiny_scene(1.0), {}, "").first.metadata.id);
  for (int k = 0; k < 2; ++k) ids.push_back(engine.submit(tiny_scene(), {}, "").first.metadata.id);
  EXPECT_EQ(state_of(engine, ids[2]), RunState::pending);
  ASSERT_TRUE(eventually([&] { return state_of(engine, ids[0]) == RunState::running; }));
  EXPECT_EQ(state_of(engine, ids[1]), RunState::pending) << "one worker: the second waits";
  EXPECT_EQ(state_of(engine, ids[2]), RunState::pending);
  const EngineMetrics m = engine.metrics();
  EXPECT_GE(m.queue_length, 1u);

  ASSERT_TRUE(reaches(engine, ids[2], RunState::succeeded, 30));
  // Transitions in order: each run starts after the one before it has finished.
  std::vector<std::pair<std::string, std::string>> transitions;
  for (const auto& e : drain_until(*events, state_event(ids[2], "SUCCEEDED"))) {
    const std::string s = e->event.body["status"]["state"];
    if (s == "PENDING") continue;
    const std::pair<std::string, std::string> t{e->event.run, s};
    if (transitions.empty() || transitions.back() != t) transitions.push_back(t);
  }
  const std::vector<std::pair<std::string, std::string>> expected = {
      {ids[0], "RUNNING"},   {ids[0], "SUCCEEDED"}, {ids[1], "RUNNING"},
      {ids[1], "SUCCEEDED"}, {ids[2], "RUNNING"},   {ids[2], "SUCCEEDED"}};
  EXPECT_EQ(transitions, expected);
}

TEST_F(RunEngineTest, TwoWorkersDriveTwoRunsAtOnce) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config(2));
  engine.start();
  std::vector<std::string> ids;
  for (int k = 0; k < 3; ++k) ids.push_back(engine.submit(tiny_scene(), {}, "").first.metadata.id);
  std::size_t most_running = 0;
  bool patched = false;
  ASSERT_TRUE(eventually([&] {
    const EngineMetrics m = engine.metrics();
    most_running = std::max(most_running, m.running.size());
    EXPECT_LE(m.running.size(), 2u) << "never more than the workers";
    if (!patched && state_of(engine, ids[1]) == RunState::running) {
      engine.patch_control(ids[1], {{"gravity", 0.01}}, std::nullopt);
      patched = true;
    }
    return state_of(engine, ids[2]) == RunState::succeeded &&
           state_of(engine, ids[1]) == RunState::succeeded &&
           state_of(engine, ids[0]) == RunState::succeeded;
  }));
  EXPECT_EQ(most_running, 2u);
  ASSERT_TRUE(patched);
  const proto::Run second = *engine.get(ids[1]);
  EXPECT_EQ(second.metadata.generation, 2u);
  EXPECT_EQ(second.status.observed_generation, 2u);
  EXPECT_EQ(engine.control_log(ids[1]).size(), 2u);
  EXPECT_EQ(engine.get(ids[0])->metadata.generation, 1u);
  // The metrics' state index is updated just after the store (RunEngine::modify): on a loaded
  // machine a reader may see the stored SUCCEEDED a moment before the count.
  EXPECT_TRUE(eventually(
      [&] { return engine.metrics().runs_by_state.at(RunState::succeeded) == 3u; }));
}

TEST_F(RunEngineTest, PatchControlTakesEffectAtAStepAndTheWallFollows) {
  EventBus bus;
  const auto events = bus.subscribe(100000, {EventKind::control, EventKind::state});
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  const std::string id = engine.submit(tiny_scene(3), {}, "").first.metadata.id;
  ASSERT_TRUE(eventually([&] {
    const auto r = engine.get(id);
    return r->status.state == RunState::running && r->status.phase == "shear";
  }));
  const std::uint64_t step_at_patch = engine.get(id)->status.step;
  const double strain_at_patch = engine.get(id)->status.strain;

  EXPECT_EQ(code_of([&] {
              engine.patch_control(id, {{"pressure", 2.0}}, 7);
            }),
            ErrorCode::precondition_failed);
  EXPECT_EQ(code_of([&] {
              engine.patch_control(id, {{"pressure", -1.0}}, std::nullopt);
            }),
            ErrorCode::invalid_argument);
  const json source = {{"via", "rest"}, {"request", "PATCH /v1/runs/" + id}};
  const proto::Run patched = engine.patch_control(id, {{"pressure", 2.0}}, 1, source);
  EXPECT_EQ(patched.metadata.generation, 2u);
  EXPECT_EQ(patched.spec.control.pressure, 2.0);
  EXPECT_EQ(patched.spec.control_source["via"], "rest");
  EXPECT_EQ(patched.spec.control_source["patch"], json({{"pressure", 2.0}}));
  EXPECT_EQ(code_of([&] {
              engine.patch_control(id, {{"pressure", 3.0}}, 1);
            }),
            ErrorCode::precondition_failed);
  // The same setpoints again: no new generation.
  EXPECT_EQ(engine.patch_control(id, {{"pressure", 2.0}}, std::nullopt).metadata.generation, 2u);

  ASSERT_TRUE(reaches(engine, id, RunState::succeeded));
  const proto::Run done = *engine.get(id);
  EXPECT_EQ(done.status.observed_generation, 2u);
  EXPECT_EQ(done.metadata.generation, 2u);

  const auto log = engine.control_log(id);
  ASSERT_EQ(log.size(), 2u);
  EXPECT_EQ(log[1]["generation"], 2);
  EXPECT_GE(log[1]["step"].get<std::uint64_t>(), step_at_patch);
  EXPECT_EQ(log[1]["control"]["pressure"], 2.0);
  EXPECT_TRUE(log[1].contains("wall_time"));
  EXPECT_EQ(log[0]["source"]["via"], "scene");
  EXPECT_EQ(log[1]["source"]["request"], "PATCH /v1/runs/" + id);
  EXPECT_EQ(log[1]["source"]["patch"], json({{"pressure", 2.0}}));

  bool control_event = false;
  const auto drained = drain_until(*events, state_event(id, "SUCCEEDED"));
  for (const auto& e : drained) {
    if (e->event.kind != EventKind::control || e->event.body["generation"] != 2) continue;
    control_event = true;
    EXPECT_EQ(e->topic, "r/" + id + "/state/");
    EXPECT_EQ(e->event.body["step"], log[1]["step"]);
    EXPECT_EQ(e->event.generation, 2u);
    EXPECT_EQ(e->event.body["source"], log[1]["source"]);
  }
  EXPECT_TRUE(control_event);

  // Provenance: the scene stays as submitted, and the summary says which setpoints were in
  // force at the end, and since when and why.
  const json summary_doc = json::parse(*engine.file(id, "summary.json"));
  EXPECT_EQ(summary_doc["scene"]["control"]["pressure"], 1.0);
  EXPECT_EQ(summary_doc["control"]["in_effect"]["pressure"], 2.0);
  ASSERT_EQ(summary_doc["control"]["history"].size(), 2u);
  EXPECT_EQ(summary_doc["control"]["history"][1]["step"], log[1]["step"]);
  EXPECT_EQ(summary_doc["control"]["history"][1]["source"]["via"], "rest");
  EXPECT_EQ(summary_doc["provenance"]["start_time"], done.status.start_time);
  EXPECT_TRUE(done.status.provenance["software"].contains("git_commit"));

  // The statistics restarted with the change, so the averages belong to P = 2 alone. (The
  // final, instantaneous P_w of 100 grains scatters by some 30%: too noisy to test.)
  const json summary = json::parse(*engine.file(id, "summary.json"));
  const double wall_pressure = summary["observables"]["wall"]["pressure"]["value"];
  EXPECT_LT(std::abs(wall_pressure - 2.0), std::abs(wall_pressure - 1.0))
      << "the wall pressure follows the new setpoint, got " << wall_pressure
      << " (final instantaneous " << summary["final"]["wall_pressure"] << ")";
  EXPECT_GE(summary["observables"]["from_strain"].get<double>(), strain_at_patch)
      << "averaged after the change only";
  // A PATCH restarts detection at the step it took effect, and the summary says so.
  const json& detection = summary["steady_state"]["detection"];
  EXPECT_EQ(detection["reason"], "control change, generation 2");
  EXPECT_EQ(detection["started_at_step"], log[1]["step"]);
  EXPECT_GE(detection["started_at_strain"].get<double>(), strain_at_patch);
  EXPECT_GE(detection["floor_strain"].get<double>(), detection["started_at_strain"].get<double>());
  // The stream said so too: a state message after the change carries the restart.
  bool restart_streamed = false;
  for (const auto& e : drained) {
    if (e->event.kind != EventKind::state) continue;
    const json stats = e->event.body["status"].value("statistics", json());
    if (stats.is_object() &&
        stats["steady_state"]["detection"]["reason"] == "control change, generation 2")
      restart_streamed = true;
  }
  EXPECT_TRUE(restart_streamed);

  EXPECT_EQ(code_of([&] {
              engine.patch_control(id, {{"pressure", 1.0}}, std::nullopt);
            }),
            ErrorCode::conflict);
  EXPECT_EQ(code_of([&] { engine.patch_control("r-000000000000", {}, std::nullopt); }),
            ErrorCode::not_found);
}

TEST_F(RunEngineTest, PatchWhilePendingAppliesWhenTheRunStarts) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config());
  const std::string id = engine.submit(tiny_scene(), {}, "").first.metadata.id;
  engine.patch_control(id, {{"wall_velocity", 0.5}}, 1);
  engine.start();
  ASSERT_TRUE(reaches(engine, id, RunState::succeeded));
  // The history says both: submitted with the scene's setpoints, changed before step 0.
  const auto log = engine.control_log(id);
  ASSERT_EQ(log.size(), 2u);
  EXPECT_EQ(log[0]["generation"], 1);
  EXPECT_EQ(log[0]["source"]["via"], "scene");
  EXPECT_EQ(log[1]["generation"], 2);
  EXPECT_EQ(log[1]["step"], 0);
  EXPECT_EQ(log[1]["control"]["wall_velocity"], 0.5);
  const json summary = json::parse(*engine.file(id, "summary.json"));
  EXPECT_DOUBLE_EQ(summary["final"]["wall_velocity"].get<double>(), 0.5);
}

TEST_F(RunEngineTest, PauseCheckpointsAndResumeFinishes) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  const std::string id = engine.submit(tiny_scene(1.5), {}, "").first.metadata.id;
  ASSERT_TRUE(eventually([&] {
    const auto r = engine.get(id);
    return r->status.state == RunState::running && r->status.step > 0;
  }));
  const proto::Run paused = engine.pause(id);
  ASSERT_EQ(paused.status.state, RunState::paused);
  EXPECT_TRUE(store_->read_file(id, "checkpoint.bin"));
  EXPECT_TRUE(store_->read_file(id, "timeseries.csv"));
  EXPECT_EQ(engine.pause(id).status.state, RunState::paused) << "idempotent";
  const std::uint64_t paused_step = paused.status.step;
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(engine.get(id)->status.step, paused_step) << "a paused run does not move";
  EXPECT_TRUE(engine.metrics().running.empty());

  const Snapshot snap = engine.snapshot(id);  // from the checkpoint
  EXPECT_EQ(snap.step, paused_step);

  EXPECT_EQ(engine.resume(id).status.state, RunState::pending);
  ASSERT_TRUE(reaches(engine, id, RunState::succeeded));
  const proto::Run done = *engine.get(id);
  EXPECT_GT(done.status.step, paused_step);
  EXPECT_EQ(code_of([&] { engine.resume(id); }), ErrorCode::conflict);
  EXPECT_EQ(code_of([&] { engine.pause(id); }), ErrorCode::conflict);
}

TEST_F(RunEngineTest, PauseAQueuedRunAndPatchItWhilePaused) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config(1));
  engine.start();
  const std::string first = engine.submit(tiny_scene(), {}, "").first.metadata.id;
  const std::string second = engine.submit(tiny_scene(), {}, "").first.metadata.id;
  const proto::Run paused = engine.pause(second);
  EXPECT_EQ(paused.status.state, RunState::paused);
  const proto::Run patched = engine.patch_control(second, {{"wall_velocity", 0.5}}, 1);
  EXPECT_EQ(patched.status.state, RunState::paused);
  EXPECT_EQ(patched.metadata.generation, 2u);
  ASSERT_TRUE(reaches(engine, first, RunState::succeeded));
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(state_of(engine, second), RunState::paused) << "taken off the queue";
  EXPECT_EQ(engine.get(second)->status.step, 0u);
  engine.resume(second);
  ASSERT_TRUE(reaches(engine, second, RunState::succeeded));
  const json summary = json::parse(*engine.file(second, "summary.json"));
  EXPECT_DOUBLE_EQ(summary["final"]["wall_velocity"].get<double>(), 0.5);
}

TEST_F(RunEngineTest, TheWallClockBudgetStopsARun) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  json scene = tiny_scene(100);
  scene["run"]["max_wall_seconds"] = 0.2;
  const std::string id = engine.submit(scene, {}, "").first.metadata.id;
  ASSERT_TRUE(reaches(engine, id, RunState::succeeded));
  const json summary = json::parse(*engine.file(id, "summary.json"));
  EXPECT_EQ(summary["status"], "stopped");
  EXPECT_EQ(summary["stop_reason"], "max_wall_seconds");
  EXPECT_LT(summary["shear_strain"].get<double>(), 100.0);
}

TEST_F(RunEngineTest, CancelRunningAndQueuedRuns) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config(1));
  engine.start();
  const std::string running = engine.submit(tiny_scene(3), {}, "").first.metadata.id;
  const std::string queued = engine.submit(tiny_scene(), {}, "").first.metadata.id;
  ASSERT_TRUE(eventually([&] { return state_of(engine, running) == RunState::running; }));

  const proto::Run c = engine.cancel(queued);
  EXPECT_EQ(c.status.state, RunState::cancelled);
  EXPECT_FALSE(c.status.end_time.empty());
  const proto::Run r = engine.cancel(running);
  EXPECT_EQ(r.status.state, RunState::cancelled);
  EXPECT_EQ(engine.cancel(running).status.state, RunState::cancelled) << "idempotent";
  EXPECT_EQ(code_of([&] { engine.pause(running); }), ErrorCode::conflict);
  EXPECT_EQ(code_of([&] { engine.resume(running); }), ErrorCode::conflict);
  const json summary = json::parse(*engine.file(running, "summary.json"));
  EXPECT_EQ(summary["status"], "cancelled");
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(state_of(engine, queued), RunState::cancelled) << "never started";
  EXPECT_EQ(engine.get(queued)->status.step, 0u);
  const EngineMetrics m = engine.metrics();
  EXPECT_EQ(m.runs_by_state.at(RunState::cancelled), 2u);
}

TEST_F(RunEngineTest, RemoveDeletesTheRunAndItsEvents) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  const std::string done = engine.submit(tiny_scene(), {}, "").first.metadata.id;
  ASSERT_TRUE(reaches(engine, done, RunState::succeeded));
  const fs::path dir = store_->directory(done);
  ASSERT_TRUE(fs::exists(dir));
  EXPECT_FALSE(bus.replay(done, 0).empty());
  engine.remove(done);
  EXPECT_FALSE(fs::exists(dir));
  EXPECT_FALSE(engine.get(done));
  EXPECT_TRUE(bus.replay(done, 0).empty());
  EXPECT_EQ(code_of([&] { engine.remove(done); }), ErrorCode::not_found);

  const std::string running = engine.submit(tiny_scene(3), {}, "").first.metadata.id;
  ASSERT_TRUE(eventually([&] { return state_of(engine, running) == RunState::running; }));
  engine.remove(running);
  EXPECT_FALSE(engine.get(running));
  EXPECT_FALSE(fs::exists(store_->directory(running)));
  EXPECT_TRUE(eventually([&] { return engine.metrics().running.empty(); }))
      << "its worker lets go at its next slice boundary";
  EXPECT_EQ(engine.metrics().runs_by_state.at(RunState::succeeded), 0u);
}

TEST_F(RunEngineTest, SnapshotOfARunningRunHasEveryRow) {
  EventBus bus;
  RunEngine engine(*store_, bus, test_config());
  const std::string id = engine.submit(tiny_scene(2), {}, "").first.metadata.id;
  EXPECT_EQ(code_of([&] { engine.snapshot(id); }), ErrorCode::not_found) << "nothing yet";
  engine.start();
  ASSERT_TRUE(eventually([&] { return engine.get(id)->status.step > 0; }));
  const Snapshot s = engine.snapshot(id);
  EXPECT_EQ(s.names, (std::vector<std::string>{"x", "y", "vx", "vy", "omega", "r"}));
  ASSERT_EQ(s.columns.size(), 6u);
  EXPECT_EQ(s.flowing, 100u);
  EXPECT_GT(s.kind.size(), 100u) << "wall grains follow the flowing ones";
  for (const auto& column : s.columns) EXPECT_EQ(column.size(), s.kind.size());
  EXPECT_EQ(s.kind.front(), 0);
  EXPECT_EQ(s.kind.back(), 2);
  EXPECT_EQ(std::count(s.kind.begin(), s.kind.end(), 0), 100);
  EXPECT_GT(std::count(s.kind.begin(), s.kind.end(), 1), 0);
  EXPECT_DOUBLE_EQ(s.length, 10.0);
  EXPECT_GT(s.height, 0.0);
  EXPECT_GT(s.step, 0u);
  EXPECT_EQ(s.generation, 1u);
  EXPECT_EQ(code_of([&] { engine.snapshot("r-000000000000"); }), ErrorCode::not_found);
  engine.cancel(id);
}

TEST_F(RunEngineTest, ShutdownThenANewEngineResumesBitForBit) {
  const json scene = tiny_scene(1.5);
  std::string id;
  std::uint64_t step_at_shutdown = 0;
  {
    EventBus bus;
    RunEngine engine(*store_, bus, test_config());
    engine.start();
    id = engine.submit(scene, {}, "").first.metadata.id;
    ASSERT_TRUE(eventually([&] {
      const auto r = engine.get(id);
      return r->status.state == RunState::running && r->status.phase == "shear";
    }));
    engine.shutdown();
    EXPECT_FALSE(engine.ready());
    const proto::Run stopped = *engine.get(id);
    EXPECT_EQ(stopped.status.state, RunState::running) << "left RUNNING for the next start";
    step_at_shutdown = stopped.status.step;
    EXPECT_GT(step_at_shutdown, 0u);
    ASSERT_TRUE(store_->read_file(id, "checkpoint.bin"));
    EXPECT_EQ(code_of([&] { engine.submit(scene, {}, ""); }), ErrorCode::unavailable);
    engine.shutdown();  // idempotent
  }
  EventBus bus;
  const auto events = bus.subscribe(100000, {EventKind::state});
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  ASSERT_TRUE(reaches(engine, id, RunState::succeeded));
  const proto::Run done = *engine.get(id);
  EXPECT_GT(done.status.step, step_at_shutdown);
  std::vector<std::string> states;
  for (const auto& e : drain_until(*events, state_event(id, "SUCCEEDED"))) {
    const std::string s = e->event.body["status"]["state"];
    if (states.empty() || states.back() != s) states.push_back(s);
  }
  EXPECT_EQ(states, (std::vector<std::string>{"PENDING", "RUNNING", "SUCCEEDED"}))
      << "an interrupted run is PENDING again until a worker resumes it";

  // The same scene uninterrupted, driven directly.
  ShearRun reference(proto::shear_run_def(proto::parse_scene(scene)));
  while (reference.advance(4096, [](const RunSample&) {}) == StopReason::none) {
  }
  EXPECT_EQ(done.status.step, reference.simulation().step_index());
  EXPECT_EQ(final_hash(*store_, id, scene), reference.simulation().state_hash())
      << "checkpoint and resume continue bit for bit";

  // The series has no row twice across the restart.
  const std::string series = *engine.file(id, "timeseries.csv");
  std::istringstream lines(series);
  std::string line;
  std::getline(lines, line);  // header
  long previous = -1;
  while (std::getline(lines, line)) {
    const long step = std::stol(line.substr(0, line.find(',')));
    EXPECT_GT(step, previous);
    previous = step;
  }
}

TEST_F(RunEngineTest, ABlowUpFailsTheRunWithItsMessage) {
  EventBus bus;
  const auto logs = bus.subscribe(1000, {EventKind::log});
  RunEngine engine(*store_, bus, test_config());
  engine.start();
  json scene = tiny_scene();
  scene["numerics"] = {{"time_step", 0.0625}};  // accepted, above gear3's limit at e = 0.1
  const std::string id = engine.submit(scene, {}, "").first.metadata.id;
  ASSERT_TRUE(reaches(engine, id, RunState::failed));
  const proto::Run failed = *engine.get(id);
  EXPECT_FALSE(failed.status.error.empty());
  EXPECT_FALSE(failed.status.end_time.empty());
  const json summary = json::parse(*engine.file(id, "summary.json"));
  EXPECT_EQ(summary["status"], "failed");
  EXPECT_EQ(summary["error"], failed.status.error);
  bool error_logged = false;
  const auto failed_logged = [&](const PublishedEvent& e) {
    return e.event.body["level"] == "error";
  };
  for (const auto& e : drain_until(*logs, failed_logged))
    if (e->event.body["level"] == "error" && e->event.body["message"] == failed.status.error)
      error_logged = true;
  EXPECT_TRUE(error_logged);
}

TEST_F(RunEngineTest, RefusesScenesTooLargeOrMalformed) {
  EventBus bus;
  EngineConfig config = test_config();
  config.max_grains = 50;
  RunEngine engine(*store_, bus, config);
  EXPECT_EQ(code_of([&] { engine.submit(tiny_scene(), {}, ""); }), ErrorCode::payload_too_large);
  EXPECT_NE(message_of([&] { engine.submit(tiny_scene(), {}, ""); }).find("grains.count"),
            std::string::npos);
  json bad = {{"grains", {{"count", 10}}}, {"material", {{"restitution", 1.5}}}};
  EXPECT_EQ(code_of([&] { engine.submit(bad, {}, ""); }), ErrorCode::invalid_argument);
  EXPECT_NE(message_of([&] { engine.submit(bad, {}, ""); }).find("material.restitution"),
            std::string::npos);
  EXPECT_EQ(code_of([&] {
              engine.submit({{"no_such_block", 1}}, {}, "");
            }),
            ErrorCode::invalid_argument);
  EXPECT_TRUE(engine.list({}).runs.empty());
}

}  // namespace
}  // namespace shearcell::server
