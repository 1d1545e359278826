# SQLite too: one test edits the index behind the store's back to stage a crash.
find_package(SQLite3 REQUIRED)

add_executable(test_server_run_store test_run_store.cc)
target_link_libraries(test_server_run_store PRIVATE shearcell::server_store SQLite::SQLite3
  GTest::gtest_main)
gtest_discover_tests(test_server_run_store)
