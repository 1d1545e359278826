// The durable run store: round trips, idempotent submits, list filters and pages, and what a
// crash can leave behind (a process killed mid-create, a lost index, temporaries, a torn
// control.log line, a removal cut short), each reopened into a consistent store.
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <memory>
#include <atomic>
#include <filesystem>
#include <fstream>
#include <set>
#include <stdexcept>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "run_store.h"

namespace shearcell::server {
namespace {
namespace fs = std::filesystem;
using proto::RunState;

proto::Run make_run(const std::string& id, RunState state = RunState::pending,
                    std::map<std::string, std::string> labels = {}, std::string request_id = {}) {
  proto::Run run;
  run.metadata.id = id;
  run.metadata.labels = std::move(labels);
  run.metadata.request_id = std::move(request_id);
  run.metadata.create_time = "2024-05-01T12:00:00Z";
  run.spec.control = proto::control_of(run.spec.scene);
  run.status.state = state;
  return run;
}

nlohmann::json doc(const proto::Run& run) { return proto::run_to_json(run); }

std::vector<std::string> ids_of(const std::vector<proto::Run>& runs) {
  std::vector<std::string> ids;
  for (const proto::Run& r : runs) ids.push_back(r.metadata.id);
  return ids;
}

std::string slurp(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void spill(const fs::path& path, const std::string& content) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << content;
}

/// Polls until `done` holds (true) or `seconds` pass (false).
bool eventually(const std::function<bool()>& done, double seconds = 10) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < until) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return done();
}

/// A remover that takes `seconds` before it deletes and says when it began; once `cut` is
/// set it gives up without deleting, as a daemon killed mid-deletion would.
struct SlowRemover {
  double seconds;
  std::shared_ptr<std::atomic<int>> started = std::make_shared<std::atomic<int>>(0);
  std::shared_ptr<std::atomic<bool>> cut = std::make_shared<std::atomic<bool>>(false);
  TrashRemover::RemoveTree tree() const {
    return [seconds = seconds, started = started, cut = cut](const fs::path& directory) {
      ++*started;
      const auto until =
          std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
      while (std::chrono::steady_clock::now() < until) {
        if (*cut) throw std::runtime_error("cut short");
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      }
      TrashRemover::remove_tree(directory);
    };
  }
};

class RunStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::temp_directory_path() /
            ("shearcell_store_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(root_);
  }
  void TearDown() override { fs::remove_all(root_); }
  fs::path root_;
};

TEST_F(RunStoreTest, CreateGetUpdateListRoundTrip) {
  RunStore store(root_);
  EXPECT_TRUE(store.recovery().index_recreated);  // a fresh root has no index yet
  proto::Run run = make_run("r-000000000001", RunState::pending, {{"project", "rheology"}});
  run.metadata.create_time.clear();
  const auto [stored, created] = store.create(run);
  ASSERT_TRUE(created);
  EXPECT_FALSE(stored.metadata.create_time.empty()) << "an empty create_time is set to now";

  const auto got = store.get("r-000000000001");
  ASSERT_TRUE(got);
  EXPECT_EQ(doc(*got), doc(stored));
  EXPECT_EQ(nlohmann::json::parse(slurp(store.directory(run.metadata.id) / "run.json")),
            doc(stored));
  EXPECT_FALSE(store.get("r-00000000000f"));

  proto::Run changed = stored;
  changed.status.state = RunState::running;
  changed.status.step = 1234;
  changed.metadata.labels["owner"] = "ada";
  store.update(changed);
  EXPECT_EQ(doc(*store.get(run.metadata.id)), doc(changed));
  EXPECT_EQ(nlohmann::json::parse(slurp(store.directory(run.metadata.id) / "run.json")),
            doc(changed));
  EXPECT_THROW(store.update(make_run("r-0000000000ff")), StoreError);

  ListQuery running;
  running.state = RunState::running;
  EXPECT_EQ(ids_of(store.list(running).runs), std::vector<std::string>{"r-000000000001"});
  ListQuery pending;
  pending.state = RunState::pending;
  EXPECT_TRUE(store.list(pending).runs.empty());
  EXPECT_EQ(store.all().size(), 1u);

  store.write_file(run.metadata.id, "summary.json", "{\"status\":\"done\"}\n");
  EXPECT_EQ(store.read_file(run.metadata.id, "summary.json"), "{\"status\":\"done\"}\n");
  EXPECT_FALSE(store.read_file(run.metadata.id, "profiles.csv"));
  EXPECT_THROW(store.write_file(run.metadata.id, "run.json", "{}"), StoreArgumentError);
  EXPECT_THROW(store.write_file(run.metadata.id, "../escape", "x"), StoreArgumentError);
  EXPECT_THROW(store.write_file(run.metadata.id, ".removing", "x"), StoreArgumentError);
  EXPECT_THROW(store.write_file("r-0000000000ff", "summary.json", "x"), StoreError);
  EXPECT_THROW(store.read_file("../..", "etc"), StoreArgumentError);

  EXPECT_THROW(RunStore second(root_), StoreError) << "one store per data root";
}

