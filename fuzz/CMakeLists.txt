# The libFuzzer targets (README.md here): a project of its own, built with clang, from the
# readers' sources only (proto's scene and run readers, the ZeroMQ envelope), so that it stays
# small enough for every `make test`. The core library comes from the main (GCC) build, as
# SHEARCELL_CORE_LIBRARY: the readers need a few of its functions, not its coverage; both
# compilers use libstdc++, so the two link.
#   cmake -S fuzz -B build/fuzz -DCMAKE_CXX_COMPILER=clang++ \
#         -DSHEARCELL_CORE_LIBRARY=$PWD/build/core/libshearcell_core.a
cmake_minimum_required(VERSION 3.25)
project(shearcell_fuzz LANGUAGES CXX)

if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "libFuzzer needs clang: -DCMAKE_CXX_COMPILER=clang++")
endif()
set(SHEARCELL_CORE_LIBRARY "" CACHE FILEPATH "libshearcell_core.a of the main build")
if(NOT EXISTS "${SHEARCELL_CORE_LIBRARY}")
  message(FATAL_ERROR "SHEARCELL_CORE_LIBRARY: no such file '${SHEARCELL_CORE_LIBRARY}'")
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_BUILD_TYPE "" CACHE STRING "" FORCE)  # the flags below are the whole story

find_package(nlohmann_json 3.10 CONFIG REQUIRED)
find_package(Threads REQUIRED)

get_filename_component(ROOT ${CMAKE_CURRENT_SOURCE_DIR}/.. ABSOLUTE)

# -O1 and line tables only: the readers are template-heavy (nlohmann, valijson) and this build
# is part of `make test`. UBSan aborts instead of printing, so that it fails the run.
set(sanitize -fsanitize=address,undefined -fno-sanitize-recover=undefined)
add_compile_options(-O1 -gline-tables-only -fno-omit-frame-pointer ${sanitize}
                    -fsanitize=fuzzer-no-link)
add_link_options(${sanitize})

# The same built-in schema text as proto/CMakeLists.txt makes.
file(READ ${ROOT}/proto/scene.schema.json SCENE_SCHEMA_TEXT)
configure_file(${ROOT}/proto/src/scene_schema.cc.in ${CMAKE_CURRENT_BINARY_DIR}/scene_schema.cc
               @ONLY)

add_library(fuzz_readers STATIC
  ${ROOT}/proto/src/scene.cc
  ${ROOT}/proto/src/run.cc
  ${ROOT}/proto/src/schema_check.cc
  ${ROOT}/proto/src/json_reader.cc
  ${ROOT}/proto/src/physical_limits.cc
  ${CMAKE_CURRENT_BINARY_DIR}/scene_schema.cc
  ${ROOT}/server/zmq_envelope.cc)
target_include_directories(fuzz_readers
  PUBLIC ${ROOT}/proto/include ${ROOT}/core/include ${ROOT}/server
  PRIVATE ${ROOT}/proto/src)
# What the core library links privately (core/CMakeLists.txt), a static library's users link
# after it: xxHash (Simulation::state_hash).
find_package(PkgConfig REQUIRED)
pkg_check_modules(XXHASH REQUIRED IMPORTED_TARGET libxxhash)
target_link_libraries(fuzz_readers PUBLIC nlohmann_json::nlohmann_json ${SHEARCELL_CORE_LIBRARY}
                      PkgConfig::XXHASH Threads::Threads)

foreach(target scene_reader control_patch zmq_envelope)
  add_executable(fuzz_${target} ${target}.cc)
  target_link_libraries(fuzz_${target} PRIVATE fuzz_readers)
  target_link_options(fuzz_${target} PRIVATE -fsanitize=fuzzer)
endforeach()
