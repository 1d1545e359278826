// Derivation side of the recorder: bulk values, profiles and distributions from block sums,
// with the in-layer dispersion (1 d slabs) and the error of the time average from the
// jackknife's pseudo-values over time blocks and their statistical inefficiency.
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numbers>

#include "bin_fits.h"
#include "shearcell/core/observables.h"
#include "shearcell/core/principal_axes.h"
#include "shearcell/core/statistics.h"

namespace shearcell {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Every scalar with an error bar, in one array so that the jackknife treats them alike.
enum Scalar : int {
  kHeight, kEnergy, kWallPressure, kWallShear, kWallFriction, kBottomFriction,
  kNu, kPressure, kShear, kFriction, kShearRate, kInertial,
  kSxx, kSyy, kSxy, kSyx, kKineticPressure, kNormalRatio,
  kRotationRatio, kFluctuationRatio, kRotationFluctuationRatio,
  kZ, kZs, kMobilization, kFabric, kFabricNormal, kFabricTangential, kAnisotropy,
  kLayerWidth, kStressAngle, kStressAnisotropy, kFabricAngle, kFabricAnisotropy,
  kScalarCount
};
using Scalars = std::array<double, kScalarCount>;
using Block = ObservablesRecorder::Block;

double ratio(double a, double b) { return b != 0 ? a / b : kNaN; }

// Bins of the range [y0, y1] (bins wholly inside it).
struct BinRange {
  std::size_t begin = 0, end = 0;
};
BinRange bins_inside(double y0, double y1, double dy, std::size_t bin_count) {
  const double eps = 1e-9 * dy;
  BinRange r;
  r.begin = static_cast<std::size_t>(std::max(0.0, std::ceil((y0 - eps) / dy)));
  const double last = std::floor((y1 + eps) / dy);
  r.end = last > 0 ? std::min(bin_count, static_cast<std::size_t>(last)) : 0;
  if (r.end < r.begin) r.end = r.begin;
  return r;
}


// Bulk values of the layer y in [y0, y1] from the sums of `b` (profiles over bins of dy).
Scalars compute(const Block& b, double y0, double y1, double dy, const ObservablesDef& def) {
  Scalars s;
  s.fill(kNaN);
  const double n = static_cast<double>(b.samples);
  if (n == 0) return s;
  const double length = b.length;
  s[kHeight] = b.height / n;
  s[kEnergy] = b.energy / n;
  s[kWallPressure] = b.top_fy / (n * length);
  s[kWallShear] = -b.top_fx / (n * length);
  s[kWallFriction] = ratio(-b.top_fx, b.top_fy);
  s[kBottomFriction] = ratio(b.bottom_fx, -b.bottom_fy);

  if (def.profiles && !b.bins.empty()) {
    const std::size_t bin_count = b.bins.size() / kBinColumns;
    const BinRange range = bins_inside(y0, y1, dy, bin_count);
    std::array<double, kBinColumns> sum{};
    double kinetic_xx = 0, kinetic_yy = 0, kinetic_xy = 0, variance_v = 0, variance_w = 0;
    for (std::size_t k = range.begin; k < range.end; ++k) {
      const double* bin = b.bins.data() + k * kBinColumns;
      for (int c = 0; c < kBinColumns; ++c) sum[c] += bin[c];
      const double m = bin[kMass];
      if (m <= 0) continue;
      // Fluctuations about the bin's own time-averaged velocity, eq. (deffluct).
      const double kxx = bin[kVxVx] - bin[kMomentumX] * bin[kMomentumX] / m;
      const double kyy = bin[kVyVy] - bin[kMomentumY] * bin[kMomentumY] / m;
      kinetic_xx += kxx, kinetic_yy += kyy;
      kinetic_xy += bin[kVxVy] - bin[kMomentumX] * bin[kMomentumY] / m;
      variance_v += kxx + kyy;
      variance_w += bin[kSpinSpin] - bin[kSpin] * bin[kSpin] / m;
    }
    const double extent = sum[kExtent];
    if (extent > 0 && sum[kMass] > 0) {
      s[kNu] = sum[kArea] / extent;
      const double sxx = (sum[kContactXX] + kinetic_xx) / extent;
      const double syy = (sum[kContactYY] + kinetic_yy) / extent;
      const double sxy = (sum[kContactXY] + kinetic_xy) / extent;
      const double syx = (sum[kContactYX] + kinetic_xy) / extent;
      s[kSxx] = sxx, s[kSyy] = syy, s[kSxy] = sxy, s[kSyx] = syx;
      s[kPressure] = 0.5 * (sxx + syy);
      s[kShear] = -sxy;
      s[kFriction] = ratio(-sxy, s[kPressure]);
      s[kKineticPressure] = 0.5 * (kinetic_xx + kinetic_yy) / extent;
      s[kNormalRatio] = ratio(sxx, syy);
      // Principal axes of the stress (its symmetric part; Sigma_xy = Sigma_yx within the
      // errors, eq. (sigma)): the major (most compressive) direction's angle to the flow,
      // and (sigma_1 - sigma_2) / (sigma_1 + sigma_2).
      const PrincipalAxes stress = principal_axes(sxx, 0.5 * (sxy + syx), syy);
      s[kStressAngle] = stress.major_angle_degrees;
      s[kStressAnisotropy] = ratio(stress.major - stress.minor, stress.major + stress.minor);
      const double rate = velocity_slope(b.bins.data(), range.begin, range.end);
      s[kShearRate] = rate;
      // I = gammadot d sqrt(m / P), eq. (defI), with d = m = 1.
      s[kInertial] = s[kPressure] > 0 ? rate / std::sqrt(s[kPressure]) : kNaN;
      s[kRotationRatio] = ratio(sum[kSpin] / sum[kMass], rate);
      s[kFluctuationRatio] = ratio(std::sqrt(std::max(0.0, variance_v / sum[kMass])), rate);
      s[kRotationFluctuationRatio] =
          ratio(std::sqrt(std::max(0.0, variance_w / sum[kMass])), rate);
    }
    // Sec. X: fit ln v_x = y / lambda + c in the upper part, where v_x is resolved (between
    // 2 % and 90 % of V), over the whole layer but its walls' first diameter: a localised
    // flow lives next to the moving wall, outside the central layer.
    if (b.gravity > 0 && b.wall_velocity > 0) {
      // Mass-weighted as the shear rate's fit (bin_fits.h).
      const BinRange layer = bins_inside(1.0, s[kHeight] - 1.0, dy, bin_count);
      std::vector<std::vector<double>> design;
      std::vector<double> log_velocity, sigma;
      for (std::size_t k = layer.begin; k < layer.end; ++k) {
        const double* bin = b.bins.data() + k * kBinColumns;
        if (bin[kMass] <= 0) continue;
        const double v = bin[kMomentumX] / bin[kMass];
        if (v < 0.02 * b.wall_velocity || v > 0.9 * b.wall_velocity) continue;
        design.push_back({1.0, bin[kMassY] / bin[kMass]});
        log_velocity.push_back(std::log(v));
        sigma.push_back(1 / std::sqrt(bin[kMass]));
      }
      const stats::LinearFit fit = stats::weighted_least_squares(design, log_velocity, sigma, false);
      if (fit.ok) s[kLayerWidth] = fit.parameters[1] > 0 ? 1.0 / fit.parameters[1] : kNaN;
    }
  }

  if (def.network && b.grains > 0) {
    s[kZ] = b.contact_ends / b.grains;
    s[kZs] = b.sliding_ends / b.grains;
    s[kMobilization] = ratio(b.sliding_ends, b.contact_ends);
    // Eq. (prediction-mu*): mu* = -int [zeta_N sin 2phi + zeta_T cos 2phi] dphi, with the
    // integrals taken over the contacts themselves (no binning error).
    s[kFabricNormal] = ratio(-b.normal_sin2, b.normal_sum);
    s[kFabricTangential] = ratio(-b.tangential_cos2, b.normal_sum);
    s[kFabric] = s[kFabricNormal] + s[kFabricTangential];
    // Eq. (zetaT(I)): least-squares f_T in zeta_T = f_T zeta_N cos 2phi.
    // Unweighted over the angle bins, through the origin.
    const std::size_t bins = b.angle_count.size();
    std::vector<std::vector<double>> basis(bins);
    const std::vector<double> unit(bins, 1.0);
    for (std::size_t k = 0; k < bins; ++k) {
      const double phi = (static_cast<double>(k) + 0.5) * std::numbers::pi / static_cast<double>(bins);
      basis[k] = {b.angle_normal[k] * std::cos(2 * phi)};
    }
    const stats::LinearFit f_t = stats::weighted_least_squares(basis, b.angle_tangential, unit, false);
    s[kAnisotropy] = f_t.ok ? f_t.parameters[0] : kNaN;
    // Fabric tensor F = <n n> of the contacts (Sec. VIII.C), from the orientation histogram:
    // F = (1/2) [[1 + <cos 2phi>, <sin 2phi>], [<sin 2phi>, 1 - <cos 2phi>]]. Bin counts of a
    // distribution 1 + a cos 2(phi - theta) carry its harmonic times sin(D) / D (D = pi / bins,
    // the bin width), so the bins' centres understate <cos 2phi> and <sin 2phi> by that
    // factor; corrected here. The major axis is the direction contacts favour; F's
    // eigenvalue difference its anisotropy.
    double count = 0, cos2 = 0, sin2 = 0;
    for (std::size_t k = 0; k < bins; ++k) {
      const double phi = (static_cast<double>(k) + 0.5) * std::numbers::pi / static_cast<double>(bins);
      count += b.angle_count[k];
      cos2 += b.angle_count[k] * std::cos(2 * phi), sin2 += b.angle_count[k] * std::sin(2 * phi);
    }
    if (count > 0 && bins > 0) {
      const double width = std::numbers::pi / static_cast<double>(bins);
      const double widening = width / std::sin(width);
      const double c = cos2 / count * widening, sn = sin2 / count * widening;
      const PrincipalAxes fabric = principal_axes(0.5 * (1 + c), 0.5 * sn, 0.5 * (1 - c));
      s[kFabricAngle] = fabric.major_angle_degrees;
      s[kFabricAnisotropy] = fabric.major - fabric.minor;
    }
  }
  return s;
}

// The jackknife's pseudo-values, one per block: n theta - (n - 1) theta_without_block, the
// linearised contribution of each block to theta (NaN where a value is undefined).
std::vector<Scalars> pseudo_values(const Scalars& value, const std::vector<Scalars>& without) {
  const double n = static_cast<double>(without.size());
  std::vector<Scalars> pseudo(without.size());
  for (std::size_t b = 0; b < without.size(); ++b)
    for (int k = 0; k < kScalarCount; ++k) pseudo[b][k] = n * value[k] - (n - 1) * without[b][k];
  return pseudo;
}

BulkValue bulk(const Scalars& value, const std::vector<Scalars>& slabs,
               const std::vector<Scalars>& pseudo, double block_strain, int k) {
  BulkValue out{value[k], kNaN, kNaN, 0, kNaN};
  if (slabs.size() >= 2) {
    double mean = 0, count = 0;
    for (const Scalars& s : slabs)
      if (std::isfinite(s[k])) mean += s[k], count += 1;
    if (count >= 2) {
      mean /= count;
      double sq = 0;
      for (const Scalars& s : slabs)
        if (std::isfinite(s[k])) sq += (s[k] - mean) * (s[k] - mean);
      out.dispersion = std::sqrt(sq / (count - 1));
    }
  }
  std::vector<double> series;
  series.reserve(pseudo.size());
  for (const Scalars& p : pseudo)
    if (std::isfinite(p[k])) series.push_back(p[k]);
  if (series.size() >= 2) {
    const stats::Inefficiency e = stats::statistical_inefficiency(series);
    out.effective_samples = e.effective_samples;
    out.correlation_strain = 0.5 * e.g * block_strain;
    if (e.reliable) out.error = e.error();
  }
  return out;
}

}  // namespace

