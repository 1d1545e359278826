// Sampling side of the recorder: one instantaneous state into the sums of its time block.
#include <algorithm>
#include <cmath>
#include <istream>
#include <numbers>
#include <ostream>
#include <stdexcept>

#include "byte_stream.h"
#include "shearcell/core/checkpoint.h"
#include "bin_fits.h"
#include "shearcell/core/observables.h"

namespace shearcell {

namespace {

// Then pairs merge: memory stays bounded (about 16 kB a block at H = 26 d), and the error
// analysis keeps 128 to 256 blocks of a long steady part to estimate their correlation.
constexpr std::size_t kMaxBlocks = 256;

// Area of a disk of radius r centred at 0 below the line y = u r (u clipped to [-1, 1]).
double disk_area_below(double y, double r) {
  const double u = std::clamp(y / r, -1.0, 1.0);
  return r * r * (u * std::sqrt(1.0 - u * u) + std::asin(u) + 0.5 * std::numbers::pi);
}

double fold_angle(double nx, double ny) {  // direction of n in [0, pi)
  double phi = std::atan2(ny, nx);
  if (phi < 0) phi += std::numbers::pi;
  if (phi >= std::numbers::pi) phi -= std::numbers::pi;
  return phi;
}

}  // namespace

void ObservablesRecorder::Block::add(const Block& other) {
  if (other.samples > 0) last_strain = std::max(last_strain, other.last_strain);
  samples += other.samples;
  length = other.length;
  gravity = other.gravity;
  wall_velocity = other.wall_velocity;
  height += other.height, height2 += other.height2;
  energy += other.energy, energy2 += other.energy2;
  top_fx += other.top_fx, top_fy += other.top_fy;
  bottom_fx += other.bottom_fx, bottom_fy += other.bottom_fy;
  auto add_columns = [](std::vector<double>& to, const std::vector<double>& from) {
    if (to.size() < from.size()) to.resize(from.size(), 0.0);
    for (std::size_t k = 0; k < from.size(); ++k) to[k] += from[k];
  };
  add_columns(bins, other.bins);
  grains += other.grains, contact_ends += other.contact_ends, sliding_ends += other.sliding_ends;
  normal_sum += other.normal_sum, normal_sin2 += other.normal_sin2;
  tangential_sum += other.tangential_sum, tangential_cos2 += other.tangential_cos2;
  add_columns(angle_count, other.angle_count);
  add_columns(angle_normal, other.angle_normal);
  add_columns(angle_tangential, other.angle_tangential);
}

void ObservablesRecorder::Block::subtract(const Block& other) {
  samples -= other.samples;
  height -= other.height, height2 -= other.height2;
  energy -= other.energy, energy2 -= other.energy2;
  top_fx -= other.top_fx, top_fy -= other.top_fy;
  bottom_fx -= other.bottom_fx, bottom_fy -= other.bottom_fy;
  auto subtract_columns = [](std::vector<double>& from, const std::vector<double>& what) {
    for (std::size_t k = 0; k < what.size() && k < from.size(); ++k) from[k] -= what[k];
  };
  subtract_columns(bins, other.bins);
  grains -= other.grains, contact_ends -= other.contact_ends, sliding_ends -= other.sliding_ends;
  normal_sum -= other.normal_sum, normal_sin2 -= other.normal_sin2;
  tangential_sum -= other.tangential_sum, tangential_cos2 -= other.tangential_cos2;
  subtract_columns(angle_count, other.angle_count);
  subtract_columns(angle_normal, other.angle_normal);
  subtract_columns(angle_tangential, other.angle_tangential);
}

ObservablesRecorder::ObservablesRecorder(const ObservablesDef& def) : def_(def) {
  if (!(def.bin_width > 0 && def.bin_width <= 5))
    throw std::invalid_argument("observables.bin_width must be in (0, 5] d");
  if (!(def.wall_exclusion >= 0))
    throw std::invalid_argument("observables.wall_exclusion must be >= 0");
  if (def.angle_bins < 4 || def.angle_bins > 3600)
    throw std::invalid_argument("observables.angle_bins must be in [4, 3600]");
  if (!(def.block_strain > 0))
    throw std::invalid_argument("observables.block_strain must be > 0");
  block_strain_ = def.block_strain;
}

std::uint64_t ObservablesRecorder::samples() const {
  std::uint64_t n = 0;
  for (const Block& b : blocks_) n += b.samples;
  return n;
}

void ObservablesRecorder::reset(double strain) {
  blocks_.clear();
  origin_ = strain;
  block_strain_ = def_.block_strain;
}

void ObservablesRecorder::merge_blocks() {
  std::vector<Block> merged((blocks_.size() + 1) / 2);
  for (std::size_t k = 0; k < blocks_.size(); ++k) {
    Block& into = merged[k / 2];
    if (k % 2 == 0) into.start = blocks_[k].start;
    if (into.samples == 0) into.first_strain = blocks_[k].first_strain;
    into.add(blocks_[k]);
  }
  blocks_ = std::move(merged);
  block_strain_ *= 2;
}

ObservablesRecorder::Block& ObservablesRecorder::block_for(double strain) {
  if (!blocks_.empty() && strain < blocks_.back().start)
    throw std::invalid_argument("observables: samples must come in increasing shear strain");
  auto index = [&] {
    return static_cast<std::size_t>(std::max(0.0, std::floor((strain - origin_) / block_strain_)));
  };
  while (index() >= kMaxBlocks) merge_blocks();
  while (blocks_.size() <= index()) {
    Block b;
    b.start = origin_ + static_cast<double>(blocks_.size()) * block_strain_;
    blocks_.push_back(std::move(b));
  }
  return blocks_[index()];
}

InstantObservables ObservablesRecorder::record(const Simulation& sim) {
  const GrainState& g = sim.grains();
  const WallState& w = sim.walls();
  const double length = sim.length(), height = w.height;
  InstantObservables now;
  now.strain = sim.shear_strain();
  now.height = height;
  now.kinetic_energy = sim.kinetic_energy();

  Block& b = block_for(now.strain);
  if (b.samples == 0) b.first_strain = now.strain;
  b.last_strain = now.strain;
  b.samples += 1;
  b.length = length;
  b.gravity = sim.setpoints().gravity;
  b.wall_velocity = w.velocity;
  b.height += height, b.height2 += height * height;
  b.energy += now.kinetic_energy, b.energy2 += now.kinetic_energy * now.kinetic_energy;
  b.top_fx += w.top_force_x, b.top_fy += w.top_force_y;
  b.bottom_fx += w.bottom_force_x, b.bottom_fy += w.bottom_force_y;

  if (def_.profiles || def_.network) measure_contacts(sim, contacts_);
  const double central_from = def_.wall_exclusion, central_to = height - def_.wall_exclusion;

  if (def_.profiles) {
    const double dy = def_.bin_width;
    const std::size_t bin_count = static_cast<std::size_t>(std::ceil(height / dy)) + 1;
    sample_bins_.assign(bin_count * kBinColumns, 0.0);  // this sample alone, then added
    double* bins = sample_bins_.data();
    for (std::size_t k = 0; k < bin_count; ++k) {
      const double lo = static_cast<double>(k) * dy, hi = std::min(lo + dy, height);
      if (hi > lo) bins[k * kBinColumns + kExtent] += length * (hi - lo);
    }
    // Each disk's area (and, for flowing grains, its mass) over the bins it spans, inside
    // [0, H]: wall grains contribute their inner half.
    for (std::size_t i = 0; i < g.size(); ++i) {
      const double r = g.radius[i], yc = g.y[i];
      const double lo = std::max(0.0, yc - r), hi = std::min(height, yc + r);
      if (hi <= lo) continue;
      const bool flowing = i < g.flowing;
      const double mass_per_area = flowing ? g.mass[i] / (std::numbers::pi * r * r) : 0.0;
      const std::size_t k0 = static_cast<std::size_t>(lo / dy);
      const std::size_t k1 = std::min(bin_count - 1, static_cast<std::size_t>(hi / dy));
      double below = disk_area_below(static_cast<double>(k0) * dy - yc, r);
      for (std::size_t k = k0; k <= k1; ++k) {
        const double top = std::min(static_cast<double>(k + 1) * dy, height);
        const double below_top = disk_area_below(top - yc, r);
        const double area = below_top - below;
        below = below_top;
        if (area <= 0) continue;
        double* bin = bins + k * kBinColumns;
        bin[kArea] += area;
        if (!flowing) continue;
        const double wt = mass_per_area * area;
        const double vx = g.vx[i], vy = g.vy[i], om = g.omega[i];
        bin[kMass] += wt;
        bin[kMomentumX] += wt * vx, bin[kMomentumY] += wt * vy, bin[kSpin] += wt * om;
        bin[kVxVx] += wt * vx * vx, bin[kVyVy] += wt * vy * vy, bin[kVxVy] += wt * vx * vy;
        bin[kSpinSpin] += wt * om * om;
        bin[kMassY] += wt * yc;
      }
    }
    // Each contact's F (x) r over the bins crossed by its branch vector, by length.
    for (const MeasuredContact& c : contacts_) {
      const double fx = c.normal * c.nx - c.tangential * c.ny;
      const double fy = c.normal * c.ny + c.tangential * c.nx;
      const double rx = c.branch_x, ry = c.branch_y;
      const double ya = g.y[c.first], yb = ya + ry;
      const double lo = std::clamp(std::min(ya, yb), 0.0, height);
      const double hi = std::clamp(std::max(ya, yb), 0.0, height);
      const std::size_t k0 = std::min(bin_count - 1, static_cast<std::size_t>(lo / dy));
      const std::size_t k1 = std::min(bin_count - 1, static_cast<std::size_t>(hi / dy));
      for (std::size_t k = k0; k <= k1; ++k) {
        double share = 1.0;
        if (k1 > k0) {
          const double s0 = std::max(lo, static_cast<double>(k) * dy);
          const double s1 = std::min(hi, static_cast<double>(k + 1) * dy);
          share = (s1 - s0) / (hi - lo);
        }
        double* bin = bins + k * kBinColumns;
        bin[kContactXX] += share * fx * rx, bin[kContactXY] += share * fx * ry;
        bin[kContactYX] += share * fy * rx, bin[kContactYY] += share * fy * ry;
      }
    }
    // This sample's central layer, for the live stream and the monitor.
    double area = 0, extent = 0, sxx = 0, syy = 0, sxy = 0, kinetic = 0;
    std::size_t first = bin_count, last = 0;
    for (std::size_t k = 0; k < bin_count; ++k) {
      const double lo = static_cast<double>(k) * dy;
      if (lo < central_from || lo + dy > central_to) continue;
      first = std::min(first, k), last = k + 1;
      const double* bin = bins + k * kBinColumns;
      area += bin[kArea], extent += bin[kExtent];
      sxx += bin[kContactXX], syy += bin[kContactYY], sxy += bin[kContactXY];
      if (bin[kMass] > 0)  // fluctuations about the bin's mean velocity in this sample
        kinetic += bin[kVxVx] + bin[kVyVy] -
                   (bin[kMomentumX] * bin[kMomentumX] + bin[kMomentumY] * bin[kMomentumY]) /
                       bin[kMass];
    }
    if (extent > 0) now.solid_fraction = area / extent;
    if (sxx + syy > 0) now.friction = -2 * sxy / (sxx + syy);
    // I = gammadot / sqrt(P) with d = m = 1, P = (Sigma_xx + Sigma_yy) / 2, eq. (defI).
    if (extent > 0) now.pressure = 0.5 * (sxx + syy + kinetic) / extent;
    if (first < last) now.shear_rate = velocity_slope(bins, first, last);
    if (now.pressure > 0) now.inertial_number = now.shear_rate / std::sqrt(now.pressure);
    if (b.bins.size() < sample_bins_.size()) b.bins.resize(sample_bins_.size(), 0.0);
    for (std::size_t k = 0; k < sample_bins_.size(); ++k) b.bins[k] += sample_bins_[k];
  } else {
    now.solid_fraction = sim.solid_fraction();
    now.friction = w.top_force_y != 0 ? -w.top_force_x / w.top_force_y : 0.0;
  }

  if (def_.network) {
    const std::size_t bins = static_cast<std::size_t>(def_.angle_bins);
    if (b.angle_count.size() != bins) {
      b.angle_count.assign(bins, 0.0);
      b.angle_normal.assign(bins, 0.0);
      b.angle_tangential.assign(bins, 0.0);
    }
    const double bin_angle = std::numbers::pi / static_cast<double>(bins);
    double grains = 0, ends = 0;
    for (std::size_t i = 0; i < g.flowing; ++i)
      if (g.y[i] >= central_from && g.y[i] <= central_to) grains += 1;
    auto central = [&](std::uint32_t i) {
      return i < g.flowing && g.y[i] >= central_from && g.y[i] <= central_to;
    };
    for (const MeasuredContact& c : contacts_) {
      const int at_ends = static_cast<int>(central(c.first)) + static_cast<int>(central(c.second));
      ends += at_ends;
      if (c.sliding) b.sliding_ends += at_ends;
      const double ym = g.y[c.first] + 0.5 * c.branch_y;
      if (ym < central_from || ym > central_to) continue;
      const double phi = fold_angle(c.nx, c.ny);
      const std::size_t k = std::min(bins - 1, static_cast<std::size_t>(phi / bin_angle));
      b.angle_count[k] += 1;
      b.angle_normal[k] += c.normal;
      b.angle_tangential[k] += c.tangential;
      b.normal_sum += c.normal;
      b.tangential_sum += c.tangential;
      b.normal_sin2 += c.normal * std::sin(2 * phi);
      b.tangential_cos2 += c.tangential * std::cos(2 * phi);
    }
    b.grains += grains;
    b.contact_ends += ends;
    now.coordination = grains > 0 ? ends / grains : 0.0;
  }
  return now;
}

// --- checkpoint -------------------------------------------------------------------------

namespace {

constexpr char kRecorderMagic[8] = {'S', 'C', 'O', 'B', 'S', 'R', 'E', 'C'};
constexpr std::uint32_t kRecorderVersion = 1;

}  // namespace

void ObservablesRecorder::save(std::ostream& out) const {
  bytes::Writer w;
  w.raw(std::string_view(kRecorderMagic, sizeof kRecorderMagic));
  w(kRecorderVersion);
  w(static_cast<std::uint8_t>(def_.profiles)), w(static_cast<std::uint8_t>(def_.network));
  w(def_.bin_width), w(def_.wall_exclusion);
  w(static_cast<std::int32_t>(def_.angle_bins)), w(def_.block_strain);
  w(origin_), w(block_strain_);
  w(static_cast<std::uint64_t>(blocks_.size()));
  for (const Block& b : blocks_) {
    for (double v : {b.start, b.first_strain, b.last_strain, b.length, b.gravity, b.wall_velocity, b.height, b.height2, b.energy,
                     b.energy2, b.top_fx, b.top_fy, b.bottom_fx, b.bottom_fy, b.grains,
                     b.contact_ends, b.sliding_ends, b.normal_sum, b.normal_sin2,
                     b.tangential_sum, b.tangential_cos2})
      w(v);
    w(b.samples);
    w(b.bins), w(b.angle_count), w(b.angle_normal), w(b.angle_tangential);
  }
  out.write(w.bytes().data(), static_cast<std::streamsize>(w.bytes().size()));
}

ObservablesRecorder ObservablesRecorder::load(std::istream& in) {
  char magic[8];
  if (!in.read(magic, sizeof magic) || !std::equal(magic, magic + 8, kRecorderMagic))
    throw CheckpointError("not an observables checkpoint");
  bytes::Reader r(bytes::StreamSource(in), "observables checkpoint");
  std::uint32_t version = 0;
  r(version);
  if (version != kRecorderVersion)
    throw CheckpointError("observables checkpoint version " + std::to_string(version) +
                          " is not supported (expected " + std::to_string(kRecorderVersion) + ")");
  ObservablesRecorder rec;
  std::uint8_t profiles = 0, network = 0;
  std::int32_t angle_bins = 0;
  r(profiles), r(network);
  rec.def_.profiles = profiles != 0, rec.def_.network = network != 0;
  r(rec.def_.bin_width), r(rec.def_.wall_exclusion);
  r(angle_bins), r(rec.def_.block_strain);
  rec.def_.angle_bins = angle_bins;
  r(rec.origin_), r(rec.block_strain_);
  std::uint64_t count = 0;
  r(count);
  if (count > kMaxBlocks) throw CheckpointError("observables checkpoint is corrupt");
  rec.blocks_.resize(count);
  for (Block& b : rec.blocks_) {
    for (double* v : {&b.start, &b.first_strain, &b.last_strain, &b.length, &b.gravity, &b.wall_velocity, &b.height, &b.height2,
                      &b.energy, &b.energy2, &b.top_fx, &b.top_fy, &b.bottom_fx, &b.bottom_fy,
                      &b.grains, &b.contact_ends, &b.sliding_ends, &b.normal_sum,
                      &b.normal_sin2, &b.tangential_sum, &b.tangential_cos2})
      r(*v);
    r(b.samples);
    for (std::vector<double>* v : {&b.bins, &b.angle_count, &b.angle_normal, &b.angle_tangential}) {
      r.bounded(*v, std::uint64_t{1} << 28);
    }
  }
  return rec;
}

}  // namespace shearcell
