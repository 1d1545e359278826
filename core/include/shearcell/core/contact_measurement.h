// The contacts of the current state with their forces, for measurements (stress, fabric,
// network, pictures). Reads the state; the simulation's contact history is not touched.
#pragma once

#include <cstdint>
#include <vector>

#include "shearcell/core/simulation.h"

namespace shearcell {

/// One closed contact. Conventions of Sec. II.B: n_ij points from i to j, t_ij is n_ij
/// turned by +90 degrees, and F_ij = N n_ij + T t_ij is the force exerted on j by i.
struct MeasuredContact {
  std::uint32_t first = 0, second = 0;  ///< grain rows i < j (wall grains included)
  double branch_x = 0, branch_y = 0;    ///< r_ij = r_j - r_i, minimum image along x
  double nx = 0, ny = 0;                ///< n_ij
  double normal = 0;                    ///< N = N^e + N^v (eqs. Ne, Nv)
  double normal_elastic = 0;            ///< N^e = k_n h
  double tangential = 0;                ///< T = k_t delta^e (eq. T2)
  bool sliding = false;                 ///< |T| = mu N^e (eq. T3, first case)
};

/// Fills `out` with every closed contact. The tangential force is the one the last step
/// applied; "sliding" allows a relative 1e-3 below mu N^e, because N^e is re-evaluated at the
/// corrected positions while the Coulomb clip used the predicted ones (a change of O(dt^3)).
void measure_contacts(const Simulation& sim, std::vector<MeasuredContact>& out);

}  // namespace shearcell