Observables ObservablesRecorder::derive(double from_strain) const {
  Observables o;
  o.from_strain = from_strain;
  std::vector<const Block*> used;
  for (const Block& b : blocks_)
    if (b.samples > 0 && b.first_strain >= from_strain) used.push_back(&b);
  if (used.empty()) return o;
  Block total;
  for (const Block* b : used) total.add(*b);
  o.from_strain = used.front()->first_strain;  // what was averaged, not what was asked
  o.samples = total.samples;
  o.blocks = used.size();
  o.to_strain = total.last_strain;
  const double dy = def_.bin_width;
  const double mean_height = total.height / static_cast<double>(total.samples);
  o.central_from = def_.wall_exclusion;
  o.central_to = mean_height - def_.wall_exclusion;

  const Scalars value = compute(total, o.central_from, o.central_to, dy, def_);
  std::vector<Scalars> slabs;  // 1 d slabs of the central layer
  if (def_.profiles)
    for (double y = o.central_from; y + 1.0 <= o.central_to + 1e-9; y += 1.0)
      slabs.push_back(compute(total, y, y + 1.0, dy, def_));
  // Leave-one-out by subtraction: O(n) sums, not O(n^2).
  std::vector<Scalars> without;
  if (used.size() >= 2) {
    for (const Block* b : used) {
      Block rest = total;
      rest.subtract(*b);
      without.push_back(compute(rest, o.central_from, o.central_to, dy, def_));
    }
  }
  const std::vector<Scalars> pseudo = pseudo_values(value, without);
  const std::vector<Scalars> none;
  auto layer = [&](int k) { return bulk(value, none, pseudo, block_strain_, k); };
  auto central = [&](int k) { return bulk(value, slabs, pseudo, block_strain_, k); };

  o.height = layer(kHeight);
  o.kinetic_energy = layer(kEnergy);
  const double n = static_cast<double>(total.samples);
  const double mean_energy = total.energy / n;
  const double energy_variance = std::max(0.0, total.energy2 / n - mean_energy * mean_energy);
  o.kinetic_energy_fluctuation = ratio(std::sqrt(energy_variance), mean_energy);
  o.intermittent = o.kinetic_energy_fluctuation > 0.1;  // Sec. IV.A
  o.wall_pressure = layer(kWallPressure);
  o.wall_shear_stress = layer(kWallShear);
  o.wall_friction = layer(kWallFriction);
  o.bottom_wall_friction = layer(kBottomFriction);

  if (def_.profiles && !total.bins.empty()) {
    o.has_bulk = true;
    o.solid_fraction = central(kNu);
    o.pressure = central(kPressure);
    o.shear_stress = central(kShear);
    o.friction = central(kFriction);
    o.shear_rate = central(kShearRate);
    o.inertial_number = central(kInertial);
    o.sigma_xx = central(kSxx), o.sigma_yy = central(kSyy);
    o.sigma_xy = central(kSxy), o.sigma_yx = central(kSyx);
    o.kinetic_pressure = central(kKineticPressure);
    o.normal_stress_ratio = central(kNormalRatio);
    o.principal_stress_angle = central(kStressAngle);
    o.stress_anisotropy = central(kStressAnisotropy);
    o.rotation_ratio = central(kRotationRatio);
    o.velocity_fluctuation_ratio = central(kFluctuationRatio);
    o.rotation_fluctuation_ratio = central(kRotationFluctuationRatio);
    if (total.gravity > 0 && std::isfinite(value[kLayerWidth]))
      o.shear_layer_width = layer(kLayerWidth);

    // Time-averaged profiles, one row per bin.
    const std::size_t bin_count = total.bins.size() / kBinColumns;
    const int half_window = std::max(1, static_cast<int>(std::lround(0.5 / dy)));
    for (std::size_t k = 0; k < bin_count; ++k) {
      const double* bin = total.bins.data() + k * kBinColumns;
      if (bin[kExtent] <= 0) continue;
      ProfileRow row;
      row.y = (static_cast<double>(k) + 0.5) * dy;
      const double extent = bin[kExtent], m = bin[kMass];
      row.solid_fraction = bin[kArea] / extent;
      row.contact_xx = bin[kContactXX] / extent, row.contact_xy = bin[kContactXY] / extent;
      row.contact_yx = bin[kContactYX] / extent, row.contact_yy = bin[kContactYY] / extent;
      if (m > 0) {
        row.velocity_x = bin[kMomentumX] / m, row.velocity_y = bin[kMomentumY] / m;
        row.rotation = bin[kSpin] / m;
        const double kxx = bin[kVxVx] - bin[kMomentumX] * bin[kMomentumX] / m;
        const double kyy = bin[kVyVy] - bin[kMomentumY] * bin[kMomentumY] / m;
        row.kinetic_xx = kxx / extent, row.kinetic_yy = kyy / extent;
        row.kinetic_xy = (bin[kVxVy] - bin[kMomentumX] * bin[kMomentumY] / m) / extent;
        row.velocity_fluctuation = std::sqrt(std::max(0.0, (kxx + kyy) / m));
        row.rotation_fluctuation =
            std::sqrt(std::max(0.0, bin[kSpinSpin] / m - row.rotation * row.rotation));
        const std::size_t lo = k >= static_cast<std::size_t>(half_window) ? k - half_window : 0;
        const std::size_t hi = std::min(bin_count, k + half_window + 1);
        row.shear_rate = velocity_slope(total.bins.data(), lo, hi);
      }
      row.sigma_xx = row.contact_xx + row.kinetic_xx;
      row.sigma_yy = row.contact_yy + row.kinetic_yy;
      row.sigma_xy = row.contact_xy + row.kinetic_xy;
      row.pressure = 0.5 * (row.sigma_xx + row.sigma_yy);
      row.shear_stress = -row.sigma_xy;
      row.friction = ratio(row.shear_stress, row.pressure);
      row.inertial_number =
          row.pressure > 0 ? row.shear_rate / std::sqrt(row.pressure) : kNaN;
      o.profile.push_back(row);
    }
  }

  if (def_.network && total.grains > 0) {
    o.has_network = true;
    o.coordination = layer(kZ);
    o.sliding_coordination = layer(kZs);
    o.mobilization = layer(kMobilization);
    o.fabric_friction = layer(kFabric);
    o.fabric_friction_normal = layer(kFabricNormal);
    o.fabric_friction_tangential = layer(kFabricTangential);
    o.tangential_anisotropy = layer(kAnisotropy);
    o.fabric_angle = layer(kFabricAngle);
    o.fabric_anisotropy = layer(kFabricAnisotropy);
    o.zeta_t_integral = ratio(total.tangential_sum, total.normal_sum);
    const std::size_t bins = total.angle_count.size();
    const double bin_angle = std::numbers::pi / static_cast<double>(bins);
    double contacts = 0;
    for (double c : total.angle_count) contacts += c;
    const double mean_normal = ratio(total.normal_sum, contacts);
    AngularDistribution& a = o.angular;
    for (std::size_t k = 0; k < bins; ++k) {
      a.phi.push_back((static_cast<double>(k) + 0.5) * bin_angle);
      a.rho.push_back(ratio(total.angle_count[k], contacts * bin_angle));
      a.zeta_n.push_back(ratio(total.angle_normal[k], total.normal_sum * bin_angle));
      a.zeta_t.push_back(ratio(total.angle_tangential[k], total.normal_sum * bin_angle));
      const double count = total.angle_count[k];
      a.xi_n.push_back(count > 0 ? total.angle_normal[k] / count / mean_normal : kNaN);
      a.xi_t.push_back(count > 0 ? total.angle_tangential[k] / count / mean_normal : kNaN);
    }
  }
  return o;
}

