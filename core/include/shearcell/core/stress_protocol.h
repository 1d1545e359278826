// A protocol of the applied S/P over the shear phase (issue 18: the flow threshold): a ramp
// (S/P moving at a stated rate from one value to another) or a step (S/P held, then changed
// at once). The variable is time, in sqrt(m/P) of the scene's P, not strain: a jammed wall
// shears no strain, so a protocol in strain would never move on. The protocol's S/P is a
// function of the simulated time alone, applied before each step of the shear phase, so a
// run is deterministic and a resumed one continues bit for bit.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace shearcell {

enum class ProtocolKind : std::uint8_t { none = 0, ramp = 1, step = 2 };

struct StressProtocolDef {
  ProtocolKind kind = ProtocolKind::none;
  double from = 0;  ///< S/P from the start of shear
  double to = 0;    ///< S/P at the end
  double rate = 1e-3;  ///< ramp: |d(S/P)/dt|, per sqrt(m/P) (a step ignores it)
  double hold = 0;  ///< time at `from` before the change, in sqrt(m/P)
  bool operator==(const StressProtocolDef&) const = default;

  /// S/P at shear time t (sqrt(m/P) since shearing began).
  double stress_ratio(double t) const {
    if (kind == ProtocolKind::none || t < hold) return from;
    if (kind == ProtocolKind::step) return to;
    const double moved = rate * (t - hold);
    return to >= from ? std::min(to, from + moved) : std::max(to, from - moved);
  }
  /// The shear time at which S/P reaches `to`.
  double end_time() const {
    return kind == ProtocolKind::ramp ? hold + std::abs(to - from) / rate : hold;
  }
};

}  // namespace shearcell
