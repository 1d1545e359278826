#include "shearcell/proto/provenance.h"

#include <sched.h>
#include <unistd.h>

#include <fstream>
#include <thread>

#include "shearcell/proto/build_info.h"

namespace shearcell::proto {

Software this_software() {
  return {SHEARCELL_VERSION,   SHEARCELL_GIT_COMMIT,   SHEARCELL_COMPILER,
          SHEARCELL_CXX_FLAGS, SHEARCELL_BUILD_TYPE, SHEARCELL_NATIVE != 0};
}

Host this_host() {
  Host h;
  char name[256] = {};
  h.name = ::gethostname(name, sizeof name - 1) == 0 ? name : "unknown";
  h.cpu_model = "unknown";
  std::ifstream cpuinfo("/proc/cpuinfo");
  for (std::string line; std::getline(cpuinfo, line);) {
    if (line.rfind("model name", 0) == 0) {
      const std::size_t colon = line.find(':');
      if (colon != std::string::npos) h.cpu_model = line.substr(line.find_first_not_of(' ', colon + 1));
      break;
    }
  }
  cpu_set_t set;
  h.cores = ::sched_getaffinity(0, sizeof set, &set) == 0
                ? static_cast<unsigned>(CPU_COUNT(&set))
                : std::thread::hardware_concurrency();
  return h;
}

nlohmann::json provenance_json() {
  const Software s = this_software();
  const Host h = this_host();
  return {{"software",
           {{"version", s.version},
            {"git_commit", s.git_commit},
            {"compiler", s.compiler},
            {"flags", s.flags},
            {"build_type", s.build_type},
            {"native", s.native}}},
          {"host", {{"name", h.name}, {"cpu_model", h.cpu_model}, {"cores", h.cores}}}};
}

}  // namespace shearcell::proto
