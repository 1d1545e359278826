// The measurements of da Cruz et al. (2005), Secs. IV-IX: profiles along y, bulk values of
// the central layer, the contact network and its anisotropy, kinetic-energy fluctuations,
// wall friction, and (with gravity) the width of the shear layer.
//
// An ObservablesRecorder is fed instantaneous samples of a running simulation (record()) and
// keeps sums, never per-sample copies, in blocks of shear strain. Everything the paper
// reports is then derived from the sums of the blocks after a given strain (the steady part),
// with two error bars per bulk value:
//  * dispersion: the standard deviation inside the layer, over slabs 1 d thick of the central
//    part (the paper's "statistical dispersion inside the layer");
//  * error: the standard error of the time average. The jackknife over the time blocks turns
//    every derived value, ratios such as mu* = S/P included, into one pseudo-value per block
//    (its linearisation); these are correlated over strains of order one (the wall and the
//    dilatancy relax slowly), so the error is that of the mean of a correlated series,
//    sqrt(g var / n) with g their statistical inefficiency (statistics.h). Where the steady
//    part holds fewer than 10 effectively independent blocks the error cannot be estimated:
//    it is NaN (null in JSON) and effective_samples says why.
//
// Binning conserves totals: a grain's mass is split among bins by the area of the disk inside
// each bin, and a contact's F_ij (x) r_ij among the bins its branch vector crosses, in
// proportion to the length inside each (the Irving-Kirkwood line split). So the profile of
// any density integrates to the layer's total (tests/core/test_observables.cc).
#pragma once

#include <cstdint>
#include <iosfwd>
#include <limits>
#include <optional>
#include <span>
#include <string_view>
#include <string>
#include <vector>

#include "shearcell/core/contact_measurement.h"
#include "shearcell/core/simulation.h"

namespace shearcell {

/// What to measure; a run pays only for what it asks.
struct ObservablesDef {
  bool profiles = true;        ///< bins along y: nu, v, omega, fluctuations, stress; bulk values
  bool network = true;         ///< Z, Z_s, M, angular distributions, fabric mu* (Sec. VIII)
  double bin_width = 0.2;      ///< profile bin width, in d
  double wall_exclusion = 5;   ///< width next to each wall left out of bulk values, in d
  int angle_bins = 36;         ///< bins of phi on [0, pi)
  double block_strain = 0.1;   ///< time block of the error estimate, in shear strain
};

/// A bulk value of the central layer. dispersion: standard deviation over 1 d slabs of the
/// central part; error: standard error of the time average (see the file header). NaN where
/// undefined.
struct BulkValue {
  double value = 0;
  double dispersion = 0;
  double error = 0;
  double effective_samples = 0;  ///< independent blocks the error rests on (n / g)
  double correlation_strain = 0;  ///< integrated autocorrelation time of the blocks, in strain
};

/// One bin of the time-averaged profiles, at bin centre y.
struct ProfileRow {
  double y = 0;
  double solid_fraction = 0;           ///< nu(y)
  double velocity_x = 0, velocity_y = 0;
  double shear_rate = 0;               ///< dv_x/dy, local linear fit over +-0.5 d
  double rotation = 0;                 ///< omega(y)
  double velocity_fluctuation = 0;     ///< delta v(y), eq. (deffluct)
  double rotation_fluctuation = 0;     ///< delta omega(y), eq. (deffluct)
  double contact_xx = 0, contact_xy = 0, contact_yx = 0, contact_yy = 0;  ///< Sigma^c, eq. (sigma)
  double kinetic_xx = 0, kinetic_xy = 0, kinetic_yy = 0;                   ///< Sigma^f, eq. (sigma)
  double sigma_xx = 0, sigma_yy = 0, sigma_xy = 0;  ///< Sigma = Sigma^c + Sigma^f
  double pressure = 0;                 ///< P = (Sigma_xx + Sigma_yy) / 2
  double shear_stress = 0;             ///< S = -Sigma_xy
  double inertial_number = 0;          ///< I(y) = gammadot d sqrt(m / P)
  double friction = 0;                 ///< mu*(y) = S / P
};

/// Angular distributions of Sec. VIII.C on bins of phi in [0, pi).
struct AngularDistribution {
  std::vector<double> phi;      ///< bin centres
  std::vector<double> rho;      ///< contact orientations, integral 1
  std::vector<double> zeta_n;   ///< rho xi_N, integral 1
  std::vector<double> zeta_t;   ///< rho xi_T, integral ~0 in steady state
  std::vector<double> xi_n, xi_t;
};

/// Everything derived from the blocks after `from_strain`.
struct Observables {
  double from_strain = 0, to_strain = 0;
  std::uint64_t samples = 0;
  std::uint64_t blocks = 0;
  double central_from = 0, central_to = 0;  ///< y range of the bulk values

