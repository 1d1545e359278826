# The daemon shearcelld (issue #4). Its durable store is a library of its own so that tests
# link it without the daemon.
find_package(SQLite3 REQUIRED)  # Debian: libsqlite3-dev (CMake's FindSQLite3 module)
find_package(Threads REQUIRED)
find_package(spdlog CONFIG REQUIRED)

add_library(shearcell_server_store STATIC index_sql.cc run_store.cc run_store_samples.cc
  trash_remover.cc)
add_library(shearcell::server_store ALIAS shearcell_server_store)
target_include_directories(shearcell_server_store PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_server_store
  PUBLIC shearcell::proto nlohmann_json::nlohmann_json Threads::Threads
  PRIVATE SQLite::SQLite3)

# The engine: event bus, run drivers, and the executors (worker processes behind the worker
# socket, Slurm jobs), before any transport (REST and ZeroMQ build on it).
find_package(cppzmq CONFIG REQUIRED)
add_library(shearcell_server_engine STATIC access.cc event_bus.cc executor.cc run_driver.cc
  run_engine.cc run_engine_remote.cc storage_health.cc worker_hub.cc worker_wire.cc)
add_library(shearcell::server_engine ALIAS shearcell_server_engine)
target_include_directories(shearcell_server_engine PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_server_engine
  PUBLIC shearcell::server_store shearcell::proto shearcell::session nlohmann_json::nlohmann_json
  Threads::Threads cppzmq
  PRIVATE spdlog::spdlog)

# The transports and the executable shearcelld. Debian's cpp-httplib has no CMake config, and
# its shared library is built with OpenSSL, zlib and Brotli: pkg-config gives the matching
# -DCPPHTTPLIB_* flags (CPPHTTPLIB_OPENSSL_SUPPORT among them: httplib::SSLServer and
# SSLClient), which every user of httplib.h must share (GLOBAL: the daemon's integration tests
# talk HTTP and HTTPS with httplib::Client).
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)
if(NOT "${HTTPLIB_CFLAGS}" MATCHES "CPPHTTPLIB_OPENSSL_SUPPORT")
  message(FATAL_ERROR "cpp-httplib without OpenSSL: shearcelld's HTTPS needs CPPHTTPLIB_OPENSSL_SUPPORT")
endif()
# TLS for REST (tls_context.cc loads the credentials into httplib's SSL_CTX). Debian:
# libssl-dev. libzmq's CURVE (libsodium) needs nothing more here.
find_package(OpenSSL REQUIRED)

# Metrics in Prometheus' data model and text format: prometheus-cpp's core (Debian
# prometheus-cpp-dev); its HTTP exposer is not used (/metrics is a REST route).
find_package(prometheus-cpp CONFIG REQUIRED)
add_library(shearcell_server_api STATIC run_documents.cc rest_api.cc zmq_api.cc
  zmq_envelope.cc daemon_config.cc daemon_metrics.cc tls_context.cc zap_authenticator.cc)
add_library(shearcell::server_api ALIAS shearcell_server_api)
target_include_directories(shearcell_server_api PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_server_api
  PUBLIC shearcell::server_engine prometheus-cpp::core
  PRIVATE PkgConfig::HTTPLIB cppzmq CLI11::CLI11 Threads::Threads shearcell::curve_keys
  OpenSSL::SSL OpenSSL::Crypto spdlog::spdlog)

add_executable(shearcelld main.cc)
target_link_libraries(shearcelld PRIVATE shearcell::server_api spdlog::spdlog)

# The worker process of the process and slurm executors: one run's driver, talking to the
# daemon over the worker socket (worker_wire.h).
add_executable(shearcelld-worker worker_main.cc)
target_link_libraries(shearcelld-worker PRIVATE shearcell::server_engine shearcell::curve_keys
  CLI11::CLI11 spdlog::spdlog)
