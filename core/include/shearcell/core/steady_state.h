// Steady-state monitor: tells, while a run goes on, whether its measured series (H, mu* = S/P,
// nu, E_c ...) are still transient or steady, the shear strain at which steadiness began, and the
// average over the steady part only (da Cruz et al. 2005, Sec. IV.A: "we look for a steady flow,
// characterized by constant time-averaged quantities of the flowing layer").
//
// Scheme. Samples (strain, K values) are grouped into consecutive blocks of `block_strain` of
// strain, aligned on a grid that starts at the first sample (or at reset). Means of blocks longer
// than the correlation time are nearly independent and nearly Gaussian (batch means), which is
// why the tests run on block means and not on raw, correlated samples. Each time a block closes,
// the last M = window_strain / block_strain blocks are tested, per series, for two kinds of drift:
//   trend: a least-squares line through the block means against strain; drift = slope * window.
//          Its standard error comes from the residual scatter around the line (M - 2 dof).
//   shift: mean of the second half of the window minus that of the first half (Student's
//          two-sample test, pooled within-half scatter, M - 2 dof). It catches a step or a
//          curved relaxation that the straight line fits badly.
// A series is stationary when both |drift| <= max(c * standard error, relative_tolerance * |mean|),
// and the window is steady when every series is; both tests use the same critical value c.
//
// Why c is not z itself: the standard errors are estimated from only M - 2 degrees of freedom
// (6 for the default 8 blocks), so drift / standard error follows Student's t, not a Gaussian.
// Comparing with z = 3 directly would call 2.4% of stationary windows transient per test at
// M = 8 instead of the 0.27% that "3 sigma" promises. The monitor therefore reads z as a Gaussian
// confidence level and uses c = the Student-t quantile with M - 2 dof at the same two-sided level
// 2 (1 - Phi(z)) (c = 4.904 for M = 8, z = 3; c -> z for large M). On stationary block means each
// test then rejects with probability 2 (1 - Phi(z)) and a window with at most twice that
// (union bound: 0.54% for z = 3; measured on white noise: 0.27% per test, 0.51% per window;
// on AR(1) noise with a correlation strain of block_strain / 5: 0.82% per window).
//
// Costs: O(K) per sample, plus O(M K) when a block closes; memory is M blocks of K + 3 numbers
// whatever the run length (a ring buffer). Blocks without samples are skipped, so with samples
// sparser than block_strain the window spans more strain than window_strain. Block means are not
// weighted by their sample counts (uniform sampling gives equal counts to within one).
#pragma once

#include <cstddef>
#include <cstdint>
#include <iosfwd>
#include <optional>
#include <span>
#include <string>
#include <vector>

namespace shearcell {

/// One monitored series.
struct SteadySeriesDef {
  std::string name;  ///< named in the verdict when it drifts ("H", "mu_star", "nu", "E_c" ...)
  /// A drift smaller than relative_tolerance * |window mean| is always accepted, so a very quiet
  /// series (H) is not called transient for a physically irrelevant 0.01% drift. 0: none.
  double relative_tolerance = 0.0;
};

/// Plain definition of a monitor; checked by the SteadyStateMonitor constructor.
struct SteadyStateConfig {
  std::vector<SteadySeriesDef> series;  ///< K >= 1 series, unique non-empty names
  double block_strain = 0.5;            ///< strain per block; longer than the correlation strain
  double window_strain = 4.0;           ///< tested window: a whole number M >= 3 of blocks
  double z = 3.0;  ///< drift allowed, in Gaussian standard errors (0 < z <= 20); see file header
  /// Samples less than this strain after the first sample (or a reset) are ignored: the
  /// sharp relaxation right after shear starts or a setpoint changes would otherwise inflate
  /// the first window's scatter enough to hide the slower drift that follows it.
  double burn_in_strain = 0.0;
};

enum class SteadyVerdict : std::uint8_t {
  unknown = 0,    ///< fewer than M blocks since construction or reset
  transient = 1,  ///< the last window had a drifting series
  steady = 2,     ///< every window since steady_since() was steady
};

/// The last window's test of one series, for display ("how far from steady").
struct SeriesDrift {
  double mean = 0;             ///< mean of the window's block means
  double trend = 0;            ///< fitted slope times window_strain (signed, series units)
  double trend_threshold = 0;  ///< largest |trend| still counted as noise
  double shift = 0;            ///< second-half mean minus first-half mean (signed)
  double shift_threshold = 0;  ///< largest |shift| still counted as noise
  bool stationary = false;     ///< |trend| <= trend_threshold and |shift| <= shift_threshold

