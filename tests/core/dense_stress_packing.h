// The stress-control tests' packing: 300 dense mu = 0.4 grains (the default material), L = 15 d
// (H about 17 d), Verlet at tau_c / 25, the wall driven by S/P from the start of shear. Its
// flow needs S/P above mu*_min of about 0.25.
#pragma once

#include "shearcell/core/definition.h"

namespace shearcell::testing {

inline SimulationDef dense_stress_packing(double stress_ratio) {
  SimulationDef def;
  def.seed = 11;
  def.grains.count = 300;
  def.cell.length = 15;
  def.preparation.kind = PreparationKind::dense;
  def.preparation.window = 2.0;
  def.numerics.integrator = IntegratorKind::velocity_verlet;
  def.numerics.time_step = 0.04;
  def.control.inertial_number.reset();
  def.control.stress_ratio = stress_ratio;
  return def;
}

}  // namespace shearcell::testing
