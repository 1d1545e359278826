// shearcelld and its disk (issue 14, defects 2 and 8), end to end with the real daemon:
//  - a data root on a small tmpfs that fills up while a run shears: within seconds the run is
//    PAUSED with the condition StorageFull (path, OS error), /readyz answers 503 with the
//    reason, the log says so; once space returns the run resumes by itself and ends with the
//    same files, byte for byte, as the same scene on a roomy disk. Mounting needs root: the
//    test skips otherwise (CI runs as root).
//  - a DELETE answers at once while the run's directory (tens of thousands of files) is still
//    being deleted; the run is gone from GET and the list at once; a daemon killed mid-deletion
//    finishes it at the next start.
#include <sys/stat.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "daemon_process.h"

namespace {

using namespace shearcell::daemon_test;

/// 100 grains: a strain of 1 takes about a second on one core.
json tiny_scene(double strain) {
  return {{"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}}}};
}

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

json storage_condition(const json& run) {
  for (const json& c : run["status"]["conditions"])
    if (c["type"] == "StorageFull") return c;
  return json();
}

/// The files that depend on the trajectory only (summary.json has clocks, the logs wall
/// times, run.json the daemon's status).
const char* const kDeterministicFiles[] = {"timeseries.csv", "profiles.csv", "angular.csv",
                                           "snapshot.vtk",   "snapshot.vtu", "checkpoint.bin"};

/// Writes `path` until the file system is full; false if it never filled (no limit).
bool fill(const fs::path& path) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) return false;
  const std::string block(1 << 16, 'f');
  for (int i = 0; i < 1 << 16; ++i) {  // 4 GiB at most
    if (std::fwrite(block.data(), 1, block.size(), f) != block.size()) break;
    if (std::fflush(f) != 0) break;
  }
  const bool full = std::fflush(f) != 0 || errno == ENOSPC || std::ferror(f);
  std::fclose(f);
  return full;
}

/// A tmpfs of `size` mounted on `dir` for the test's lifetime.
class Tmpfs {
 public:
  Tmpfs(const fs::path& dir, const std::string& size) : dir_(dir) {
    fs::create_directories(dir_);
    mounted_ = std::system(("mount -t tmpfs -o size=" + size + " tmpfs " + dir_.string()).c_str()) == 0;
  }
  ~Tmpfs() {
    if (mounted_) std::system(("umount -l " + dir_.string()).c_str());
  }
  bool mounted() const { return mounted_; }

