# Benchmarks (not tests): Google Benchmark from Debian's libbenchmark-dev, when installed.
find_package(benchmark CONFIG QUIET)
if(benchmark_FOUND)
  add_executable(bench_observables bench_observables.cc)
  target_link_libraries(bench_observables PRIVATE shearcell::core benchmark::benchmark)
  # The stages of one step, one by one.
  add_executable(bench_stages bench_stages.cc)
  target_link_libraries(bench_stages PRIVATE shearcell::core shearcell::proto benchmark::benchmark)
  target_compile_definitions(bench_stages PRIVATE
    SHEARCELL_EXAMPLES_DIR="${PROJECT_SOURCE_DIR}/examples")
endif()

# The steady-state monitor's false-alarm rate and detection delay on AR(1) noise (not a test).
add_executable(monitor_rates monitor_rates.cc)
target_link_libraries(monitor_rates PRIVATE shearcell::core CLI11::CLI11)
target_include_directories(monitor_rates PRIVATE ${PROJECT_SOURCE_DIR}/tests/core)
add_executable(monitor_replay monitor_replay.cc)
target_link_libraries(monitor_replay PRIVATE shearcell::core CLI11::CLI11)

# The daemon measured end to end (not a test, no Google Benchmark): control latency, stream
# throughput, cost against the offline runner. bench/daemon_measure.sh builds and runs it.
find_package(cppzmq CONFIG REQUIRED)
find_package(Threads REQUIRED)
add_executable(daemon_measure daemon_measure.cc)
target_link_libraries(daemon_measure PRIVATE PkgConfig::HTTPLIB cppzmq CLI11::CLI11
  nlohmann_json::nlohmann_json Threads::Threads)
target_compile_definitions(daemon_measure PRIVATE
  SHEARCELLD="$<TARGET_FILE:shearcelld>"
  SHEARCELL="$<TARGET_FILE:shearcell>"
  SHEARCELL_EXAMPLES_DIR="${PROJECT_SOURCE_DIR}/examples")
# The daemon as a child process: tests/server/daemon_process.h (its layer without Google Test).
target_include_directories(daemon_measure PRIVATE ${PROJECT_SOURCE_DIR}/tests/server)
add_dependencies(daemon_measure shearcelld shearcell)

# Side by side with LAMMPS (not a test): the same prepared state written as a LAMMPS data
# file and input, and continued by shearcell. bench/vs_lammps.sh builds and runs it.
add_executable(lammps_scene lammps_scene.cc)
target_link_libraries(lammps_scene PRIVATE shearcell::core shearcell::proto CLI11::CLI11)

# Whole-scene throughput against n, integrator, diagnostics and threads (bench_scene.cc).
add_executable(bench_scene bench_scene.cc)
target_link_libraries(bench_scene PRIVATE shearcell::core shearcell::proto CLI11::CLI11
  nlohmann_json::nlohmann_json)
target_compile_definitions(bench_scene PRIVATE
  SHEARCELL_EXAMPLES_DIR="${PROJECT_SOURCE_DIR}/examples")

# The step counted by valgrind's callgrind (step_instructions.cc, bench/instructions.sh).
add_executable(step_instructions step_instructions.cc)
target_link_libraries(step_instructions PRIVATE shearcell::core shearcell::proto CLI11::CLI11)
target_compile_definitions(step_instructions PRIVATE
  SHEARCELL_EXAMPLES_DIR="${PROJECT_SOURCE_DIR}/examples")

# What a second thread pays to talk to the first (core_latency.cc): docs/performance.md, Threads.
add_executable(core_latency core_latency.cc)
target_link_libraries(core_latency PRIVATE shearcell::core CLI11::CLI11 Threads::Threads)
target_include_directories(core_latency PRIVATE ${PROJECT_SOURCE_DIR}/core/src)
