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

# The ZeroMQ request envelope alone (its fuzz target: fuzz/zmq_envelope.cc).
add_executable(test_server_zmq_envelope test_zmq_envelope.cc)
target_link_libraries(test_server_zmq_envelope PRIVATE shearcell::server_api GTest::gtest_main)
gtest_discover_tests(test_server_zmq_envelope)

# The daemon end to end: the real shearcelld on free loopback ports, over HTTP and ZeroMQ
# (PkgConfig::HTTPLIB is server/'s, imported GLOBAL).
find_package(cppzmq CONFIG REQUIRED)
add_executable(test_server_daemon test_daemon.cc)
target_link_libraries(test_server_daemon PRIVATE PkgConfig::HTTPLIB cppzmq
  nlohmann_json::nlohmann_json GTest::gtest_main)
target_compile_definitions(test_server_daemon PRIVATE
  SHEARCELLD="$<TARGET_FILE:shearcelld>"
  SHEARCELL_PROTO_DIR="${PROJECT_SOURCE_DIR}/proto")
add_dependencies(test_server_daemon shearcelld)
gtest_discover_tests(test_server_daemon PROPERTIES TIMEOUT 120)

# The daemon under abuse (issue #4): kill -9 mid-run, slow subscribers, bad input on every
# surface. The daemon as a child process and the request helpers: daemon_process.h.
add_executable(test_server_daemon_robustness test_daemon_robustness.cc)
target_link_libraries(test_server_daemon_robustness PRIVATE PkgConfig::HTTPLIB cppzmq
  nlohmann_json::nlohmann_json GTest::gtest_main)
target_compile_definitions(test_server_daemon_robustness PRIVATE
  SHEARCELLD="$<TARGET_FILE:shearcelld>"
  SHEARCELL_PROTO_DIR="${PROJECT_SOURCE_DIR}/proto")
add_dependencies(test_server_daemon_robustness shearcelld)
gtest_discover_tests(test_server_daemon_robustness PROPERTIES TIMEOUT 120)