TEST_F(RunStoreTest, ReopenKeepsEverything) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001", RunState::succeeded, {{"a", "1"}}, "req-1"));
    store.create(make_run("r-000000000002", RunState::failed));
  }
  RunStore store(root_);
  EXPECT_FALSE(store.recovery().index_recreated);
  EXPECT_EQ(store.recovery().rows_inserted, 0u);
  EXPECT_EQ(ids_of(store.all()), (std::vector<std::string>{"r-000000000001", "r-000000000002"}));
  const auto [existing, created] = store.create(make_run("r-000000000003", {}, {}, "req-1"));
  EXPECT_FALSE(created);
  EXPECT_EQ(existing.metadata.id, "r-000000000001");
}

TEST_F(RunStoreTest, SameRequestIdReturnsTheExistingRun) {
  RunStore store(root_);
  const auto first = store.create(make_run("r-0000000000a1", RunState::pending, {}, "req-42"));
  ASSERT_TRUE(first.second);
  const auto again = store.create(make_run("r-0000000000a2", RunState::pending, {}, "req-42"));
  EXPECT_FALSE(again.second);
  EXPECT_EQ(again.first.metadata.id, "r-0000000000a1");
  EXPECT_EQ(doc(again.first), doc(first.first));
  EXPECT_FALSE(fs::exists(root_ / "runs" / "r-0000000000a2"));
  EXPECT_EQ(store.all().size(), 1u);

  // Without a request id every submit is new; a reused id is refused.
  EXPECT_TRUE(store.create(make_run("r-0000000000a3")).second);
  EXPECT_TRUE(store.create(make_run("r-0000000000a4")).second);
  EXPECT_THROW(store.create(make_run("r-0000000000a3")), StoreError);
  EXPECT_THROW(store.create(make_run("../r-1")), StoreArgumentError);
  EXPECT_THROW(store.create(make_run("")), StoreArgumentError);
  EXPECT_EQ(store.all().size(), 3u);
}

TEST_F(RunStoreTest, ListFiltersByStateAndLabelsAndPages) {
  RunStore store(root_);
  const RunState states[] = {RunState::running, RunState::succeeded, RunState::running,
                             RunState::failed, RunState::running};
  for (int i = 0; i < 5; ++i) {
    std::map<std::string, std::string> labels{{"sweep", i < 3 ? "ig" : "mu"},
                                              {"grains/n", std::to_string(1000 * (i % 2 + 1))}};
    store.create(make_run("r-00000000000" + std::to_string(i), states[i], labels));
  }

  ListQuery by_state;
  by_state.state = RunState::running;
  EXPECT_EQ(ids_of(store.list(by_state).runs),
            (std::vector<std::string>{"r-000000000000", "r-000000000002", "r-000000000004"}));

  ListQuery by_label;
  by_label.labels = {{"sweep", "ig"}};
  EXPECT_EQ(ids_of(store.list(by_label).runs),
            (std::vector<std::string>{"r-000000000000", "r-000000000001", "r-000000000002"}));
  by_label.labels = {{"sweep", "ig"}, {"grains/n", "2000"}};  // all pairs must match
  EXPECT_EQ(ids_of(store.list(by_label).runs), std::vector<std::string>{"r-000000000001"});
  by_label.labels = {{"sweep", "ig"}, {"grains/n", "2000"}, {"missing", "x"}};
  EXPECT_TRUE(store.list(by_label).runs.empty());
  by_label.labels = {{"sweep", "i%"}};  // values are compared, not patterns
  EXPECT_TRUE(store.list(by_label).runs.empty());

  ListQuery both;
  both.state = RunState::running;
  both.labels = {{"sweep", "mu"}};
  EXPECT_EQ(ids_of(store.list(both).runs), std::vector<std::string>{"r-000000000004"});

  ListQuery paged;
  paged.limit = 2;
  std::vector<std::string> seen;
  std::vector<std::size_t> sizes;
  for (int page = 0; page < 10; ++page) {
    const ListPage result = store.list(paged);
    sizes.push_back(result.runs.size());
    for (const auto& id : ids_of(result.runs)) seen.push_back(id);
    if (result.next_page_token.empty()) break;
    paged.page_token = result.next_page_token;
  }
  EXPECT_EQ(sizes, (std::vector<std::size_t>{2, 2, 1}));
  EXPECT_EQ(seen, (std::vector<std::string>{"r-000000000000", "r-000000000001", "r-000000000002",
                                            "r-000000000003", "r-000000000004"}));

  // Pages of a filtered list, and a page boundary that lands on the last run.
  ListQuery running_pages;
  running_pages.state = RunState::running;
  running_pages.limit = 3;
  const ListPage exact = store.list(running_pages);
  EXPECT_EQ(exact.runs.size(), 3u);
  EXPECT_TRUE(exact.next_page_token.empty()) << "no empty page after an exact fit";
  running_pages.limit = 1;
  const ListPage first = store.list(running_pages);
  running_pages.page_token = first.next_page_token;
  EXPECT_EQ(ids_of(store.list(running_pages).runs), std::vector<std::string>{"r-000000000002"});
}