 private:
  fs::path dir_;
  bool mounted_ = false;
};

TEST(DaemonStorage, AFullDiskPausesTheRunThenItResumesWithTheFilesOfAnUninterruptedRun) {
  if (::geteuid() != 0) GTEST_SKIP() << "mounting a small tmpfs as the data root needs root";
  const fs::path dir = scratch("full_disk");
  Tmpfs disk(dir / "disk", "16m");
  if (!disk.mounted()) GTEST_SKIP() << "cannot mount a tmpfs on " << dir / "disk";
  const json scene = tiny_scene(4);

  // The reference: the same scene on a disk with room, at the same time.
  Daemon roomy(dir / "roomy", dir / "roomy" / "data");
  roomy.set_workers(1);
  Daemon full(dir, dir / "disk" / "data");
  full.set_workers(1);
  {
    // Scoped: the daemons stop (and the files close) before the tmpfs is unmounted.
    fs::create_directories(dir / "roomy");
    roomy.start();
    full.start();
    auto rc = std::make_unique<httplib::Client>(roomy.client());
    auto c = std::make_unique<httplib::Client>(full.client());
    const std::string reference = submit(*rc, {{"scene", scene}})["metadata"]["id"];
    const std::string id = submit(*c, {{"scene", scene}})["metadata"]["id"];
    wait_shearing(*c, id);

    ASSERT_TRUE(fill(dir / "disk" / "filler")) << "the tmpfs did not fill";
    const auto filled = Clock::now();
    const json paused = wait_for(
        *c, id,
        [](const json& r) {
          return state_of(r) == "PAUSED" && storage_condition(r).value("status", "") == "True";
        },
        10s);
    const double to_pause = seconds_since(filled);
    std::printf("left RUNNING for PAUSED/StorageFull %.3f s after the disk filled\n", to_pause);
    EXPECT_LT(to_pause, 5.0);
    const json condition = storage_condition(paused);
    EXPECT_EQ(condition["reason"], "NoSpace");
    EXPECT_EQ(condition["os_error"], std::strerror(ENOSPC));
    EXPECT_EQ(condition["path"].get<std::string>().rfind((dir / "disk" / "data").string(), 0), 0u)
        << condition.dump();
    EXPECT_EQ(paused["status"]["steps_per_second"], 0);

    const auto ready = c->Get("/readyz");
    expect_problem(ready, 503, "UNAVAILABLE", "no space left");
    EXPECT_NE(read_text(full.log()).find("msg=\"no space left: run paused until its write succeeds\""),
              std::string::npos)
        << read_text(full.log());
    // It stays so, without advancing, as long as the disk is full.
    std::this_thread::sleep_for(1500ms);
    const json still = get_run(*c, id);
    EXPECT_EQ(state_of(still), "PAUSED");
    EXPECT_EQ(still["status"]["step"], paused["status"]["step"]);

    fs::remove(dir / "disk" / "filler");
    const auto freed = Clock::now();
    const json resumed = wait_for(
        *c, id, [](const json& r) { return state_of(r) != "PAUSED"; }, 10s);
    std::printf("resumed %.3f s after space returned\n", seconds_since(freed));
    const json done = wait_state(*c, id, "SUCCEEDED", 120s);
    EXPECT_EQ(storage_condition(done)["status"], "False");
    EXPECT_EQ(storage_condition(done)["reason"], "SpaceAvailable");
    const auto ready_again = c->Get("/readyz");
    ASSERT_TRUE(ready_again);
    EXPECT_EQ(ready_again->status, 200) << ready_again->body;
    EXPECT_NE(read_text(full.log()).find("msg=\"space available again: run resumed\""),
              std::string::npos);

    const json reference_done = wait_state(*rc, reference, "SUCCEEDED", 120s);
    EXPECT_EQ(done["status"]["step"], reference_done["status"]["step"]);
    for (const char* name : kDeterministicFiles) {
      const fs::path mine = full.data_root() / "runs" / id / name;
      const fs::path theirs = roomy.data_root() / "runs" / reference / name;
      ASSERT_TRUE(fs::exists(mine) && fs::exists(theirs)) << name;
      EXPECT_TRUE(read_text(mine) == read_text(theirs))
          << name << " differs from the uninterrupted run's";
    }
    // summary.json: the same but for its clocks (wall, CPU, rate; start and end times).
    const auto without_clocks = [](json summary) {
      for (const char* key : {"wall_seconds", "cpu_seconds", "particle_steps_per_second"})
        summary.erase(key);
      summary["provenance"].erase("start_time");
      summary["provenance"].erase("end_time");
      for (json& change : summary["control"]["history"]) change.erase("wall_time");
      return summary;
    };
    const json summary = json::parse(read_text(full.data_root() / "runs" / id / "summary.json"));
    EXPECT_EQ(summary["status"], "completed");
    const json reference_summary =
        json::parse(read_text(roomy.data_root() / "runs" / reference / "summary.json"));
    EXPECT_EQ(without_clocks(summary).dump(2), without_clocks(reference_summary).dump(2));
    // No temporary left behind by the failed writes.
    for (const auto& entry : fs::directory_iterator(full.data_root() / "runs" / id))
      EXPECT_FALSE(entry.path().string().ends_with(".tmp")) << entry.path();
    EXPECT_EQ(full.terminate(), 0) << read_text(full.log());
    EXPECT_EQ(roomy.terminate(), 0);
  }
  std::error_code ec;
  fs::remove_all(dir / "roomy", ec);
}

TEST(DaemonStorage, DeleteAnswersAtOnceAndARestartFinishesTheRemoval) {
  const fs::path dir = scratch("delete");
  Daemon d(dir, dir / "data");
  d.set_workers(1);
  d.start();
  auto c = std::make_unique<httplib::Client>(d.client());
  const std::string id = submit(*c, {{"scene", tiny_scene(0.3)}})["metadata"]["id"];
  const std::string other = submit(*c, {{"scene", tiny_scene(0.3)}})["metadata"]["id"];
  wait_state(*c, id, "SUCCEEDED");
  wait_state(*c, other, "SUCCEEDED");
  // A large run directory: deleting 30 000 files takes about a second.
  const fs::path run_dir = d.data_root() / "runs" / id;
  for (int i = 0; i < 30000; ++i) {
    const fs::path p = run_dir / ("bulk-" + std::to_string(i));
    std::FILE* f = std::fopen(p.c_str(), "wb");
    ASSERT_TRUE(f) << p;
    std::fclose(f);
  }

  const auto begin = Clock::now();
  const auto r = c->Delete("/v1/runs/" + id);
  const double reply = seconds_since(begin);
  ASSERT_TRUE(r && r->status == 204) << describe(r);
  std::printf("DELETE answered in %.4f s\n", reply);
  EXPECT_LT(reply, 1.0);
  EXPECT_FALSE(fs::is_empty(d.data_root() / "trash")) << "the deletion goes on after the reply";
  const auto gone = c->Get("/v1/runs/" + id);
  ASSERT_TRUE(gone);
  EXPECT_EQ(gone->status, 404);
  const json list = body_of(c->Get("/v1/runs"));
  ASSERT_EQ(list["runs"].size(), 1u) << list.dump();
  EXPECT_EQ(list["runs"][0]["metadata"]["id"], other);
  EXPECT_FALSE(fs::exists(run_dir));

  // Killed mid-deletion: the next start finishes it (and counts it), in the background.
  d.kill9();
  ASSERT_FALSE(fs::is_empty(d.data_root() / "trash")) << "the deletion ended before the kill";
  d.start();
  c = std::make_unique<httplib::Client>(d.client());
  EXPECT_NE(read_text(d.log()).find("removals_completed=1"), std::string::npos)
      << read_text(d.log());
  const auto deadline = Clock::now() + 30s;
  while (!fs::is_empty(d.data_root() / "trash") && Clock::now() < deadline)
    std::this_thread::sleep_for(20ms);
  EXPECT_TRUE(fs::is_empty(d.data_root() / "trash"));
  EXPECT_EQ(c->Get("/v1/runs/" + id)->status, 404);
  EXPECT_EQ(state_of(get_run(*c, other)), "SUCCEEDED");
  EXPECT_EQ(d.terminate(), 0) << read_text(d.log());
  std::error_code ec;
  fs::remove_all(dir, ec);
}

}  // namespace
