# Benchmarks (not tests): Google Benchmark from Debian's libbenchmark-dev, when installed.
find_package(benchmark CONFIG QUIET)
if(benchmark_FOUND)
  add_executable(bench_observables bench_observables.cc)
  target_link_libraries(bench_observables PRIVATE shearcell::core benchmark::benchmark)
endif()
