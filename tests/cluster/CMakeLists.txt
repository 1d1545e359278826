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
set_tests_properties(SlurmArray.SweepRunsAsAJobArrayAndCollects PROPERTIES
  FIXTURES_REQUIRED slurm SKIP_RETURN_CODE 77 TIMEOUT 300)
