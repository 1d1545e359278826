add_executable(test_client_simulate test_simulate.cc)
target_link_libraries(test_client_simulate PRIVATE nlohmann_json::nlohmann_json GTest::gtest_main)
target_compile_definitions(test_client_simulate PRIVATE
  SHEARCELL_CLI="$<TARGET_FILE:shearcell>"
  SHEARCELL_EXAMPLES_DIR="${PROJECT_SOURCE_DIR}/examples")
add_dependencies(test_client_simulate shearcell)
gtest_discover_tests(test_client_simulate)

# How runs are shown (client/run_view.cc, compiled in: it belongs to the CLI executable).
add_executable(test_client_run_view test_run_view.cc ${PROJECT_SOURCE_DIR}/client/run_view.cc)
target_include_directories(test_client_run_view PRIVATE ${PROJECT_SOURCE_DIR}/client)
target_link_libraries(test_client_run_view PRIVATE nlohmann_json::nlohmann_json GTest::gtest_main)
gtest_discover_tests(test_client_run_view)

add_executable(test_client_render test_render.cc)
target_link_libraries(test_client_render PRIVATE shearcell_client_files shearcell::proto PkgConfig::CAIRO
  GTest::gtest_main)
target_compile_definitions(test_client_render PRIVATE SHEARCELL_CLI="$<TARGET_FILE:shearcell>")
add_dependencies(test_client_render shearcell)
gtest_discover_tests(test_client_render)

# The daemon subcommands against the real shearcelld on free loopback ports (and a fake
# ROUTER for the protocol-version and timeout cases).
find_package(cppzmq CONFIG REQUIRED)
add_executable(test_client_daemon_cli test_daemon_cli.cc)
target_link_libraries(test_client_daemon_cli PRIVATE PkgConfig::HTTPLIB cppzmq
  nlohmann_json::nlohmann_json GTest::gtest_main)
# The daemon as a child process: tests/server/daemon_process.h.
target_include_directories(test_client_daemon_cli PRIVATE ${PROJECT_SOURCE_DIR}/tests/server)
target_compile_definitions(test_client_daemon_cli PRIVATE
  SHEARCELL_CLI="$<TARGET_FILE:shearcell>"
  SHEARCELLD="$<TARGET_FILE:shearcelld>"
  SHEARCELL_PROTO_DIR="${PROJECT_SOURCE_DIR}/proto")
add_dependencies(test_client_daemon_cli shearcell shearcelld)
gtest_discover_tests(test_client_daemon_cli PROPERTIES TIMEOUT 120)

# snapshot.vtu read by meshio (Debian python3-meshio) and compared with snapshot.vtk.
add_test(NAME SnapshotReaders.MeshioReadsTheVtuAsTheVtkSays
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/snapshot_readers.py
          $<TARGET_FILE:shearcell> ${CMAKE_CURRENT_BINARY_DIR}/snapshot_readers)

# HTTPS and CURVE end to end (issue #14): a throwaway CA made with the openssl command, CURVE
# keys with `shearcell keygen`; the keypair reader checks what keygen wrote.
add_executable(test_client_daemon_security test_daemon_security.cc)
target_link_libraries(test_client_daemon_security PRIVATE PkgConfig::HTTPLIB cppzmq
  shearcell::curve_keys nlohmann_json::nlohmann_json GTest::gtest_main)
target_include_directories(test_client_daemon_security PRIVATE ${PROJECT_SOURCE_DIR}/tests/server)
target_compile_definitions(test_client_daemon_security PRIVATE
  SHEARCELL_CLI="$<TARGET_FILE:shearcell>"
  SHEARCELLD="$<TARGET_FILE:shearcelld>"
  SHEARCELL_PROTO_DIR="${PROJECT_SOURCE_DIR}/proto")
add_dependencies(test_client_daemon_security shearcell shearcelld shearcelld-worker)
gtest_discover_tests(test_client_daemon_security PROPERTIES TIMEOUT 120)

# The headless sweep (issue 15): --emit-slurm-array, its tasks run here one by one, --collect,
# against the daemon's sweep of the same file. On a real Slurm cluster: tests/cluster.
add_executable(test_client_sweep_headless test_sweep_headless.cc)
target_link_libraries(test_client_sweep_headless PRIVATE PkgConfig::HTTPLIB cppzmq
  nlohmann_json::nlohmann_json GTest::gtest_main)
target_include_directories(test_client_sweep_headless PRIVATE ${PROJECT_SOURCE_DIR}/tests/server)
target_compile_definitions(test_client_sweep_headless PRIVATE
  SHEARCELL_CLI="$<TARGET_FILE:shearcell>"
  SHEARCELLD="$<TARGET_FILE:shearcelld>"
  SHEARCELL_PROTO_DIR="${PROJECT_SOURCE_DIR}/proto")
add_dependencies(test_client_sweep_headless shearcell shearcelld)
gtest_discover_tests(test_client_sweep_headless PROPERTIES TIMEOUT 120)

# The Python client (client/python, issue 16) against the real shearcelld, with Debian's
# interpreter (python3-numpy; python3-zmq and python3-matplotlib for the parts that use them).
# Exits 77 (skipped) without numpy.
add_test(NAME PythonClient.DrivesARealDaemon
  COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/client/python/tests/test_client.py
          $<TARGET_FILE:shearcelld> ${CMAKE_CURRENT_BINARY_DIR}/python_client)
set_tests_properties(PythonClient.DrivesARealDaemon PROPERTIES TIMEOUT 180 SKIP_RETURN_CODE 77)

# validation/plot_run.py on a real run with a control change (issue 16).
add_test(NAME PlotRun.DrawsARunAndMarksItsControlChange
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/plot_run_test.py $<TARGET_FILE:shearcell>
          ${CMAKE_CURRENT_BINARY_DIR}/plot_run)
set_tests_properties(PlotRun.DrawsARunAndMarksItsControlChange PROPERTIES TIMEOUT 120)
