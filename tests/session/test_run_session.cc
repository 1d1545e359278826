// The run session (session/run_session.h) on its own, in a directory: what a resume keeps
// after a crash, what a fresh run forgets, and what each ending writes.
#include "shearcell/session/run_session.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using namespace shearcell;
using session::DirectorySink;
using session::RunSession;

proto::Scene tiny_scene(double shear_strain = 50) {
  return proto::parse_scene(json{{"grains", {{"count", 100}}},
                                 {"cell", {{"length", 10}}},
                                 {"preparation", {{"window", 1}}},
                                 {"run", {{"shear_strain", shear_strain},
                                          {"sample_every_strain", 0.05}}}});
}

class RunSessionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("shearcell_session_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string read(const std::string& name) {
    std::ifstream in(dir_ / name, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  }
  /// Advances until shearing has begun and a few samples of it are in.
  static void shear_a_little(RunSession& s, double strain = 0.2) {
    while (s.run().simulation().phase() != Phase::shear ||
           s.run().simulation().shear_strain() < strain)
      ASSERT_EQ(s.advance(256), StopReason::none);
  }
  static std::uint64_t last_row_step(const std::string& series) {
    const std::size_t end = series.find_last_of('\n', series.size() - 2);
    return std::stoull(series.substr(end + 1, series.find(',', end + 1) - end - 1));
  }
  fs::path dir_;
};

// A crash after a checkpoint loses what came after it, and a resume says so consistently:
// the time series is cut at the checkpoint's step and a control change made after it is not
// in the history (the trajectory never went through it).
TEST_F(RunSessionTest, ResumeAfterACrashKeepsOnlyWhatTheCheckpointHas) {
  DirectorySink sink(dir_);
  std::uint64_t checkpoint_step = 0;
  {
    RunSession first(tiny_scene(), sink);
    ASSERT_EQ(first.control_history().size(), 1u);
    EXPECT_EQ(first.control_history()[0].source["via"], "scene");
    shear_a_little(first);
    first.checkpoint();
    checkpoint_step = first.run().simulation().step_index();
    shear_a_little(first, 0.4);
    proto::Control higher = first.control();
    higher.pressure = 1.5;
    first.apply_control(higher, 2, {{"via", "test"}});
    shear_a_little(first, 0.6);
    sink.write("timeseries.csv", first.series());  // written, then the process dies
    ASSERT_GT(last_row_step(read("timeseries.csv")), checkpoint_step);
  }
  session::SessionOptions resume;
  resume.resume = true;
  RunSession second(tiny_scene(), sink, resume);
  EXPECT_EQ(second.run().simulation().step_index(), checkpoint_step);
  EXPECT_LE(last_row_step(second.series()), checkpoint_step);
  ASSERT_EQ(second.control_history().size(), 1u);
  EXPECT_EQ(second.control().pressure, 1.0);
  EXPECT_EQ(second.generation(), 1u);
  // A control change from here on is appended after the kept history.
  proto::Control lower = second.control();
  lower.pressure = 0.8;
  second.apply_control(lower, 2, {{"via", "test"}});
  EXPECT_EQ(second.control_history().back().step, checkpoint_step);
}

// A fresh run in a directory that holds an earlier run starts its own history.
TEST_F(RunSessionTest, AFreshRunStartsANewControlHistory) {
  DirectorySink sink(dir_);
  for (int i = 0; i < 3; ++i)
    sink.append_control({{"generation", i + 1}, {"step", 0}, {"time", 0},
                         {"control", {{"pressure", 2.0}, {"inertial_number", 0.1},
                                      {"gravity", 0.0}}}});
  RunSession fresh(tiny_scene(), sink);
  ASSERT_EQ(sink.control_records().size(), 1u);
  EXPECT_EQ(sink.control_records()[0]["source"]["via"], "scene");
  EXPECT_EQ(sink.control_records()[0]["control"]["pressure"], 1.0);
}

// How a run ends decides what is written: a failed run keeps its last good checkpoint (the
// state it failed in is not one to resume) but still gets its series and summary; an
// interrupted one writes a checkpoint of where it stopped.
TEST_F(RunSessionTest, EachEndingWritesItsFiles) {
  DirectorySink sink(dir_);
  RunSession s(tiny_scene(), sink);
  shear_a_little(s);
  s.checkpoint();
  const std::string good = read("checkpoint.bin");
  const std::uint64_t checkpoint_step = s.run().simulation().step_index();
  shear_a_little(s, 0.4);
  const json failed = s.finish(s.outcome("failed", "failed", "blew up (test)"));
  EXPECT_EQ(failed["status"], "failed");
  EXPECT_EQ(failed["error"], "blew up (test)");
  EXPECT_TRUE(read("checkpoint.bin") == good);
  EXPECT_TRUE(read("timeseries.csv") == s.series());
  EXPECT_GT(last_row_step(read("timeseries.csv")), checkpoint_step);
  EXPECT_EQ(json::parse(read("summary.json")), failed);

  shear_a_little(s, 0.5);
  const json interrupted = s.finish(s.outcome("interrupted", "interrupted"));
  EXPECT_EQ(interrupted["status"], "interrupted");
  EXPECT_FALSE(read("checkpoint.bin") == good);
  for (const char* name : {"profiles.csv", "snapshot.vtk", "control.log"})
    EXPECT_TRUE(fs::exists(dir_ / name)) << name;
  EXPECT_LE(interrupted["provenance"]["start_time"].get<std::string>(),
            interrupted["provenance"]["end_time"].get<std::string>());
}

