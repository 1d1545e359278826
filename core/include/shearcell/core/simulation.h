// A plane-shear simulation: grains between two rough walls, periodic along x, one top wall
// moving at V along x and along y under pressure control (da Cruz et al. 2005, Sec. II).
// Along x the top wall either moves at a prescribed V (velocity control, the paper's) or
// under a prescribed shear stress S, following M dV/dt = L (S - S_w) (stress control, the
// paper's conclusion, Sec. X: the flow threshold).
//
// One step is a short list of named stages (see Simulation::step):
//   predict -> move walls -> neighbours -> contact forces -> correct -> pressure control
//   -> preparation protocol -> blow-up guard.
// Control setpoints (P, V, g) change only between steps. The library owns no threads and
// does no I/O besides checkpoint streams the caller hands in.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <iosfwd>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "shearcell/core/contact_law.h"
#include "shearcell/core/definition.h"
#include "shearcell/core/grain_state.h"
#include "shearcell/core/neighbor_list.h"

namespace shearcell {

namespace detail {
class ThreadTeam;  // core/src/thread_team.h

// A grain as another thread's contact law reads it: packed by its owner after the
// predictor, so that the reader pulls one or two cache lines per grain from the owner's core
// instead of a line of each of six columns shared with the owner's writes.
struct HaloGrain {
  double x, y, vx, vy, omega, radius;
};

// What a pair with a wall grain adds to the wall grain (minus that to its flowing grain),
// kept for the walls' sums.
struct CrossContribution {
  double fx, fy, tangential, wall_damping;
};

// The contacts a pass over pairs has counted and their largest relative overlap. std::max
// drops a NaN, so a sum of the overlaps keeps it for the guard.
struct OverlapTally {
  std::size_t contacts = 0;
  double largest = 0, sum = 0;
  void add(double relative_overlap) {
    ++contacts;
    largest = std::max(largest, relative_overlap);
    sum += relative_overlap;
  }
  void merge(const OverlapTally& other) {
    contacts += other.contacts;
    largest = std::max(largest, other.largest);
    sum += other.sum;
  }
  double max_overlap() const { return std::isnan(sum) ? sum : largest; }
};

// The threaded force stage's plan (contact_forces.cc), made again at each neighbour build:
// each thread owns a range of flowing grains (and integrates them: the predictor and the
// corrector use the same ranges) and the pairs whose first grain it owns. A pair whose
// second grain it does not own (another thread's, or a wall's) is a cross pair. Its owner
// adds it to the first grain; the second grain's owner computes it again from the copies
// (a mirrored pair) and adds it to the second grain, before its own pairs as in pair order;
// a wall's share is kept and summed after the threads.
struct ThreadedPairs {
  static constexpr std::uint32_t kNone = ~std::uint32_t{0};
  std::vector<std::uint32_t> grain_begin;  // per thread, + 1 (the last is `flowing`)
  std::vector<std::uint32_t> pair_begin;   // per thread, + 1
  std::vector<std::uint32_t> cross_begin;  // per thread, + 1: its cross pairs in `cross`
  std::vector<std::uint32_t> cross;        // pair index of each cross pair, ascending
  std::vector<std::uint32_t> cross_halo;   // per cross pair: its second grain's copy, or kNone
  std::vector<CrossContribution> contribution;  // per cross pair; set for a wall's only
  std::vector<std::uint32_t> mirror_begin;      // per thread, + 1: its mirrored pairs
  std::vector<std::uint32_t> mirror;            // cross pair of each mirrored pair, ascending
  std::vector<std::uint32_t> mirror_halo;       // per mirrored pair: its first grain's copy
  // Per mirrored pair, the second grain owner's own copy of the tangential history: updated
  // as the pair's owner updates the pair's, so that no thread writes what another reads.
  std::vector<double> mirror_history;
  std::vector<std::uint32_t> wall_start;        // per wall grain, + 1: its entries in wall_cross
  std::vector<std::uint32_t> wall_cross;        // cross pairs on each wall grain, in order
  std::vector<std::uint32_t> top_cross;         // cross pairs with a top-wall grain, in order
  std::vector<std::uint32_t> halo_grain;        // per copy: its grain, ascending
  std::vector<std::uint32_t> halo_begin;        // per thread, + 1: the copies of its grains
  std::vector<HaloGrain> halo;
  std::vector<std::uint32_t> scratch;           // per grain, for the counting sort and copies
  std::vector<double> cost;                     // per pair, + 1: the cost of the pairs before
  std::vector<OverlapTally> tally;              // per thread
  std::uint64_t planned_build = ~std::uint64_t{0};
  int planned_threads = 0;  // 0: no plan (the history copies are stale after one thread)
  bool halo_copied = false;  // by this step's predictor, for this plan
};
}  // namespace detail

/// Thrown by the blow-up guard; the message names the likely cause.
class SimulationError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// An explicitly placed grain (tests, and the plane-shear builder).
struct GrainSpec {
  double x = 0, y = 0, vx = 0, vy = 0, omega = 0;
  double diameter = 1;
};

/// A wall grain: position along its wall and diameter. Walls never rotate.
struct WallGrainSpec {
  double x = 0;
  double diameter = 1;
};

/// Low-level description of a system: explicit grains and walls. The plane-shear builder
/// (plane_shear.h) produces one from a SimulationDef; tests write their own.
struct SystemSetup {
  MaterialDef material;
  NumericsDef numerics;
  double length = 40;             ///< periodic length L along x
  double reference_pressure = 1;  ///< k_n = kappa * reference_pressure
  double areal_density = 1;       ///< grain mass = areal_density * pi d^2 / 4
  double pressure = 1;            ///< prescribed P on the top wall
  double wall_velocity = 0;       ///< V of the top wall
  double gravity = 0;             ///< g along -y
  std::vector<GrainSpec> grains;
  std::vector<WallGrainSpec> bottom_wall;  ///< at y = 0; empty: no bottom wall
  std::vector<WallGrainSpec> top_wall;     ///< at y = top_wall_height; empty: no top wall
  double top_wall_height = 0;
  bool pressure_control = true;  ///< top wall moves along y under eq. of Sec. II.A
};

enum class Phase : std::uint8_t {
  compression = 0,  ///< preparation: pressure being applied (loose: slow shear; dense: mu = 0)
  shear = 1,        ///< prescribed V (or I_g) and P: the measured flow
};

/// The state of both walls. Forces are those exerted by the flowing grains on the wall.
struct WallState {
  bool has_bottom = false, has_top = false;
  double height = 0;       ///< H: y of the top wall's grain centres
  double height_rate = 0;  ///< dH/dt from pressure control
  double offset = 0;       ///< displacement of the top wall along x since the start
  double velocity = 0;     ///< V (under stress control, the integrated one)
  /// dV/dt and d^2V/dt^2 under stress control (the integrators' state of the wall's x
  /// motion; the jerk is Gear's only); both 0 under velocity control.
  double acceleration = 0, jerk = 0;
  double top_force_x = 0, top_force_y = 0;
  double bottom_force_x = 0, bottom_force_y = 0;
};

/// Setpoints, changed between steps by set_pressure & co.
struct Setpoints {
  double pressure = 1;
  double wall_velocity = 0;  ///< the last prescribed V (in force under velocity control only)
  double gravity = 0;
  bool inertial_number_target = false;  ///< V derived from I_g when shearing starts
  double inertial_number = 0;
  /// Stress control: drive shear_stress or stress_ratio, with its setpoint (the other is 0).
  /// Under velocity control the drive is wall_velocity or inertial_number, as
  /// inertial_number_target says.
  WallDrive drive = WallDrive::wall_velocity;
  double shear_stress = 0;  ///< S, m/T^2 (drive shear_stress)
  double stress_ratio = 0;  ///< S/P (drive stress_ratio)
  bool stress_controlled() const { return is_stress_drive(drive); }
  /// The shear stress S prescribed on the moving wall now (stress control only).
  double applied_shear_stress() const {
    return drive == WallDrive::stress_ratio ? stress_ratio * pressure : shear_stress;
  }
};

/// What the preparation protocol remembers between steps (checkpointed).
struct PreparationState {
  PreparationDef def;
  Phase phase = Phase::shear;
  double window_pressure_sum = 0;
  std::uint64_t window_steps = 0;
  double shear_start_time = 0;
  double shear_strain = 0;
  bool converged = true;  ///< false when compression stopped at max_time
};

/// The mass of the top wall's grains (the unit of numerics.wall_mass), in m.
double top_wall_grain_mass(const GrainState& grains);

class Simulation {
 public:
  /// Plane shear from a scene definition: random deposit, walls, preparation protocol.
  explicit Simulation(const SimulationDef& def);
  /// Explicit system, starts directly in the shear phase.
  explicit Simulation(const SystemSetup& setup);
  ~Simulation();
  Simulation(const Simulation&) = delete;
  Simulation& operator=(const Simulation&) = delete;

