// What the executor tests compare (tests/server/test_daemon_executor.cc,
// tests/cluster/test_daemon_slurm.cc): the files of a run that do not depend on wall clocks,
// and those of the same scenes run uninterrupted on a threads daemon.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "daemon_process.h"

namespace shearcell::daemon_test {

/// 100 grains in a cell of length 10, sheared to `strain` (about 0.25 s per unit on one core).
inline json tiny_run_scene(double strain, std::uint64_t seed = 1) {
  return {{"seed", seed},
          {"grains", {{"count", 100}}},
          {"cell", {{"length", 10}}},
          {"preparation", {{"window", 1}}},
          {"run", {{"shear_strain", strain}}}};
}

/// The files a run ends with that do not depend on wall clocks.
inline std::map<std::string, std::string> trajectory_files(const fs::path& data_root,
                                                           const std::string& id) {
  std::map<std::string, std::string> files;
  for (const char* name : {"timeseries.csv", "profiles.csv", "angular.csv", "snapshot.vtk"})
    files[name] = read_text(data_root / "runs" / id / name);
  return files;
}

/// Uninterrupted runs of `scenes` on a threads daemon: their files, in order.
inline std::vector<std::map<std::string, std::string>> threads_reference(
    const std::vector<json>& scenes) {
  const fs::path dir = scratch("threads_reference");
  Daemon d(dir, dir / "data");
  d.start();
  auto c = d.client();
  std::vector<std::string> ids;
  for (const json& s : scenes) ids.push_back(submit(c, {{"scene", s}})["metadata"]["id"]);
  std::vector<std::map<std::string, std::string>> files;
  for (const std::string& id : ids) {
    wait_state(c, id, "SUCCEEDED", 120s);
    files.push_back(trajectory_files(d.data_root(), id));
  }
  return files;
}

}  // namespace shearcell::daemon_test