// Nothing to resume is an error that says so, not a fresh run.
// A run under an S/P ramp (run.protocol) resumed mid-ramp is the run never stopped: the
// same time series (the stress_ratio column following the ramp), the same control history
// (one generation: the moving setpoint is the protocol's, not a change) and summary.json's
// protocol and flow alike. A live control change then ends the protocol.
TEST_F(RunSessionTest, AResumeMidRampContinuesTheRampAndALiveChangeEndsIt) {
  const auto scene = [] {
    return proto::parse_scene(json{
        {"grains", {{"count", 100}}},
        {"cell", {{"length", 10}}},
        {"preparation", {{"kind", "dense"}, {"window", 1}}},
        {"numerics", {{"integrator", "velocity_verlet"}, {"time_step", 0.04}}},
        {"run",
         {{"max_time", 40},
          {"flow", {{"window", 5}}},
          {"protocol", {{"kind", "ramp"}, {"from", 0.1}, {"to", 0.5}, {"rate", 0.01}, {"hold", 5}}}}}});
  };
  const fs::path straight_dir = dir_ / "straight", resumed_dir = dir_ / "resumed";
  DirectorySink straight_sink(straight_dir), resumed_sink(resumed_dir);
  RunSession straight(scene(), straight_sink);
  while (straight.advance(100000) == StopReason::none) {
  }
  const json straight_summary = straight.finish(straight.outcome("completed", "max_time"));
  {
    RunSession first(scene(), resumed_sink);
    while (first.run().simulation().phase() != Phase::shear || first.run().shear_time() < 20)
      ASSERT_EQ(first.advance(500), StopReason::none);
    first.checkpoint();
  }
  RunSession resumed(scene(), resumed_sink, {.resume = true});
  while (resumed.advance(100000) == StopReason::none) {
  }
  const json resumed_summary = resumed.finish(resumed.outcome("completed", "max_time"));
  EXPECT_EQ(resumed.series(), straight.series());
  EXPECT_EQ(resumed.control_history().size(), 1U);
  EXPECT_EQ(resumed_summary["protocol"], straight_summary["protocol"]);
  EXPECT_EQ(resumed_summary["flow"], straight_summary["flow"]);
  EXPECT_EQ(straight_summary["protocol"]["kind"], "ramp");
  EXPECT_TRUE(straight_summary["protocol"]["active"].get<bool>());
  // max_time 40 ends within one step past t = 40: S/P = 0.1 + 0.01 * 35.
  EXPECT_NEAR(straight_summary["protocol"]["stress_ratio"].get<double>(), 0.45, 1e-5);
  // The last row, up to one sample interval before the end, has the ramp's S/P as set before
  // its step (at t - dt), to the rounding of the times (P = 1: T is sqrt(m/P)).
  const proto::SeriesRow last = straight.series_rows().back();
  const Simulation& sim = straight.run().simulation();
  const double row_time = last.time - sim.preparation().shear_start_time - sim.time_step();
  EXPECT_NEAR(last.stress_ratio, 0.1 + 0.01 * (row_time - 5), 1e-9) << "the ramp's S/P in the series";
  EXPECT_GT(last.stress_ratio, 0.44);
  // A live change ends the protocol: S/P stays at the change's value.
  proto::Control hold = straight.control();
  hold.stress_ratio = 0.2;
  straight.apply_control(hold, 2, {{"via", "set"}});
  EXPECT_FALSE(straight.run().protocol_active());
  straight.run().set_targets(1e6, 0, {}, 45);
  while (straight.advance(100000) == StopReason::none) {
  }
  EXPECT_EQ(straight.run().simulation().setpoints().stress_ratio, 0.2);
}

TEST_F(RunSessionTest, ResumeWithoutACheckpointIsRefused) {
  DirectorySink sink(dir_);
  session::SessionOptions resume;
  resume.resume = true;
  EXPECT_THROW(RunSession(tiny_scene(), sink, resume), session::SessionError);
}

// A time series written before the wall_velocity column existed (issue 18) is read through
// its own header on a resume: every row kept, the missing column nan, the others as written.
TEST(ReadSeries, AnOlderFileIsReadThroughItsOwnHeader) {
  const std::string older =
      "step,time[T],phase,shear_strain,height[d],wall_pressure[m/T^2],"
      "wall_shear_stress[m/T^2],kinetic_energy[m*d^2/T^2],solid_fraction,contacts,"
      "bulk_solid_fraction,bulk_friction,bulk_inertial_number,coordination,steady\n"
      "10,0.5,compression,0,20,0.9,0.01,3,0.8,400,nan,nan,nan,nan,unknown\n"
      "20,1,shear,0.05,20.5,1.01,0.3,2.5,0.79,410,0.8,0.31,0.09,3.1,transient\n";
  const std::vector<proto::SeriesRow> rows = session::read_series(older, 100);
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_EQ(rows[1].step, 20u);
  EXPECT_EQ(rows[1].wall_shear_stress, 0.3);
  EXPECT_EQ(rows[1].kinetic_energy, 2.5);
  EXPECT_EQ(rows[1].bulk_friction, 0.31);
  EXPECT_TRUE(std::isnan(rows[1].wall_velocity));
  EXPECT_EQ(rows[1].verdict, SteadyVerdict::transient);
  // This build's own file reads back as written.
  const std::string current = proto::csv_text(proto::series_columns(), rows);
  EXPECT_EQ(proto::csv_text(proto::series_columns(), session::read_series(current, 100)), current);
}

}  // namespace
