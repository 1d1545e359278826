// The headless sweep without Slurm: `shearcell sweep --emit-slurm-array DIR` writes a batch
// script, its tasks are run here one after another as Slurm would run them
// (SLURM_ARRAY_TASK_ID=K bash DIR/sweep.sbatch), and `sweep --collect DIR` must tabulate
// exactly what the daemon's sweep tabulates for the same sweep file (the runs are
// deterministic: the same scene gives the same trajectory in both). The run on a real Slurm
// cluster is tests/cluster/test_slurm_array.sh.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "cli_process.h"
#include "daemon_process.h"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using shearcell::testing::CliResult;
using shearcell::daemon_test::read_text;
using shearcell::testing::run_cli;
using shearcell::testing::run_shell;

/// Three points of a 100-grain scene, a strain of 0.5 each (about a second), I swept: the
/// tables and the fits.
fs::path write_sweep(const fs::path& dir) {
  const json sweep = {{"name", "headless-test"},
                      {"base",
                       {{"grains", {{"count", 100}}},
                        {"cell", {{"length", 10}}},
                        {"preparation", {{"window", 1}}},
                        {"run", {{"shear_strain", 0.5}, {"sample_every_strain", 0.05}}}}},
                      {"grid", {{"control.inertial_number", {0.05, 0.1, 0.2}}}}};
  const fs::path path = dir / "sweep.json";
  std::ofstream(path) << sweep.dump(2);
  return path;
}

/// A results file with the run column dropped: the daemon names runs r-..., the headless
/// sweep points/KKK; every other cell, and the fits, must be the same.
std::string without_run_column(const std::string& text, char separator) {
  std::istringstream in(text);
  std::string line, out;
  bool fits = false;  // results.md's fit table, after "## Fits", has no run column
  while (std::getline(in, line)) {
    fits = fits || line.rfind("## ", 0) == 0;
    if (fits) {
      out += line + "\n";
      continue;
    }
    // csv: index,run,...; md rows: | index | run | ...
    const std::size_t skip = separator == ',' ? 1 : 2;
    std::size_t from = std::string::npos, at = 0;
    for (std::size_t k = 0; k < skip + 1 && at != std::string::npos; ++k) {
      at = line.find(separator, k == 0 ? 0 : at + 1);
      if (k == skip - 1) from = at;
    }
    if (line.rfind(separator == ',' ? "" : "|", 0) == 0 && from != std::string::npos &&
        at != std::string::npos)
      line.erase(from, at - from);
    out += line + "\n";
  }
  return out;
}

int count_of(const std::string& text, const std::string& what) {
  int n = 0;
  for (std::size_t at = text.find(what); at != std::string::npos; at = text.find(what, at + 1))
    ++n;
  return n;
}

