// Running the `shearcell` binary from a test, and scratch directories for its outputs.
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>

namespace shearcell::testing {

struct CliResult {
  int exit_code;
  std::string output;  ///< stdout and stderr together
};

/// Runs a shell command line and collects its stdout (redirect stderr yourself).
inline CliResult run_shell(const std::string& command) {
  FILE* pipe = popen(command.c_str(), "r");
  std::string output;
  char buffer[4096];
  while (std::size_t n = fread(buffer, 1, sizeof buffer, pipe)) output.append(buffer, n);
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, output};
}

/// Runs SHEARCELL_CLI with `arguments` (a shell command line) and collects its output.
inline CliResult run_cli(const std::string& arguments) {
  return run_shell(std::string(SHEARCELL_CLI) + " " + arguments + " 2>&1");
}

/// A fresh, empty directory under the system's temporary directory, unique per process.
inline std::filesystem::path scratch_directory(const std::string& name) {
  const std::filesystem::path dir = std::filesystem::temp_directory_path() /
                                    ("shearcell_test_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

}  // namespace shearcell::testing