TEST_F(RunStoreTest, MalformedPageTokenOrLimitIsRefused) {
  RunStore store(root_);
  store.create(make_run("r-000000000001"));
  for (const std::string token :
       {"abc", "-1", "01", "0", "12x", " 1", "1e3", "99999999999999999999999"}) {
    ListQuery query;
    query.page_token = token;
    EXPECT_THROW(store.list(query), StoreArgumentError) << token;
  }
  ListQuery past_the_end;
  past_the_end.page_token = "12345";
  EXPECT_TRUE(store.list(past_the_end).runs.empty());
  ListQuery zero;
  zero.limit = 0;
  EXPECT_THROW(store.list(zero), StoreArgumentError);
  ListQuery huge;
  huge.limit = kMaxListLimit + 1;
  EXPECT_THROW(store.list(huge), StoreArgumentError);
}

TEST_F(RunStoreTest, RemoveDeletesRowAndDirectory) {
  RunStore store(root_);
  store.create(make_run("r-000000000001"));
  store.create(make_run("r-000000000002"));
  store.write_file("r-000000000001", "checkpoint.bin", std::string(100000, 'x'));
  store.append_control("r-000000000001", {{"generation", 2}});
  EXPECT_TRUE(store.remove("r-000000000001"));
  EXPECT_FALSE(store.get("r-000000000001"));
  EXPECT_FALSE(fs::exists(root_ / "runs" / "r-000000000001"));
  EXPECT_TRUE(eventually([&] { return fs::is_empty(root_ / "trash"); }));
  EXPECT_EQ(store.pending_removals(), 0u);
  EXPECT_FALSE(store.remove("r-000000000001"));
  EXPECT_FALSE(store.remove("../runs"));
  EXPECT_EQ(ids_of(store.all()), std::vector<std::string>{"r-000000000002"});
  EXPECT_THROW(store.append_control("r-000000000001", {{"generation", 3}}), StoreError);
  // The id is free again.
  EXPECT_TRUE(store.create(make_run("r-000000000001")).second);
}

// (a) A process killed with SIGKILL while creating runs leaves a store that reopens with every
// run whose create() returned.
TEST_F(RunStoreTest, KilledWhileCreatingLosesNoReturnedRun) {
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    ::close(fds[0]);
    try {
      RunStore store(root_);
      for (int i = 0; i < 1000000; ++i) {
        proto::Run run = make_run(store.new_id(), RunState::pending, {{"i", std::to_string(i)}},
                                  "req-" + std::to_string(i));
        store.create(run);
        store.append_control(run.metadata.id, {{"generation", 1}, {"i", i}});
        const std::string line = run.metadata.id + "\n";  // < PIPE_BUF: one atomic write
        if (::write(fds[1], line.data(), line.size()) != static_cast<ssize_t>(line.size()))
          ::_exit(3);
      }
    } catch (...) {
      ::_exit(2);
    }
    ::_exit(1);  // it should have been killed long before
  }
  ::close(fds[1]);
  std::string received;
  char buffer[4096];
  auto lines = [&] { return std::count(received.begin(), received.end(), '\n'); };
  while (lines() < 40) {
    const ssize_t n = ::read(fds[0], buffer, sizeof buffer);
    if (n <= 0) break;
    received.append(buffer, static_cast<std::size_t>(n));
  }
  ::kill(child, SIGKILL);
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  for (ssize_t n; (n = ::read(fds[0], buffer, sizeof buffer)) > 0;)
    received.append(buffer, static_cast<std::size_t>(n));
  ::close(fds[0]);
  ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL)
      << "the child ended by itself, status " << status;

  std::vector<std::string> returned;
  std::istringstream in(received);
  for (std::string id; std::getline(in, id);) returned.push_back(id);
  ASSERT_GE(returned.size(), 40u);

  RunStore store(root_);
  const std::vector<proto::Run> runs = store.all();
  const std::vector<std::string> ids = ids_of(runs);
  for (std::size_t i = 0; i < returned.size(); ++i) {
    ASSERT_TRUE(store.get(returned[i])) << returned[i] << " was returned but is lost";
    EXPECT_EQ(ids[i], returned[i]) << "creation order kept";
    EXPECT_EQ(store.control_log(returned[i]).size(), 1u);
  }
  // At most the create() in flight when the child died may have landed as well.
  EXPECT_LE(runs.size(), returned.size() + 1);
  for (const auto& entry : fs::directory_iterator(root_ / "runs"))
    EXPECT_TRUE(store.get(entry.path().filename().string()))
        << entry.path() << " is on disk but not indexed";
  // Request ids survive: resubmitting a returned one is answered with the same run.
  const auto again = store.create(make_run(store.new_id(), {}, {}, "req-0"));
  EXPECT_FALSE(again.second);
  EXPECT_EQ(again.first.metadata.id, returned[0]);
}

