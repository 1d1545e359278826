# SQLite too: one test edits the index behind the store's back to stage a crash.
find_package(SQLite3 REQUIRED)

add_executable(test_server_run_store test_run_store.cc)
target_link_libraries(test_server_run_store PRIVATE shearcell::server_store SQLite::SQLite3
  GTest::gtest_main)
gtest_discover_tests(test_server_run_store)

add_executable(test_server_event_bus test_event_bus.cc)
target_link_libraries(test_server_event_bus PRIVATE shearcell::server_engine GTest::gtest_main)
gtest_discover_tests(test_server_event_bus)

add_executable(test_server_run_engine test_run_engine.cc)
target_link_libraries(test_server_run_engine PRIVATE shearcell::server_engine GTest::gtest_main)
gtest_discover_tests(test_server_run_engine)

# A full disk (injected ENOSPC) and deletes that answer at once (issue 14).
add_executable(test_server_run_engine_storage test_run_engine_storage.cc)
target_link_libraries(test_server_run_engine_storage PRIVATE shearcell::server_engine
  GTest::gtest_main)
gtest_discover_tests(test_server_run_engine_storage PROPERTIES TIMEOUT 300)

# The ZeroMQ request envelope alone (its fuzz target: fuzz/zmq_envelope.cc).
add_executable(test_server_zmq_envelope test_zmq_envelope.cc)
target_link_libraries(test_server_zmq_envelope PRIVATE shearcell::server_api GTest::gtest_main)
gtest_discover_tests(test_server_zmq_envelope)

# The daemon end to end: the real shearcelld on free loopback ports, over HTTP and ZeroMQ
# (PkgConfig::HTTPLIB is server/'s, imported GLOBAL). The daemon as a child process and the
# request helpers: daemon_process.h.
find_package(cppzmq CONFIG REQUIRED)
# shearcell_daemon_test(target source [timeout_seconds, default 120])
function(shearcell_daemon_test target source)
  set(timeout 120)
  if(ARGC GREATER 2)
    set(timeout ${ARGV2})
  endif()
  add_executable(${target} ${source})
  target_link_libraries(${target} PRIVATE PkgConfig::HTTPLIB cppzmq nlohmann_json::nlohmann_json
    GTest::gtest_main)
  target_compile_definitions(${target} PRIVATE
    SHEARCELLD="$<TARGET_FILE:shearcelld>"
    SHEARCELL_PROTO_DIR="${PROJECT_SOURCE_DIR}/proto")
  add_dependencies(${target} shearcelld)
  gtest_discover_tests(${target} PROPERTIES TIMEOUT ${timeout})
endfunction()

shearcell_daemon_test(test_server_daemon test_daemon.cc)
# The daemon under abuse (issue #4): kill -9 mid-run, slow subscribers, bad input on every
# surface.
shearcell_daemon_test(test_server_daemon_robustness test_daemon_robustness.cc)
# Who may do what (issue 14): scoped tokens, the tokens file, the queue limit, served files.
shearcell_daemon_test(test_server_daemon_access test_daemon_access.cc)
# The daemon and its disk (issue 14): a full tmpfs as the data root (root only, skipped
# otherwise), and deletes that answer at once.
shearcell_daemon_test(test_server_daemon_storage test_daemon_storage.cc 300)
# Runs in worker processes (issue 15): the process executor, a worker's death, the daemon's.
shearcell_daemon_test(test_server_daemon_executor test_daemon_executor.cc 180)
add_dependencies(test_server_daemon_executor shearcelld-worker)
# /metrics and what reads it (issue 16): promtool's linter, per-run series, and the names the
# Prometheus rules and the Grafana dashboard query; the rules' own files with promtool.
shearcell_daemon_test(test_server_daemon_metrics test_daemon_metrics.cc)
add_test(NAME PrometheusFiles.ConfigRulesAndAlertTestsPassPromtool
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/prometheus_files.sh ${PROJECT_SOURCE_DIR})
set_tests_properties(PrometheusFiles.ConfigRulesAndAlertTestsPassPromtool PROPERTIES
  SKIP_RETURN_CODE 77 TIMEOUT 60)
