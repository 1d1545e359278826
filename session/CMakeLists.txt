# A run's execution and outputs, shared by `shearcell simulate` and the daemon's workers
# (between core's ShearRun and proto's documents on one side, the drivers on the other).
add_library(shearcell_session STATIC src/run_sink.cc src/run_session.cc src/resource_estimate.cc)
add_library(shearcell::session ALIAS shearcell_session)
target_include_directories(shearcell_session PUBLIC include)
target_link_libraries(shearcell_session PUBLIC shearcell::core shearcell::proto
  nlohmann_json::nlohmann_json)