TEST(SweepHeadless, TasksRunLocallyThenCollectTabulateAsTheDaemonSweep) {
  const fs::path dir = shearcell::testing::scratch_directory("sweep_headless");
  const fs::path sweep = write_sweep(dir);
  const fs::path root = dir / "array";

  const CliResult emitted = run_cli("sweep " + sweep.string() + " --emit-slurm-array " +
                                    root.string() + " -o json");
  ASSERT_EQ(emitted.exit_code, 0) << emitted.output;
  const std::string script = read_text(root / "sweep.sbatch");
  EXPECT_NE(script.find("#SBATCH --array=0-2\n"), std::string::npos) << script;
  EXPECT_NE(script.find("#SBATCH --job-name=shearcell-headless-test\n"), std::string::npos);
  EXPECT_NE(script.find("#SBATCH --cpus-per-task=1\n"), std::string::npos);  // numerics.threads
  EXPECT_TRUE(std::regex_search(script, std::regex(R"(#SBATCH --mem=[1-9][0-9]*M\n)"))) << script;
  EXPECT_TRUE(std::regex_search(script, std::regex(R"(#SBATCH --time=[0-9]+-[0-9]{2}:[0-9]{2}:00\n)")))
      << script;
  EXPECT_TRUE(fs::is_directory(root / "logs"));  // Slurm does not create it

  // The tasks, one after another, as the array's tasks run them.
  for (int k = 0; k < 3; ++k) {
    const CliResult task = run_shell("SLURM_ARRAY_TASK_ID=" + std::to_string(k) + " bash " +
                                     (root / "sweep.sbatch").string() + " 2>&1");
    ASSERT_EQ(task.exit_code, 0) << "task " << k << ": " << task.output;
  }
  // Each task's directory holds what an offline simulate writes, and which point it is.
  for (const char* file : {"summary.json", "timeseries.csv", "checkpoint.bin", "snapshot.vtk",
                           "scene.json", "point.json"})
    EXPECT_TRUE(fs::exists(root / "points" / "001" / file)) << file;
  const json point = json::parse(read_text(root / "points" / "002" / "point.json"));
  EXPECT_EQ(point["index"], 2);
  EXPECT_EQ(point["values"]["control.inertial_number"], 0.2);

  const CliResult collected = run_cli("sweep " + sweep.string() + " --collect " + root.string());
  ASSERT_EQ(collected.exit_code, 0) << collected.output;
  const std::string csv = read_text(root / "results.csv"), md = read_text(root / "results.md");
  EXPECT_EQ(count_of(csv, ",SUCCEEDED,"), 3) << csv;
  EXPECT_NE(csv.find("\n1,points/001,0.1,SUCCEEDED,"), std::string::npos) << csv;
  EXPECT_NE(md.find("mu_min = "), std::string::npos) << md;  // I swept: the fits

  // The same sweep on the daemon (threads executor): the same tables.
  const fs::path daemon_dir = shearcell::daemon_test::scratch("sweep_daemon");
  shearcell::daemon_test::Daemon daemon(daemon_dir, daemon_dir / "data");
  daemon.start();
  ASSERT_FALSE(::testing::Test::HasFatalFailure());
  const fs::path on_daemon = dir / "daemon";
  const CliResult swept = run_cli("sweep " + sweep.string() + " --out " + on_daemon.string() +
                                  " --server " + daemon.zmq_endpoint("control"));
  daemon.terminate();
  fs::remove_all(daemon_dir);
  ASSERT_EQ(swept.exit_code, 0) << swept.output;
  const std::string daemon_csv = read_text(on_daemon / "results.csv");
  EXPECT_EQ(count_of(daemon_csv, ",SUCCEEDED,"), 3) << daemon_csv;
  EXPECT_EQ(without_run_column(csv, ','), without_run_column(daemon_csv, ','));
  EXPECT_EQ(without_run_column(md, '|'), without_run_column(read_text(on_daemon / "results.md"), '|'));

  // A point gone (a task that never ran) and one failed: collect says which, and still tabulates.
  fs::remove(root / "points" / "001" / "summary.json");
  json failed = json::parse(read_text(root / "points" / "002" / "summary.json"));
  failed["status"] = "failed";
  failed["error"] = "blow-up at step 1234";
  std::ofstream(root / "points" / "002" / "summary.json") << failed.dump(2);
  const CliResult partial = run_cli("sweep " + sweep.string() + " --collect " + root.string() +
                                    " --out " + (dir / "partial").string());
  EXPECT_EQ(partial.exit_code, 3) << partial.output;
  EXPECT_NE(partial.output.find("point 1 (control.inertial_number=0.1): MISSING: no "),
            std::string::npos)
      << partial.output;
  EXPECT_NE(partial.output.find("point 2 (control.inertial_number=0.2): FAILED: blow-up at step 1234"),
            std::string::npos)
      << partial.output;
  EXPECT_NE(partial.output.find("2 of 3 points did not succeed"), std::string::npos);
  const std::string partial_csv = read_text(dir / "partial" / "results.csv");
  EXPECT_NE(partial_csv.find("\n1,points/001,0.1,MISSING,"), std::string::npos) << partial_csv;
  EXPECT_NE(partial_csv.find("\n2,points/002,0.2,FAILED,"), std::string::npos) << partial_csv;
  // The sweep file changed since the points ran (another seed): their results are not its.
  json changed = json::parse(read_text(sweep));
  changed["base"]["seed"] = 7;
  std::ofstream(dir / "changed.json") << changed.dump(2);
  const CliResult stale = run_cli("sweep " + (dir / "changed.json").string() + " --collect " +
                                  root.string() + " --out " + (dir / "stale").string());
  EXPECT_EQ(stale.exit_code, 3) << stale.output;
  EXPECT_NE(stale.output.find("point 0 (control.inertial_number=0.05): STALE: "), std::string::npos)
      << stale.output;
  fs::remove_all(dir);
}

std::vector<std::string> split(const std::string& line, char separator) {
  std::vector<std::string> cells(1);  // "a,," is three cells, the last ones empty
  for (const char c : line) {
    if (c == separator)
      cells.emplace_back();
    else
      cells.back().push_back(c);
  }
  if (separator == '\n' && cells.back().empty()) cells.pop_back();  // the file's last newline
  return cells;
}