// (b) Without index.sqlite the store rebuilds the index from the run directories.
TEST_F(RunStoreTest, LostIndexIsRebuiltFromDirectories) {
  {
    RunStore store(root_);
    for (int i = 0; i < 6; ++i) {
      proto::Run run = make_run("r-00000000000" + std::to_string(i),
                                i % 2 ? RunState::succeeded : RunState::failed,
                                {{"parity", i % 2 ? "odd" : "even"}}, "req-" + std::to_string(i));
      run.metadata.create_time = "2024-05-01T12:00:0" + std::to_string(i) + "Z";
      store.create(run);
    }
    proto::Run updated = *store.get("r-000000000003");
    updated.status.strain = 7.5;
    store.update(updated);
  }
  for (const char* name : {"index.sqlite", "index.sqlite-wal", "index.sqlite-shm"})
    fs::remove(root_ / name);

  RunStore store(root_);
  EXPECT_TRUE(store.recovery().index_recreated);
  EXPECT_EQ(store.recovery().rows_inserted, 6u);
  EXPECT_EQ(ids_of(store.all()),
            (std::vector<std::string>{"r-000000000000", "r-000000000001", "r-000000000002",
                                      "r-000000000003", "r-000000000004", "r-000000000005"}))
      << "rebuilt in create_time order";
  EXPECT_DOUBLE_EQ(store.get("r-000000000003")->status.strain, 7.5);
  ListQuery odd;
  odd.state = RunState::succeeded;
  odd.labels = {{"parity", "odd"}};
  EXPECT_EQ(store.list(odd).runs.size(), 3u);
  EXPECT_FALSE(store.create(make_run("r-0000000000ff", {}, {}, "req-4")).second);
}

/// Rows with every kind of cell: counts, numbers (NaN and infinities among them), words.
std::vector<proto::SeriesRow> sample_rows() {
  std::vector<proto::SeriesRow> rows;
  for (std::uint64_t i = 0; i < 5; ++i) {
    proto::SeriesRow r;
    r.step = 100 * i;
    r.time = 0.1 * static_cast<double>(i) + 1e-13;  // beyond the CSV's %.10g
    r.shearing = i >= 2;
    r.strain = 1.0 / 3.0 * static_cast<double>(i);
    r.height = 26.123456789012345;
    r.wall_shear_stress = i % 2 ? -0.0 : 2.0;  // -0.0 keeps its sign; 2.0 stays a double
    r.wall_velocity = i == 3 ? std::numeric_limits<double>::infinity() : 0.5;
    r.contacts = 1000 + i;
    r.bulk_friction = i < 2 ? std::nan("") : 0.3605 + 1e-12 * static_cast<double>(i);
    r.verdict = i == 4 ? SteadyVerdict::steady : SteadyVerdict::transient;
    r.stress_ratio = std::nan("");
    r.flow = i == 4 ? FlowState::flowing : FlowState::unknown;
    rows.push_back(r);
  }
  return rows;
}

/// Equal cell by cell (NaN equal to NaN), through every column of the table.
void expect_same_rows(const std::vector<proto::SeriesRow>& got,
                      const std::vector<proto::SeriesRow>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < got.size(); ++i)
    for (const auto& c : proto::series_columns()) {
      const proto::Cell a = c.get(got[i]), b = c.get(want[i]);
      if (c.format == proto::CellFormat::word)
        EXPECT_EQ(a.word, b.word) << c.name << " row " << i;
      else if (std::isnan(b.number))
        EXPECT_TRUE(std::isnan(a.number)) << c.name << " row " << i;
      else  // bit for bit: no rounding, and -0.0 is not 0.0
        EXPECT_EQ(std::bit_cast<std::uint64_t>(a.number), std::bit_cast<std::uint64_t>(b.number))
            << c.name << " row " << i << ": " << a.number << " for " << b.number;
    }
}

TEST_F(RunStoreTest, TheTypedSeriesRoundTripsInFullPrecisionAndSurvivesAReopen) {
  const std::vector<proto::SeriesRow> rows = sample_rows();
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001", RunState::succeeded));
    store.create(make_run("r-000000000002", RunState::succeeded));
    EXPECT_FALSE(store.series("r-000000000001")) << "no series stored yet";
    store.put_series("r-000000000001", rows);
    store.put_series("r-000000000002", {});
    expect_same_rows(*store.series("r-000000000001"), rows);
    ASSERT_TRUE(store.series("r-000000000002")) << "an empty series is a stored series";
    EXPECT_TRUE(store.series("r-000000000002")->empty());
    // From a step on, and a second put replaces the first (a shorter series: no old rows).
    const auto tail = *store.series("r-000000000001", 250);
    ASSERT_EQ(tail.size(), 2u);
    EXPECT_EQ(tail.front().step, 300u);
    store.put_series("r-000000000002", {rows.begin(), rows.begin() + 2});
    EXPECT_EQ(store.series("r-000000000002")->size(), 2u);
    store.put_series("r-000000000002", {rows.begin(), rows.begin() + 1});
    EXPECT_EQ(store.series("r-000000000002")->size(), 1u);
    EXPECT_THROW(store.put_series("r-0000000000ff", rows), StoreError) << "unknown run";
    EXPECT_FALSE(store.put_series("r-000000000002", rows, /*replace=*/false))
        << "a stored series is kept";
    EXPECT_EQ(store.series("r-000000000002")->size(), 1u);
  }
  RunStore store(root_);
  expect_same_rows(*store.series("r-000000000001"), rows);
  store.clear_series("r-000000000001");
  EXPECT_FALSE(store.series("r-000000000001")) << "cleared: the run's files are the truth";
  EXPECT_TRUE(store.remove("r-000000000002"));
  EXPECT_FALSE(store.series("r-000000000002"));
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open((root_ / "index.sqlite").c_str(), &db), SQLITE_OK);
  sqlite3_stmt* count = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(db, "SELECT COUNT(*) FROM samples", -1, &count, nullptr), SQLITE_OK);
  ASSERT_EQ(sqlite3_step(count), SQLITE_ROW);
  EXPECT_EQ(sqlite3_column_int64(count, 0), 0) << "clear and remove delete the rows";
  sqlite3_finalize(count);
  sqlite3_close(db);
}

