# Cairo draws `shearcell render`'s pictures; Debian ships no CMake config for it, hence
# pkg-config. GLOBAL: the render tests read the pictures back with Cairo too.
find_package(PkgConfig REQUIRED)
pkg_check_modules(CAIRO REQUIRED IMPORTED_TARGET GLOBAL cairo)

# The files the client writes and reads (snapshots, series, pictures), a library of their
# own so that tests link them without the command line.
add_library(shearcell_client_files STATIC output_writers.cc snapshot_reader.cc render.cc
  cli_output.cc)
target_include_directories(shearcell_client_files PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell_client_files
  PUBLIC shearcell::core shearcell::session nlohmann_json::nlohmann_json
  PRIVATE PkgConfig::CAIRO)

# The daemon's client side (issue #5): ZeroMQ requests and the run stream (daemon_client),
# the subcommands that use them, and how runs are shown (run_view).
find_package(cppzmq CONFIG REQUIRED)

add_executable(shearcell main.cc completion.cc simulate.cc daemon_client.cc daemon_commands.cc interrupt.cc
  run_view.cc watch.cc fetch.cc sweep.cc keygen.cc)
target_include_directories(shearcell PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(shearcell PRIVATE shearcell_client_files shearcell::core shearcell::proto
  shearcell::session shearcell::curve_keys
  CLI11::CLI11 nlohmann_json::nlohmann_json cppzmq)
