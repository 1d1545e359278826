// Fits over the recorder's profile bins (observables.h: kBinColumns values per bin), shared by
// the per-sample values (observables_record.cc) and the time averages (observables_derive.cc)
// so that both measure the shear rate the same way.
#pragma once

#include <cmath>
#include <cstddef>
#include <limits>

#include "shearcell/core/observables.h"

namespace shearcell {

/// Mass-weighted least-squares slope of v_x against y over bins [begin, end): the shear rate
/// gammadot of eq. (defI) (NaN when fewer than two bins hold mass at distinct heights).
inline double velocity_slope(const double* bins, std::size_t begin, std::size_t end) {
  double w = 0, wy = 0, wv = 0, wyy = 0, wyv = 0;
  for (std::size_t k = begin; k < end; ++k) {
    const double* bin = bins + k * kBinColumns;
    const double m = bin[kMass];
    if (m <= 0) continue;
    const double y = bin[kMassY] / m, v = bin[kMomentumX] / m;
    w += m, wy += m * y, wv += m * v, wyy += m * y * y, wyv += m * y * v;
  }
  const double denominator = w * wyy - wy * wy;
  return denominator > 0 ? (w * wyv - wy * wv) / denominator
                         : std::numeric_limits<double>::quiet_NaN();
}

}  // namespace shearcell