TEST_F(RunStoreTest, AVersionOneIndexGainsTheSeriesTablesAndAColumnTheTableLacks) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001", RunState::succeeded));
  }
  // As a version-1 index: no series tables; then a samples table without its last column,
  // as an index of a build whose column table was shorter.
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open((root_ / "index.sqlite").c_str(), &db), SQLITE_OK);
  const std::string last = proto::series_columns().back().name;
  std::string create = "CREATE TABLE samples(run TEXT NOT NULL";
  for (const auto& c : proto::series_columns())
    if (c.name != last) create += std::string(", \"") + c.name + "\"";
  create += ", PRIMARY KEY(run, \"step\")) WITHOUT ROWID";
  for (const std::string& sql :
       {std::string("DROP TABLE samples"), std::string("DROP TABLE series_runs"), create,
        std::string("UPDATE meta SET value = '1' WHERE key = 'schema_version'")})
    ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sql;
  sqlite3_close(db);

  RunStore store(root_);
  EXPECT_FALSE(store.recovery().index_recreated) << "upgraded in place, not rebuilt";
  const std::vector<proto::SeriesRow> rows = sample_rows();
  store.put_series("r-000000000001", rows);
  expect_same_rows(*store.series("r-000000000001"), rows);
}

TEST_F(RunStoreTest, CorruptIndexIsSetAsideAndRebuilt) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001"));
  }
  fs::remove(root_ / "index.sqlite-wal");
  spill(root_ / "index.sqlite", std::string(8192, 'G'));
  RunStore store(root_);
  EXPECT_TRUE(store.recovery().index_recreated);
  EXPECT_EQ(store.recovery().problems.size(), 1u);
  EXPECT_TRUE(store.get("r-000000000001"));
}

// The crash windows of create() and update(): a run.json whose row was never written, and a
// row one version older than its run.json; and a row whose directory is gone.
TEST_F(RunStoreTest, OpenReconcilesFilesAndRows) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001", RunState::running));
    store.create(make_run("r-000000000002"));
  }
  fs::create_directory(root_ / "runs" / "r-000000000003");
  write_file_durably(root_ / "runs" / "r-000000000003" / "run.json",
                     doc(make_run("r-000000000003", RunState::pending, {}, "req-3")).dump(2));
  write_file_durably(root_ / "runs" / "r-000000000001" / "run.json",
                     doc(make_run("r-000000000001", RunState::succeeded)).dump(2));
  fs::remove_all(root_ / "runs" / "r-000000000002");
  fs::create_directory(root_ / "runs" / "r-000000000004");  // mkdir, then the crash

  RunStore store(root_);
  EXPECT_EQ(store.recovery().rows_inserted, 1u);
  EXPECT_EQ(store.recovery().rows_refreshed, 1u);
  EXPECT_EQ(store.recovery().rows_dropped, 1u);
  EXPECT_EQ(store.recovery().incomplete_removed, 1u);
  EXPECT_EQ(ids_of(store.all()), (std::vector<std::string>{"r-000000000001", "r-000000000003"}));
  EXPECT_EQ(store.get("r-000000000001")->status.state, RunState::succeeded);
  EXPECT_FALSE(fs::exists(root_ / "runs" / "r-000000000004"));
  EXPECT_FALSE(store.create(make_run("r-000000000009", {}, {}, "req-3")).second);
}

// (c) Temporaries of an interrupted write are ignored and deleted.
TEST_F(RunStoreTest, LeftoverTemporariesAreIgnoredAndCleaned) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001", RunState::running));
  }
  const fs::path dir = root_ / "runs" / "r-000000000001";
  spill(dir / "run.json.tmp", "{\"truncated\": ");
  spill(dir / "summary.json.0badc0de.tmp", "garbage");
  RunStore store(root_);
  EXPECT_EQ(store.recovery().temporaries_removed, 2u);
  EXPECT_FALSE(fs::exists(dir / "run.json.tmp"));
  EXPECT_FALSE(fs::exists(dir / "summary.json.0badc0de.tmp"));
  ASSERT_TRUE(store.get("r-000000000001"));
  EXPECT_EQ(store.get("r-000000000001")->status.state, RunState::running);
  EXPECT_TRUE(store.recovery().problems.empty());
}

