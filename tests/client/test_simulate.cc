// `shearcell simulate` end to end, as a user runs it: a small scene runs to its strain and
// leaves a summary, a time series, a snapshot and a checkpoint; bad input gets exit code 2
// and a message naming the key; --resume continues the same run; Ctrl-C keeps what was run.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <regex>
#include <set>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "cli_process.h"

namespace {

namespace fs = std::filesystem;

using Result = shearcell::testing::CliResult;
Result run(const std::string& arguments) { return shearcell::testing::run_cli(arguments); }
fs::path scratch(const std::string& name) {
  return shearcell::testing::scratch_directory("" + name);
}

fs::path write_scene(const fs::path& dir, const nlohmann::json& scene) {
  const fs::path path = dir / "scene.json";
  std::ofstream(path) << scene.dump(2);
  return path;
}

nlohmann::json small_scene(double strain) {
  return {{"name", "small"},
          {"seed", 4},
          {"grains", {{"count", 200}}},
          {"cell", {{"length", 15}}},
          {"control", {{"inertial_number", 0.1}}},
          {"preparation", {{"window", 1.0}}},
          {"run", {{"shear_strain", strain}, {"sample_every_strain", 0.05}}}};
}

nlohmann::json read_json(const fs::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

TEST(Simulate, RunsSceneAndWritesAllOutputs) {
  const fs::path dir = scratch("outputs");
  const Result r = run("simulate " + write_scene(dir, small_scene(1.0)).string() + " --out " +
                       (dir / "out").string() + " --quiet");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json summary = read_json(dir / "out" / "summary.json");
  std::string header, line;
  EXPECT_EQ(summary["status"], "completed");
  EXPECT_GE(summary["shear_strain"].get<double>(), 1.0);
  EXPECT_EQ(summary["scene"]["grains"]["count"], 200);
  EXPECT_TRUE(summary["preparation"]["converged"].get<bool>());
  const nlohmann::json& observed = summary["observables"];
  const double pressure = observed["wall"]["pressure"]["value"].get<double>();
  EXPECT_GT(pressure, 0.5);  // the layer is confined at about P = 1
  EXPECT_LT(pressure, 1.5);
  EXPECT_EQ(observed["format"], "shearcell/observables/v1");
  const double friction = observed["bulk"]["friction"]["value"].get<double>();
  EXPECT_GT(friction, 0.1);
  EXPECT_LT(friction, 0.7);
  // One strain is far too short to estimate the error of a time average: it says so.
  EXPECT_TRUE(observed["bulk"]["friction"]["error"].is_null());
  EXPECT_TRUE(observed["bulk"]["friction"]["effective_samples"].is_number());
  EXPECT_TRUE(observed["network"]["coordination"]["value"].is_number());
  EXPECT_TRUE(summary["steady_state"]["verdict"].is_string());
  EXPECT_EQ(summary["stop_reason"], "shear_strain");

  std::ifstream profiles(dir / "out" / "profiles.csv");
  std::getline(profiles, header);
  EXPECT_EQ(header.rfind("y[d],solid_fraction,velocity_x[d/T]", 0), 0u) << header;
  int profile_rows = 0;
  while (std::getline(profiles, line)) ++profile_rows;
  const double height = summary["final"]["height"].get<double>();
  EXPECT_NEAR(profile_rows, height / 0.2, 3);  // one row per bin of 0.2 d up to H
  std::ifstream angular(dir / "out" / "angular.csv");
  int angular_rows = -1;
  while (std::getline(angular, line)) ++angular_rows;
  EXPECT_EQ(angular_rows, 36);
  EXPECT_GT(summary["final"]["solid_fraction"].get<double>(), 0.7);

  std::ifstream series(dir / "out" / "timeseries.csv");
  std::getline(series, header);
  EXPECT_EQ(header.rfind("step,time[T],phase,shear_strain,height[d]", 0), 0u) << header;
  int shear_rows = 0;
  while (std::getline(series, line)) shear_rows += line.find(",shear,") != std::string::npos;
  EXPECT_GE(shear_rows, 15);  // one row per 0.05 of strain

  std::ifstream vtk(dir / "out" / "snapshot.vtk");
  std::getline(vtk, line);
  EXPECT_EQ(line, "# vtk DataFile Version 3.0");
  EXPECT_TRUE(fs::exists(dir / "out" / "checkpoint.bin"));
  fs::remove_all(dir);
}

TEST(Simulate, ResumeContinuesToHigherStrain) {
  const fs::path dir = scratch("resume");
  const fs::path out = dir / "out";
  ASSERT_EQ(
      run("simulate " + write_scene(dir, small_scene(2.0)).string() + " -q --out " + out.string())
          .exit_code,
      0);
  const nlohmann::json first = read_json(out / "summary.json");
  const auto steps_first = first["steps"].get<std::uint64_t>();
  const Result r = run("simulate " + write_scene(dir, small_scene(3.0)).string() +
                       " -q --resume --out " + out.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json summary = read_json(out / "summary.json");
  EXPECT_GE(summary["shear_strain"].get<double>(), 3.0);
  EXPECT_GT(summary["steps"].get<std::uint64_t>(), steps_first);
  // The observables' sums survive the resume: samples of both parts are averaged (the run is
  // too short to be steady, so everything after the burn-in is, provisionally).
  EXPECT_EQ(summary["observables"]["averaged_over"], "provisional");
  EXPECT_GE(summary["observables"]["samples"].get<int>(),
            first["observables"]["samples"].get<int>() + 19);
  fs::remove_all(dir);
}

std::string read_text(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// Starts `shearcell simulate ARGS` (stderr piped back), waits for its first progress line of
/// the shear phase, sends `signal` and returns the exit code.
int simulate_until_shearing_then(int signal, const std::vector<std::string>& args) {
  int pipe_fds[2];
  if (::pipe(pipe_fds) != 0) return -1;
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::dup2(pipe_fds[1], STDERR_FILENO);
    ::close(pipe_fds[0]);
    std::vector<char*> argv = {const_cast<char*>(SHEARCELL_CLI), const_cast<char*>("simulate")};
    for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    ::execv(SHEARCELL_CLI, argv.data());
    ::_exit(127);
  }
  ::close(pipe_fds[1]);
  std::string seen;
  char buffer[512];
  while (seen.find("shearing:") == std::string::npos) {
    const ssize_t n = ::read(pipe_fds[0], buffer, sizeof buffer);
    if (n <= 0) break;  // it ended (or failed) first: the exit code tells
    seen.append(buffer, static_cast<std::size_t>(n));
  }
  ::kill(pid, signal);
  while (::read(pipe_fds[0], buffer, sizeof buffer) > 0) {
  }
  ::close(pipe_fds[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

// Ctrl-C (SIGINT) and SIGTERM end the run after the current slice with every file written
// (status "interrupted", exit 130), and --resume continues it: the resumed run's time series
// is the uninterrupted run's byte for byte, so nothing of the trajectory is lost or doubled.
TEST(Simulate, InterruptKeepsTheRunAndResumeContinuesItExactly) {
  for (const int signal : {SIGINT, SIGTERM}) {
    SCOPED_TRACE(signal == SIGINT ? "SIGINT" : "SIGTERM");
    const fs::path dir = scratch("interrupt");
    const fs::path out = dir / "out", reference = dir / "reference";
    const fs::path scene = write_scene(dir, small_scene(1000.0));  // ends by the signal only
    ASSERT_EQ(simulate_until_shearing_then(signal, {scene.string(), "--out", out.string()}), 130);
    const nlohmann::json interrupted = read_json(out / "summary.json");
    EXPECT_EQ(interrupted["status"], "interrupted");
    EXPECT_EQ(interrupted["stop_reason"], "interrupted");
    for (const char* name : {"timeseries.csv", "checkpoint.bin", "snapshot.vtk", "control.log"})
      EXPECT_TRUE(fs::exists(out / name)) << name;
    const double strain = interrupted["shear_strain"].get<double>();
    ASSERT_GT(strain, 0.0);

    // Continue to a strain a little further, and run the same scene uninterrupted to it.
    const std::string target = "--set run.shear_strain=" + std::to_string(strain + 0.3);
    const Result resumed =
        run("simulate " + scene.string() + " -q --resume --out " + out.string() + " " + target);
    ASSERT_EQ(resumed.exit_code, 0) << resumed.output;
    const Result whole = run("simulate " + scene.string() + " -q --out " + reference.string() +
                             " " + target);
    ASSERT_EQ(whole.exit_code, 0) << whole.output;
    const nlohmann::json after = read_json(out / "summary.json");
    EXPECT_EQ(after["status"], "completed");
    EXPECT_EQ(after["provenance"]["start_time"], interrupted["provenance"]["start_time"])
        << "the run's start is its first start";
    EXPECT_TRUE(read_text(out / "timeseries.csv") == read_text(reference / "timeseries.csv"));
    EXPECT_EQ(after["steps"], read_json(reference / "summary.json")["steps"]);
    EXPECT_EQ(after["observables"], read_json(reference / "summary.json")["observables"]);
    fs::remove_all(dir);
  }
}

// --set overrides a scene key as on `submit`; on a resume, new setpoints take effect there and
// the control history (summary.json and control.log) says when and from which --set.
TEST(Simulate, SetOverridesTheSceneAndAResumedChangeIsInTheHistory) {
  const fs::path dir = scratch("set");
  const fs::path out = dir / "out";
  const fs::path scene = write_scene(dir, small_scene(1.0));
  const Result first = run("simulate " + scene.string() + " -q --out " + out.string() +
                           " --set grains.count=150 --set control.pressure=1.5");
  ASSERT_EQ(first.exit_code, 0) << first.output;
  nlohmann::json summary = read_json(out / "summary.json");
  EXPECT_EQ(summary["scene"]["grains"]["count"], 150);
  EXPECT_EQ(summary["control"]["in_effect"]["pressure"], 1.5);
  ASSERT_EQ(summary["control"]["history"].size(), 1u);
  EXPECT_EQ(summary["control"]["history"][0]["source"]["via"], "scene");

  const Result resumed = run("simulate " + scene.string() + " -q --resume --out " + out.string() +
                             " --set grains.count=150 --set control.pressure=2 " +
                             "--set run.shear_strain=1.5");
  ASSERT_EQ(resumed.exit_code, 0) << resumed.output;
  summary = read_json(out / "summary.json");
  EXPECT_EQ(summary["control"]["in_effect"]["pressure"], 2.0);
  const nlohmann::json& history = summary["control"]["history"];
  ASSERT_EQ(history.size(), 2u);
  EXPECT_EQ(history[1]["generation"], 2);
  EXPECT_EQ(history[1]["source"]["via"], "set");
  EXPECT_EQ(history[1]["source"]["keys"][0], "control.pressure=2");
  EXPECT_GE(history[1]["strain"].get<double>(), 1.0);
  EXPECT_EQ(summary["steady_state"]["detection"]["reason"], "control change, generation 2");
  // control.log holds the same history, one line per change.
  std::istringstream log(read_text(out / "control.log"));
  std::vector<nlohmann::json> lines;
  for (std::string line; std::getline(log, line);) lines.push_back(nlohmann::json::parse(line));
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_EQ(lines[1]["control"], history[1]["control"]);
  // A --set of an unknown key is refused before anything runs, naming it.
  const Result bad = run("simulate " + scene.string() + " -q --out " + (dir / "bad").string() +
                         " --set grains.colour=3");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_NE(bad.output.find("grains.colour"), std::string::npos) << bad.output;
  EXPECT_FALSE(fs::exists(dir / "bad" / "summary.json"));
  fs::remove_all(dir);
}

// A stress-controlled run below the flow threshold: the wall jams, shears almost no strain,
// and run.max_time ends the run. The result names the wall's condition and the shear time
// against max_time, and under a protocol its thresholds.
TEST(Simulate, AJammedStressControlledRunEndsAtMaxTimeAndSaysSo) {
  const fs::path dir = scratch("jammed");
  const fs::path scene = write_scene(dir, small_scene(1000));
  const Result r = run("simulate " + scene.string() + " -q --out " + (dir / "out").string() +
                       " --set control.stress_ratio=0.05 --set run.max_time=60" +
                       " --set run.sample_every_time=1 --set run.flow.window=5");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json summary = read_json(dir / "out" / "summary.json");
  EXPECT_EQ(summary["stop_reason"], "max_time");
  EXPECT_LT(summary["shear_strain"].get<double>(), 1.0) << "jammed: far from the strain cap";
  EXPECT_TRUE(std::regex_search(
      r.output, std::regex(R"(\n  flow: jammed \(I_w [0-9.e+-]+\), shear time 6[0-9] of 60\n)")))
      << r.output;
  EXPECT_EQ(r.output.find("  protocol: "), std::string::npos) << "no protocol, no thresholds";

  const Result ramp = run("simulate " + scene.string() + " -q --out " + (dir / "ramp").string() +
                          " --set control.stress_ratio=0.05 --set run.max_time=60" +
                          " --set run.sample_every_time=1 --set run.flow.window=5" +
                          " --set run.protocol.kind=ramp --set run.protocol.from=0.05" +
                          " --set run.protocol.to=0.1 --set run.protocol.rate=0.001");
  ASSERT_EQ(ramp.exit_code, 0) << ramp.output;
  EXPECT_TRUE(std::regex_search(ramp.output,
                                std::regex(R"(\n  protocol: mu_start -, mu_stop -\n)")))
      << "a ramp below the threshold measures neither: " << ramp.output;
  fs::remove_all(dir);
}

// A resumed run keeps the S/P protocol it was started with (the checkpoint holds it, with
// its clock): a scene that now names another run.protocol is refused, naming the key and
// both protocols, and the run's files are left as they were. The same protocol resumes.
TEST(Simulate, AResumeWithAnotherProtocolIsRefusedNamingRunProtocol) {
  const fs::path dir = scratch("reprotocol");
  const fs::path out = dir / "out";
  const fs::path scene = write_scene(dir, small_scene(1000));
  const std::string ramp = " --set control.stress_ratio=0.05 --set run.max_time=40" +
                           std::string(" --set run.protocol.kind=ramp --set run.protocol.from=0.05"
                                       " --set run.protocol.to=0.1 --set run.protocol.rate=0.001");
  const Result first = run("simulate " + scene.string() + " -q --out " + out.string() + ramp);
  ASSERT_EQ(first.exit_code, 0) << first.output;
  const std::string before = read_text(out / "summary.json");
  const Result other = run("simulate " + scene.string() + " -q --resume --out " + out.string() +
                           ramp + " --set run.protocol.to=0.3 --set run.max_time=80");
  EXPECT_EQ(other.exit_code, 2) << other.output;
  EXPECT_NE(other.output.find("run.protocol: the run was started with a ramp of S/P from 0.05 to "
                              "0.1 at 0.001 after a hold of 0 and a resumed run keeps it, but the "
                              "scene now asks for a ramp of S/P from 0.05 to 0.3"),
            std::string::npos)
      << other.output;
  EXPECT_EQ(read_text(out / "summary.json"), before) << "the refused resume wrote nothing";
  const Result same = run("simulate " + scene.string() + " -q --resume --out " + out.string() +
                          ramp + " --set run.max_time=60");
  ASSERT_EQ(same.exit_code, 0) << same.output;
  EXPECT_GE(read_json(out / "summary.json")["protocol"]["shear_time"].get<double>(), 60.0);
  fs::remove_all(dir);
}

// Stress control end to end (issue 18): --set control.stress_ratio replaces the scene's
// inertial number; the wall's integrated velocity is a column of the time series; a resumed
// stress-controlled run continues exactly as one never stopped (the checkpoint keeps the
// drive, V and the wall's acceleration), and summary.json says the drive in force. Bad
// stress setpoints exit 2 naming the key.
TEST(Simulate, StressControlledRunResumesExactlyAndSaysItsDrive) {
  const fs::path dir = scratch("stress");
  const fs::path out = dir / "out", reference = dir / "reference";
  const fs::path scene = write_scene(dir, small_scene(1.0));
  const std::string stress = " --set control.stress_ratio=0.4";
  const Result first = run("simulate " + scene.string() + " -q --out " + out.string() + stress);
  ASSERT_EQ(first.exit_code, 0) << first.output;
  const Result resumed = run("simulate " + scene.string() + " -q --resume --out " + out.string() +
                             stress + " --set run.shear_strain=1.5");
  ASSERT_EQ(resumed.exit_code, 0) << resumed.output;
  const Result whole = run("simulate " + scene.string() + " -q --out " + reference.string() +
                           stress + " --set run.shear_strain=1.5");
  ASSERT_EQ(whole.exit_code, 0) << whole.output;
  EXPECT_TRUE(read_text(out / "timeseries.csv") == read_text(reference / "timeseries.csv"));
  const nlohmann::json summary = read_json(out / "summary.json");
  EXPECT_EQ(summary["steps"], read_json(reference / "summary.json")["steps"]);
  EXPECT_EQ(summary["observables"], read_json(reference / "summary.json")["observables"]);
  const nlohmann::json drive = {{"pressure", 1.0}, {"gravity", 0.0}, {"stress_ratio", 0.4}};
  EXPECT_EQ(summary["control"]["in_effect"], drive);
  ASSERT_EQ(summary["control"]["history"].size(), 1u) << "the same setpoints: no change";
  EXPECT_EQ(summary["control"]["history"][0]["control"], drive);
  EXPECT_EQ(summary["scene"]["control"], drive);
  // The wall's velocity as integrated: it varies from sample to sample.
  std::istringstream lines(read_text(out / "timeseries.csv"));
  std::string header, line;
  std::getline(lines, header);
  const std::size_t at = header.find("wall_velocity[d/T]");
  ASSERT_NE(at, std::string::npos) << header;
  const auto column = static_cast<std::size_t>(std::count(header.begin(), header.begin() + at, ','));
  std::set<std::string> velocities;
  while (std::getline(lines, line)) {
    if (line.find(",shear,") == std::string::npos) continue;
    std::istringstream fields(line);
    std::string field;
    for (std::size_t k = 0; k <= column; ++k) std::getline(fields, field, ',');
    velocities.insert(field);
  }
  EXPECT_GT(velocities.size(), 10u);
  EXPECT_GT(summary["final"]["wall_velocity"].get<double>(), 0.0);

  for (const auto& [set, key] : std::vector<std::pair<std::string, std::string>>{
           {"--set control.stress_ratio=-1", "control.stress_ratio"},
           {"--set control.stress_ratio=11", "control.stress_ratio"},
           {"--set control.shear_stress=25", "control.shear_stress"},
           {"--set numerics.wall_mass=0", "numerics.wall_mass"}}) {
    const Result bad =
        run("simulate " + scene.string() + " -q --out " + (dir / "bad").string() + " " + set);
    EXPECT_EQ(bad.exit_code, 2) << set;
    EXPECT_NE(bad.output.find(key + ": "), std::string::npos) << bad.output;
  }
  EXPECT_FALSE(fs::exists(dir / "bad" / "summary.json"));
  fs::remove_all(dir);
}

// Provenance: which software and machine computed the numbers, and when (summary v4).
TEST(Simulate, SummaryRecordsItsProvenance) {
  const fs::path dir = scratch("provenance");
  const fs::path out = dir / "out";
  ASSERT_EQ(run("simulate " + write_scene(dir, small_scene(0.5)).string() + " -q --out " +
                out.string())
                .exit_code,
            0);
  const nlohmann::json summary = read_json(out / "summary.json");
  EXPECT_EQ(summary["schema"], "shearcell/summary/v4");
  const nlohmann::json& p = summary["provenance"];
  EXPECT_FALSE(p["software"]["version"].get<std::string>().empty());
  const std::string commit = p["software"]["git_commit"];
  EXPECT_TRUE(commit == "unknown" || commit.size() >= 40) << commit;
  EXPECT_FALSE(p["software"]["compiler"].get<std::string>().empty());
  EXPECT_TRUE(p["software"]["native"].is_boolean());
  EXPECT_GE(p["host"]["cores"].get<int>(), 1);
  EXPECT_FALSE(p["host"]["cpu_model"].get<std::string>().empty());
  // RFC 3339 UTC times compare as text; the run ends after it starts.
  const std::string start = p["start_time"], end = p["end_time"];
  EXPECT_EQ(start.back(), 'Z');
  EXPECT_LE(start, end);
  fs::remove_all(dir);
}

// Every offline command takes --output json (-o: --output everywhere): its result as a JSON
// document on stdout, and its errors as a JSON document too, so that a script parses both.
TEST(Simulate, OfflineCommandsSpeakJson) {
  const fs::path dir = scratch("json");
  const fs::path scene = write_scene(dir, small_scene(0.3));
  const Result simulated =
      run("simulate " + scene.string() + " -q --out " + (dir / "out").string() + " -o json");
  ASSERT_EQ(simulated.exit_code, 0) << simulated.output;
  const nlohmann::json summary = nlohmann::json::parse(simulated.output);
  EXPECT_EQ(summary, read_json(dir / "out" / "summary.json"));
  const Result drawn = run("render " + (dir / "out" / "snapshot.vtk").string() + " --out " +
                           (dir / "s.png").string() + " --output json");
  ASSERT_EQ(drawn.exit_code, 0) << drawn.output;
  const nlohmann::json picture = nlohmann::json::parse(drawn.output);
  EXPECT_GE(picture["grains"].get<int>(), 200) << "the flowing grains, and the walls";
  EXPECT_GT(picture["contacts"].get<int>(), 0);
  EXPECT_GT(picture["bytes"].get<int>(), 1000);
  const Result scene_json = run("scene " + scene.string() + " -o json");
  ASSERT_EQ(scene_json.exit_code, 0) << scene_json.output;
  EXPECT_EQ(nlohmann::json::parse(scene_json.output)["grains"]["count"], 200);
  const Result table = run("scene " + scene.string() + " -o table");
  EXPECT_NE(table.output.find("grains"), std::string::npos) << table.output;

  // Errors: a scene that is not there, a bad key, an unknown option.
  for (const std::string& args :
       {"simulate " + (dir / "none.json").string() + " --out " + (dir / "x").string(),
        "simulate " + scene.string() + " --out " + (dir / "x").string() + " --set grains.count=-4",
        "render " + (dir / "out" / "snapshot.vtk").string() + " --out " + (dir / "s.bmp").string(),
        std::string("simulate --frobnicate")}) {
    SCOPED_TRACE(args);
    const Result r = run(args + " -o json");
    EXPECT_EQ(r.exit_code, 2) << r.output;
    const nlohmann::json error = nlohmann::json::parse(r.output);  // nothing else printed
    EXPECT_EQ(error["error"]["exit_code"], 2);
    EXPECT_FALSE(error["error"]["message"].get<std::string>().empty());
  }
  fs::remove_all(dir);
}

// `shearcell completion bash` completes subcommands, their options and --output's choices
// (checked in bash itself, as a user's shell would run it); zsh gets the same through
// bashcompinit.
TEST(Simulate, CompletionScriptsCompleteTheCommandLine) {
  const Result bash = run("completion bash");
  ASSERT_EQ(bash.exit_code, 0);
  const fs::path dir = scratch("completion");
  std::ofstream(dir / "c.bash") << bash.output;
  const auto complete = [&](const std::string& words, int cword) {
    const std::string command = "bash -c 'source " + (dir / "c.bash").string() +
                                "; COMP_WORDS=(" + words + "); COMP_CWORD=" +
                                std::to_string(cword) + "; _shearcell; echo \"${COMPREPLY[*]}\"'";
    return shearcell::testing::run_shell(command).output;
  };
  EXPECT_EQ(complete("shearcell sim", 1), "simulate\n");
  EXPECT_EQ(complete("shearcell --server tcp://h:1 simulate --res", 4), "--resume\n");
  EXPECT_EQ(complete("shearcell ls -o j", 3), "json\n");
  EXPECT_NE(complete("shearcell set r-1 --", 3).find("--pressure"), std::string::npos);
  const Result zsh = run("completion zsh");
  EXPECT_EQ(zsh.exit_code, 0);
  EXPECT_NE(zsh.output.find("bashcompinit"), std::string::npos);
  EXPECT_EQ(run("completion fish").exit_code, 2);
  fs::remove_all(dir);
}

// run.target_error end to end: the run stops before its cap once the steady part gives mu*
// to the error asked, and summary.json says so with the error it promised.
TEST(Simulate, StopsAtTheRequestedPrecision) {
  const fs::path dir = scratch("precision");
  nlohmann::json scene = small_scene(40.0);
  scene["run"]["target_error"] = {{"friction", 0.015}};
  const Result r =
      run("simulate " + write_scene(dir, scene).string() + " --out " + (dir / "out").string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json summary = read_json(dir / "out" / "summary.json");
  EXPECT_EQ(summary["stop_reason"], "target_error");
  EXPECT_LT(summary["shear_strain"].get<double>(), 40.0);
  EXPECT_EQ(summary["steady_state"]["verdict"], "steady");
  EXPECT_TRUE(summary["precision"]["reached"].get<bool>());
  EXPECT_EQ(summary["precision"]["strain_needed"], 0.0);
  const nlohmann::json& friction = summary["observables"]["bulk"]["friction"];
  ASSERT_TRUE(friction["error"].is_number());
  EXPECT_LE(friction["error"].get<double>(), 0.015);
  EXPECT_EQ(summary["precision"]["targets"]["friction"]["error"], friction["error"]);
  EXPECT_NE(r.output.find("target error of friction"), std::string::npos) << r.output;
  fs::remove_all(dir);
}

TEST(Simulate, StopsOnceSteadyForTheRequestedStrain) {
  const fs::path dir = scratch("steady");
  nlohmann::json scene = small_scene(30.0);
  scene["run"]["steady_strain"] = 1.0;
  scene["steady_state"] = {{"block_strain", 0.25}};
  scene["observables"] = {{"profiles", false}, {"network", false}};
  const Result r =
      run("simulate " + write_scene(dir, scene).string() + " -q --out " + (dir / "out").string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json summary = read_json(dir / "out" / "summary.json");
  EXPECT_EQ(summary["stop_reason"], "steady_strain");
  EXPECT_EQ(summary["steady_state"]["verdict"], "steady");
  EXPECT_LT(summary["shear_strain"].get<double>(), 30.0);
  EXPECT_GE(summary["steady_state"]["steady_strain"].get<double>(), 1.0);
  EXPECT_EQ(summary["observables"]["averaged_over"], "steady");
  EXPECT_GE(summary["observables"]["from_strain"].get<double>(),
            summary["steady_state"]["steady_since"].get<double>());
  // Diagnostics that were not asked for are not computed, nor written.
  EXPECT_TRUE(summary["observables"]["bulk"].is_null());
  EXPECT_TRUE(summary["observables"]["network"].is_null());
  EXPECT_FALSE(fs::exists(dir / "out" / "profiles.csv"));
  fs::remove_all(dir);
}

TEST(Simulate, BadSceneExitsTwoNamingTheKey) {
  const fs::path dir = scratch("bad");
  nlohmann::json scene = small_scene(1.0);
  scene["material"] = {{"restitution", 1.5}};
  const Result r =
      run("simulate " + write_scene(dir, scene).string() + " --out " + (dir / "out").string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("material.restitution"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir / "out" / "summary.json"));
  fs::remove_all(dir);
}

TEST(Simulate, BlowUpExitsThreeWithTheCauseInSummary) {
  const fs::path dir = scratch("blowup");
  nlohmann::json scene = small_scene(1.0);
  // The largest step accepted at e = 0.1 (physical_limits.h), above gear3's limit there.
  scene["numerics"] = {{"time_step", 0.0625}};
  const Result r =
      run("simulate " + write_scene(dir, scene).string() + " -q --out " + (dir / "out").string());
  EXPECT_EQ(r.exit_code, 3) << r.output;
  const nlohmann::json summary = read_json(dir / "out" / "summary.json");
  EXPECT_EQ(summary["status"], "failed");
  EXPECT_NE(summary["error"].get<std::string>().find("time step"), std::string::npos);
  fs::remove_all(dir);
}

TEST(Simulate, AbsurdInputsAreRefusedNamingTheKeyAndWhy) {
  // Values no physical scene needs, which once reached invariants inside the simulation (an
  // uncaught exception, a grid sized from 1e292, NaN from dt^3 overflowing) or never ended:
  // each is refused before anything runs (exit 2), naming its key and the reason.
  const std::vector<std::pair<nlohmann::json, std::string>> absurd = {
      {{{"control", {{"gravity", 1e300}}}}, "control.gravity"},
      {{{"control", {{"pressure", 1e300}}}}, "control.pressure"},
      {{{"control", {{"pressure", 1e-320}}}}, "control.pressure"},
      {{{"control", {{"wall_velocity", 1e300}}}}, "control.wall_velocity"},
      {{{"control", {{"wall_velocity", 0}}}}, "control.wall_velocity"},
      {{{"control", {{"inertial_number", 10}}}}, "control.inertial_number"},
      {{{"numerics", {{"pressure_damping", 1e-300}}}}, "numerics.pressure_damping"},
      {{{"numerics", {{"time_step", 1.0}}}}, "numerics.time_step"},
      {{{"material", {{"restitution", 1e-320}}}}, "material.restitution"},
      {{{"material", {{"friction", 1e308}}}}, "material.friction"},
      {{{"material", {{"kappa", 1e308}}}}, "material.kappa"},
      {{{"observables", {{"bin_width", 1e-320}}}}, "observables.bin_width"},
      {{{"steady_state", {{"block_strain", 1e-320}}}}, "steady_state.block_strain"},
      {{{"run", {{"shear_strain", 1e308}}}}, "run.shear_strain"},
  };
  for (const auto& [extreme, key] : absurd) {
    SCOPED_TRACE(extreme.dump());
    const fs::path dir = scratch("absurd");
    nlohmann::json scene = small_scene(0.3);
    if (extreme.contains("control") && extreme["control"].contains("wall_velocity"))
      scene["control"].erase("inertial_number");
    for (const auto& [section, values] : extreme.items())
      for (const auto& [k, value] : values.items()) scene[section][k] = value;
    const Result r =
        run("simulate " + write_scene(dir, scene).string() + " -q --out " + (dir / "out").string());
    EXPECT_EQ(r.exit_code, 2) << r.output;
    EXPECT_NE(r.output.find(key + ": "), std::string::npos) << r.output;
    // A reason follows the bound: "must be in [a, b], got x: <why>" or a sentence of its own.
    EXPECT_GT(r.output.size(), key.size() + 60) << r.output;
    EXPECT_FALSE(fs::exists(dir / "out" / "summary.json"));
    fs::remove_all(dir);
  }
}

TEST(Simulate, ExtremeButAcceptedInputsEndCleanly) {
  // At the edges of what is accepted: a layer whose weight nearly reaches the stiffness's
  // limit, a nearly undamped wall, the softest and the most dissipative grains. Each ends
  // completed or stopped by the guard with its message (exit 3), never a crash, and no
  // infinite number or NaN outside the cells the format leaves undefined (the central-layer
  // columns during preparation) may be written.
  const std::vector<nlohmann::json> extremes = {
      {{"control", {{"gravity", 70}}}},
      {{"numerics", {{"pressure_damping", 1e-3}}}},
      {{"material", {{"kappa", 10}}}},
      {{"material", {{"restitution", 1e-3}}}},
  };
  for (const nlohmann::json& extreme : extremes) {
    SCOPED_TRACE(extreme.dump());
    const fs::path dir = scratch("extreme");
    nlohmann::json scene = small_scene(0.3);
    for (const auto& [section, values] : extreme.items())
      for (const auto& [key, value] : values.items()) scene[section][key] = value;
    const Result r =
        run("simulate " + write_scene(dir, scene).string() + " -q --out " + (dir / "out").string());
    EXPECT_TRUE(r.exit_code == 0 || r.exit_code == 3) << r.exit_code << ": " << r.output;
    if (r.exit_code == 3)
      EXPECT_NE(r.output.find("simulation blew up at step"), std::string::npos) << r.output;
    EXPECT_EQ(read_json(dir / "out" / "summary.json")["status"],
              r.exit_code == 0 ? "completed" : "failed");
    std::ifstream series(dir / "out" / "timeseries.csv");
    std::string line;
    std::getline(series, line);
    while (std::getline(series, line)) {
      EXPECT_EQ(line.find("inf"), std::string::npos) << line;
      // step .. contacts (the first ten columns) are always defined.
      std::stringstream cells(line);
      std::string cell;
      for (int k = 0; k < 10 && std::getline(cells, cell, ','); ++k)
        EXPECT_NE(cell, "nan") << "column " << k << ": " << line;
    }
    if (fs::exists(dir / "out" / "snapshot.vtk")) {
      std::ifstream vtk(dir / "out" / "snapshot.vtk");
      const std::string text((std::istreambuf_iterator<char>(vtk)), {});
      EXPECT_EQ(text.find("nan"), std::string::npos);
      EXPECT_EQ(text.find("inf"), std::string::npos);
    }
    fs::remove_all(dir);
  }
}

TEST(Simulate, ShippedExamplesAreValidScenes) {
  for (const auto& entry : fs::directory_iterator(SHEARCELL_EXAMPLES_DIR)) {
    const Result r = run("scene " + entry.path().string());
    EXPECT_EQ(r.exit_code, 0) << entry.path() << ": " << r.output;
  }
}

}  // namespace
