// Verlet list of candidate contacts built from cell lists, with the tangential contact
// history stored next to each pair (flat, contiguous, sorted by (first, second)).
//
// A pair is kept when its gap is below `skin`; the list stays valid until some grain has
// moved by more than skin/2 since the build (then no new contact can have appeared).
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
  /// Rebuilds the pair list. Pairs of two wall grains are never listed.
  void build(const GrainState& grains, double length, double skin);
  /// True when some grain moved more than skin/2 since the last build (checked on `threads`).
  bool needs_rebuild(const GrainState& grains, double length,
                     detail::ThreadTeam* team = nullptr) const;

  std::size_t size() const { return first.size(); }

  std::vector<std::uint32_t> first, second;     // first < second
  std::vector<double> tangential_displacement;  // delta^e of eq. (T2), zero when not in contact
  // Positions at the last build, for the displacement trigger.
  std::vector<double> reference_x, reference_y;
  double skin = 0;
  std::uint64_t builds = 0;

 private:
  // Scratch reused across builds (no allocation once warm).
  std::vector<std::uint32_t> cell_start_, cell_grains_, grain_cell_;
  std::vector<std::uint64_t> keys_, old_keys_;
  std::vector<std::uint32_t> order_;
  std::vector<double> old_history_;
};

/// Minimum-image separation along the periodic x direction.
inline double periodic_dx(double dx, double length) {
  if (dx > 0.5 * length) return dx - length;
  if (dx < -0.5 * length) return dx + length;
  return dx;
}

}  // namespace shearcell
