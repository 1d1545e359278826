// Verlet list of candidate contacts built from cell lists, with the tangential contact
// history stored next to each pair (flat, contiguous, sorted by (first, second)).
//
// A pair is kept when its gap is below `skin`. The list stays valid while no pair left out
// can have closed its gap. In plane shear most of each grain's displacement is the mean
// flow, which moves neighbours together: the check (needs_rebuild) subtracts the affine
// shear u = gamma y x (gamma = the top wall's displacement since the build over H), which
// two grains in contact share up to a pure shear of their separation, and bounds what is
// left. A pure shear of strain gamma shrinks a separation by at most the factor
// s(gamma) = sqrt(1 + gamma^2/4) - gamma/2 (the smaller singular value of [[1, g], [0, 1]]),
// so a pair at least c + skin apart at the build (c <= c_max, the largest contact distance)
// stays apart while 2 max_i |dr_i - u_i| < skin - (1 - s(gamma)) (c_max + skin). Without
// shear (gamma = 0) this is the usual rule, every displacement below skin/2. In the standard
// scene's packing sheared at I_g = 0.1 it spaces builds 1250 steps apart instead of 208 at
// H = 26 d, and instead of 53 at H = 104 d, where the mean flow is 4 times faster.
// Rebuilding carries each surviving pair's elastic tangential displacement over by a merge
// on the sorted keys, so contact history survives rebuilds and the periodic boundary (pairs
// are identified by grain rows, never by image).
#pragma once

#include <cstdint>
#include <vector>

#include "shearcell/core/grain_state.h"

namespace shearcell {

namespace detail {
class ThreadTeam;  // core/src/thread_team.h
}

class NeighborList {
 public:
  /// Rebuilds the pair list. Pairs of two wall grains are never listed. `shear_offset` and
  /// `height`: the top wall's x offset and H now (0 and 0 without shearing walls). On `team`
  /// when given: the same list.
  void build(const GrainState& grains, double length, double skin, double shear_offset = 0,
             double height = 0, detail::ThreadTeam* team = nullptr);
  /// True when a pair left out may have come into contact since the last build (see above);
  /// `shear_offset` the top wall's offset now. The check runs on `team` when given: thread k
  /// checks grains [owned[k], owned[k + 1]) when `owned` is given (the last thread the walls
  /// too), else an even share of all rows.
  bool needs_rebuild(const GrainState& grains, double length, double shear_offset = 0,
                     detail::ThreadTeam* team = nullptr,
                     const std::uint32_t* owned = nullptr) const;

  std::size_t size() const { return first.size(); }

  std::vector<std::uint32_t> first, second;     // first < second
  std::vector<double> tangential_displacement;  // delta^e of eq. (T2), zero when not in contact
  // Positions at the last build, for the displacement trigger.
  std::vector<double> reference_x, reference_y;
  double reference_offset = 0, reference_height = 0;  // of the walls at the last build
  double max_contact_distance = 0;                    // c_max: twice the largest radius
  double skin = 0;
  std::uint64_t builds = 0;

 private:
  // Scratch reused across builds (no allocation once warm).
  std::vector<std::uint32_t> cell_start_, cell_grains_, grain_cell_;
  std::vector<std::uint64_t> old_keys_;
  std::vector<std::uint32_t> order_;
  std::vector<double> cell_x_, cell_y_, cell_radius_;  // the grains' in cell order
  std::vector<std::vector<std::uint64_t>> chunk_keys_;  // per thread: its grains' pairs
  std::vector<std::vector<std::uint32_t>> chunk_found_;  // per thread: one grain's neighbours
  std::vector<std::size_t> chunk_offset_;                // per thread, + 1: its pairs' start
  std::vector<double> old_history_;
  mutable std::vector<double> chunk_largest_move2_;  // needs_rebuild's per-thread maxima
};

/// Minimum-image separation along the periodic x direction.
inline double periodic_dx(double dx, double length) {
  if (dx > 0.5 * length) return dx - length;
  if (dx < -0.5 * length) return dx + length;
  return dx;
}

/// The same value as selects, for loops that must not branch (and vectorise): the second
/// select never undoes the first, since dx - length > -half_length when dx > half_length.
inline double periodic_dx_selects(double dx, double half_length, double length) {
  dx = dx > half_length ? dx - length : dx;
  return dx < -half_length ? dx + length : dx;
}

}  // namespace shearcell
