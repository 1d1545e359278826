#include "shearcell/core/simulation.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <new>
#include <numbers>
#include <random>
#include <sstream>

#include <xxhash.h>

#include "shearcell/core/plane_shear.h"
#include "thread_team.h"

namespace shearcell {

namespace {

// Gear's order-three (four-value) predictor-corrector for second-order equations
// (Allen & Tildesley, App. E): corrector coefficients on the scaled derivatives
// r_k = dt^k/k! d^k x/dt^k. c0 = 19/90 instead of 1/6 because the forces depend on the
// velocities (viscous damping, tangential springs).
constexpr double kGearC0 = 19.0 / 90.0;
constexpr double kGearC1 = 5.0 / 6.0;
constexpr double kGearC3 = 1.0 / 3.0;

// The integrators' loops over one range of grains. Plain functions with every constant a
// by-value parameter: inside a lambda whose address escapes to the thread team, the
// compiler must reload each captured constant after every store and gives up vectorising.
void gear_predict(double* __restrict q, double* __restrict v, double* __restrict a,
                  const double* __restrict j, std::size_t begin, std::size_t end, double dt,
                  double half_dt2, double sixth_dt3) {
  for (std::size_t i = begin; i < end; ++i) {
    q[i] += dt * v[i] + half_dt2 * a[i] + sixth_dt3 * j[i];
    v[i] += dt * a[i] + half_dt2 * j[i];
    a[i] += dt * j[i];
  }
}

void verlet_predict(double* __restrict q, double* __restrict v, const double* __restrict a,
                    std::size_t begin, std::size_t end, double dt, double half_dt2) {
  for (std::size_t i = begin; i < end; ++i) {
    q[i] += dt * v[i] + half_dt2 * a[i];
    v[i] += dt * a[i];
  }
}

void correct_range(double* __restrict q, double* __restrict v, double* __restrict a,
                   double* __restrict jerk, const double* __restrict f,
                   const double* __restrict inv, std::size_t begin, std::size_t end,
                   double body_acceleration, double c_position, double c_velocity, double c_jerk) {
  for (std::size_t i = begin; i < end; ++i) {
    const double delta = f[i] * inv[i] + body_acceleration - a[i];
    q[i] += c_position * delta;
    v[i] += c_velocity * delta;
    a[i] += delta;
    jerk[i] += c_jerk * delta;
  }
}

double wrap(double x, double length) {
  if (x < 0) return x + length;
  if (x >= length) return x - length;
  return x;
}

/// x put back into [0, L) over one range of grains: in the stage's parallel region, so that
/// each thread wraps the grains it has just moved (a serial pass would pull every thread's
/// cache lines of x to one core twice a step).
void wrap_range(double* __restrict x, std::size_t begin, std::size_t end, double length) {
  for (std::size_t i = begin; i < end; ++i) x[i] = wrap(x[i], length);
}

}  // namespace

double top_wall_grain_mass(const GrainState& g) {
  double mass = 0;
  for (std::size_t i = g.top_begin; i < g.size(); ++i) mass += g.mass[i];
  return mass;
}

Simulation::Simulation(const SimulationDef& def) {
  std::mt19937_64 rng(def.seed);
  init_from_setup(make_plane_shear_setup(def, rng));
  seed_ = def.seed;
  prep_.def = def.preparation;
  prep_.phase = Phase::compression;
  prep_.converged = false;
  setpoints_.drive = drive_of(def.control);
  switch (setpoints_.drive) {
    case WallDrive::stress_ratio:
      setpoints_.stress_ratio = *def.control.stress_ratio;
      break;
    case WallDrive::shear_stress:
      setpoints_.shear_stress = *def.control.shear_stress;
      break;
    case WallDrive::wall_velocity:
      setpoints_.wall_velocity = *def.control.wall_velocity;
      break;
    case WallDrive::inertial_number:
      setpoints_.inertial_number_target = true;
      setpoints_.inertial_number = def.control.inertial_number.value_or(kDefaultInertialNumber);
      break;
  }
  // Dense preparation compacts frictionless grains (Sec. IV.A); loose shears them slowly.
  friction_enabled_ = def.preparation.kind == PreparationKind::loose && material_.friction > 0;
}

Simulation::Simulation(const SystemSetup& setup) {
  init_from_setup(setup);
  prep_.phase = Phase::shear;
  setpoints_.wall_velocity = setup.wall_velocity;
  walls_.velocity = setup.wall_velocity;
}

void Simulation::init_from_setup(const SystemSetup& setup) {
  material_ = setup.material;
  numerics_ = setup.numerics;
  set_threads(setup.numerics.threads);
  integrator_ = setup.numerics.integrator;
  length_ = setup.length;
  normal_stiffness_ = material_.kappa * setup.reference_pressure;
  contact_ =
      ContactConstants::make(normal_stiffness_, material_.stiffness_ratio, material_.friction,
                             material_.restitution, material_.clip_attractive_normal_force);
  friction_enabled_ = material_.friction > 0;
  // Units: the mean grain mass m = 1.
  tau_c_ = shearcell::collision_time(0.5, normal_stiffness_, material_.restitution);
  dt_ = numerics_.time_step * tau_c_;
  pressure_damping_ = numerics_.pressure_damping * std::sqrt(normal_stiffness_);
  pressure_control_ = setup.pressure_control && !setup.top_wall.empty();
  setpoints_.pressure = setup.pressure;
  setpoints_.gravity = setup.gravity;

  const std::size_t nf = setup.grains.size();
  const std::size_t nb = setup.bottom_wall.size();
  const std::size_t nt = setup.top_wall.size();
  grains_.resize(nf + nb + nt);
  grains_.flowing = nf;
  grains_.bottom_begin = nf;
  grains_.top_begin = nf + nb;
  auto set_constants = [&](std::size_t i, double diameter, bool wall) {
    const double r = 0.5 * diameter;
    const double mass = setup.areal_density * std::numbers::pi * r * r;
    grains_.radius[i] = r;
    grains_.mass[i] = mass;
    grains_.inv_mass[i] = wall ? 0.0 : 1.0 / mass;
    grains_.inv_inertia[i] = wall ? 0.0 : 2.0 / (mass * r * r);  // disk: I = m d^2 / 8
  };
  for (std::size_t k = 0; k < nf; ++k) {
    const GrainSpec& g = setup.grains[k];
    set_constants(k, g.diameter, false);
    grains_.x[k] = wrap(std::fmod(g.x, length_), length_);
    grains_.y[k] = g.y;
    grains_.vx[k] = g.vx;
    grains_.vy[k] = g.vy;
    grains_.omega[k] = g.omega;
  }
  for (std::size_t k = 0; k < nb; ++k) {
    const std::size_t i = nf + k;
    set_constants(i, setup.bottom_wall[k].diameter, true);
    grains_.x[i] = wrap(std::fmod(setup.bottom_wall[k].x, length_), length_);
    grains_.y[i] = 0.0;
  }
  top_reference_x_.resize(nt);
  for (std::size_t k = 0; k < nt; ++k) {
    const std::size_t i = nf + nb + k;
    set_constants(i, setup.top_wall[k].diameter, true);
    top_reference_x_[k] = wrap(std::fmod(setup.top_wall[k].x, length_), length_);
    grains_.x[i] = top_reference_x_[k];
    grains_.y[i] = setup.top_wall_height;
  }
  walls_.has_bottom = nb > 0;
  walls_.has_top = nt > 0;
  wall_mass_ = numerics_.wall_mass * top_wall_grain_mass(grains_);
  walls_.height = setup.top_wall_height;
  pairs_.build(grains_, length_, numerics_.skin, walls_.offset,
               walls_.has_top && walls_.has_bottom ? walls_.height : 0.0);
  compute_forces();  // accelerations of the initial state, for the first predictor
  for (std::size_t i = 0; i < nf; ++i) {
    grains_.ax[i] = grains_.fx[i] * grains_.inv_mass[i];
    grains_.ay[i] = grains_.fy[i] * grains_.inv_mass[i] - setpoints_.gravity;
    grains_.alpha[i] = grains_.torque[i] * grains_.inv_inertia[i];
  }
}

// ---------------------------------------------------------------------------------------
// Stages of one step.

void Simulation::step() {
  predict();
  move_walls();
  update_neighbors();
  compute_forces();
  correct();
  control_pressure();
  time_ += dt_;
  ++step_;
  run_protocol();
  guard();
}

template <typename Body>
void Simulation::parallel_over_grains(Body&& body) {
  const std::size_t n = grains_.flowing;
  if (!team_) {
    body(0, std::size_t{0}, n);
    return;
  }
  // The ranges the force stage's plan gives each thread, so that each integrates the grains
  // whose forces it sums: no cache line of the grains passes between cores but the copies.
  const std::uint32_t* owned = owned_ranges();
  team_->run(n, [&](int chunk, std::size_t begin, std::size_t end) {
    if (owned)
      body(chunk, std::size_t{owned[chunk]}, std::size_t{owned[chunk + 1]});
    else
      body(chunk, begin, end);
  });
}

void Simulation::predict() {
  const double dt = dt_, half_dt2 = 0.5 * dt * dt, length = length_;
  GrainState& g = grains_;
  // With threads, each copies its grains that other threads' pairs read once they are
  // predicted (contact_forces.cc); a new plan at this step's build copies them again.
  const bool copies = owned_ranges() != nullptr;
  if (integrator_ == IntegratorKind::gear3) {
    // Taylor (Pascal triangle) predictor on x, v, a, da/dt.
    const double sixth_dt3 = dt * dt * dt / 6.0;
    // The three axes in one parallel region: one join of the team instead of three.
    parallel_over_grains([&](int chunk, std::size_t begin, std::size_t end) {
      gear_predict(g.x.data(), g.vx.data(), g.ax.data(), g.jerk_x.data(), begin, end, dt,
                   half_dt2, sixth_dt3);
      gear_predict(g.y.data(), g.vy.data(), g.ay.data(), g.jerk_y.data(), begin, end, dt,
                   half_dt2, sixth_dt3);
      gear_predict(g.theta.data(), g.omega.data(), g.alpha.data(), g.jerk_theta.data(), begin,
                   end, dt, half_dt2, sixth_dt3);
      wrap_range(g.x.data(), begin, end, length);
      if (copies) copy_halo(chunk);
    });
  } else {
    // Velocity Verlet: x(t+dt) = x + v dt + a dt^2/2; v is predicted to v + a dt for the
    // velocity-dependent forces and corrected with the new acceleration (see correct()).
    parallel_over_grains([&](int chunk, std::size_t begin, std::size_t end) {
      verlet_predict(g.x.data(), g.vx.data(), g.ax.data(), begin, end, dt, half_dt2);
      verlet_predict(g.y.data(), g.vy.data(), g.ay.data(), begin, end, dt, half_dt2);
      verlet_predict(g.theta.data(), g.omega.data(), g.alpha.data(), begin, end, dt, half_dt2);
      wrap_range(g.x.data(), begin, end, length);
      if (copies) copy_halo(chunk);
    });
  }
  threaded_pairs_.halo_copied = copies;
  if (wall_integrated()) predict_wall_velocity();
}

// Stress control (the paper's conclusion, Sec. X: "a specific study of the jamming mechanisms
// should be performed by controlling the shear stress"). The wall's x motion follows
// Newton's law with a stated inertia,
//   M dV/dt = L (S - S_w),   S_w = -F_x / L,
// F_x the x force of the grains on the wall's grains, so that the steady state is <S_w> = S.
// It is the analogue along x of the paper's pressure law along y, dH/dt = (P - P_w) L / g_p
// (Sec. II.A; the sign that restores P is in control_pressure()), which keeps acting, with
// an inertia in place of the damping: an overdamped V = (S - S_w) L / g would make the
// grains carry S - g V / L on average, biasing the steady stress by the drag, while
// Newton's law with any M leaves <S_w> = S exactly.
// The wall's (offset, V, dV/dt, d^2V/dt^2) are integrated as one more degree of freedom by
// the scheme of the grains: Gear's predictor here, its corrector on the wall's acceleration
// at the predicted state in correct_wall_velocity(); velocity Verlet likewise.
void Simulation::predict_wall_velocity() {
  WallState& w = walls_;
  const double dt = dt_, half_dt2 = 0.5 * dt * dt;
  if (integrator_ == IntegratorKind::gear3) {
    w.offset += dt * w.velocity + half_dt2 * w.acceleration + dt * dt * dt / 6.0 * w.jerk;
    w.velocity += dt * w.acceleration + half_dt2 * w.jerk;
    w.acceleration += dt * w.jerk;
  } else {
    w.offset += dt * w.velocity + half_dt2 * w.acceleration;
    w.velocity += dt * w.acceleration;
  }
  w.offset = wrap(w.offset, length_);
}

void Simulation::correct_wall_velocity() {
  // M is numerics.wall_mass times the mass of the wall's own grains, about L m; the
  // dimensionless number is M / (m L / d), as g_p / sqrt(m k_n) is for the pressure law.
  // The default 1 makes the wall as heavy as the grain layer it is made of. That is light
  // against the flowing layer (n m: 25 times heavier in the standard cell): with the layer
  // as a drag dS/dV = b sqrt(m P) / H (b = dmu*/dI, about 0.8), the wall settles within a
  // strain of about I H M / (b L m), 3 at I = 0.1 and H = 25 d, sooner than momentum crosses
  // the layer (a strain of about nu I^2 H^2 / (mu* d^2), about 17), so the grains' rheology
  // and not the wall sets the flow. And it is not so light that it rattles: each wall grain
  // carries about its own mass, so the wall's contacts ring at the grains' collision
  // frequency, which the time step resolves (a wall k times lighter rings sqrt(k) faster).
  WallState& w = walls_;
  const double dt = dt_;
  const bool gear = integrator_ == IntegratorKind::gear3;
  const double force = length_ * setpoints_.applied_shear_stress() + w.top_force_x;
  const double delta = force / wall_mass_ - w.acceleration;
  // The grains' corrector coefficients (correct()).
  if (gear) {
    w.offset = wrap(w.offset + kGearC0 * 0.5 * dt * dt * delta, length_);
    w.velocity += kGearC1 * 0.5 * dt * delta;
    w.jerk += kGearC3 * 3.0 / dt * delta;
  } else {
    w.velocity += 0.5 * dt * delta;
  }
  w.acceleration = force / wall_mass_;  // a_pred + delta, without its rounding
  place_top_wall();  // the wall's grains where the corrected wall is
}

void Simulation::place_top_wall() {
  for (std::size_t k = 0; k < top_reference_x_.size(); ++k) {
    const std::size_t i = grains_.top_begin + k;
    grains_.x[i] = wrap(top_reference_x_[k] + walls_.offset, length_);
    grains_.y[i] = walls_.height;
    grains_.vx[i] = walls_.velocity;
    grains_.vy[i] = pressure_control_ ? walls_.height_rate : 0.0;
  }
}

void Simulation::start_stress_control() {
  // From the velocity the wall has now, with the acceleration of the last forces.
  if (wall_mass_ > 0)
    walls_.acceleration =
        (length_ * setpoints_.applied_shear_stress() + walls_.top_force_x) / wall_mass_;
}

void Simulation::move_walls() {
  if (!walls_.has_top) return;
  // Under stress control the predictor has moved the wall along x already.
  if (!wall_integrated()) walls_.offset = wrap(walls_.offset + walls_.velocity * dt_, length_);
  if (pressure_control_) walls_.height += walls_.height_rate * dt_;
  place_top_wall();
}

void Simulation::update_neighbors() {
  // The mean shear flow moves neighbours together: measured from the top wall's offset.
  const bool sheared = walls_.has_top && walls_.has_bottom;
  const double offset = sheared ? walls_.offset : 0.0, height = sheared ? walls_.height : 0.0;
  // With threads, each checks the grains it owns (parallel_over_grains).
  if (!pairs_.needs_rebuild(grains_, length_, offset, team_.get(), owned_ranges())) return;
  try {
    pairs_.build(grains_, length_, numerics_.skin, offset, height, team_.get());
  } catch (const std::range_error& e) {  // grains flung out of any sensible grid
    blow_up(e.what());
  }
}

Simulation::Simulation() = default;
Simulation::~Simulation() = default;

void Simulation::set_threads(int threads) {
  if (threads < 1) throw std::invalid_argument("numerics.threads: must be >= 1");
  if (threads == this->threads()) return;
  team_ = threads > 1 ? std::make_unique<detail::ThreadTeam>(threads) : nullptr;
  // A plan's copies of the tangential history go stale while another count steps.
  threaded_pairs_.planned_threads = 0;
}

int Simulation::threads() const { return team_ ? team_->size() : 1; }

void Simulation::correct() {
  GrainState& g = grains_;
  const double dt = dt_, gravity = setpoints_.gravity, length = length_;
  const bool gear = integrator_ == IntegratorKind::gear3;
  // Corrector on Delta a = a(forces at predicted state) - a_predicted.
  const double c_position = gear ? kGearC0 * 0.5 * dt * dt : 0.0;
  const double c_velocity = gear ? kGearC1 * 0.5 * dt : 0.5 * dt;
  const double c_jerk = gear ? kGearC3 * 3.0 / dt : 0.0;
  // The three axes in one parallel region, as in predict().
  parallel_over_grains([&](int, std::size_t begin, std::size_t end) {
    correct_range(g.x.data(), g.vx.data(), g.ax.data(), g.jerk_x.data(), g.fx.data(),
                  g.inv_mass.data(), begin, end, 0.0, c_position, c_velocity, c_jerk);
    correct_range(g.y.data(), g.vy.data(), g.ay.data(), g.jerk_y.data(), g.fy.data(),
                  g.inv_mass.data(), begin, end, -gravity, c_position, c_velocity, c_jerk);
    correct_range(g.theta.data(), g.omega.data(), g.alpha.data(), g.jerk_theta.data(),
                  g.torque.data(), g.inv_inertia.data(), begin, end, 0.0, c_position, c_velocity,
                  c_jerk);
    if (gear) wrap_range(g.x.data(), begin, end, length);
  });
  if (wall_integrated()) correct_wall_velocity();
}

void Simulation::control_pressure() {
  if (!pressure_control_) return;
  // Sec. II.A: g_p dH/dt = (P_w - P) L. (The paper prints P - P_w, which would drive the
  // wall away from the prescribed pressure: the wall must rise when the grains push harder
  // than P.) The wall is massless, so its velocity and the viscous contact forces on it are
  // solved together: with Z = sum of zeta_ij n_y^2 over its contacts, the force at wall
  // velocity u is F(u) = F(u_0) - Z (u - u_0). Taking the previous step's force explicitly
  // instead amplifies velocity errors by Z / g_p (tens, for e = 0.1) and diverges.
  const double used_rate = walls_.height_rate;
  walls_.height_rate =
      (walls_.top_force_y + top_wall_damping_ * used_rate - setpoints_.pressure * length_) /
      (pressure_damping_ + top_wall_damping_);
}

// ---------------------------------------------------------------------------------------
// Preparation protocol (Sec. IV.A) and live control.

void Simulation::run_protocol() {
  if (prep_.phase == Phase::shear) {
    if (walls_.has_top && walls_.height > 0)
      prep_.shear_strain += walls_.velocity / walls_.height * dt_;
    return;
  }
  const double pressure = setpoints_.pressure;
  const double inertial_time = std::sqrt(1.0 / pressure);
  if (prep_.def.kind == PreparationKind::loose)
    walls_.velocity = prep_.def.shear_inertial_number * walls_.height / inertial_time;
  prep_.window_pressure_sum += wall_pressure();
  ++prep_.window_steps;
  const auto window = static_cast<std::uint64_t>(std::ceil(prep_.def.window * inertial_time / dt_));
  if (prep_.window_steps < window) return;
  const double mean = prep_.window_pressure_sum / static_cast<double>(prep_.window_steps);
  prep_.window_pressure_sum = 0;
  prep_.window_steps = 0;
  bool reached = std::abs(mean - pressure) <= prep_.def.pressure_tolerance * pressure;
  if (prep_.def.kind == PreparationKind::dense) {
    // Compaction is over when the packing is also at rest: kinetic energy per grain far
    // below the elastic energy scale P d^2.
    const double per_grain = kinetic_energy() / static_cast<double>(grains_.flowing);
    reached = reached && per_grain < 1e-5 * pressure;
  }
  if (reached) {
    prep_.converged = true;
    start_shear();
  } else if (time_ >= prep_.def.max_time * inertial_time) {
    prep_.converged = false;
    start_shear();
  }
}

void Simulation::start_shear() {
  prep_.phase = Phase::shear;
  prep_.shear_start_time = time_;
  prep_.shear_strain = 0;
  friction_enabled_ = material_.friction > 0;
  if (setpoints_.stress_controlled()) {
    // The wall goes on from the preparation's velocity (at rest after a dense one).
    walls_.jerk = 0;
    start_stress_control();
    return;
  }
  if (setpoints_.inertial_number_target)
    setpoints_.wall_velocity = velocity_for_inertial_number(setpoints_.inertial_number);
  const double previous = walls_.velocity;
  walls_.velocity = setpoints_.wall_velocity;
  if (prep_.def.affine_start && walls_.has_top && walls_.height > 0) {
    const double rate_change = (walls_.velocity - previous) / walls_.height;
    // Frictionless grains exert no torque: a spin given now would stay forever.
    const double spin_change = material_.friction > 0 ? -0.5 * rate_change : 0.0;
    for (std::size_t i = 0; i < grains_.flowing; ++i) {
      grains_.vx[i] += rate_change * grains_.y[i];
      grains_.omega[i] += spin_change;
    }
  }
}

double Simulation::velocity_for_inertial_number(double inertial_number) const {
  // I_g = (V/H) sqrt(m/P), with m = 1.
  return inertial_number * walls_.height * std::sqrt(setpoints_.pressure);
}

void Simulation::set_pressure(double pressure) {
  if (!(pressure > 0) || !std::isfinite(pressure))
    throw std::invalid_argument("pressure must be a positive finite number");
  setpoints_.pressure = pressure;
  if (wall_integrated() && setpoints_.drive == WallDrive::stress_ratio) start_stress_control();
}

void Simulation::set_wall_velocity(double velocity) {
  if (!std::isfinite(velocity)) throw std::invalid_argument("wall velocity must be finite");
  setpoints_.drive = WallDrive::wall_velocity;
  setpoints_.inertial_number_target = false;
  setpoints_.wall_velocity = velocity;
  walls_.acceleration = walls_.jerk = 0;  // (always 0 under velocity control)
  if (prep_.phase == Phase::shear) walls_.velocity = velocity;
}

void Simulation::set_inertial_number(double inertial_number) {
  if (!(inertial_number >= 0) || !std::isfinite(inertial_number))
    throw std::invalid_argument("inertial number must be a non-negative finite number");
  setpoints_.drive = WallDrive::inertial_number;
  setpoints_.inertial_number_target = true;
  setpoints_.inertial_number = inertial_number;
  walls_.acceleration = walls_.jerk = 0;
  if (prep_.phase != Phase::shear) return;  // applied when shearing starts
  setpoints_.wall_velocity = velocity_for_inertial_number(inertial_number);
  walls_.velocity = setpoints_.wall_velocity;
}

void Simulation::set_shear_stress(double shear_stress) {
  if (!(shear_stress >= 0) || !std::isfinite(shear_stress))
    throw std::invalid_argument("shear stress must be a non-negative finite number");
  const bool integrated = wall_integrated();
  setpoints_.drive = WallDrive::shear_stress;
  setpoints_.inertial_number_target = false;
  setpoints_.shear_stress = shear_stress;
  setpoints_.stress_ratio = 0;
  if (prep_.phase != Phase::shear) return;  // takes over when shearing starts
  if (!integrated) walls_.jerk = 0;  // from velocity control: V goes on as it is
  start_stress_control();
}

void Simulation::set_stress_ratio(double stress_ratio) {
  if (!(stress_ratio >= 0) || !std::isfinite(stress_ratio))
    throw std::invalid_argument("stress ratio must be a non-negative finite number");
  const bool integrated = wall_integrated();
  setpoints_.drive = WallDrive::stress_ratio;
  setpoints_.inertial_number_target = false;
  setpoints_.stress_ratio = stress_ratio;
  setpoints_.shear_stress = 0;
  if (prep_.phase != Phase::shear) return;
  if (!integrated) walls_.jerk = 0;
  start_stress_control();
}

void Simulation::set_gravity(double gravity) {
  if (!(gravity >= 0) || !std::isfinite(gravity))
    throw std::invalid_argument("gravity must be a non-negative finite number");
  setpoints_.gravity = gravity;
}

// ---------------------------------------------------------------------------------------
// Measurements.

double Simulation::kinetic_energy() const {
  const GrainState& g = grains_;
  double energy = 0;
  for (std::size_t i = 0; i < g.flowing; ++i) {
    const double inertia = 1.0 / g.inv_inertia[i];
    energy += 0.5 * g.mass[i] * (g.vx[i] * g.vx[i] + g.vy[i] * g.vy[i]) +
              0.5 * inertia * g.omega[i] * g.omega[i];
  }
  return energy;
}

double Simulation::elastic_energy() const {
  const GrainState& g = grains_;
  double energy = 0;
  for (std::size_t p = 0; p < pairs_.size(); ++p) {
    const std::uint32_t i = pairs_.first[p], j = pairs_.second[p];
    const double dx = periodic_dx(g.x[j] - g.x[i], length_), dy = g.y[j] - g.y[i];
    const double overlap = g.radius[i] + g.radius[j] - std::sqrt(dx * dx + dy * dy);
    if (overlap <= 0) continue;
    const double delta = pairs_.tangential_displacement[p];
    energy += 0.5 * (contact_.normal_stiffness * overlap * overlap +
                     contact_.tangential_stiffness * delta * delta);
  }
  return energy;
}

double Simulation::solid_fraction() const {
  if (!walls_.has_top || !walls_.has_bottom || walls_.height <= 0) return 0;
  const GrainState& g = grains_;
  double area = 0;
  for (std::size_t i = 0; i < g.size(); ++i)
    area += (i < g.flowing ? 1.0 : 0.5) * std::numbers::pi * g.radius[i] * g.radius[i];
  return area / (length_ * walls_.height);
}

// ---------------------------------------------------------------------------------------
// Blow-up guard.

namespace {

/// The guard's scan of grains [begin, end): the sum of the squares of their positions and
/// velocities (a finite sum of huge terms of both signs could otherwise hide an overflow),
/// and the first grain outside the walls (`kNone` if none; no wall check where height < 0).
constexpr std::size_t kNone = ~std::size_t{0};

double guard_squares(const GrainState& g, std::size_t begin, std::size_t end) {
  double squares = 0;
  for (std::size_t i = begin; i < end; ++i)
    squares += g.x[i] * g.x[i] + g.y[i] * g.y[i] + g.vx[i] * g.vx[i] + g.vy[i] * g.vy[i] +
               g.omega[i] * g.omega[i];
  return squares;
}

std::size_t first_escaped(const GrainState& g, std::size_t begin, std::size_t end,
                          double height) {
  if (height >= 0)
    for (std::size_t i = begin; i < end; ++i)
      if (g.y[i] < 0.0 || g.y[i] > height) return i;
  return kNone;
}

/// The walls' share of the guard's sum.
double wall_terms(const WallState& w) {
  return w.height + w.height_rate + w.offset + w.velocity * w.velocity +
         w.acceleration * w.acceleration;
}

}  // namespace

bool Simulation::state_is_finite() const {
  return std::isfinite(wall_terms(walls_) + guard_squares(grains_, 0, grains_.flowing));
}

void Simulation::guard() {
  if (!(max_overlap_ <= numerics_.max_overlap)) {  // also NaN
    std::ostringstream what;
    if (std::isnan(max_overlap_))
      what << "an overlap is no longer a number";
    else
      what << "an overlap reached " << max_overlap_ << " of the mean diameter of the pair (limit "
           << numerics_.max_overlap << ")";
    blow_up(what.str());
  }
  if (step_ % 16 != 0) return;
  // Each thread scans the grains it integrates (one serial scan would pull every thread's
  // cache lines to one core). The first escaped grain is the lowest of any chunk's, as in
  // one scan.
  const GrainState& g = grains_;
  const double height = walls_.has_top && walls_.has_bottom ? walls_.height : -1.0;
  const int chunks = team_ ? team_->size() : 1;
  guard_squares_.assign(chunks, 0.0);
  guard_escaped_.assign(chunks, kNone);
  parallel_over_grains([&](int chunk, std::size_t begin, std::size_t end) {
    guard_squares_[chunk] = guard_squares(g, begin, end);
    guard_escaped_[chunk] = first_escaped(g, begin, end, height);
  });
  // The squares are >= 0 (or NaN), so the sum is finite exactly when every chunk's is.
  double sum = wall_terms(walls_);
  for (const double squares : guard_squares_) sum += squares;
  if (!std::isfinite(sum)) blow_up("a position or velocity is no longer finite");
  const std::size_t escaped = *std::min_element(guard_escaped_.begin(), guard_escaped_.end());
  if (escaped != kNone) blow_up("grain " + std::to_string(escaped) + " escaped through a wall");
}

SimulationError Simulation::blow_up_error(const std::string& what) const {
  std::ostringstream message;
  message << "simulation blew up at step " << step_ << " (t = " << time_ << "): " << what
          << ". Likely cause: the time step dt = " << numerics_.time_step
          << " tau_c is too large for kappa = " << material_.kappa
          << " and e = " << material_.restitution
          << " (each collision must span many steps): lower numerics.time_step.";
  // dt is in units of tau_c, so a stiffer material does not shorten it relative to the
  // collisions; but soft grains can reach the overlap limit in fast collisions at any dt
  // (docs/stability.md: kappa = 1e2 at I_g = 0.5).
  if (material_.kappa < 1e3)
    message << " Grains as soft as kappa = " << material_.kappa
            << " may also overlap that far in the collisions themselves, whatever the time "
               "step: then raise kappa.";
  return SimulationError(message.str());
}

void Simulation::blow_up(const std::string& what) const { throw blow_up_error(what); }

std::uint64_t Simulation::state_hash() const {
  // XXH3 (Debian libxxhash-dev), streamed over the columns.
  const std::unique_ptr<XXH3_state_t, decltype(&XXH3_freeState)> state(XXH3_createState(),
                                                                        &XXH3_freeState);
  if (!state) throw std::bad_alloc();
  XXH3_64bits_reset(state.get());
  auto mix = [&](const void* data, std::size_t bytes) {
    XXH3_64bits_update(state.get(), data, bytes);
  };
  for (const auto* column : grains_.columns()) mix(column->data(), column->size() * sizeof(double));
  mix(pairs_.first.data(), pairs_.first.size() * sizeof(std::uint32_t));
  mix(pairs_.second.data(), pairs_.second.size() * sizeof(std::uint32_t));
  mix(pairs_.tangential_displacement.data(),
      pairs_.tangential_displacement.size() * sizeof(double));
  const double walls[] = {walls_.height,   walls_.height_rate,  walls_.offset,
                          walls_.velocity, walls_.acceleration, walls_.jerk};
  mix(walls, sizeof walls);
  mix(&time_, sizeof time_);
  mix(&step_, sizeof step_);
  return XXH3_64bits_digest(state.get());
}

}  // namespace shearcell
