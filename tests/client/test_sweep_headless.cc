// The headless sweep without Slurm: `shearcell sweep --emit-slurm-array DIR` writes a batch
// script, its tasks are run here one after another as Slurm would run them
// (SLURM_ARRAY_TASK_ID=K bash DIR/sweep.sbatch), and `sweep --collect DIR` must tabulate
// exactly what the daemon's sweep tabulates for the same sweep file (the runs are
// deterministic: the same scene gives the same trajectory in both). The run on a real Slurm
// cluster is tests/cluster/test_slurm_array.sh.
#include <gtest/gtest.h>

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
