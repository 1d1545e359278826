#include "shearcell/core/statistics.h"

#include <Eigen/LU>
#include <Eigen/QR>
#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/students_t.hpp>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

namespace shearcell::stats {

namespace {

// A variance below this fraction of the squared mean is rounding (a constant series whose
// samples differ in the last bits): its correlation would be an arbitrary number.
constexpr double kRoundingFloor = 1e-24;

// A g known to worse than +-50% is no estimate: a series shorter than about 16 correlation
// windows looks less correlated than it is (its far lags are cut by noise).
constexpr double kMaxRelativeUncertainty = 0.5;

// The largest relative noise the one-standard-error rule accepts: beyond it every candidate
// would tie with the best and the rule would keep even a large transient.
constexpr double kMaxRuleTolerance = 0.5;

}  // namespace

double Inefficiency::error() const {
  return effective_samples > 0 ? std::sqrt(variance / effective_samples) : 0.0;
}

double Inefficiency::relative_uncertainty(std::size_t n) const {
  if (n == 0) return 0;
  return std::sqrt(2.0 * (2.0 * static_cast<double>(window) + 1.0) / static_cast<double>(n));
}

Inefficiency statistical_inefficiency(std::span<const double> x, double min_effective_samples) {
  Inefficiency out;
  const std::size_t n = x.size();
  if (n == 0) return out;
  double mean = 0;
  for (double v : x) mean += v;
  mean /= static_cast<double>(n);
  out.mean = mean;
  std::vector<double> d(n);
  double c0 = 0;
  for (std::size_t i = 0; i < n; ++i) d[i] = x[i] - mean, c0 += d[i] * d[i];
  c0 /= static_cast<double>(n);
  out.variance = c0;
  const double nd = static_cast<double>(n);
  if (c0 <= kRoundingFloor * mean * mean || n < 4) {
    out.effective_samples = nd;
    out.resolved = n >= 4;
    out.reliable = n >= 4 && nd >= min_effective_samples;
    return out;
  }
  const auto autocovariance = [&](std::size_t lag) {
    double s = 0;
    const double* a = d.data();
    const double* b = d.data() + lag;
    for (std::size_t i = 0, m = n - lag; i < m; ++i) s += a[i] * b[i];
    return s / nd;
  };
  // Geyer's initial monotone sequence, lags up to n / 2 (beyond, C(t) has no meaning).
  const std::size_t max_lag = n / 2;
  double previous = c0 + autocovariance(1);
  double sum = std::max(previous, 0.0);  // anticorrelated at lag one: Gamma_0 alone
  std::size_t last_lag = 1;
  bool cut = previous <= 0;
  for (std::size_t m = 1; !cut && 2 * m + 1 <= max_lag; ++m) {
    double gamma = autocovariance(2 * m) + autocovariance(2 * m + 1);
    if (gamma <= 0) {
      cut = true;
      break;
    }
    gamma = std::min(gamma, previous);
    sum += gamma;
    previous = gamma;
    last_lag = 2 * m + 1;
  }
  // -C(0) + 2 sum Gamma_m is the sum of C(t) over all lags; Wolff's factor for the bias.
  const double g =
      (2 * sum - c0) / c0 * (1.0 + (2.0 * static_cast<double>(last_lag) + 1.0) / nd);
  out.g = std::max(g, 1.0 / nd);
  out.window = last_lag;
  out.effective_samples = nd / out.g;
  out.resolved = cut;
  out.reliable = cut && out.effective_samples >= min_effective_samples &&
                 out.relative_uncertainty(n) <= kMaxRelativeUncertainty;
  return out;
}

WarmUp detect_warm_up(std::span<const double> x, std::span<const std::size_t> candidates,
                      std::size_t min_tail, double min_effective_samples) {
  const std::size_t n = x.size();
  struct Tried {
    std::size_t start;
    Inefficiency after;
  };
  std::vector<Tried> tried;
  for (std::size_t t : candidates) {
    if (t >= n || n - t < std::max<std::size_t>(min_tail, 4)) continue;
    tried.push_back({t, statistical_inefficiency(x.subspan(t), min_effective_samples)});
  }
  if (tried.empty()) return {n, {}};
  const auto best = std::max_element(tried.begin(), tried.end(), [](const Tried& a, const Tried& b) {
    return a.after.effective_samples < b.after.effective_samples;
  });
  const double tolerance =
      std::min(kMaxRuleTolerance, best->after.relative_uncertainty(n - best->start));
  const double good_enough = best->after.effective_samples * (1 - tolerance);
  for (const Tried& t : tried)
    if (t.after.effective_samples >= good_enough) return {t.start, t.after};
  return {best->start, best->after};  // not reached: best itself qualifies
}

double cusum_average_run_length(double h, double k) {
  if (!(k > 0)) throw std::invalid_argument("cusum allowance k must be positive");
  const double b = h + 1.166;
  const double a = 2 * k * b;
  return (std::exp(a) - a - 1) / (2 * k * k);
}

double cusum_threshold(double run_length, double k) {
  if (!(run_length >= 1) || !std::isfinite(run_length))
    throw std::invalid_argument("cusum run length must be a finite number >= 1");
  double lo = -1.166, hi = 1;
  while (cusum_average_run_length(hi, k) < run_length) lo = hi, hi *= 2;
  for (int i = 0; i < 200 && hi - lo > 1e-12 * std::max(1.0, hi); ++i) {
    const double mid = 0.5 * (lo + hi);
    (cusum_average_run_length(mid, k) < run_length ? lo : hi) = mid;
  }
  return std::max(0.0, 0.5 * (lo + hi));
}

double ReplicaCombination::interval(double probability) const {
  if (count < 2 || !(probability > 0 && probability < 1)) return 0;
  const boost::math::students_t t(dof);
  return boost::math::quantile(t, 0.5 + 0.5 * probability) * error;
}

ReplicaCombination combine_replicas(std::span<const double> values,
                                    std::span<const double> errors) {
  if (!errors.empty() && errors.size() != values.size())
    throw std::invalid_argument("combine_replicas: as many errors as values, or none");
  ReplicaCombination c;
  std::vector<double> v, e;
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (!std::isfinite(values[i])) continue;
    v.push_back(values[i]);
    e.push_back(errors.empty() ? std::nan("") : errors[i]);
  }
  c.count = v.size();
  if (c.count == 0) return c;
  for (double x : v) c.mean += x;
  c.mean /= static_cast<double>(c.count);
  if (c.count < 2) return c;
  c.dof = static_cast<int>(c.count) - 1;
  double sq = 0;
  for (double x : v) sq += (x - c.mean) * (x - c.mean);
  c.error = std::sqrt(sq / c.dof / static_cast<double>(c.count));
  c.tested = std::all_of(e.begin(), e.end(), [](double x) { return std::isfinite(x) && x > 0; });
  if (c.tested) {
    // Against the mean weighted by the stated errors, so that chi2 has k - 1 degrees of
    // freedom even where the replicas' errors differ (the reported mean stays unweighted:
    // the errors are what is on trial).
    double weights = 0, weighted = 0;
    for (std::size_t i = 0; i < v.size(); ++i) weights += 1 / (e[i] * e[i]), weighted += v[i] / (e[i] * e[i]);
    const double centre = weighted / weights;
    for (std::size_t i = 0; i < v.size(); ++i)
      c.chi2 += (v[i] - centre) * (v[i] - centre) / (e[i] * e[i]);
    c.scatter_over_errors = std::sqrt(c.chi2 / c.dof);
    c.p_value = boost::math::cdf(boost::math::complement(boost::math::chi_squared(c.dof), c.chi2));
  }
  return c;
}