// "replicas": 3 runs each point with seeds 1, 2 and 3 (a last grid axis), and collect
// combines them: replicas.csv's mean and error are the mean of the three summaries' values
// and their standard deviation over sqrt(3), which the fits then use (one point per I).
TEST(SweepHeadless, ReplicasRunAsSeedsAndAreCombinedFromTheirScatter) {
  const fs::path dir = shearcell::testing::scratch_directory("sweep_replicas");
  json doc = json::parse(read_text(write_sweep(dir)));
  doc["name"] = "replicas-test";
  doc["grid"] = {{"control.inertial_number", {0.05, 0.2}}};
  doc["replicas"] = 3;
  const fs::path sweep = dir / "replicas.json";
  std::ofstream(sweep) << doc.dump(2);
  const fs::path root = dir / "array";
  const CliResult emitted = run_cli("sweep " + sweep.string() + " --emit-slurm-array " + root.string());
  ASSERT_EQ(emitted.exit_code, 0) << emitted.output;
  EXPECT_NE(read_text(root / "sweep.sbatch").find("#SBATCH --array=0-5\n"), std::string::npos);
  for (int k = 0; k < 6; ++k) {
    const CliResult task = run_shell("SLURM_ARRAY_TASK_ID=" + std::to_string(k) + " bash " +
                                     (root / "sweep.sbatch").string() + " 2>&1");
    ASSERT_EQ(task.exit_code, 0) << "task " << k << ": " << task.output;
  }
  // The seed varies fastest: points 3, 4, 5 are I = 0.2 with seeds 1, 2, 3.
  const json point4 = json::parse(read_text(root / "points" / "004" / "point.json"));
  EXPECT_EQ(point4["values"]["control.inertial_number"], 0.2);
  EXPECT_EQ(point4["values"]["seed"], 2);
  EXPECT_EQ(json::parse(read_text(root / "points" / "004" / "scene.json"))["seed"], 2);

  const CliResult collected = run_cli("sweep " + sweep.string() + " --collect " + root.string());
  ASSERT_EQ(collected.exit_code, 0) << collected.output;
  const std::string md = read_text(root / "results.md");
  EXPECT_NE(md.find("## Replicas combined"), std::string::npos) << md;
  EXPECT_NE(md.find("| all (2) | mu_min = "), std::string::npos) << md;  // combined points
  const std::vector<std::string> lines = split(read_text(root / "replicas.csv"), '\n');
  ASSERT_EQ(lines.size(), 3u);
  const std::vector<std::string> header = split(lines[0], ',');
  const auto column = [&](const std::string& name) {
    return static_cast<std::size_t>(std::find(header.begin(), header.end(), name) - header.begin());
  };
  ASSERT_LT(column("friction_error"), header.size()) << lines[0];
  for (int group = 0; group < 2; ++group) {
    const std::vector<std::string> row = split(lines[1 + group], ',');
    ASSERT_EQ(row.size(), header.size()) << lines[1 + group];
    EXPECT_EQ(row[column("replicas")], "3");
    EXPECT_EQ(row[column("succeeded")], "3");
    for (const char* name : {"friction", "solid_fraction"}) {
      std::vector<double> v;
      for (int seed = 0; seed < 3; ++seed) {
        char sub[8];
        std::snprintf(sub, sizeof sub, "%03d", 3 * group + seed);
        const json summary = json::parse(read_text(root / "points" / sub / "summary.json"));
        v.push_back(summary["observables"]["bulk"][name]["value"].get<double>());
      }
      const double mean = (v[0] + v[1] + v[2]) / 3;
      double sq = 0;
      for (double x : v) sq += (x - mean) * (x - mean);
      const double error = std::sqrt(sq / 2 / 3);
      EXPECT_NEAR(std::stod(row[column(name)]), mean, 1e-5 * std::abs(mean)) << name;
      EXPECT_NEAR(std::stod(row[column(std::string(name) + "_error")]), error, 1e-5 * error + 1e-12)
          << name;
      EXPECT_EQ(row[column(std::string(name) + "_dof")], "2");
      EXPECT_GT(error, 0) << name << ": the seeds are different samples";
    }
  }
  fs::remove_all(dir);
}

// Replicas that cannot be: fewer than two, not an integer, or beside a swept seed.
TEST(SweepHeadless, BadReplicasAreRefusedSayingWhy) {
  const fs::path dir = shearcell::testing::scratch_directory("sweep_replicas_bad");
  const json base = json::parse(read_text(write_sweep(dir)));
  const auto refused = [&](const json& replicas, const json& grid, const std::string& why) {
    json doc = base;
    doc["replicas"] = replicas;
    if (!grid.is_null()) doc["grid"] = grid;
    std::ofstream(dir / "bad.json") << doc.dump(2);
    const CliResult r = run_cli("sweep " + (dir / "bad.json").string() + " --emit-slurm-array " +
                                (dir / "a").string());
    EXPECT_EQ(r.exit_code, 2) << r.output;
    EXPECT_NE(r.output.find(why), std::string::npos) << r.output;
  };
  refused(1, nullptr, "replicas: an integer from 2 to 100 (seeds per point), got 1");
  refused("3", nullptr, "replicas: an integer from 2 to 100 (seeds per point), got \"3\"");
  refused(101, nullptr, "got 101");
  refused(3, json{{"seed", {1, 2}}}, "replicas and grid.seed exclude each other");
  fs::remove_all(dir);
}

