// Running a shell command line from a test: its exit code and its stdout.
#pragma once

#include <sys/wait.h>

#include <cstdio>
#include <string>

namespace shearcell::testing {

struct CliResult {
  int exit_code;
  std::string output;  ///< stdout (redirect stderr yourself)
};

/// Runs a shell command line and collects its stdout (redirect stderr yourself).
inline CliResult run_shell(const std::string& command) {
  FILE* pipe = popen(command.c_str(), "r");
  std::string output;
  if (!pipe) return {-1, output};
  char buffer[4096];
  while (std::size_t n = fread(buffer, 1, sizeof buffer, pipe)) output.append(buffer, n);
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, output};
}

}  // namespace shearcell::testing