  /// Advances one time step. Throws SimulationError when the blow-up guard fires.
  void step();
  void advance(std::uint64_t steps) {
    for (std::uint64_t s = 0; s < steps; ++s) step();
  }

  // Live control, applied at the next step.
  void set_pressure(double pressure);
  void set_wall_velocity(double velocity);
  /// V = I_g H sqrt(P/m) with the current H (or, during preparation, when shear starts).
  void set_inertial_number(double inertial_number);
  /// Stress control with a prescribed S (m/T^2, >= 0): from the next step the wall's x
  /// motion follows M dV/dt = L (S - S_w), starting from the velocity it has now (no jump).
  /// During the preparation it takes over when shearing starts.
  void set_shear_stress(double shear_stress);
  /// Stress control with a prescribed S/P (>= 0), S = (S/P) P following later changes of P.
  void set_stress_ratio(double stress_ratio);
  void set_gravity(double gravity);
  const Setpoints& setpoints() const { return setpoints_; }
  /// Whether the wall's x motion is integrated now: stress control, while shearing.
  bool wall_integrated() const { return setpoints_.stress_controlled() && prep_.phase == Phase::shear; }
  /// M, the inertia of the moving wall along x under stress control (units of m).
  double wall_mass() const { return wall_mass_; }

  // State.
  const GrainState& grains() const { return grains_; }
  const NeighborList& pairs() const { return pairs_; }
  const WallState& walls() const { return walls_; }
  const PreparationState& preparation() const { return prep_; }
  Phase phase() const { return prep_.phase; }
  double time() const { return time_; }
  std::uint64_t step_index() const { return step_; }
  double time_step() const { return dt_; }
  /// tau_c of two grains of the mean mass m (reduced mass m/2).
  double collision_time() const { return tau_c_; }
  double length() const { return length_; }
  const ContactConstants& contact_constants() const { return contact_; }
  IntegratorKind integrator() const { return integrator_; }
  /// Threads of the step (numerics.threads). The trajectory is the same for any number.
  int threads() const;
  /// >= 1 (std::invalid_argument otherwise). Not part of the state, nor of checkpoints.
  void set_threads(int threads);