TEST(SweepHeadless, BadIndexAndOptionsAreRefusedNamingWhatIsWrong) {
  const fs::path dir = shearcell::testing::scratch_directory("sweep_headless_bad");
  const fs::path sweep = write_sweep(dir);
  const CliResult beyond =
      run_cli("simulate " + sweep.string() + " --index 3 --out " + (dir / "p").string());
  EXPECT_EQ(beyond.exit_code, 2) << beyond.output;
  EXPECT_NE(beyond.output.find("--index 3: out of range; sweep headless-test"), std::string::npos)
      << beyond.output;
  EXPECT_NE(beyond.output.find("has 3 points, 0 to 2"), std::string::npos) << beyond.output;
  EXPECT_FALSE(fs::exists(dir / "p"));  // nothing written for a point that is not there
  const CliResult negative =
      run_cli("simulate " + sweep.string() + " --index -1 --out " + (dir / "p").string());
  EXPECT_EQ(negative.exit_code, 2) << negative.output;
  EXPECT_NE(negative.output.find("--index"), std::string::npos) << negative.output;
  // --index reads a sweep file: a scene is refused with the sweep reader's message.
  std::ofstream(dir / "scene.json") << R"({"grains": {"count": 100}})";
  const CliResult scene = run_cli("simulate " + (dir / "scene.json").string() +
                                  " --index 0 --out " + (dir / "p").string());
  EXPECT_EQ(scene.exit_code, 2) << scene.output;
  EXPECT_NE(scene.output.find("grains: unknown key"), std::string::npos) << scene.output;
  const CliResult with_set = run_cli("simulate " + sweep.string() + " --index 0 --set seed=3 --out " +
                                     (dir / "p").string());
  EXPECT_EQ(with_set.exit_code, 2) << with_set.output;
  EXPECT_NE(with_set.output.find("--set is not allowed"), std::string::npos) << with_set.output;

  const std::string emit = "sweep " + sweep.string() + " --emit-slurm-array " + (dir / "a").string();
  const CliResult partition = run_cli(emit + " --partition 'a b'");
  EXPECT_EQ(partition.exit_code, 2) << partition.output;
  EXPECT_NE(partition.output.find("--partition: letters, digits"), std::string::npos)
      << partition.output;
  EXPECT_NE(partition.output.find("got \"a b\""), std::string::npos) << partition.output;
  const CliResult out = run_cli(emit + " --out " + (dir / "elsewhere").string());
  EXPECT_EQ(out.exit_code, 2) << out.output;
  EXPECT_NE(out.output.find("--out: not with --emit-slurm-array"), std::string::npos) << out.output;
  const CliResult cpus = run_cli("sweep " + sweep.string() + " --cpus-per-task 2");
  EXPECT_EQ(cpus.exit_code, 2) << cpus.output;  // only with --emit-slurm-array
  EXPECT_NE(cpus.output.find("--emit-slurm-array"), std::string::npos) << cpus.output;
  const CliResult both = run_cli(emit + " --collect " + (dir / "a").string());
  EXPECT_EQ(both.exit_code, 2) << both.output;
  // --submit without Slurm's client: said, and the script is still there to submit by hand.
  const CliResult no_sbatch = run_shell("env PATH=/nonexistent " SHEARCELL_CLI " " + emit +
                                        " --submit 2>&1");
  EXPECT_EQ(no_sbatch.exit_code, 1) << no_sbatch.output;
  EXPECT_NE(no_sbatch.output.find("--submit: sbatch not found"), std::string::npos)
      << no_sbatch.output;
  EXPECT_TRUE(fs::exists(dir / "a" / "sweep.sbatch"));
  // Collect where nothing ran.
  const CliResult nothing = run_cli("sweep " + sweep.string() + " --collect " + (dir / "none").string());
  EXPECT_EQ(nothing.exit_code, 4) << nothing.output;
  EXPECT_NE(nothing.output.find("/none/points is not a directory"), std::string::npos)
      << nothing.output;
  fs::remove_all(dir);
}

}  // namespace
