// Issue 14, defects 2 and 8, in the engine: a full disk (writes failing with ENOSPC through
// the store's test hook, so no root is needed) pauses a running run within seconds with the
// condition StorageFull and the path, freezes it, lets pause, cancel and delete act, and once
// space returns the run goes on and ends with the files of an uninterrupted run byte for
// byte. A delete answers before the worker lets go and before the files are deleted.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <functional>
#include <memory>
#include <thread>

#include "event_bus.h"
#include "run_engine.h"
#include "run_store.h"

namespace shearcell::server {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using proto::ErrorCode;
using proto::RunState;
using Clock = std::chrono::steady_clock;

/// 100 grains: a strain of 1 takes about a second on one core.
json tiny_scene(double shear_strain) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", shear_strain}, {"sample_every_strain", 0.05}}}};
}

double wait_scale() {
  const char* s = std::getenv("SHEARCELL_TEST_WAIT_SCALE");
  return s && std::atof(s) > 0 ? std::atof(s) : 1.0;
}

EngineConfig test_config() {
  EngineConfig c;
  c.workers = 1;
  c.status_every_seconds = 0.1;
  c.checkpoint_every_seconds = 0.3;
  c.steps_per_slice = 256;
  c.wait_seconds = 5 * wait_scale();
  c.storage_retry_seconds = 0.2;
  return c;
}

bool eventually(const std::function<bool()>& done, double seconds = 30) {
  const auto until = Clock::now() + std::chrono::duration<double>(seconds * wait_scale());
  while (Clock::now() < until) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return done();
}

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

const proto::Condition* condition(const proto::Run& run, const std::string& type) {
  for (const proto::Condition& c : run.status.conditions)
    if (c.type == type) return &c;
  return nullptr;
}

bool storage_full(const proto::Run& run) {
  const proto::Condition* c = condition(run, "StorageFull");
  return c && c->status == "True";
}

/// The files a run writes that depend on the trajectory only (summary.json has clocks,
/// control.log and log.jsonl wall times).
const char* const kDeterministicFiles[] = {"timeseries.csv", "profiles.csv", "angular.csv",
                                           "snapshot.vtk",   "snapshot.vtu", "checkpoint.bin"};

/// A store whose writes fail with ENOSPC while `full` is set.
struct FullableStore {
  std::shared_ptr<std::atomic<bool>> full = std::make_shared<std::atomic<bool>>(false);
  std::unique_ptr<RunStore> store;
  explicit FullableStore(const fs::path& root, TrashRemover::RemoveTree remove = {}) {
    StoreOptions options;
    options.inject_write_error = [full = full](const fs::path&) { return full->load() ? ENOSPC : 0; };
    if (remove) options.remove_tree = std::move(remove);
    store = std::make_unique<RunStore>(root, options);
  }
};

ErrorCode code_of_remove(RunEngine& engine, const std::string& id) {
  try {
    engine.remove(id);
  } catch (const proto::ProtoError& e) {
    return e.code();
  }
  return ErrorCode::internal;
}

class EngineStorageTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::temp_directory_path() /
            ("shearcell_engine_storage_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(root_);
  }
  void TearDown() override { fs::remove_all(root_); }

  /// Waits until the run is RUNNING and shearing.
  static bool shearing(RunEngine& engine, const std::string& id) {
    return eventually([&] {
      const auto r = engine.get(id);
      return r && r->status.state == RunState::running && r->status.phase == "shear";
    });
  }
  /// Seconds until the run shows PAUSED with StorageFull True; -1 if not within 10 s.
  static double seconds_to_storage_pause(RunEngine& engine, const std::string& id) {
    const auto begin = Clock::now();
    const bool paused = eventually(
        [&] {
          const auto r = engine.get(id);
          return r && r->status.state == RunState::paused && storage_full(*r);
        },
        10);
    return paused ? seconds_since(begin) : -1;
  }

  fs::path root_;
};

