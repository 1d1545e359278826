// Fits over the recorder's profile bins (observables.h: kBinColumns values per bin), shared by
// the per-sample values (observables_record.cc) and the time averages (observables_derive.cc)
// so that both measure the shear rate the same way.
#pragma once

#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>

#include "shearcell/core/observables.h"
#include "shearcell/core/statistics.h"

namespace shearcell {

/// Mass-weighted least-squares slope of v_x against y over bins [begin, end): the shear rate
/// gammadot of eq. (defI) (NaN when fewer than two bins hold mass at distinct heights). The
/// line v_x = c + gammadot y is fitted with weights m_k (sigma_k = 1 / sqrt(m_k)) by the one
/// weighted least squares of the project (stats::weighted_least_squares, Eigen's QR).
inline double velocity_slope(const double* bins, std::size_t begin, std::size_t end) {
  std::vector<std::vector<double>> design;
  std::vector<double> velocity, sigma;
  for (std::size_t k = begin; k < end; ++k) {
    const double* bin = bins + k * kBinColumns;
    const double m = bin[kMass];
    if (m <= 0) continue;
    design.push_back({1.0, bin[kMassY] / m});
    velocity.push_back(bin[kMomentumX] / m);
    sigma.push_back(1 / std::sqrt(m));
  }
  const stats::LinearFit fit = stats::weighted_least_squares(design, velocity, sigma, false);
  return fit.ok ? fit.parameters[1] : std::numeric_limits<double>::quiet_NaN();
}

}  // namespace shearcell