// (d) A torn last line of control.log is ignored, and cut off before the next record.
TEST_F(RunStoreTest, TornControlLineIsIgnored) {
  RunStore store(root_);
  store.create(make_run("r-000000000001"));
  EXPECT_TRUE(store.control_log("r-000000000001").empty());
  store.append_control("r-000000000001", {{"generation", 2}, {"control", {{"pressure", 2.0}}}});
  store.append_control("r-000000000001", {{"generation", 3}});
  const fs::path log = root_ / "runs" / "r-000000000001" / "control.log";
  { std::ofstream(log, std::ios::app) << "{\"generation\": 4, \"con"; }

  auto records = store.control_log("r-000000000001");
  ASSERT_EQ(records.size(), 2u);
  EXPECT_EQ(records[0]["generation"], 2);
  EXPECT_EQ(records[0]["control"]["pressure"], 2.0);
  EXPECT_EQ(records[1]["generation"], 3);

  store.append_control("r-000000000001", {{"generation", 5}});
  records = store.control_log("r-000000000001");
  ASSERT_EQ(records.size(), 3u);
  EXPECT_EQ(records[2]["generation"], 5);
  const std::string text = slurp(log);
  EXPECT_EQ(std::count(text.begin(), text.end(), '\n'), 3);

  // A line torn with nothing before it.
  store.create(make_run("r-000000000002"));
  const fs::path log2 = root_ / "runs" / "r-000000000002" / "control.log";
  spill(log2, "{\"gen");
  EXPECT_TRUE(store.control_log("r-000000000002").empty());
  store.append_control("r-000000000002", {{"generation", 1}});
  EXPECT_EQ(slurp(log2), "{\"generation\":1}\n");

  // Corruption before the last line is an error naming the file and line.
  spill(log2, "{\"generation\":1}\nnot json\n{\"generation\":2}\n");
  try {
    store.control_log("r-000000000002");
    ADD_FAILURE() << "a corrupt middle line was accepted";
  } catch (const StoreError& error) {
    EXPECT_NE(std::string(error.what()).find("control.log:2"), std::string::npos) << error.what();
  }
  EXPECT_THROW(store.append_control("r-000000000002", nlohmann::json::array()), StoreArgumentError);
}

// The log messages are a journal of their own, like control.log, and no file write can
// replace either.
TEST_F(RunStoreTest, LogRecordsAreAppendedApartFromTheControlLog) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001"));
    EXPECT_TRUE(store.log("r-000000000001").empty());
    store.append_log("r-000000000001", {{"level", "info"}, {"message", "one"}});
    store.append_log("r-000000000001", {{"level", "error"}, {"message", "two"}});
    const auto records = store.log("r-000000000001");
    ASSERT_EQ(records.size(), 2u);
    EXPECT_EQ(records[0]["message"], "one");
    EXPECT_EQ(records[1]["level"], "error");
    EXPECT_TRUE(store.control_log("r-000000000001").empty());
    for (const char* name : {"log.jsonl", "control.log", "run.json"}) {
      EXPECT_THROW(store.write_file("r-000000000001", name, "x"), StoreArgumentError) << name;
    }
    EXPECT_THROW(store.append_log("r-000000000009", {{"message", "x"}}), StoreError);
  }
  // It survives reopening.
  RunStore reopened(root_);
  EXPECT_EQ(reopened.log("r-000000000001").size(), 2u);
}

// (e) A removal cut short after its tombstone is finished by the next open, whether the row
// was already deleted or not; and a directory left in trash/ is deleted.
TEST_F(RunStoreTest, TombstonedRemovalIsCompletedOnReopen) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001"));
    store.create(make_run("r-000000000002"));
    store.create(make_run("r-000000000003"));
    store.write_file("r-000000000002", "checkpoint.bin", "state");
  }
  // Crash right after the tombstone: row and directory still there.
  write_file_durably(root_ / "runs" / "r-000000000001" / ".removing", "");
  // Crash after the row was deleted: without the tombstone this directory would be re-indexed.
  write_file_durably(root_ / "runs" / "r-000000000002" / ".removing", "");
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((root_ / "index.sqlite").c_str(), &db), SQLITE_OK);
    ASSERT_EQ(
        sqlite3_exec(db, "DELETE FROM runs WHERE id = 'r-000000000002'", nullptr, nullptr, nullptr),
        SQLITE_OK);
    ASSERT_EQ(sqlite3_changes(db), 1);
    sqlite3_close(db);
  }
  // Crash during the final delete.
  fs::create_directories(root_ / "trash" / "r-000000000007.deadbeef");
  spill(root_ / "trash" / "r-000000000007.deadbeef" / "run.json", "{}");

  RunStore store(root_);
  EXPECT_EQ(store.recovery().removals_completed, 3u) << "two tombstones and one in trash/";
  EXPECT_EQ(ids_of(store.all()), std::vector<std::string>{"r-000000000003"});
  EXPECT_FALSE(fs::exists(root_ / "runs" / "r-000000000001"));
  EXPECT_FALSE(fs::exists(root_ / "runs" / "r-000000000002"));
  EXPECT_TRUE(eventually([&] { return fs::is_empty(root_ / "trash"); }));
}