TEST_F(EngineStorageTest, AFullDiskPausesTheRunAndItResumesByItselfBitForBit) {
  const json scene = tiny_scene(3);
  // The reference: the same scene on a store that never fills.
  std::string reference_id;
  RunStore reference_store(root_ / "reference");
  {
    EventBus bus;
    RunEngine engine(reference_store, bus, test_config());
    engine.start();
    reference_id = engine.submit(scene, {}, "").first.metadata.id;
    ASSERT_TRUE(eventually([&] { return engine.get(reference_id)->status.state == RunState::succeeded; }, 120));
  }

  FullableStore disk(root_ / "full");
  EventBus bus;
  RunEngine engine(*disk.store, bus, test_config());
  engine.start();
  const std::string id = engine.submit(scene, {}, "").first.metadata.id;
  ASSERT_TRUE(shearing(engine, id));
  EXPECT_FALSE(engine.storage_problem());

  *disk.full = true;
  const double to_pause = seconds_to_storage_pause(engine, id);
  ASSERT_GE(to_pause, 0) << "never left RUNNING for PAUSED/StorageFull";
  EXPECT_LT(to_pause, 3.0);
  std::printf("left RUNNING %.3f s after the disk filled\n", to_pause);
  const proto::Run waiting = *engine.get(id);
  const proto::Condition* full = condition(waiting, "StorageFull");
  ASSERT_TRUE(full);
  EXPECT_EQ(full->reason, "NoSpace");
  EXPECT_EQ(full->os_error, std::strerror(ENOSPC));
  EXPECT_EQ(full->path.rfind(disk.store->directory(id).string(), 0), 0u) << full->path;
  EXPECT_NE(full->message.find(full->path), std::string::npos) << full->message;
  EXPECT_EQ(waiting.status.steps_per_second, 0);
  const auto problem = engine.storage_problem();
  ASSERT_TRUE(problem);
  EXPECT_NE(problem->find(id), std::string::npos) << *problem;
  // Listed so too, and frozen: the grains do not move while it waits.
  ASSERT_EQ(engine.list({}).runs.size(), 1u);
  EXPECT_EQ(engine.list({}).runs[0].status.state, RunState::paused);
  const std::uint64_t frozen = engine.snapshot(id).step;
  std::this_thread::sleep_for(std::chrono::milliseconds(600));
  EXPECT_EQ(engine.snapshot(id).step, frozen);
  EXPECT_EQ(engine.get(id)->status.state, RunState::paused);

  *disk.full = false;
  ASSERT_TRUE(eventually([&] { return engine.get(id)->status.state == RunState::succeeded; }, 120));
  EXPECT_FALSE(engine.storage_problem());
  const proto::Run done = *engine.get(id);
  ASSERT_TRUE(condition(done, "StorageFull"));
  EXPECT_EQ(condition(done, "StorageFull")->status, "False");
  EXPECT_EQ(condition(done, "StorageFull")->reason, "SpaceAvailable");
  EXPECT_EQ(done.status.step, reference_store.get(reference_id)->status.step);
  for (const char* name : kDeterministicFiles) {
    const auto mine = disk.store->read_file(id, name);
    const auto theirs = reference_store.read_file(reference_id, name);
    ASSERT_TRUE(mine && theirs) << name;
    EXPECT_TRUE(*mine == *theirs) << name << " differs from the uninterrupted run's";
  }
  const json summary = json::parse(*disk.store->read_file(id, "summary.json"));
  EXPECT_EQ(summary["status"], "completed");
}

TEST_F(EngineStorageTest, PauseDuringAFullDiskStaysPausedWhenSpaceReturns) {
  FullableStore disk(root_);
  EventBus bus;
  RunEngine engine(*disk.store, bus, test_config());
  engine.start();
  const std::string id = engine.submit(tiny_scene(3), {}, "").first.metadata.id;
  ASSERT_TRUE(shearing(engine, id));
  *disk.full = true;
  ASSERT_GE(seconds_to_storage_pause(engine, id), 0);

  const auto begin = Clock::now();
  EXPECT_EQ(engine.pause(id).status.state, RunState::paused);
  EXPECT_LT(seconds_since(begin), 1.0) << "pause waited for a worker that waits for space";
  *disk.full = false;
  // Space again: the worker checkpoints and lets go, and the run stays PAUSED.
  ASSERT_TRUE(eventually([&] { return engine.metrics().running.empty(); }));
  proto::Run paused = *engine.get(id);
  EXPECT_EQ(paused.status.state, RunState::paused);
  EXPECT_EQ(condition(paused, "StorageFull")->status, "False");
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(engine.get(id)->status.step, paused.status.step);
  engine.resume(id);
  EXPECT_TRUE(eventually([&] { return engine.get(id)->status.state == RunState::succeeded; }, 120));
}