  // Layer.
  BulkValue height, kinetic_energy;
  double kinetic_energy_fluctuation = 0;  ///< Delta E_c / <E_c> (Sec. VII.A)
  bool intermittent = false;              ///< Delta E_c / <E_c> > 10 %
  BulkValue wall_pressure, wall_shear_stress, wall_friction;  ///< moving wall, mu*_w = T / N
  BulkValue bottom_wall_friction;

  // Bulk of the central layer (profiles).
  bool has_bulk = false;
  BulkValue solid_fraction, pressure, shear_stress, friction, shear_rate, inertial_number;
  BulkValue sigma_xx, sigma_yy, sigma_xy, sigma_yx;  ///< total, for the symmetry check
  BulkValue kinetic_pressure;                         ///< (Sigma^f_xx + Sigma^f_yy) / 2
  BulkValue normal_stress_ratio;                      ///< Sigma_xx / Sigma_yy
  BulkValue rotation_ratio;                           ///< omega / gammadot (-1/2 expected)
  BulkValue velocity_fluctuation_ratio;               ///< delta v / (gammadot d)
  BulkValue rotation_fluctuation_ratio;               ///< delta omega / gammadot
  /// Major (most compressive) principal direction of Sigma to the flow direction x, degrees
  /// in [0, 180), counterclockwise; and (sigma_1 - sigma_2) / (sigma_1 + sigma_2).
  BulkValue principal_stress_angle, stress_anisotropy;
  std::vector<ProfileRow> profile;

  // Contact network of the central layer.
  bool has_network = false;
  BulkValue coordination, sliding_coordination, mobilization;  ///< Z, Z_s, M = Z_s / Z
  BulkValue fabric_friction;           ///< eq. (prediction-mu*), mu*_N + mu*_T
  BulkValue fabric_friction_normal;    ///< -int zeta_N sin 2phi
  BulkValue fabric_friction_tangential;  ///< -int zeta_T cos 2phi
  BulkValue tangential_anisotropy;     ///< f_T of eq. (zetaT(I)), least-squares fit
  /// Major direction of the fabric tensor <n n> to x (degrees in [0, 180)), and its
  /// eigenvalue difference (0 isotropic, 1 all contacts along one direction).
  BulkValue fabric_angle, fabric_anisotropy;
  double zeta_t_integral = 0;          ///< int zeta_T dphi = sum T / sum N
  AngularDistribution angular;