namespace {

constexpr NamedBulkValue kBulkValueNames[] = {
    {"inertial_number", &Observables::inertial_number},
    {"friction", &Observables::friction},
    {"solid_fraction", &Observables::solid_fraction},
    {"pressure", &Observables::pressure},
    {"shear_stress", &Observables::shear_stress},
    {"shear_rate", &Observables::shear_rate},
    {"sigma_xx", &Observables::sigma_xx},
    {"sigma_yy", &Observables::sigma_yy},
    {"sigma_xy", &Observables::sigma_xy},
    {"sigma_yx", &Observables::sigma_yx},
    {"kinetic_pressure", &Observables::kinetic_pressure},
    {"normal_stress_ratio", &Observables::normal_stress_ratio},
    {"rotation_ratio", &Observables::rotation_ratio},
    {"velocity_fluctuation_ratio", &Observables::velocity_fluctuation_ratio},
    {"rotation_fluctuation_ratio", &Observables::rotation_fluctuation_ratio},
    {"principal_stress_angle", &Observables::principal_stress_angle},
    {"stress_anisotropy", &Observables::stress_anisotropy},
};

}  // namespace

std::span<const NamedBulkValue> bulk_value_names() { return kBulkValueNames; }

const BulkValue* find_bulk_value(const Observables& o, std::string_view name) {
  for (const NamedBulkValue& n : kBulkValueNames)
    if (name == n.name) return &(o.*n.member);
  return nullptr;
}

}  // namespace shearcell
