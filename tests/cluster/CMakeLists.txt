# The cluster tests (issue 15) on a localhost Slurm cluster: the fixture brings it up before
# them and down after, also when they fail (FIXTURES_SETUP / FIXTURES_CLEANUP); where it cannot
# (not root; Slurm missing outside CI) the fixture and the tests report SKIPPED (exit 77).
set(cluster_dir ${CMAKE_CURRENT_SOURCE_DIR})
add_test(NAME SlurmCluster.Up COMMAND ${cluster_dir}/fixture.sh up)
add_test(NAME SlurmCluster.Down COMMAND ${cluster_dir}/fixture.sh down)
set_tests_properties(SlurmCluster.Up PROPERTIES FIXTURES_SETUP slurm SKIP_RETURN_CODE 77
  TIMEOUT 900)
set_tests_properties(SlurmCluster.Down PROPERTIES FIXTURES_CLEANUP slurm TIMEOUT 120)

add_test(NAME SlurmArray.SweepRunsAsAJobArrayAndCollects
  COMMAND ${cluster_dir}/test_slurm_array.sh $<TARGET_FILE:shearcell>
          ${CMAKE_CURRENT_BINARY_DIR}/slurm_array)
# The tests share the one node's CPUs: one at a time (RESOURCE_LOCK), or their jobs queue
# behind each other's and time out under ctest -j.
set_tests_properties(SlurmArray.SweepRunsAsAJobArrayAndCollects PROPERTIES
  FIXTURES_REQUIRED slurm SKIP_RETURN_CODE 77 TIMEOUT 300 RESOURCE_LOCK slurm_node)

# The daemon's slurm executor (issue 15): each run a job of shearcelld-worker.
find_package(cppzmq CONFIG REQUIRED)
add_executable(test_cluster_daemon_slurm test_daemon_slurm.cc)
target_link_libraries(test_cluster_daemon_slurm PRIVATE PkgConfig::HTTPLIB cppzmq
  nlohmann_json::nlohmann_json GTest::gtest_main)
target_compile_definitions(test_cluster_daemon_slurm PRIVATE
  SHEARCELLD="$<TARGET_FILE:shearcelld>"
  SHEARCELL_PROTO_DIR="${PROJECT_SOURCE_DIR}/proto")
add_dependencies(test_cluster_daemon_slurm shearcelld shearcelld-worker)
gtest_discover_tests(test_cluster_daemon_slurm PROPERTIES FIXTURES_REQUIRED slurm TIMEOUT 300
  RESOURCE_LOCK slurm_node
  SKIP_REGULAR_EXPRESSION "\\[  SKIPPED \\]")