TEST_F(EngineStorageTest, CancelAndDeleteActWhileTheDiskIsFull) {
  FullableStore disk(root_);
  EventBus bus;
  RunEngine engine(*disk.store, bus, test_config());
  engine.start();
  const std::string cancelled = engine.submit(tiny_scene(20), {}, "").first.metadata.id;
  ASSERT_TRUE(shearing(engine, cancelled));
  *disk.full = true;
  ASSERT_GE(seconds_to_storage_pause(engine, cancelled), 0);
  EXPECT_EQ(engine.cancel(cancelled).status.state, RunState::cancelled)
      << "shown CANCELLED while it cannot be stored";
  EXPECT_TRUE(engine.storage_problem());
  *disk.full = false;
  ASSERT_TRUE(eventually([&] { return disk.store->get(cancelled)->status.state == RunState::cancelled; }));
  ASSERT_TRUE(eventually([&] { return engine.metrics().running.empty(); }));
  const auto summary = disk.store->read_file(cancelled, "summary.json");
  ASSERT_TRUE(summary) << "the cancelled run's files waited for space too";
  EXPECT_EQ(json::parse(*summary)["status"], "cancelled");
  EXPECT_FALSE(engine.storage_problem());

  const std::string removed = engine.submit(tiny_scene(20), {}, "").first.metadata.id;
  ASSERT_TRUE(shearing(engine, removed));
  *disk.full = true;
  ASSERT_GE(seconds_to_storage_pause(engine, removed), 0);
  const auto begin = Clock::now();
  engine.remove(removed);
  EXPECT_LT(seconds_since(begin), 0.5);
  EXPECT_FALSE(engine.get(removed));
  EXPECT_TRUE(eventually([&] { return engine.metrics().running.empty(); }));
  EXPECT_TRUE(eventually([&] { return !engine.storage_problem(); }))
      << "the deleted run's failed writes no longer count";
  *disk.full = false;
}

TEST_F(EngineStorageTest, ARunThatCannotStartForLackOfSpaceWaitsAndStartsLater) {
  FullableStore disk(root_);
  EventBus bus;
  RunEngine engine(*disk.store, bus, test_config());
  const std::string id = engine.submit(tiny_scene(0.5), {}, "").first.metadata.id;
  *disk.full = true;
  engine.start();  // its first control record cannot be written
  ASSERT_GE(seconds_to_storage_pause(engine, id), 0);
  EXPECT_EQ(engine.get(id)->status.step, 0u);
  EXPECT_TRUE(engine.storage_problem());
  *disk.full = false;
  ASSERT_TRUE(eventually([&] { return engine.get(id)->status.state == RunState::succeeded; }));
  EXPECT_EQ(engine.control_log(id).size(), 1u) << "the first setpoints, once";
}

TEST_F(EngineStorageTest, RequestsRefusedForLackOfSpaceAreUnavailableUntilAProbeSucceeds) {
  FullableStore disk(root_);
  EventBus bus;
  RunEngine engine(*disk.store, bus, test_config());
  engine.start();
  *disk.full = true;
  try {
    engine.submit(tiny_scene(1), {}, "");
    ADD_FAILURE() << "submitted on a full disk";
  } catch (const proto::ProtoError& e) {
    EXPECT_EQ(e.code(), ErrorCode::unavailable);
    EXPECT_NE(std::string(e.what()).find("no space left"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(engine.list({}).runs.empty());
  ASSERT_TRUE(engine.storage_problem());
  EXPECT_NE(engine.storage_problem()->find("api"), std::string::npos);
  *disk.full = false;
  EXPECT_TRUE(eventually([&] { return !engine.storage_problem(); }, 5));
  EXPECT_TRUE(engine.submit(tiny_scene(1), {}, "").second);
}

// Defect 8: a delete returns before the worker let go and before the files are deleted.
TEST_F(EngineStorageTest, RemoveAnswersAtOnceWhileTheFilesAreDeletedInTheBackground) {
  auto started = std::make_shared<std::atomic<int>>(0);
  FullableStore disk(root_, [started](const fs::path& directory) {
    ++*started;
    std::this_thread::sleep_for(std::chrono::seconds(2));  // a very large run directory
    TrashRemover::remove_tree(directory);
  });
  EventBus bus;
  RunEngine engine(*disk.store, bus, test_config());
  engine.start();
  const std::string id = engine.submit(tiny_scene(20), {}, "").first.metadata.id;
  ASSERT_TRUE(shearing(engine, id));
  const auto begin = Clock::now();
  engine.remove(id);
  const double took = seconds_since(begin);
  EXPECT_LT(took, 0.5);
  std::printf("remove() of a running run returned after %.4f s\n", took);
  EXPECT_FALSE(engine.get(id));
  EXPECT_TRUE(engine.list({}).runs.empty());
  EXPECT_EQ(code_of_remove(engine, id), ErrorCode::not_found);
  EXPECT_FALSE(fs::exists(disk.store->directory(id)));
  ASSERT_TRUE(eventually([&] { return *started == 1; }, 5));
  EXPECT_EQ(disk.store->pending_removals(), 1u) << "still deleting when remove() returned";
  EXPECT_TRUE(eventually([&] { return disk.store->pending_removals() == 0; }, 10));
  EXPECT_TRUE(fs::is_empty(disk.store->root() / "trash"));
  EXPECT_TRUE(eventually([&] { return engine.metrics().running.empty(); }));
  // The worker is free for the next run.
  const std::string next = engine.submit(tiny_scene(0.5), {}, "").first.metadata.id;
  EXPECT_TRUE(eventually([&] { return engine.get(next)->status.state == RunState::succeeded; }));
}

}  // namespace
}  // namespace shearcell::server