// Issue 14, defect 8: a removal answers at once however long deleting the files takes; the
// run is gone from get/list/all at once, and a stop or crash mid-deletion is finished by the
// next open, in the background as well.
TEST_F(RunStoreTest, RemoveAnswersAtOnceAndDeletesInTheBackground) {
  const SlowRemover slow{1.5};
  {
    StoreOptions options;
    options.remove_tree = slow.tree();
    RunStore store(root_, options);
    store.create(make_run("r-000000000001"));
    store.create(make_run("r-000000000002"));
    store.write_file("r-000000000001", "checkpoint.bin", std::string(1 << 20, 'x'));

    const auto begin = std::chrono::steady_clock::now();
    EXPECT_TRUE(store.remove("r-000000000001"));
    const double took =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - begin).count();
    EXPECT_LT(took, 0.5) << "remove() waited for the deletion";
    EXPECT_FALSE(store.get("r-000000000001"));
    EXPECT_EQ(ids_of(store.list({}).runs), std::vector<std::string>{"r-000000000002"});
    EXPECT_EQ(ids_of(store.all()), std::vector<std::string>{"r-000000000002"});
    EXPECT_FALSE(fs::exists(root_ / "runs" / "r-000000000001"));
    EXPECT_THROW(store.write_file("r-000000000001", "x.csv", "late"), StoreError);
    ASSERT_TRUE(eventually([&] { return *slow.started == 1; }));
    EXPECT_EQ(store.pending_removals(), 1u) << "still deleting";
    EXPECT_FALSE(fs::is_empty(root_ / "trash"));
    *slow.cut = true;
  }  // closed mid-deletion: the directory stays in trash/
  ASSERT_FALSE(fs::is_empty(root_ / "trash"));

  RunStore store(root_);  // the next open finishes it, in the background
  EXPECT_EQ(store.recovery().removals_completed, 1u);
  EXPECT_EQ(ids_of(store.all()), std::vector<std::string>{"r-000000000002"});
  EXPECT_TRUE(eventually([&] { return fs::is_empty(root_ / "trash"); }));
  EXPECT_EQ(store.pending_removals(), 0u);
}

// A crash after the directory went to trash/ but before its row was deleted: the next open
// drops the row (the directory is gone) and deletes what trash/ holds.
TEST_F(RunStoreTest, RemovalCutShortAfterTheMoveIsFinishedOnReopen) {
  {
    RunStore store(root_);
    store.create(make_run("r-000000000001"));
    store.create(make_run("r-000000000002"));
  }
  fs::rename(root_ / "runs" / "r-000000000001", root_ / "trash" / "r-000000000001.0badf00d");
  RunStore store(root_);
  EXPECT_EQ(store.recovery().rows_dropped, 1u);
  EXPECT_EQ(store.recovery().removals_completed, 1u);
  EXPECT_EQ(ids_of(store.all()), std::vector<std::string>{"r-000000000002"});
  EXPECT_TRUE(eventually([&] { return fs::is_empty(root_ / "trash"); }));
}

// Issue 14, defect 2: a write that fails for lack of space is a StorageFullError naming the
// path and the OS's reason, and leaves the file as it was: no temporary, no torn record.
TEST_F(RunStoreTest, WritesFailingForLackOfSpaceLeaveTheFilesAsTheyWere) {
  auto full = std::make_shared<std::atomic<bool>>(false);
  StoreOptions options;
  options.inject_write_error = [full](const fs::path&) { return full->load() ? ENOSPC : 0; };
  RunStore store(root_, options);
  store.create(make_run("r-000000000001"));
  store.write_file("r-000000000001", "checkpoint.bin", "good");
  store.append_control("r-000000000001", {{"generation", 1}});
  store.create(make_run("r-000000000003"));

  *full = true;
  try {
    store.write_file("r-000000000001", "checkpoint.bin", "new");
    ADD_FAILURE() << "no StorageFullError";
  } catch (const StorageFullError& e) {
    EXPECT_EQ(e.path(), (root_ / "runs" / "r-000000000001" / "checkpoint.bin").string());
    EXPECT_EQ(e.os_error(), std::strerror(ENOSPC));
    EXPECT_NE(std::string(e.what()).find(e.path()), std::string::npos) << e.what();
  }
  EXPECT_THROW(store.append_control("r-000000000001", {{"generation", 2}}), StorageFullError);
  EXPECT_THROW(store.update(make_run("r-000000000001", RunState::running)), StorageFullError);
  EXPECT_THROW(store.create(make_run("r-000000000002")), StorageFullError);
  EXPECT_THROW(store.probe_space(), StorageFullError);
  // A full disk still lets runs be deleted (a rename needs no space).
  EXPECT_TRUE(store.remove("r-000000000003"));
  EXPECT_FALSE(store.get("r-000000000003"));
  *full = false;
  EXPECT_EQ(*store.read_file("r-000000000001", "checkpoint.bin"), "good");
  EXPECT_EQ(store.control_log("r-000000000001").size(), 1u);
  EXPECT_EQ(store.get("r-000000000001")->status.state, RunState::pending);
  EXPECT_FALSE(store.get("r-000000000002"));
  EXPECT_FALSE(fs::exists(root_ / "runs" / "r-000000000002")) << "a refused create leaves nothing";
  for (const auto& entry : fs::directory_iterator(root_ / "runs" / "r-000000000001"))
    EXPECT_FALSE(entry.path().string().ends_with(".tmp")) << entry.path();
  store.probe_space();
  store.write_file("r-000000000001", "checkpoint.bin", "new");
  EXPECT_EQ(*store.read_file("r-000000000001", "checkpoint.bin"), "new");
}

