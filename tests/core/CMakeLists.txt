# One executable per physical fact keeps failures readable; each links the core library.
set(SHEARCELL_CORE_TESTS
  test_binary_collision
  test_coulomb_friction
  test_neighbor_list
  test_periodic_history
  test_conservation
  test_pressure_control
  test_checkpoint
  test_blow_up_guard
  test_preparation
  test_statistics
  test_error_coverage
  test_steady_state
  test_observables
  test_shear_run
  test_threads
  test_stability_extremes
  test_stress_control
  test_flow_threshold
)
foreach(name IN LISTS SHEARCELL_CORE_TESTS)
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE shearcell::core GTest::gtest_main)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
endforeach()
# The threaded neighbour build is tested against the serial one on a team of its own, and the
# team itself is tested beside the threaded step.
target_include_directories(test_neighbor_list PRIVATE ${PROJECT_SOURCE_DIR}/core/src)
target_include_directories(test_threads PRIVATE ${PROJECT_SOURCE_DIR}/core/src)
