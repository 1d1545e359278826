// Unit-variance AR(1) noise with correlation exp(-t / tau) (t in samples), and the exact
// variance of the mean of m consecutive samples: the series whose statistics are known
// exactly, for the statistics and monitor tests and bench/monitor_rates.
#pragma once

#include <cmath>
#include <cstdint>
#include <random>

namespace shearcell::testing {

class Ar1Noise {
 public:
  Ar1Noise(double tau, std::uint64_t seed)
      : phi_(std::exp(-1 / tau)), rng_(seed), value_(normal_(rng_)) {}
  double next() {
    const double v = value_;
    value_ = phi_ * value_ + std::sqrt(1 - phi_ * phi_) * normal_(rng_);
    return v;
  }

 private:
  double phi_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_;
  double value_;
};

/// var(mean of m samples) = [(1 + phi) / (1 - phi) - 2 phi (1 - phi^m) / (m (1 - phi)^2)] / m.
inline double ar1_mean_variance(double tau, double m) {
  const double phi = std::exp(-1 / tau);
  return ((1 + phi) / (1 - phi) - 2 * phi * (1 - std::pow(phi, m)) / (m * (1 - phi) * (1 - phi))) /
         m;
}

}  // namespace shearcell::testing
