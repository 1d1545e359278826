#include "shearcell/core/steady_state.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <istream>
#include <limits>
#include <ostream>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <unordered_set>

#include "shearcell/core/checkpoint.h"

namespace shearcell {

namespace {

constexpr char kMagic[8] = {'S', 'H', 'S', 'T', 'E', 'A', 'D', 'Y'};
constexpr std::uint32_t kFormatVersion = 2;  // 2: burn_in_strain
constexpr std::size_t kMaxWindowBlocks = 100000;  // bounds memory and the checkpoint size
constexpr std::uint64_t kMaxPayload = std::uint64_t{1} << 32;
// A drift below this fraction of the series' magnitude is rounding: a constant series whose
// block means differ in the last bits has a residual scatter of the same size, so its
// drift / standard error would be an arbitrary O(1) number.
constexpr double kRoundingFloor = 1e-12;

// --- Student-t quantile -----------------------------------------------------------------------

// Continued fraction of the regularized incomplete beta function (modified Lentz).
double beta_fraction(double a, double b, double x) {
  constexpr double kTiny = 1e-300, kEps = 1e-16;
  const double qab = a + b, qap = a + 1, qam = a - 1;
  double c = 1, d = 1 - qab * x / qap;
  if (std::abs(d) < kTiny) d = kTiny;
  d = 1 / d;
  double h = d;
  for (int m = 1; m <= 100000; ++m) {
    const double m2 = 2.0 * m;
    double aa = m * (b - m) * x / ((qam + m2) * (a + m2));
    d = 1 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1 / d;
    h *= d * c;
    aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
    d = 1 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1 / d;
    const double step = d * c;
    h *= step;
    if (std::abs(step - 1) < kEps) break;
  }
  return h;
}

// I_x(a, b), with 1 - x passed separately so that x close to 1 keeps its precision.
double incomplete_beta(double a, double b, double x, double one_minus_x) {
  if (x <= 0) return 0;
  if (one_minus_x <= 0) return 1;
  // lgamma_r, not std::lgamma: the latter writes glibc's global signgam, a data race when
  // two daemon workers build monitors at once (all arguments here are positive).
  const auto log_gamma = [](double v) {
    int sign = 0;
    return ::lgamma_r(v, &sign);
  };
  const double log_front = log_gamma(a + b) - log_gamma(a) - log_gamma(b) + a * std::log(x) +
                           b * std::log(one_minus_x);
  if (x < (a + 1) / (a + b + 2)) return std::exp(log_front) * beta_fraction(a, b, x) / a;
  return 1 - std::exp(log_front) * beta_fraction(b, a, one_minus_x) / b;
}

// P(|T| > t) for Student's t with `dof` degrees of freedom.
double student_two_sided_tail(double t, double dof) {
  const double t2 = t * t;
  return incomplete_beta(0.5 * dof, 0.5, dof / (dof + t2), t2 / (dof + t2));
}

// The t with P(|T| > t) = P(|Z| > z) for a standard Gaussian Z: z standard errors at the
// confidence a Gaussian would give them. Bisection: the tail decreases with t, and t >= z.
double student_critical_value(double z, double dof) {
  const double alpha = std::erfc(z / std::sqrt(2.0));
  double lo = 0, hi = z;
  while (student_two_sided_tail(hi, dof) > alpha) lo = hi, hi *= 2;
  for (int i = 0; i < 200 && hi - lo > 1e-14 * hi; ++i) {
    const double mid = 0.5 * (lo + hi);
    (student_two_sided_tail(mid, dof) > alpha ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

// --- Little-endian byte streams ----------------------------------------------------------------

std::uint64_t fnv1a(const std::string& bytes) {
  std::uint64_t hash = 1469598103934665603ull;
  for (unsigned char c : bytes) hash = (hash ^ c) * 1099511628211ull;
  return hash;
}

class ByteWriter {
 public:
  void unsigned_le(std::uint64_t value, int bytes) {
    for (int i = 0; i < bytes; ++i) bytes_.push_back(static_cast<char>((value >> (8 * i)) & 0xff));
  }
  void operator()(const double& v) { unsigned_le(std::bit_cast<std::uint64_t>(v), 8); }
  void operator()(const std::uint64_t& v) { unsigned_le(v, 8); }
  void operator()(const std::int64_t& v) { unsigned_le(static_cast<std::uint64_t>(v), 8); }
  void operator()(const bool& v) { unsigned_le(v ? 1 : 0, 1); }
  void operator()(const SteadyVerdict& v) { unsigned_le(static_cast<std::uint8_t>(v), 1); }
  void operator()(const std::string& v) {
    unsigned_le(v.size(), 8);
    bytes_ += v;
  }
  template <typename T>
  void operator()(const std::vector<T>& values) {
    unsigned_le(values.size(), 8);
    for (const T& v : values) (*this)(v);
  }
  std::string& bytes() { return bytes_; }

 private:
  std::string bytes_;
};

class ByteReader {
 public:
  explicit ByteReader(const std::string& bytes) : bytes_(bytes) {}
  std::uint64_t unsigned_le(int bytes) {
    if (static_cast<std::size_t>(bytes) > bytes_.size() - offset_)
      throw CheckpointError("steady-state checkpoint is truncated");
    std::uint64_t value = 0;
    for (int i = 0; i < bytes; ++i)
      value |= std::uint64_t{static_cast<unsigned char>(bytes_[offset_++])} << (8 * i);
    return value;
  }
  void operator()(double& v) { v = std::bit_cast<double>(unsigned_le(8)); }
  void operator()(std::uint64_t& v) { v = unsigned_le(8); }
  void operator()(std::int64_t& v) { v = static_cast<std::int64_t>(unsigned_le(8)); }
  void operator()(bool& v) { v = unsigned_le(1) != 0; }
  void operator()(SteadyVerdict& v) {
    const std::uint64_t raw = unsigned_le(1);
    if (raw > static_cast<std::uint8_t>(SteadyVerdict::steady))
      throw CheckpointError("steady-state checkpoint has an unknown verdict");
    v = static_cast<SteadyVerdict>(raw);
  }
  void operator()(std::string& v) {
    const std::uint64_t n = unsigned_le(8);
    if (n > bytes_.size() - offset_) throw CheckpointError("steady-state checkpoint is truncated");
    v.assign(bytes_, offset_, n);
    offset_ += n;
  }
  // Vectors were sized from the configuration before the state is read: a length that
  // differs means the state does not belong to that configuration.
  template <typename T>
  void operator()(std::vector<T>& values) {
    const std::uint64_t n = unsigned_le(8);
    if (n != values.size())
      throw CheckpointError("steady-state checkpoint does not match its configuration");
    for (T& v : values) (*this)(v);
  }
  bool at_end() const { return offset_ == bytes_.size(); }

 private:
  const std::string& bytes_;
  std::size_t offset_ = 0;
};

std::string config_error(const std::string& field, const std::string& what) {
  return "SteadyStateConfig." + field + " " + what;
}

}  // namespace

double SeriesDrift::excess() const {
  const auto ratio = [](double drift, double threshold) {
    if (drift == 0) return 0.0;
    return threshold > 0 ? std::abs(drift) / threshold : std::numeric_limits<double>::infinity();
  };
  return std::max(ratio(trend, trend_threshold), ratio(shift, shift_threshold));
}

SteadyStateMonitor::SteadyStateMonitor(SteadyStateConfig config) : config_(std::move(config)) {
  const SteadyStateConfig& c = config_;
  if (c.series.empty())
    throw std::invalid_argument(config_error("series", "is empty: monitor at least one series"));
  std::unordered_set<std::string> names;
  for (std::size_t s = 0; s < c.series.size(); ++s) {
    const std::string field = "series[" + std::to_string(s) + "]";
    if (c.series[s].name.empty())
      throw std::invalid_argument(config_error(field + ".name", "is empty"));
    if (!names.insert(c.series[s].name).second)
      throw std::invalid_argument(
          config_error(field + ".name", "'" + c.series[s].name + "' is used twice"));
    const double tolerance = c.series[s].relative_tolerance;
    if (!std::isfinite(tolerance) || tolerance < 0)
      throw std::invalid_argument(
          config_error(field + ".relative_tolerance", "must be finite and >= 0"));
  }
  if (!std::isfinite(c.block_strain) || c.block_strain <= 0)
    throw std::invalid_argument(config_error(
        "block_strain", "must be finite and > 0 (got " + std::to_string(c.block_strain) + ")"));
  if (!std::isfinite(c.window_strain) || c.window_strain <= 0)
    throw std::invalid_argument(config_error(
        "window_strain", "must be finite and > 0 (got " + std::to_string(c.window_strain) + ")"));
  const double blocks = c.window_strain / c.block_strain;
  if (blocks < 3 - 1e-9)
    throw std::invalid_argument(config_error(
        "window_strain",
        "must span at least 3 blocks of block_strain (got " + std::to_string(blocks) + ")"));
  if (blocks > static_cast<double>(kMaxWindowBlocks))
    throw std::invalid_argument(config_error(
        "window_strain", "spans more than " + std::to_string(kMaxWindowBlocks) + " blocks"));
  const double whole = std::round(blocks);
  if (std::abs(blocks - whole) > 1e-9 * whole)
    throw std::invalid_argument(config_error(
        "window_strain",
        "must be a whole number of block_strain (got " + std::to_string(blocks) + " blocks)"));
  if (!(c.z > 0 && c.z <= 20)) throw std::invalid_argument(config_error("z", "must be in (0, 20]"));
  if (!(c.burn_in_strain >= 0 && std::isfinite(c.burn_in_strain)))
    throw std::invalid_argument(config_error("burn_in_strain", "must be finite and >= 0"));

  series_count_ = c.series.size();
  window_blocks_ = static_cast<std::size_t>(whole);
  critical_value_ = student_critical_value(c.z, static_cast<double>(window_blocks_ - 2));
  open_sums_.assign(series_count_, 0.0);
  ring_first_strain_.assign(window_blocks_, 0.0);
  ring_strain_sum_.assign(window_blocks_, 0.0);
  ring_count_.assign(window_blocks_, 0);
  ring_sums_.assign(window_blocks_ * series_count_, 0.0);
  steady_sums_.assign(series_count_, 0.0);
  steady_block_mean_.assign(series_count_, 0.0);
  steady_block_m2_.assign(series_count_, 0.0);
}

void SteadyStateMonitor::add(double strain, std::span<const double> values) {
  if (values.size() != series_count_)
    throw std::invalid_argument("sample has " + std::to_string(values.size()) +
                                " values, the monitor has " + std::to_string(series_count_) +
                                " series");
  if (!std::isfinite(strain)) throw std::invalid_argument("sample strain is not finite");
  for (std::size_t s = 0; s < series_count_; ++s)
    if (!std::isfinite(values[s]))
      throw std::invalid_argument("sample value of series '" + config_.series[s].name +
                                  "' is not finite");
  if (started_ && strain < last_strain_)
    throw std::invalid_argument("sample strain " + std::to_string(strain) +
                                " goes backwards (last strain " + std::to_string(last_strain_) +
                                ")");
  const double origin = started_ ? origin_ : strain;
  if (strain < origin + config_.burn_in_strain) {  // the relaxation after a start or reset
    started_ = true;
    origin_ = origin;
    last_strain_ = strain;
    return;
  }
  const double index = std::floor((strain - origin) / config_.block_strain);
  if (index > 0x1p62) throw std::invalid_argument("sample strain is too far from the block origin");
  started_ = true;
  origin_ = origin;
  last_strain_ = strain;

  const auto block = static_cast<std::int64_t>(index);
  if (open_count_ > 0 && block != open_index_) close_block();
  if (open_count_ == 0) {
    open_index_ = block;
    open_first_strain_ = strain;
  }
  ++open_count_;
  open_strain_sum_ += strain;
  for (std::size_t s = 0; s < series_count_; ++s) open_sums_[s] += values[s];
}

void SteadyStateMonitor::reset(double strain) {
  if (!std::isfinite(strain)) throw std::invalid_argument("reset strain is not finite");
  SteadyStateMonitor fresh(config_);
  fresh.critical_value_ = critical_value_;  // as loaded, so a resumed run stays bit for bit
  fresh.started_ = true;
  fresh.origin_ = strain;
  fresh.last_strain_ = strain;
  *this = std::move(fresh);
}

std::optional<double> SteadyStateMonitor::steady_since() const {
  if (!steady()) return std::nullopt;
  return steady_since_;
}

bool SteadyStateMonitor::in_steady_part(double strain) const {
  return steady() && strain >= steady_since_;
}

std::vector<std::string> SteadyStateMonitor::drifting_series() const {
  std::vector<std::string> names;
  if (verdict_ != SteadyVerdict::transient) return names;
  for (std::size_t s = 0; s < series_count_; ++s)
    if (!drift_[s].stationary) names.push_back(config_.series[s].name);
  return names;
}

SteadyAverage SteadyStateMonitor::steady_average() const {
  SteadyAverage average;
  average.mean.assign(series_count_, 0.0);
  average.standard_error.assign(series_count_, 0.0);
  if (!steady()) return average;
  average.samples = steady_samples_ + open_count_;
  average.blocks = steady_blocks_;
  const double n = static_cast<double>(steady_blocks_);
  for (std::size_t s = 0; s < series_count_; ++s) {
    average.mean[s] = (steady_sums_[s] + open_sums_[s]) / static_cast<double>(average.samples);
    if (steady_blocks_ >= 2)
      average.standard_error[s] = std::sqrt(steady_block_m2_[s] / (n - 1) / n);
  }
  return average;
}

std::size_t SteadyStateMonitor::slot(std::size_t age) const {
  return (ring_head_ + age) % window_blocks_;
}

void SteadyStateMonitor::close_block() {
  std::size_t s;
  if (ring_size_ < window_blocks_) {
    s = slot(ring_size_);
    ++ring_size_;
  } else {
    s = ring_head_;  // the oldest block leaves the window
    ring_head_ = slot(1);
  }
  ring_first_strain_[s] = open_first_strain_;
  ring_strain_sum_[s] = open_strain_sum_;
  ring_count_[s] = open_count_;
  std::copy(open_sums_.begin(), open_sums_.end(), ring_sums_.begin() + s * series_count_);
  open_count_ = 0;
  open_strain_sum_ = 0;
  std::fill(open_sums_.begin(), open_sums_.end(), 0.0);
  ++blocks_seen_;
  if (ring_size_ == window_blocks_) test_window();
}

void SteadyStateMonitor::test_window() {
  const std::size_t m = window_blocks_, k = series_count_;
  const std::size_t first_half = m / 2, second_half = m - first_half;
  const double dof = static_cast<double>(m - 2);
  const auto block_mean = [&](std::size_t age, std::size_t s) {
    const std::size_t b = slot(age);
    return ring_sums_[b * k + s] / static_cast<double>(ring_count_[b]);
  };
  const auto block_strain = [&](std::size_t age) {
    const std::size_t b = slot(age);
    return ring_strain_sum_[b] / static_cast<double>(ring_count_[b]);
  };

  double strain_mean = 0;
  for (std::size_t i = 0; i < m; ++i) strain_mean += block_strain(i);
  strain_mean /= static_cast<double>(m);
  double sxx = 0;
  for (std::size_t i = 0; i < m; ++i)
    sxx += (block_strain(i) - strain_mean) * (block_strain(i) - strain_mean);

  drift_.assign(k, SeriesDrift{});
  bool all_stationary = true;
  for (std::size_t s = 0; s < k; ++s) {
    double mean = 0, mean1 = 0, mean2 = 0, magnitude = 0;
    for (std::size_t i = 0; i < m; ++i) {
      const double y = block_mean(i, s);
      mean += y;
      (i < first_half ? mean1 : mean2) += y;
      magnitude = std::max(magnitude, std::abs(y));
    }
    mean /= static_cast<double>(m);
    mean1 /= static_cast<double>(first_half);
    mean2 /= static_cast<double>(second_half);
    double sxy = 0;
    for (std::size_t i = 0; i < m; ++i)
      sxy += (block_strain(i) - strain_mean) * (block_mean(i, s) - mean);
    const double slope = sxx > 0 ? sxy / sxx : 0.0;
    double residual2 = 0, within2 = 0;
    for (std::size_t i = 0; i < m; ++i) {
      const double y = block_mean(i, s);
      const double r = y - mean - slope * (block_strain(i) - strain_mean);
      const double w = y - (i < first_half ? mean1 : mean2);
      residual2 += r * r;
      within2 += w * w;
    }
    const double trend_error =
        sxx > 0 ? std::sqrt(residual2 / dof / sxx) * config_.window_strain : 0.0;
    const double shift_error =
        std::sqrt(within2 / dof *
                  (1.0 / static_cast<double>(first_half) + 1.0 / static_cast<double>(second_half)));
    const double accepted =
        std::max(config_.series[s].relative_tolerance * std::abs(mean), kRoundingFloor * magnitude);
    SeriesDrift& d = drift_[s];
    d.mean = mean;
    d.trend = slope * config_.window_strain;
    d.trend_threshold = std::max(critical_value_ * trend_error, accepted);
    d.shift = mean2 - mean1;
    d.shift_threshold = std::max(critical_value_ * shift_error, accepted);
    d.stationary = std::abs(d.trend) <= d.trend_threshold && std::abs(d.shift) <= d.shift_threshold;
    all_stationary = all_stationary && d.stationary;
  }

  if (!all_stationary) {
    verdict_ = SteadyVerdict::transient;
    steady_samples_ = steady_blocks_ = 0;
    std::fill(steady_sums_.begin(), steady_sums_.end(), 0.0);
    std::fill(steady_block_mean_.begin(), steady_block_mean_.end(), 0.0);
    std::fill(steady_block_m2_.begin(), steady_block_m2_.end(), 0.0);
  } else if (steady()) {
    add_block_to_steady_average(slot(m - 1));  // the block that just closed
  } else {
    verdict_ = SteadyVerdict::steady;
    steady_since_ = ring_first_strain_[slot(0)];
    start_steady_average();
  }
}

void SteadyStateMonitor::start_steady_average() {
  steady_samples_ = steady_blocks_ = 0;
  std::fill(steady_sums_.begin(), steady_sums_.end(), 0.0);
  std::fill(steady_block_mean_.begin(), steady_block_mean_.end(), 0.0);
  std::fill(steady_block_m2_.begin(), steady_block_m2_.end(), 0.0);
  for (std::size_t age = 0; age < ring_size_; ++age) add_block_to_steady_average(slot(age));
}

void SteadyStateMonitor::add_block_to_steady_average(std::size_t b) {
  const double count = static_cast<double>(ring_count_[b]);
  steady_samples_ += ring_count_[b];
  ++steady_blocks_;
  const double n = static_cast<double>(steady_blocks_);
  for (std::size_t s = 0; s < series_count_; ++s) {
    const double sum = ring_sums_[b * series_count_ + s];
    steady_sums_[s] += sum;
    const double y = sum / count, delta = y - steady_block_mean_[s];  // Welford
    steady_block_mean_[s] += delta / n;
    steady_block_m2_[s] += delta * (y - steady_block_mean_[s]);
  }
}

// Both directions list the state once, in the same order (the configuration goes first and
// is read separately, since it sizes the vectors).
template <typename Monitor, typename Io>
void SteadyStateMonitor::fields(Monitor& m, Io&& io) {
  io(m.critical_value_);
  io(m.started_), io(m.origin_), io(m.last_strain_);
  io(m.open_index_), io(m.open_count_), io(m.open_first_strain_), io(m.open_strain_sum_),
      io(m.open_sums_);
  io(m.ring_first_strain_), io(m.ring_strain_sum_), io(m.ring_sums_), io(m.ring_count_);
  auto ring_head = static_cast<std::uint64_t>(m.ring_head_);
  auto ring_size = static_cast<std::uint64_t>(m.ring_size_);
  io(ring_head), io(ring_size);
  if constexpr (!std::is_const_v<Monitor>) {
    if (ring_head >= m.window_blocks_ || ring_size > m.window_blocks_)
      throw CheckpointError("steady-state checkpoint has an invalid ring buffer");
    m.ring_head_ = static_cast<std::size_t>(ring_head);
    m.ring_size_ = static_cast<std::size_t>(ring_size);
  }
  io(m.blocks_seen_), io(m.verdict_), io(m.steady_since_);
  bool tested = !m.drift_.empty();
  io(tested);
  if constexpr (!std::is_const_v<Monitor>) m.drift_.assign(tested ? m.series_count_ : 0, {});
  for (auto& d : m.drift_)
    io(d.mean), io(d.trend), io(d.trend_threshold), io(d.shift), io(d.shift_threshold),
        io(d.stationary);
  io(m.steady_samples_), io(m.steady_blocks_), io(m.steady_sums_), io(m.steady_block_mean_),
      io(m.steady_block_m2_);
}

void SteadyStateMonitor::save(std::ostream& out) const {
  ByteWriter payload;
  payload(config_.block_strain), payload(config_.window_strain), payload(config_.z);
  payload(config_.burn_in_strain);
  payload.unsigned_le(config_.series.size(), 8);
  for (const SteadySeriesDef& s : config_.series) payload(s.name), payload(s.relative_tolerance);
  fields(*this, payload);

  ByteWriter frame;
  frame.bytes().append(kMagic, sizeof kMagic);
  frame.unsigned_le(kFormatVersion, 4);
  frame.unsigned_le(payload.bytes().size(), 8);
  frame.bytes() += payload.bytes();
  frame.unsigned_le(fnv1a(payload.bytes()), 8);
  out.write(frame.bytes().data(), static_cast<std::streamsize>(frame.bytes().size()));
  if (!out) throw CheckpointError("could not write steady-state checkpoint");
}

SteadyStateMonitor SteadyStateMonitor::load(std::istream& in) {
  const auto read = [&](std::size_t n) {
    std::string bytes(n, '\0');
    in.read(bytes.data(), static_cast<std::streamsize>(n));
    if (!in) throw CheckpointError("steady-state checkpoint is truncated");
    return bytes;
  };
  std::string header = read(sizeof kMagic + 4 + 8);
  if (std::memcmp(header.data(), kMagic, sizeof kMagic) != 0)
    throw CheckpointError("not a steady-state checkpoint (bad magic)");
  ByteReader head(header);
  head.unsigned_le(sizeof kMagic);
  const std::uint64_t version = head.unsigned_le(4), size = head.unsigned_le(8);
  if (version != kFormatVersion)
    throw CheckpointError("steady-state checkpoint format version " + std::to_string(version) +
                          " is not supported (this build reads version " +
                          std::to_string(kFormatVersion) + ")");
  if (size > kMaxPayload) throw CheckpointError("steady-state checkpoint is corrupt (size)");
  const std::string payload = read(static_cast<std::size_t>(size));
  const std::string checksum_bytes = read(8);
  if (ByteReader(checksum_bytes).unsigned_le(8) != fnv1a(payload))
    throw CheckpointError("steady-state checkpoint is corrupt (checksum mismatch)");

  ByteReader r(payload);
  SteadyStateConfig config;
  r(config.block_strain), r(config.window_strain), r(config.z);
  r(config.burn_in_strain);
  const std::uint64_t series = r.unsigned_le(8);
  if (series > payload.size()) throw CheckpointError("steady-state checkpoint is truncated");
  config.series.resize(series);
  for (SteadySeriesDef& s : config.series) r(s.name), r(s.relative_tolerance);
  std::optional<SteadyStateMonitor> monitor;
  try {
    monitor.emplace(std::move(config));
  } catch (const std::invalid_argument& e) {
    throw CheckpointError(std::string("steady-state checkpoint has a bad configuration: ") +
                          e.what());
  }
  fields(*monitor, r);
  if (!r.at_end()) throw CheckpointError("steady-state checkpoint has trailing bytes");
  return std::move(*monitor);
}

}  // namespace shearcell
