// Plain definition structs of a plane-shear simulation (the "def" a World is built from,
// as in Box2D's b2WorldDef). Units everywhere: lengths in mean grain diameters d, masses in
// mean grain masses m; the time unit is whatever makes the prescribed pressure's number
// (pressures are forces per unit length in 2D). The scene reader in proto/ fills these.
#pragma once

#include <cstdint>
#include <optional>

#include "shearcell/core/stress_protocol.h"

namespace shearcell {

enum class IntegratorKind { gear3, velocity_verlet };
enum class PreparationKind { loose, dense };

/// Grain material: the contact law of Sec. II.B.
struct MaterialDef {
  double friction = 0.4;          ///< Coulomb coefficient mu (eq. T1), >= 0
  double restitution = 0.1;       ///< normal restitution e of a binary collision, in (0, 1]
  double stiffness_ratio = 0.5;   ///< k_t / k_n
  double kappa = 1e4;             ///< k_n / P at the start of the run (Sec. III ii)
  bool clip_attractive_normal_force = false;  ///< set N to 0 when the viscous part makes it < 0
};

struct GrainsDef {
  int count = 1000;               ///< number of flowing grains n
  double polydispersity = 0.2;    ///< diameters uniform in [d(1-p), d(1+p)], 0 <= p < 1
};

struct CellDef {
  double length = 40.0;           ///< periodic length L along x, in d
};

/// Setpoints that a running simulation may change between steps.
/// Target inertial number when a definition gives neither a wall velocity nor an I_g.
inline constexpr double kDefaultInertialNumber = 0.1;

/// The control setpoints: the one type for a scene's control block, a run's spec.control, a
/// PATCH and the control history (proto/run.h calls it proto::Control). Documents hold
/// exactly one of the four drives of the moving wall along x: wall_velocity or
/// inertial_number (velocity control), shear_stress or stress_ratio (stress control: the
/// wall's x motion follows Newton's law under the prescribed shear force, simulation.h).
/// Where code sets several, the first of stress_ratio, shear_stress, wall_velocity is the one
/// in force (drive_of). Units: pressure and shear stress m/T^2, wall velocity d/T, gravity
/// d/T^2.
struct ControlDef {
  double pressure = 1.0;                      ///< prescribed normal stress P on the moving wall
  std::optional<double> wall_velocity;        ///< V of the top wall along x, in d per time unit
  /// Target I_g = (V/H) sqrt(m/P), converted to V when shearing starts.
  std::optional<double> inertial_number = kDefaultInertialNumber;
  double gravity = 0.0;                       ///< g along -y (towards the fixed wall)
  // (The stress control's members last, so that aggregate initialisers keep their meaning.)
  /// Prescribed shear stress S on the moving wall (force along x per unit length), m/T^2.
  std::optional<double> shear_stress;
  /// Prescribed S/P, the applied friction coefficient: S follows P when P changes.
  std::optional<double> stress_ratio;
  /// A live S/P protocol (a control change, not the scene: its is run.protocol), with
  /// stress_ratio = its `from`: S/P follows it from the step the change takes effect
  /// (ShearRun::start_protocol). The Simulation itself ignores it.
  std::optional<StressProtocolDef> protocol;
  bool operator==(const ControlDef&) const = default;
};

/// What drives the moving wall along x.
enum class WallDrive : std::uint8_t {
  wall_velocity = 0,    ///< prescribed V
  inertial_number = 1,  ///< prescribed I_g, converted to V with the current H
  shear_stress = 2,     ///< prescribed S: the wall moves under M dV/dt = L (S - S_w)
  stress_ratio = 3,     ///< prescribed S/P: the same law with S = (S/P) P
};

/// The drive in force in `c` (the order of precedence above; inertial_number when none).
inline WallDrive drive_of(const ControlDef& c) {
  if (c.stress_ratio) return WallDrive::stress_ratio;
  if (c.shear_stress) return WallDrive::shear_stress;
  if (c.wall_velocity) return WallDrive::wall_velocity;
  return WallDrive::inertial_number;
}

/// Whether `d` prescribes the shear stress (stress control) rather than the wall's velocity.
inline bool is_stress_drive(WallDrive d) {
  return d == WallDrive::shear_stress || d == WallDrive::stress_ratio;
}

struct PreparationDef {
  PreparationKind kind = PreparationKind::loose;
  double deposit_solid_fraction = 0.5;   ///< solid fraction of the contact-free random deposit
  double shear_inertial_number = 0.005;  ///< I_g of the slow shear while the loose sample is compressed
  double pressure_tolerance = 0.05;      ///< |<P_w> - P| / P that ends the compression
  double window = 5.0;                   ///< averaging window of <P_w>, in sqrt(m/P)
  double max_time = 2000.0;              ///< give up compressing after this time, in sqrt(m/P)
  /// When shearing starts, give the flowing grains the steady profile's mean motion,
  /// v_x = V y / H and omega = -V / (2H) (Sec. IV.B: omega = -gammadot/2), on top of their
  /// fluctuations (frictionless grains get no spin: no torque could ever change it). Without
  /// it the profile must diffuse in from the moving wall, a transient
  /// of order H^2 / (S / rho gammadot), tens of strain units for H = 25 d.
  bool affine_start = true;
};

struct NumericsDef {
  IntegratorKind integrator = IntegratorKind::gear3;
  double time_step = 0.01;        ///< dt / tau_c
  double skin = 0.3;              ///< Verlet skin, in d
  double pressure_damping = 1.0;  ///< g_p / sqrt(m k_n)
  double max_overlap = 0.2;       ///< blow-up guard: largest h / ((d_i + d_j)/2) tolerated
  /// Threads of one simulation's step (OpenMP). Changes the speed, never the trajectory.
  int threads = 1;
  /// Inertia M of the moving wall along x under stress control, in units of the mass of the
  /// wall's own (glued) grains, about L m: 1 gives the wall the mass of the grain layer it
  /// is made of. Unused under velocity control. Meaning and choice: simulation.cc,
  /// Simulation::correct_wall_velocity. (Last, so that aggregate initialisers keep theirs.)
  double wall_mass = 1.0;
};

/// Everything a plane-shear run needs; a seed fixes the whole trajectory.
struct SimulationDef {
  std::uint64_t seed = 1;
  GrainsDef grains;
  CellDef cell;
  MaterialDef material;
  ControlDef control;
  PreparationDef preparation;
  NumericsDef numerics;
};

}  // namespace shearcell
