// Where a run's numbers come from: the software that computed them (version, git commit,
// compiler and flags, fixed at build time by proto/build_info.cmake) and the machine (host
// name, CPU model, cores). summary.json (v4) and the run resource carry it (OUTPUTS.md).
#pragma once

#include <nlohmann/json.hpp>
#include <string>

namespace shearcell::proto {

struct Software {
  std::string version;     ///< the project's version, "0.1.0"
  std::string git_commit;  ///< 40 hex digits, "-dirty" with uncommitted changes; or "unknown"
  std::string compiler;    ///< "GNU 12.2.0"
  std::string flags;       ///< the core's compile flags, "-O3 -DNDEBUG ... -march=native"
  std::string build_type;  ///< "Release"
  bool native = false;     ///< compiled for the build machine's CPU (-march=native)
};

struct Host {
  std::string name;       ///< the host name
  std::string cpu_model;  ///< /proc/cpuinfo's "model name", or "unknown"
  unsigned cores = 0;     ///< hardware threads the process may use
};

Software this_software();
Host this_host();

/// {"software": {version, git_commit, compiler, flags, build_type, native},
///  "host": {name, cpu_model, cores}}.
nlohmann::json provenance_json();

}  // namespace shearcell::proto
