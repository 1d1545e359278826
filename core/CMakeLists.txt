add_library(shearcell_core
  src/plane_shear.cc
  src/neighbor_list.cc
  src/simulation.cc
  src/checkpoint.cc
  src/contact_measurement.cc
  src/steady_state.cc
  src/observables_record.cc
  src/observables_derive.cc
  src/shear_run.cc
)
add_library(shearcell::core ALIAS shearcell_core)
target_include_directories(shearcell_core PUBLIC include)
target_compile_features(shearcell_core PUBLIC cxx_std_20)