LinearFit weighted_least_squares(const std::vector<std::vector<double>>& design,
                                 const std::vector<double>& y, const std::vector<double>& sigma,
                                 bool scale_by_chi2) {
  LinearFit f;
  const std::size_t n = y.size(), p = design.empty() ? 0 : design.front().size();
  if (design.size() != n || sigma.size() != n || p == 0) {
    f.reason = "the design, the values and the sigmas differ in length";
    return f;
  }
  if (n < p) {
    f.reason = "too few points (" + std::to_string(n) + ") for " + std::to_string(p) +
               " parameters";
    return f;
  }
  Eigen::MatrixXd a(n, p);
  Eigen::VectorXd b(n);
  for (std::size_t i = 0; i < n; ++i) {
    if (!(sigma[i] > 0) || design[i].size() != p) {
      f.reason = "point " + std::to_string(i) + ": sigma must be > 0";
      return f;
    }
    for (std::size_t j = 0; j < p; ++j) a(i, j) = design[i][j] / sigma[i];
    b(i) = y[i] / sigma[i];
  }
  const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(a);
  if (qr.rank() < static_cast<Eigen::Index>(p)) {
    f.reason = "the design is rank-deficient (the points do not determine the parameters)";
    return f;
  }
  const Eigen::VectorXd solution = qr.solve(b);
  f.chi2 = (a * solution - b).squaredNorm();
  f.dof = static_cast<int>(n) - static_cast<int>(p);
  Eigen::MatrixXd covariance = (a.transpose() * a).inverse();
  if (scale_by_chi2 && f.dof > 0) covariance *= f.chi2 / f.dof;
  f.parameters.assign(solution.data(), solution.data() + p);
  f.covariance.assign(p, std::vector<double>(p));
  for (std::size_t i = 0; i < p; ++i)
    for (std::size_t j = 0; j < p; ++j) f.covariance[i][j] = covariance(i, j);
  f.ok = true;
  return f;
}

}  // namespace shearcell::stats