// The same on a real full file system (tmpfs, root only): a torn control record is cut back
// off, so a retry appends exactly one record after the good ones.
TEST_F(RunStoreTest, AFullTmpfsTearsNoRecordAndLeavesNoTemporary) {
  if (::geteuid() != 0) GTEST_SKIP() << "mounting a tmpfs needs root";
  fs::create_directories(root_);
  if (std::system(("mount -t tmpfs -o size=1m tmpfs " + root_.string()).c_str()) != 0)
    GTEST_SKIP() << "cannot mount a tmpfs on " << root_;
  struct Unmount {
    fs::path dir;
    ~Unmount() { std::system(("umount -l " + dir.string()).c_str()); }
  } unmount{root_};
  {
    RunStore store(root_ / "data");
    store.create(make_run("r-000000000001"));
    store.create(make_run("r-000000000002"));
    store.write_file("r-000000000001", "checkpoint.bin", "good");
    store.append_control("r-000000000001", {{"generation", 1}});
    {
      std::ofstream filler(root_ / "filler", std::ios::binary);
      const std::string block(1 << 16, 'f');
      while (filler.write(block.data(), static_cast<std::streamsize>(block.size()))) {
      }
    }
    // A record larger than what is left.
    const nlohmann::json big = {{"generation", 2}, {"pad", std::string(256 << 10, 'p')}};
    EXPECT_THROW(store.append_control("r-000000000001", big), StorageFullError);
    EXPECT_THROW(store.write_file("r-000000000001", "checkpoint.bin", std::string(256 << 10, 'c')),
                 StorageFullError);
    EXPECT_EQ(*store.read_file("r-000000000001", "checkpoint.bin"), "good");
    EXPECT_EQ(store.control_log("r-000000000001").size(), 1u);
    for (const auto& entry : fs::directory_iterator(root_ / "data" / "runs" / "r-000000000001"))
      EXPECT_FALSE(entry.path().string().ends_with(".tmp")) << entry.path();
    // Deleting a run frees space on a full disk: the rename needs none, and a row the full
    // index cannot delete yet is hidden until it can.
    EXPECT_TRUE(store.remove("r-000000000002"));
    EXPECT_FALSE(store.get("r-000000000002"));
    EXPECT_EQ(ids_of(store.all()), std::vector<std::string>{"r-000000000001"});
    EXPECT_EQ(ids_of(store.list({}).runs), std::vector<std::string>{"r-000000000001"});
    // Whether the index could delete the row (its WAL must grow: SQLITE_FULL on a full
    // tmpfs), as another connection sees it.
    const auto row_count = [&] {
      sqlite3* db = nullptr;
      int count = -1;
      if (sqlite3_open_v2((root_ / "data" / "index.sqlite").c_str(), &db, SQLITE_OPEN_READONLY,
                          nullptr) == SQLITE_OK) {
        sqlite3_stmt* stmt = nullptr;
        if (sqlite3_prepare_v2(db, "SELECT count(*) FROM runs WHERE id = 'r-000000000002'", -1,
                               &stmt, nullptr) == SQLITE_OK &&
            sqlite3_step(stmt) == SQLITE_ROW)
          count = sqlite3_column_int(stmt, 0);
        sqlite3_finalize(stmt);
      }
      sqlite3_close(db);
      return count;
    };
    const int left = row_count();
    std::printf("row of the removed run on the full disk: %s\n",
                left == 1 ? "kept (SQLITE_FULL), hidden" : "deleted");
    fs::remove(root_ / "filler");
    store.append_control("r-000000000001", big);
    EXPECT_EQ(store.control_log("r-000000000001").size(), 2u);
    store.probe_space();  // deletes a row the full index refused
    EXPECT_EQ(row_count(), 0);
  }
  RunStore store(root_ / "data");
  EXPECT_EQ(ids_of(store.all()), std::vector<std::string>{"r-000000000001"});
  EXPECT_TRUE(eventually([&] { return fs::is_empty(root_ / "data" / "trash"); }));
}

TEST_F(RunStoreTest, ConcurrentCreatesGiveDistinctRuns) {
  RunStore store(root_);
  constexpr int kThreads = 4, kPerThread = 50;
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t)
    threads.emplace_back([&, t] {
      for (int i = 0; i < kPerThread; ++i) {
        try {
          proto::Run run =
              make_run(store.new_id(), RunState::pending, {{"thread", std::to_string(t)}});
          if (!store.create(run).second) ++failures;
          store.append_control(run.metadata.id, {{"generation", 1}});
          if (!store.get(run.metadata.id)) ++failures;
        } catch (const std::exception&) {
          ++failures;
        }
      }
    });
  for (auto& thread : threads) thread.join();
  EXPECT_EQ(failures.load(), 0);
  ListQuery everything;
  everything.limit = kMaxListLimit;
  const std::vector<std::string> ids = ids_of(store.list(everything).runs);
  EXPECT_EQ(ids.size(), 200u);
  EXPECT_EQ(std::set<std::string>(ids.begin(), ids.end()).size(), 200u);
  for (const auto& id : ids) {
    EXPECT_EQ(id.size(), 14u);
    EXPECT_TRUE(is_valid_run_id(id)) << id;
  }
  ListQuery thread_two;
  thread_two.labels = {{"thread", "2"}};
  EXPECT_EQ(store.list(thread_two).runs.size(), 50u);
}

}  // namespace
}  // namespace shearcell::server
