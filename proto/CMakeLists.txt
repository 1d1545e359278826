# The scene schema file, built in: parse_scene validates every scene against it (valijson).
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/scene.schema.json SCENE_SCHEMA_TEXT)
# (A change of the schema re-runs the configure step, so the built-in copy follows it.)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
  ${CMAKE_CURRENT_SOURCE_DIR}/scene.schema.json)
configure_file(src/scene_schema.cc.in ${CMAKE_CURRENT_BINARY_DIR}/generated/scene_schema.cc @ONLY)

add_library(shearcell_proto
  src/scene.cc
  src/observables_output.cc
  src/run.cc
  src/run_outputs.cc
  src/snapshot_vtk.cc
  src/provenance.cc
  src/columns.cc
  src/schema_check.cc
  src/json_reader.cc
  src/physical_limits.cc
  ${CMAKE_CURRENT_BINARY_DIR}/generated/scene_schema.cc
)
add_library(shearcell::proto ALIAS shearcell_proto)
target_include_directories(shearcell_proto PUBLIC include PRIVATE src)
target_link_libraries(shearcell_proto PUBLIC shearcell::core nlohmann_json::nlohmann_json)
# Where the schema files live, for tools and tests that read the contract itself.
target_compile_definitions(shearcell_proto PUBLIC SHEARCELL_PROTO_DIR="${CMAKE_CURRENT_SOURCE_DIR}")

# The build's identity in every run's provenance (summary.json, run.json): the version, the
# git commit at build time (regenerated on every build, rewritten only when it changes), the
# compiler and the core's flags.
get_property(core_flags GLOBAL PROPERTY SHEARCELL_CORE_FLAGS)
get_property(core_native GLOBAL PROPERTY SHEARCELL_CORE_NATIVE)
string(TOUPPER "${CMAKE_BUILD_TYPE}" build_type_upper)
string(STRIP "${CMAKE_CXX_FLAGS} ${CMAKE_CXX_FLAGS_${build_type_upper}} ${core_flags}" all_flags)
set(build_info_dir ${CMAKE_CURRENT_BINARY_DIR}/generated)
add_custom_target(shearcell_build_info
  COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR}
          -DOUT=${build_info_dir}/shearcell/proto/build_info.h -DVERSION=${PROJECT_VERSION}
          "-DCOMPILER=${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION}"
          "-DFLAGS=${all_flags}" -DBUILD_TYPE=${CMAKE_BUILD_TYPE} -DNATIVE=${core_native}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/build_info.cmake
  BYPRODUCTS ${build_info_dir}/shearcell/proto/build_info.h
  COMMENT "build info (git commit)" VERBATIM)
add_dependencies(shearcell_proto shearcell_build_info)
target_include_directories(shearcell_proto PRIVATE ${build_info_dir})

# CURVE key files (shearcelld's and the CLI's): a library of its own, since it needs libzmq.
find_package(cppzmq CONFIG REQUIRED)
add_library(shearcell_curve_keys STATIC src/curve_keys.cc)
add_library(shearcell::curve_keys ALIAS shearcell_curve_keys)
target_include_directories(shearcell_curve_keys PUBLIC include)
target_link_libraries(shearcell_curve_keys PUBLIC cppzmq)
