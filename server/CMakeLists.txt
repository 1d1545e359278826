# The daemon shearcelld (issue #4). Its durable store is a library of its own so that tests
# link it without the daemon.
find_package(SQLite3 REQUIRED)  # Debian: libsqlite3-dev (CMake's FindSQLite3 module)

add_library(shearcell_server_store STATIC run_store.cc)
add_library(shearcell::server_store ALIAS shearcell_server_store)
target_include_directories(shearcell_server_store PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_server_store
  PUBLIC shearcell::proto nlohmann_json::nlohmann_json
  PRIVATE SQLite::SQLite3)
