add_library(shearcell_proto
  src/scene.cc
  src/observables_output.cc
  src/run.cc
  src/run_outputs.cc
  src/snapshot_vtk.cc
)
add_library(shearcell::proto ALIAS shearcell_proto)
target_include_directories(shearcell_proto PUBLIC include)
target_link_libraries(shearcell_proto PUBLIC shearcell::core nlohmann_json::nlohmann_json)
# Where the schema files live, for tools and tests that read the contract itself.
target_compile_definitions(shearcell_proto PUBLIC SHEARCELL_PROTO_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