  // Instantaneous measurements (from the last force evaluation).
  double wall_pressure() const { return walls_.top_force_y / length_; }       ///< P_w
  double wall_shear_stress() const { return -walls_.top_force_x / length_; }  ///< S at the wall
  std::size_t contact_count() const { return contacts_; }
  double max_overlap() const { return max_overlap_; }  ///< largest h/((d_i+d_j)/2) last step
  double kinetic_energy() const;                       ///< translation + rotation, flowing grains
  /// Energy stored in the contact springs, sum of k_n h^2/2 + k_t delta^2/2.
  double elastic_energy() const;
  /// Fraction of the strip 0 <= y <= H covered by grains (wall grains count half).
  double solid_fraction() const;
  double shear_strain() const { return prep_.shear_strain; }
  /// Whether every position, velocity and the walls are finite numbers.
  bool state_is_finite() const;
  /// The blow-up guard's error for `what` went wrong, with the step, time and likely cause;
  /// for checks made outside the step (a run's samples).
  SimulationError blow_up_error(const std::string& what) const;
  /// XXH3 64 of every state column, walls and clocks: equal hashes, equal trajectories.
  std::uint64_t state_hash() const;

  /// Whole state to a versioned binary stream; load(save(s)) continues bit for bit.
  void save(std::ostream& out) const;
  static std::unique_ptr<Simulation> load(std::istream& in);

 private:
  Simulation();
  void init_from_setup(const SystemSetup& setup);
  void predict();
  void move_walls();
  void update_neighbors();
  // The force stage (contact_forces.cc): one pass, or the threaded form over owned grains.
  void compute_forces();
  template <bool kFriction>
  void compute_contact_forces();
  template <bool kFriction>
  void compute_contact_forces_threaded();
  void plan_threaded_pairs();
  void copy_halo(int chunk);
  const std::uint32_t* owned_ranges() const;
  template <typename Body>
  void parallel_over_grains(Body&& body);
  void refresh_pair_damping();
  void correct();
  void predict_wall_velocity();
  void correct_wall_velocity();
  void place_top_wall();
  void start_stress_control();
  void control_pressure();
  void run_protocol();
  void guard();
  void start_shear();
  double velocity_for_inertial_number(double inertial_number) const;
  [[noreturn]] void blow_up(const std::string& what) const;

  GrainState grains_;
  NeighborList pairs_;
  WallState walls_;
  Setpoints setpoints_;
  PreparationState prep_;
  std::vector<double> top_reference_x_;  // x of each top-wall grain at zero offset

  MaterialDef material_;
  NumericsDef numerics_;
  ContactConstants contact_;
  IntegratorKind integrator_ = IntegratorKind::gear3;
  double length_ = 40;
  double normal_stiffness_ = 0;
  double pressure_damping_ = 0;  // g_p
  double wall_mass_ = 0;         // M = numerics.wall_mass * (mass of the top wall's grains)
  double dt_ = 0, tau_c_ = 0;
  double time_ = 0;
  std::uint64_t step_ = 0;
  bool pressure_control_ = true;
  bool friction_enabled_ = true;  // off during dense compaction

  std::size_t contacts_ = 0;
  double max_overlap_ = 0;       // NaN when an overlap was: the guard must see it
  double top_wall_damping_ = 0;  // sum of zeta n_y^2 over the top wall's contacts
  std::uint64_t seed_ = 0;

  std::unique_ptr<detail::ThreadTeam> team_;  // none: one thread, no team at all
  std::vector<double> pair_damping_;          // zeta_ij of each listed pair (eq. restit)
  std::uint64_t damping_build_ = ~std::uint64_t{0};
  // Scratch of the threaded force stage, indexed again after each neighbour rebuild.
  detail::ThreadedPairs threaded_pairs_;
  std::vector<double> guard_squares_;        // per thread: the guard's scan (guard())
  std::vector<std::size_t> guard_escaped_;

  friend struct CheckpointAccess;
  friend struct StageAccess;  // bench/bench_stages.cc times the stages one by one
};

}  // namespace shearcell
