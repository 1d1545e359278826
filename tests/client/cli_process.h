// Running the `shearcell` binary from a test, and scratch directories for its outputs.
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>

#include "run_shell.h"

namespace shearcell::testing {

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