  // Gravity (Sec. X): v_x(y) ~ V exp(-(H - y) / lambda) in the upper part.
  std::optional<BulkValue> shear_layer_width;
};

/// The bulk values of `Observables::` by the names summary.json gives them under
/// observables.bulk (run.target_error names one of these).
struct NamedBulkValue {
  const char* name;
  BulkValue Observables::*member;
};
std::span<const NamedBulkValue> bulk_value_names();
/// The bulk value called `name`, or nullptr when there is none of that name.
const BulkValue* find_bulk_value(const Observables& o, std::string_view name);

/// The few numbers of one sample, for a live stream and the steady-state monitor. The bulk
/// friction here is the contact part over the central layer (the kinetic part needs the
/// time-averaged profile; it is below 1 % of the stress for I <= 0.1, Sec. VII.B).
struct InstantObservables {
  double strain = 0, height = 0, kinetic_energy = 0;
  double solid_fraction = 0;  ///< central layer (or whole layer without profiles)
  double friction = 0;        ///< central contact S / P (or wall S / P without profiles)
  double coordination = 0;    ///< Z of the central layer, 0 without network
  /// I = gammadot d / sqrt(P / rho) of the central layer in this sample, eq. (defI): the
  /// velocity slope over its bins, P with the kinetic stress about each bin's mean velocity
  /// (NaN without profiles). Its average over samples is not exactly the time-averaged I
  /// (a mean of ratios against a ratio of means); the summary's I is the latter.
  double inertial_number = std::numeric_limits<double>::quiet_NaN();
  /// Its parts: the central layer's velocity slope gammadot and pressure P in this sample.
  double shear_rate = std::numeric_limits<double>::quiet_NaN();
  double pressure = std::numeric_limits<double>::quiet_NaN();
};

class ObservablesRecorder {
 public:
  ObservablesRecorder() = default;
  /// Throws std::invalid_argument naming a bad field of `def`.
  explicit ObservablesRecorder(const ObservablesDef& def);

  /// Adds one sample of the shear phase. Samples come in increasing shear strain.
  InstantObservables record(const Simulation& sim);
  /// Forgets every sample (after a setpoint change); blocks restart at `strain`.
  void reset(double strain);

  /// Everything measured from the blocks whose first sample is at or after `from_strain`.
  Observables derive(double from_strain) const;

  const ObservablesDef& def() const { return def_; }
  std::uint64_t samples() const;
  std::size_t block_count() const { return blocks_.size(); }
  double block_strain() const { return block_strain_; }

  void save(std::ostream& out) const;
  static ObservablesRecorder load(std::istream& in);

  /// Sums of one time block (public for the derivation code; not part of the stable API).
  struct Block {
    double start = 0;  ///< strain at which the block starts
    double first_strain = 0;  ///< strain of its first sample
    double last_strain = 0;   ///< strain of its last sample
    std::uint64_t samples = 0;
    double length = 0;  // L, constant, kept for the derivation
    double gravity = 0, wall_velocity = 0;
    double height = 0, height2 = 0, energy = 0, energy2 = 0;
    double top_fx = 0, top_fy = 0, bottom_fx = 0, bottom_fy = 0;
    std::vector<double> bins;  ///< kBinColumns values per bin, bin b covers [b dy, (b+1) dy)
    // Network, central layer.
    double grains = 0, contact_ends = 0, sliding_ends = 0;
    double normal_sum = 0, normal_sin2 = 0, tangential_sum = 0, tangential_cos2 = 0;
    std::vector<double> angle_count, angle_normal, angle_tangential;
    void add(const Block& other);
    /// The sums without `other`'s (a block added before): the jackknife's leave-one-out.
    void subtract(const Block& other);
  };

 private:
  Block& block_for(double strain);
  void merge_blocks();

  ObservablesDef def_;
  double origin_ = 0;        // strain where block 0 starts
  double block_strain_ = 0.5;  // doubles when blocks are merged
  std::vector<Block> blocks_;
  std::vector<MeasuredContact> contacts_;  // scratch
  std::vector<double> sample_bins_;        // scratch: one sample's bins
};

/// Column layout of Block::bins.
enum BinColumn : int {
  kExtent,  // L x length of the bin inside [0, H], summed over samples
  kArea,    // grain area inside the bin (walls included)
  kMass, kMomentumX, kMomentumY, kSpin,  // flowing grains: sum w, w v_x, w v_y, w omega
  kVxVx, kVyVy, kVxVy, kSpinSpin,        // sum w v_x^2, w v_y^2, w v_x v_y, w omega^2
  kContactXX, kContactXY, kContactYX, kContactYY,  // sum F_a r_b over the bin's share
  kMassY,   // sum w y_centre: the velocity fits regress on where the grains' centres are
  kBinColumns
};

}  // namespace shearcell
