// Statistics of one correlated time series: the error of its mean, where its warm-up ends,
// and the threshold of a change detector with a stated false-alarm rate. The steady-state
// monitor (steady_state.h) and the observables' error bars (observables.h) both stand on these.
//
// Error of a mean. Successive samples of a sheared layer are correlated (the wall and the
// dilatancy relax over strains of order one), so var(mean) = g C(0) / n, where C(t) is the
// autocovariance and g = 1 + 2 sum_{t>=1} C(t) / C(0) the statistical inefficiency (n / g
// samples are "effectively independent"). g is estimated with Geyer's initial monotone
// sequence (Geyer, Stat. Sci. 7, 473, 1992): the sums Gamma_m = C(2m) + C(2m + 1) are added
// while they are positive and made non-increasing, which cuts the noisy tail without a tuning
// constant. The sample autocovariances, centred on the sample mean, are biased low by about
// var(mean) each; the cut-off sum is corrected for it by the factor 1 + (2W + 1) / n of
// Wolff (Comput. Phys. Commun. 156, 143, 2004), W the last lag summed.
// Madras and Sokal (J. Stat. Phys. 50, 109, 1988): the relative standard deviation of the
// estimated g is about sqrt(2 (2W + 1) / n). So a series a few correlation times long cannot
// tell its own error: `reliable` is false below `min_effective_samples` or when g is uncertain
// by more than 50%, and callers print no error then rather than a small one.
//
// Warm-up. Chodera's automated equilibration detection (J. Chem. Theory Comput. 12, 1799,
// 2016): the start t0 that maximises the effective samples (n - t0) / g(t0) after it keeps
// as much data as possible while leaving out the part that inflates the variance. The
// estimate of that maximum is itself noisy (the relative error above), so the earliest
// candidate within one standard error of the best is taken ("one-standard-error rule"), which
// keeps stationary data from being thrown away because of noise in g.
//
// Change detection. A two-sided CUSUM (Page, Biometrika 41, 100, 1954) of standardised block
// means z: S+ = max(0, S+ + z - k), S- = max(0, S- - z - k), alarm when either exceeds h. For
// independent Gaussian z, Siegmund's approximation gives the mean run length between false
// alarms of one side, ARL0 = (exp(2 k b) - 2 k b - 1) / (2 k^2) with b = h + 1.166;
// cusum_threshold inverts it.
//
// Replicas. A time average's error from its own series cannot include a mode slower than the
// series can show: at I_g = 0.3 in a 400-grain cell, the solid fraction and I of runs of 60 to
// 120 strain carry fluctuations correlated over tens of strain, and every single-run estimator
// tried (Geyer, Sokal's window, batch means) gives 0.55-0.75 of their true error
// (docs/coverage.md). Independent replicas see it: the mean of k replica means has the error
// s / sqrt(k), s their sample standard deviation, with k - 1 degrees of freedom (Student's t).
// Their scatter against the errors they printed, chi2 = sum (v_i - m_w)^2 / e_i^2 (m_w their
// mean weighted by 1 / e_i^2) with k - 1 degrees of freedom, tests those errors: a small
// p-value says that the single runs' errors are too small.
#pragma once

#include <cstddef>
#include <span>
#include <string>
#include <vector>

namespace shearcell::stats {

/// The statistical inefficiency of a series and what follows from it.
struct Inefficiency {
  double mean = 0;
  double variance = 0;           ///< C(0), normalised by n
  double g = 1;                  ///< var(mean) = g variance / n; >= 1 after the bias factor
  std::size_t window = 0;        ///< lags summed (0: none, the series is white or too short)
  double effective_samples = 0;  ///< n / g
  bool resolved = false;         ///< Geyer's cut was reached within n / 2 lags
  /// resolved, effective_samples >= the minimum, and g known to +-50%: an error to print.
  bool reliable = false;
  /// Standard error of the mean, sqrt(g variance / n).
  double error() const;
  /// Relative standard deviation of the estimated g (Madras-Sokal).
  double relative_uncertainty(std::size_t n) const;
};

/// Default minimum of effectively independent samples for an error to be printed.
inline constexpr double kMinEffectiveSamples = 10;

/// g of x as described in the header. A constant series has g = 1 and variance 0.
Inefficiency statistical_inefficiency(std::span<const double> x,
                                      double min_effective_samples = kMinEffectiveSamples);

/// Where the warm-up of a series ends.
struct WarmUp {
  std::size_t start = 0;  ///< index of the first sample of the stationary part
  Inefficiency after;     ///< of x[start, n)
};

/// Picks t0 among `candidates` (increasing indices into x; those leaving fewer than
/// `min_tail` samples are skipped) as described in the header. With no usable candidate,
/// start = x.size() and `after` is empty.
WarmUp detect_warm_up(std::span<const double> x, std::span<const std::size_t> candidates,
                      std::size_t min_tail = 16,
                      double min_effective_samples = kMinEffectiveSamples);

/// Siegmund's ARL0 of a one-sided CUSUM with allowance k and threshold h (in standard
/// deviations of the monitored statistic).
double cusum_average_run_length(double h, double k);
/// The h whose one-sided ARL0 is `run_length` (>= 1) for allowance k > 0.
double cusum_threshold(double run_length, double k);

/// k replica means combined as described in the header.
struct ReplicaCombination {
  std::size_t count = 0;  ///< replicas with a finite value
  double mean = 0;
  double error = 0;       ///< s / sqrt(k); 0 when count < 2 (no error known)
  int dof = 0;            ///< count - 1
  /// Half-width of the central interval of this probability (0.683: one "sigma"), from
  /// Student's t with dof degrees of freedom; 0 when count < 2.
  double interval(double probability) const;
  /// Consistency of the replicas' own errors, when every replica with a value has a positive
  /// finite error and count >= 2.
  bool tested = false;
  double chi2 = 0;
  /// sqrt(chi2 / dof): their scatter over their errors (1 for honest errors).
  double scatter_over_errors = 0;
  /// P(chi2 >= observed) for honest Gaussian errors: below 0.01 in 1% of honest cases.
  double p_value = 1;
};
/// `errors` may be empty, or as long as `values` with NaN where a replica printed none. NaN
/// values are left out (and their errors with them).
ReplicaCombination combine_replicas(std::span<const double> values,
                                    std::span<const double> errors = {});

/// Weighted linear least squares y_i ~ sum_j p_j design[i][j], weights 1 / sigma_i^2, solved by
/// a rank-revealing QR of the weighted design (Eigen). `covariance` is (A^T W A)^-1, scaled by
/// chi2 / dof when `scale_by_chi2` and dof > 0 (the sigmas then give only relative weights,
/// as scipy's curve_fit without absolute_sigma). ok false (with `reason`) when the design is
/// rank-deficient, a sigma is not positive, or there are fewer points than parameters.
struct LinearFit {
  bool ok = false;
  std::string reason;
  std::vector<double> parameters;
  std::vector<std::vector<double>> covariance;
  double chi2 = 0;
  int dof = 0;
};
LinearFit weighted_least_squares(const std::vector<std::vector<double>>& design,
                                 const std::vector<double>& y, const std::vector<double>& sigma,
                                 bool scale_by_chi2 = true);

}  // namespace shearcell::stats
