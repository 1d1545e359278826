# The daemon shearcelld (issue #4). Its durable store is a library of its own so that tests
# link it without the daemon.
find_package(SQLite3 REQUIRED)  # Debian: libsqlite3-dev (CMake's FindSQLite3 module)

add_library(shearcell_server_store STATIC run_store.cc)
add_library(shearcell::server_store ALIAS shearcell_server_store)
target_include_directories(shearcell_server_store PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_server_store
  PUBLIC shearcell::proto nlohmann_json::nlohmann_json
  PRIVATE SQLite::SQLite3)

# The engine: event bus and run workers, before any transport (REST and ZeroMQ build on it).
find_package(Threads REQUIRED)
add_library(shearcell_server_engine STATIC event_bus.cc run_engine.cc)
add_library(shearcell::server_engine ALIAS shearcell_server_engine)
target_include_directories(shearcell_server_engine PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_server_engine
  PUBLIC shearcell::server_store shearcell::proto shearcell::session nlohmann_json::nlohmann_json
  Threads::Threads)

# The transports and the executable shearcelld. Debian's cpp-httplib has no CMake config, and
# its shared library is built with OpenSSL, zlib and Brotli: pkg-config gives the matching
# -DCPPHTTPLIB_* flags, which every user of httplib.h must share (GLOBAL: the daemon's
# integration tests talk HTTP with httplib::Client).
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)
find_package(cppzmq CONFIG REQUIRED)
find_package(spdlog CONFIG REQUIRED)

add_library(shearcell_server_api STATIC run_documents.cc rest_api.cc zmq_api.cc zmq_envelope.cc
  daemon_config.cc)
add_library(shearcell::server_api ALIAS shearcell_server_api)
target_include_directories(shearcell_server_api PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_server_api
  PUBLIC shearcell::server_engine
  PRIVATE PkgConfig::HTTPLIB cppzmq CLI11::CLI11 Threads::Threads)

add_executable(shearcelld main.cc)
target_link_libraries(shearcelld PRIVATE shearcell::server_api spdlog::spdlog)