  /// max(|trend| / trend_threshold, |shift| / shift_threshold): <= 1 means stationary.
  double excess() const;
};

/// Averages over the steady part (strain >= steady_since) of the samples seen so far.
struct SteadyAverage {
  std::uint64_t samples = 0;  ///< samples averaged, the open block included
  std::uint64_t blocks = 0;   ///< closed blocks averaged
  std::vector<double> mean;   ///< per series, over all `samples`
  /// Per series, standard error of the mean from the scatter of the closed blocks' means
  /// (batch means); 0 with fewer than two blocks.
  std::vector<double> standard_error;
};

/// Incremental steady-state test of K named series against shear strain. Owns no threads and
/// does no I/O besides the checkpoint streams handed in; not thread-safe.
class SteadyStateMonitor {
 public:
  /// Throws std::invalid_argument naming the bad field.
  explicit SteadyStateMonitor(SteadyStateConfig config);

  /// Adds one sample: the shear strain and one value per series, in config order. Strain must
  /// not decrease; throws std::invalid_argument on a wrong value count, a strain going backwards
  /// or a non-finite number (the monitor is then unchanged).
  void add(double strain, std::span<const double> values);

  /// Forgets everything (after a setpoint change): verdict unknown, blocks start at `strain`,
  /// later samples must not be below it. Throws std::invalid_argument if `strain` is not finite.
  void reset(double strain);

  SteadyVerdict verdict() const { return verdict_; }
  bool steady() const { return verdict_ == SteadyVerdict::steady; }
  /// Strain of the first sample of the first window that tested steady; empty unless steady.
  std::optional<double> steady_since() const;
  /// Whether a sample at `strain` belongs to the steady part (steady and strain >= steady_since).
  bool in_steady_part(double strain) const;

  /// Names of the series that failed the last window test (empty when steady or unknown).
  std::vector<std::string> drifting_series() const;
  /// The last window test per series, in config order; empty before the first test.
  const std::vector<SeriesDrift>& drift() const { return drift_; }
  /// Mean and standard error over the steady part; zero samples unless steady.
  SteadyAverage steady_average() const;

  std::uint64_t blocks_seen() const { return blocks_seen_; }    ///< closed since reset
  std::size_t buffered_blocks() const { return ring_size_; }    ///< at most window_blocks()
  std::size_t window_blocks() const { return window_blocks_; }  ///< M
  double critical_value() const { return critical_value_; }     ///< c, see the file header
  const SteadyStateConfig& config() const { return config_; }

  /// Writes the whole monitor: "SHSTEADY", version (u32), payload size (u64), payload,
  /// FNV-1a 64 of the payload; little-endian, doubles as their IEEE-754 bits, so a loaded
  /// monitor continues bit for bit. Throws CheckpointError if the stream fails.
  void save(std::ostream& out) const;
  /// Reads what save wrote; a truncated, corrupt or other-version stream throws CheckpointError
  /// (checkpoint.h).
  static SteadyStateMonitor load(std::istream& in);

 private:
  void close_block();
  void test_window();
  void start_steady_average();
  void add_block_to_steady_average(std::size_t slot);
  std::size_t slot(std::size_t age) const;  // age 0: oldest buffered block
  template <typename Monitor, typename Io>
  static void fields(Monitor& m, Io&& io);

  SteadyStateConfig config_;
  std::size_t series_count_ = 0;   // K
  std::size_t window_blocks_ = 0;  // M
  double critical_value_ = 0;      // Student-t quantile, M - 2 dof, level of z

  // Grid and open block.
  bool started_ = false;  // origin set (first sample or reset)
  double origin_ = 0;     // strain where block 0 starts
  double last_strain_ = 0;
  std::int64_t open_index_ = 0;  // grid index of the open block
  std::uint64_t open_count_ = 0;
  double open_first_strain_ = 0, open_strain_sum_ = 0;
  std::vector<double> open_sums_;  // K

  // Ring of the last M closed blocks; slot s holds value sums at [s * K, (s + 1) * K).
  std::vector<double> ring_first_strain_, ring_strain_sum_, ring_sums_;
  std::vector<std::uint64_t> ring_count_;
  std::size_t ring_head_ = 0;  // slot of the oldest block
  std::size_t ring_size_ = 0;

  // Verdict.
  std::uint64_t blocks_seen_ = 0;
  SteadyVerdict verdict_ = SteadyVerdict::unknown;
  double steady_since_ = 0;  // meaningful when steady
  std::vector<SeriesDrift> drift_;

  // Steady-part accumulators: sums over samples, Welford over closed block means.
  std::uint64_t steady_samples_ = 0, steady_blocks_ = 0;
  std::vector<double> steady_sums_, steady_block_mean_, steady_block_m2_;
};

}  // namespace shearcell
