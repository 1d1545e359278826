include(GoogleTest)

add_executable(test_proto_scene test_scene.cc)
target_link_libraries(test_proto_scene PRIVATE shearcell::proto GTest::gtest_main)
# The example scenes under examples/ are part of what these tests check.
target_compile_definitions(test_proto_scene PRIVATE
  SHEARCELL_EXAMPLES_DIR="${CMAKE_CURRENT_SOURCE_DIR}/../../examples")
gtest_discover_tests(test_proto_scene)

add_executable(test_proto_observables test_observables_output.cc)
target_link_libraries(test_proto_observables PRIVATE shearcell::proto GTest::gtest_main)
gtest_discover_tests(test_proto_observables)

# The daemon contract: proto/run.h against proto/examples/, the schemas and openapi.json.
add_executable(test_proto_run test_run.cc)
target_link_libraries(test_proto_run PRIVATE shearcell::proto GTest::gtest_main)
target_compile_definitions(test_proto_run PRIVATE
  SHEARCELL_EXAMPLES_DIR="${CMAKE_CURRENT_SOURCE_DIR}/../../examples")
gtest_discover_tests(test_proto_run)

add_executable(test_proto_columns test_columns.cc)
target_link_libraries(test_proto_columns PRIVATE shearcell::proto GTest::gtest_main)
gtest_discover_tests(test_proto_columns)

# CURVE key files (shearcelld's and the CLI's).
add_executable(test_proto_curve_keys test_curve_keys.cc)
target_link_libraries(test_proto_curve_keys PRIVATE shearcell::curve_keys GTest::gtest_main)
gtest_discover_tests(test_proto_curve_keys)
