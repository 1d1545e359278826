add_library(shearcell_core
  src/plane_shear.cc
  src/neighbor_list.cc
  src/simulation.cc
  src/contact_forces.cc
  src/thread_team.cc
  src/checkpoint.cc
  src/contact_measurement.cc
  src/statistics.cc
  src/steady_state.cc
  src/observables_record.cc
  src/observables_derive.cc
  src/shear_run.cc
  src/flow_condition.cc
  src/principal_axes.cc
)
add_library(shearcell::core ALIAS shearcell_core)
target_include_directories(shearcell_core PUBLIC include)
target_compile_features(shearcell_core PUBLIC cxx_std_20)
# Threads of one simulation's step (numerics.threads, src/thread_team.h). Contraction into
# FMAs is off so that the one-pass and the threaded force sums, written alike, compile to
# the same arithmetic.
find_package(Threads REQUIRED)
# Eigen (Debian libeigen3-dev): the principal axes of the stress and fabric tensors.
find_package(Eigen3 3.3 CONFIG REQUIRED)
# xxHash (Debian libxxhash-dev): Simulation::state_hash, the trajectory's fingerprint.
find_package(PkgConfig REQUIRED)
pkg_check_modules(XXHASH REQUIRED IMPORTED_TARGET libxxhash)
target_link_libraries(shearcell_core PRIVATE Threads::Threads Eigen3::Eigen PkgConfig::XXHASH)
# GCC 12 warns inside Eigen's own headers (a false -Wmaybe-uninitialized, hundreds of lines)
# in the two files that use it.
set_source_files_properties(src/principal_axes.cc src/statistics.cc
  PROPERTIES COMPILE_OPTIONS -Wno-maybe-uninitialized)
set(core_flags -ffp-contract=off -fno-math-errno -fopenmp-simd)
target_compile_options(shearcell_core PRIVATE ${core_flags})

# The hot loops vectorise to the machine's widest units (AVX2 where there is one: +21% on the
# standard scene). The arithmetic is the same IEEE operations in the same order (FMA
# contraction is off), so results are bit for bit those of a portable build; only a binary
# carried to an older CPU would not run, hence OFF for images (docker/Dockerfile).
option(SHEARCELL_NATIVE "Compile the core for this machine's CPU (-march=native)" ON)
# A named target instead (e.g. x86-64-v3, AVX2): the same instructions on every machine, for
# bench/instructions.sh, whose valgrind does not decode AVX-512.
set(SHEARCELL_MARCH "" CACHE STRING "Compile the core for this -march (overrides SHEARCELL_NATIVE)")
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-march=native SHEARCELL_HAVE_MARCH_NATIVE)
set(core_native 0)
if(SHEARCELL_MARCH)
  target_compile_options(shearcell_core PRIVATE -march=${SHEARCELL_MARCH})
  list(APPEND core_flags -march=${SHEARCELL_MARCH})
elseif(SHEARCELL_NATIVE AND SHEARCELL_HAVE_MARCH_NATIVE)
  target_compile_options(shearcell_core PRIVATE -march=native)
  list(APPEND core_flags -march=native)
  set(core_native 1)
endif()
# For the provenance of every run (proto/build_info.cmake): how the core was compiled.
string(JOIN " " core_flags_text ${core_flags})
set_property(GLOBAL PROPERTY SHEARCELL_CORE_FLAGS "${core_flags_text}")
set_property(GLOBAL PROPERTY SHEARCELL_CORE_NATIVE ${core_native})
