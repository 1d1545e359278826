// lammps_scene: the same prepared plane-shear state run by shearcell and by LAMMPS
// (bench/vs_lammps.sh drives it; docs/vs_lammps.md explains the model mapping).
//
//   lammps_scene prepare --scene FILE --dir DIR [--grains N] [--steps S] [--physics-strain X]
//       Runs the scene's preparation until shearing starts, then writes into DIR:
//       state.bin (shearcell checkpoint of that instant), scene.data (LAMMPS data file),
//       system.lammps + pair_hooke.lammps + pair_tsuji.lammps (shared input parts),
//       in.timing.lammps (S steps; in.timing_tsuji.lammps with pair granular), the physics
//       runs in.physics{,_tsuji,_damped,_tsuji_damped}.lammps (the LAMMPS model as given, with
//       shearcell's per-pair damping, with a damped wall, with both) and prepared.env (sizes,
//       steps and sampling, as shell assignments).
//   lammps_scene run --dir DIR --steps S [--sample-every K --burn-in B]
//       Continues state.bin for S steps in this process; prints the stepping loop's time and,
//       when sampling, the averages of the wall stresses and of the solid fraction.
//   lammps_scene log --dir DIR --log FILE [--burn-in B]
//       Reads a LAMMPS log of one of those inputs: loop time, timing breakdown and the same
//       averages, printed with the same keys as `run`.
//
// Output lines are "key value" so that the shell script can pick them with awk.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <numbers>
#include <sstream>
#include <string>
#include <vector>

#include "shearcell/core/contact_measurement.h"
#include "shearcell/core/simulation.h"
#include "shearcell/proto/scene.h"

namespace {

namespace fs = std::filesystem;
using shearcell::Phase;
using shearcell::Simulation;

constexpr double kPi = std::numbers::pi;

// ---------------------------------------------------------------------------------------
// Restitution of the linear spring-dashpot for a damping ratio xi = c / (2 sqrt(m k)): the
// velocity ratio when the overlap returns to zero (the definition shearcell's zeta obeys).
// An overdamped contact (xi >= 1) never comes back to zero overlap: e = 0.
double restitution_for_damping_ratio(double xi) {
  if (xi >= 1.0) return 0.0;
  return std::exp(-kPi * xi / std::sqrt(1.0 - xi * xi));
}

// LAMMPS pair granular "damping tsuji" turns its coefficient (a restitution, for Hertz)
// into alpha with this fixed polynomial; with the Hooke normal model the damping is then
// alpha sqrt(m_eff k_n), shearcell's form. We invert it to get alpha = shearcell's factor.
double tsuji_alpha(double cor) {
  const double c = cor;
  return 1.2728 - 4.2783 * c + 11.087 * c * c - 22.348 * std::pow(c, 3) + 27.467 * std::pow(c, 4) -
         18.022 * std::pow(c, 5) + 4.8218 * std::pow(c, 6);
}

// The cor whose tsuji_alpha is `alpha`, or a negative number when none in [0, 1] is.
double tsuji_cor_for_alpha(double alpha) {
  double lo = 0.0, hi = 1.0;  // alpha decreases from 1.2728 to ~0 on [0, 1]
  if (alpha > tsuji_alpha(lo) || alpha < tsuji_alpha(hi)) return -1.0;
  for (int k = 0; k < 200; ++k) {
    const double mid = 0.5 * (lo + hi);
    (tsuji_alpha(mid) > alpha ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

// ---------------------------------------------------------------------------------------
// prepared.env: flat key=value numbers shared by the three subcommands and the script.

using Env = std::map<std::string, std::string>;

Env read_env(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read " + path.string());
  Env env;
  std::string line;
  while (std::getline(in, line)) {
    const auto eq = line.find('=');
    if (line.empty() || line[0] == '#' || eq == std::string::npos) continue;
    env[line.substr(0, eq)] = line.substr(eq + 1);
  }
  return env;
}

double env_number(const Env& env, const std::string& key) {
  const auto it = env.find(key);
  if (it == env.end()) throw std::runtime_error("prepared.env has no " + key);
  return std::stod(it->second);
}

std::string fmt(double v) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.17g", v);
  return buffer;
}

void write_text(const fs::path& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
  if (!out) throw std::runtime_error("cannot write " + path.string());
}

// ---------------------------------------------------------------------------------------
// Averages over the samples after the burn-in, with the error of the mean from 8 blocks
// (samples one strain unit apart are far from independent; blocks of ~0.4 strain are).

struct Sample {
  double height, wall_velocity, force_x, force_y;  // forces of the grains on the top wall
};

struct Stat {
  double mean = 0, error = 0;
};

void print_averages(const std::vector<Sample>& samples, double length, double area) {
  const std::size_t n = samples.size();
  std::printf("samples %zu\n", n);
  if (n == 0) return;
  const std::size_t blocks = std::min<std::size_t>(8, n);
  auto stat = [&](auto&& value_of_block) {
    std::vector<double> means;
    for (std::size_t b = 0; b < blocks; ++b) means.push_back(value_of_block(b));
    Stat s;
    for (double m : means) s.mean += m / static_cast<double>(blocks);
    if (blocks > 1) {
      double var = 0;
      for (double m : means) var += (m - s.mean) * (m - s.mean);
      s.error = std::sqrt(var / static_cast<double>(blocks - 1) / static_cast<double>(blocks));
    }
    return s;
  };
  auto block_mean = [&](std::size_t b, auto&& field) {
    const std::size_t begin = b * n / blocks, end = (b + 1) * n / blocks;
    double sum = 0;
    for (std::size_t k = begin; k < end; ++k) sum += field(samples[k]);
    return sum / static_cast<double>(end - begin);
  };
  auto shear = [&](const Sample& s) { return -s.force_x / length; };
  auto pressure = [&](const Sample& s) { return s.force_y / length; };
  auto fraction = [&](const Sample& s) { return area / (length * s.height); };
  const Stat h =
      stat([&](std::size_t b) { return block_mean(b, [](const Sample& s) { return s.height; }); });
  const Stat v = stat([&](std::size_t b) {
    return block_mean(b, [](const Sample& s) { return s.wall_velocity; });
  });
  const Stat p = stat([&](std::size_t b) { return block_mean(b, pressure); });
  const Stat s = stat([&](std::size_t b) { return block_mean(b, shear); });
  const Stat nu = stat([&](std::size_t b) { return block_mean(b, fraction); });
  // mu* = <S>/<P_w> per block: the ratio of averages, as the paper takes it.
  const Stat mu =
      stat([&](std::size_t b) { return block_mean(b, shear) / block_mean(b, pressure); });
  std::printf("height %.6g %.2g\n", h.mean, h.error);
  std::printf("wall_velocity %.6g %.2g\n", v.mean, v.error);
  std::printf("wall_pressure %.6g %.2g\n", p.mean, p.error);
  std::printf("wall_shear_stress %.6g %.2g\n", s.mean, s.error);
  std::printf("mu %.5g %.2g\n", mu.mean, mu.error);
  std::printf("nu %.5g %.2g\n", nu.mean, nu.error);
  // I_g = (V/H) sqrt(m/P) with the run's mean H and <P_w> (m = 1).
  std::printf("inertial_number %.5g\n", v.mean / h.mean / std::sqrt(p.mean));
}

// ---------------------------------------------------------------------------------------
// prepare

struct PrepareOptions {
  std::string scene_path, dir;
  int grains = 0;               // 0: the scene's count
  std::uint64_t steps = 20000;  // timing run
  double physics_strain = 5;    // physics runs, from the start of shear
  double burn_in_strain = 2;    // physics averages start here
  double sample_strain = 0.01;  // physics sampling interval
};

std::string lammps_system(const Simulation& sim, const PrepareOptions& o, const Env& env) {
  const double pressure = sim.setpoints().pressure;
  std::ostringstream in;
  in << "# Written by lammps_scene from " << o.scene_path
     << " at the start of shear (shearcell step " << sim.step_index() << ").\n"
     << "# Units: shearcell's (d = 1, mean grain mass m = 1, P = " << pressure << ").\n"
     << "units lj\n"
     << "dimension 2\n"
     << "atom_style sphere\n"
     << "boundary p f p\n"
     << "comm_modify vel yes  # granular pairs read the ghosts' velocities\n"
     << "read_data scene.data\n"
     << "# Masses as shearcell's, rho pi r^2: this LAMMPS's read_data takes the density as a\n"
     << "# volume one even in 2d, so the areal density is set again here whatever the version.\n"
     << "set group all density/disc " << fmt(env_number(env, "AREAL_DENSITY")) << "\n"
     << "group flow type 1\n"
     << "group bottom type 2\n"
     << "group top type 3\n"
     << "variable mass_flow equal mass(flow)\n"
     << "print \"lammps_scene mass_flow ${mass_flow} expected " << fmt(env_number(env, "MASS_FLOW"))
     << "\"\n"
     << "# Verlet list rebuilt when a grain moved by half the skin, as shearcell's; wall-wall\n"
     << "# pairs are never listed there either.\n"
     << "neighbor " << fmt(env_number(env, "SKIN")) << " bin\n"
     << "neigh_modify delay 0 every 1 check yes"
     << " exclude type 2 2 exclude type 3 3 exclude type 2 3\n"
     << "timestep " << fmt(sim.time_step()) << "  # " << fmt(env_number(env, "TIME_STEP_TAU_C"))
     << " tau_c\n"
     << "# Flowing grains: velocity Verlet, disks (I = m r^2 / 2, shearcell's m d^2 / 8).\n"
     << "fix integrate flow nve/sphere disc\n";
  if (sim.setpoints().gravity > 0)
    in << "fix gravity flow gravity " << fmt(sim.setpoints().gravity) << " vector 0 -1 0\n";
  in << "# Bottom wall: not integrated, zero velocity. fix freeze also makes the pair style use\n"
     << "# the grain's own mass as m_eff of a grain-wall contact (shearcell's wall mass is\n"
     << "# infinite) and records the wall's force before zeroing it.\n"
     << "fix bottom_wall bottom freeze\n"
     << "# Top wall: one rigid body translating at V along x (x force ignored) and free along y,\n"
     << "# no rotation; its mass is the sum of its grains' (shearcell's wall is massless).\n"
     << "fix top_wall top rigid single force * off on off torque * off off off\n"
     << "fix two_d all enforce2d\n"
     << "variable H equal xcm(top,y)\n"
     << "variable V equal vcm(top,x)\n"
     << "# The in.*.lammps files add the load on the top wall (fix load) and the thermo output.\n";
  return in.str();
}

int run_prepare(const PrepareOptions& o) {
  shearcell::proto::Scene scene = shearcell::proto::load_scene_file(o.scene_path);
  if (o.grains > 0) scene.simulation.grains.count = o.grains;
  const shearcell::MaterialDef& material = scene.simulation.material;
  const auto start = std::chrono::steady_clock::now();
  Simulation sim(scene.simulation);
  while (sim.phase() != Phase::shear) sim.step();
  const double prepare_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();

  const fs::path dir(o.dir);
  fs::create_directories(dir);
  {
    std::ofstream out(dir / "state.bin", std::ios::binary);
    sim.save(out);
    if (!out) throw std::runtime_error("cannot write state.bin");
  }

  const auto& g = sim.grains();
  const auto& walls = sim.walls();
  const auto& contact = sim.contact_constants();
  const double length = sim.length(), pressure = sim.setpoints().pressure;
  const double dt = sim.time_step(), height = walls.height, velocity = walls.velocity;
  const double areal_density = g.mass[0] / (kPi * g.radius[0] * g.radius[0]);
  double area = 0, mass_flow = 0, mass_top = 0, largest = 0;
  for (std::size_t i = 0; i < g.size(); ++i) {
    area += (i < g.flowing ? 1.0 : 0.5) * kPi * g.radius[i] * g.radius[i];
    if (i < g.flowing) mass_flow += g.mass[i];
    if (i >= g.top_begin) mass_top += g.mass[i];
    largest = std::max(largest, g.radius[i]);
  }
  const double strain_per_step = velocity / height * dt;
  const auto steps_for = [&](double strain) {
    return static_cast<std::uint64_t>(std::ceil(strain / strain_per_step));
  };
  const std::uint64_t physics_steps = steps_for(o.physics_strain);
  const std::uint64_t sample_every = std::max<std::uint64_t>(1, steps_for(o.sample_strain));
  const std::uint64_t burn_in = steps_for(o.burn_in_strain);
  const std::uint64_t timing_thermo = std::max<std::uint64_t>(1, o.steps / 10);
  // Mean pair: two grains of the mean mass m = 1, reduced mass 1/2. LAMMPS's damping force is
  // m_eff gamma_n dh/dt, shearcell's factor sqrt(m_ij k_n) dh/dt: equal for m_eff = 1/2.
  const double gamma_n = contact.damping_factor * std::sqrt(contact.normal_stiffness / 0.5);
  const double tsuji_cor = tsuji_cor_for_alpha(contact.damping_factor);
  const double pressure_damping = scene.simulation.numerics.pressure_damping *
                                  std::sqrt(contact.normal_stiffness);  // g_p, m = 1

  std::ostringstream env;
  env << "# lammps_scene prepare " << o.scene_path << "\n"
      << "FLOWING=" << g.flowing << "\nATOMS=" << g.size()
      << "\nTOP_GRAINS=" << g.size() - g.top_begin
      << "\nBOTTOM_GRAINS=" << g.top_begin - g.bottom_begin << "\nLENGTH=" << fmt(length)
      << "\nHEIGHT0=" << fmt(height) << "\nWALL_VELOCITY=" << fmt(velocity)
      << "\nPRESSURE=" << fmt(pressure) << "\nAREA=" << fmt(area)
      << "\nAREAL_DENSITY=" << fmt(areal_density) << "\nMASS_FLOW=" << fmt(mass_flow)
      << "\nMASS_TOP_WALL=" << fmt(mass_top) << "\nDT=" << fmt(dt)
      << "\nTIME_STEP_TAU_C=" << fmt(scene.simulation.numerics.time_step)
      << "\nSKIN=" << fmt(scene.simulation.numerics.skin)
      << "\nKN=" << fmt(contact.normal_stiffness) << "\nKT=" << fmt(contact.tangential_stiffness)
      << "\nGAMMA_N=" << fmt(gamma_n) << "\nTSUJI_COR=" << fmt(tsuji_cor)
      << "\nPRESSURE_DAMPING=" << fmt(pressure_damping) << "\nTIMING_STEPS=" << o.steps
      << "\nPHYSICS_STEPS=" << physics_steps << "\nSAMPLE_EVERY=" << sample_every
      << "\nBURN_IN_STEPS=" << burn_in << "\nPREPARE_SECONDS=" << fmt(prepare_seconds)
      << "\nPREPARE_STEPS=" << sim.step_index() << "\nRESTITUTION=" << fmt(material.restitution)
      << "\nFRICTION=" << fmt(material.friction) << "\nINTEGRATOR="
      << (sim.integrator() == shearcell::IntegratorKind::gear3 ? "gear3" : "velocity_verlet")
      << "\n";
  write_text(dir / "prepared.env", env.str());
  const Env values = read_env(dir / "prepared.env");

  // The data file: positions and velocities of the shear start, every grain.
  {
    std::ostringstream data;
    const double y_low = -2.0 * largest - 1.0;
    // The top wall rises with dilatancy (a few d at most); atoms leaving a fixed boundary
    // are lost and LAMMPS stops, so leave ample room.
    const double y_high = 1.5 * height + 5.0;
    data << "LAMMPS data file by lammps_scene: " << scene.name << ", shearcell step "
         << sim.step_index() << " (start of shear)\n\n"
         << g.size() << " atoms\n3 atom types\n\n"
         << "0 " << fmt(length) << " xlo xhi\n"
         << fmt(y_low) << " " << fmt(y_high) << " ylo yhi\n"
         << "-0.5 0.5 zlo zhi\n\n"
         << "Atoms # sphere\n\n";
    for (std::size_t i = 0; i < g.size(); ++i) {
      const int type = i < g.flowing ? 1 : i < g.top_begin ? 2 : 3;
      const double r = g.radius[i];
      // Density as this LAMMPS's read_data converts it (mass / (4/3 pi r^3)); system.lammps
      // then sets the same masses again from the areal density.
      data << i + 1 << " " << type << " " << fmt(2 * r) << " "
           << fmt(g.mass[i] / (4.0 / 3.0 * kPi * r * r * r)) << " " << fmt(g.x[i]) << " "
           << fmt(g.y[i]) << " 0\n";
    }
    data << "\nVelocities\n\n";
    for (std::size_t i = 0; i < g.size(); ++i) {
      const bool top = i >= g.top_begin, bottom = i >= g.flowing && !top;
      const double vx = top ? velocity : bottom ? 0.0 : g.vx[i];
      const double vy = top ? walls.height_rate : bottom ? 0.0 : g.vy[i];
      const double omega = i < g.flowing ? g.omega[i] : 0.0;
      data << i + 1 << " " << fmt(vx) << " " << fmt(vy) << " 0 0 0 " << fmt(omega) << "\n";
    }
    write_text(dir / "scene.data", data.str());
  }

  write_text(dir / "system.lammps", lammps_system(sim, o, values));
  std::ostringstream hooke;
  hooke << "# k_n = kappa P, k_t = " << material.stiffness_ratio << " k_n.\n"
        << "# gamma_n is per unit reduced mass: e = " << material.restitution
        << " for two mean grains (m_eff = 1/2) only.\n"
        << "# gamma_t = 0 (dampflag 0). The Coulomb limit is mu |N^e + N^v| here, mu N^e in\n"
        << "# shearcell.\n"
        << "pair_style gran/hooke/history " << fmt(contact.normal_stiffness) << " "
        << fmt(contact.tangential_stiffness) << " " << fmt(gamma_n) << " 0.0 "
        << fmt(contact.friction) << " 0\npair_coeff * *\n";
  write_text(dir / "pair_hooke.lammps", hooke.str());
  std::ostringstream tsuji;
  tsuji << "# pair granular: Hooke normal force, tsuji damping alpha sqrt(m_eff k_n),\n"
        << "# shearcell's zeta_ij, so every pair has e = " << material.restitution << ".\n"
        << "# The coefficient is the 'cor' that LAMMPS's Tsuji polynomial maps to\n"
        << "# alpha = " << fmt(contact.damping_factor)
        << ".\n# The Coulomb limit is still mu |N^e + N^v|.\n"
        << "pair_style granular\n"
        << "pair_coeff * * hooke " << fmt(contact.normal_stiffness) << " " << fmt(tsuji_cor)
        << " damping tsuji tangential linear_history " << fmt(contact.tangential_stiffness)
        << " 0.0 " << fmt(contact.friction) << "\n";
  write_text(dir / "pair_tsuji.lammps", tsuji.str());

  const std::size_t top_count = g.size() - g.top_begin;
  auto input = [&](const std::string& pair, std::uint64_t thermo, std::uint64_t steps,
                   double wall_damping) {
    std::ostringstream in;
    in << "# lmp -in this file, from its directory: the prepared state, " << steps << " steps.\n"
       << "include system.lammps\ninclude " << pair << "\n"
       << "# The load P L on the whole top wall, split evenly over its " << top_count
       << " grains.\n"
       << "# fix addforce records the grains' force on the wall before adding its own\n"
       << "# (f_load[1], f_load[2]).\n";
    if (wall_damping > 0) {
      // Evaluated every step (a reduction over the wall), so only in this variant.
      in << "# With -g_p dH/dt added (g_p = " << fmt(wall_damping)
         << " = sqrt(m k_n)), the wall relaxes as shearcell's first-order\n"
         << "# control g_p dH/dt = (P_w - P) L once its inertia M / g_p is negligible.\n"
         << "variable load equal -(" << fmt(pressure * length) << "+" << fmt(wall_damping)
         << "*vcm(top,y))/" << top_count << "\n"
         << "fix load top addforce 0.0 v_load 0.0\n";
    } else {
      in << "fix load top addforce 0.0 " << fmt(-pressure * length / static_cast<double>(top_count))
         << " 0.0\n";
    }
    in << "thermo_style custom step v_H v_V f_load[1] f_load[2] f_bottom_wall[1] f_bottom_wall[2]\n"
       << "thermo_modify norm no lost error\n"
       << "thermo " << thermo << "\nrun " << steps << "\n";
    return in.str();
  };
  write_text(dir / "in.timing.lammps", input("pair_hooke.lammps", timing_thermo, o.steps, 0));
  write_text(dir / "in.timing_tsuji.lammps", input("pair_tsuji.lammps", timing_thermo, o.steps, 0));
  write_text(dir / "in.physics.lammps", input("pair_hooke.lammps", sample_every, physics_steps, 0));
  write_text(dir / "in.physics_tsuji.lammps",
             input("pair_tsuji.lammps", sample_every, physics_steps, 0));
  write_text(dir / "in.physics_damped.lammps",
             input("pair_hooke.lammps", sample_every, physics_steps, pressure_damping));
  write_text(dir / "in.physics_tsuji_damped.lammps",
             input("pair_tsuji.lammps", sample_every, physics_steps, pressure_damping));
  if (tsuji_cor < 0)
    std::fprintf(stderr, "warning: no tsuji coefficient gives alpha = %g; pair_tsuji is unusable\n",
                 contact.damping_factor);
  if (material.clip_attractive_normal_force)
    std::fprintf(stderr,
                 "warning: the scene clips attractive normal forces; the LAMMPS inputs do not\n");

  std::printf(
      "prepare_seconds %.3f\nprepare_steps %llu\nflowing %zu\nheight0 %.6g\nwall_velocity %.6g\n"
      "dt %.6g\nphysics_steps %llu\n",
      prepare_seconds, static_cast<unsigned long long>(sim.step_index()), g.flowing, height,
      velocity, dt, static_cast<unsigned long long>(physics_steps));
  // Restitution of a few pairs under LAMMPS's damping m_eff gamma_n: xi grows as sqrt(m_eff).
  const double p = scene.simulation.grains.polydispersity;
  const auto mass_of = [&](double d) { return areal_density * kPi * d * d / 4.0; };
  struct Pair {
    const char* name;
    double reduced_mass;
  };
  const double small = mass_of(1 - p), mean = 1.0, big = mass_of(1 + p);
  const Pair pairs[] = {{"small-small", small / 2}, {"mean-mean", mean / 2},
                        {"big-big", big / 2},       {"small-big", small * big / (small + big)},
                        {"small-wall", small},      {"mean-wall", mean},
                        {"big-wall", big}};
  for (const Pair& pair : pairs) {
    const double xi = gamma_n * std::sqrt(pair.reduced_mass / contact.normal_stiffness) / 2.0;
    std::printf("lammps_restitution %s %.4g\n", pair.name, restitution_for_damping_ratio(xi));
  }
  return 0;
}

// ---------------------------------------------------------------------------------------
// run: shearcell from the same state.

struct ContactTally {
  double contacts = 0, sliding = 0;
  double elastic = 0, viscous = 0;                 // sums of N^e and |N^v|, all contacts
  double sliding_elastic = 0, sliding_total = 0;   // sums of N^e and |N|, sliding contacts
  double over_lammps_limit = 0, higher_limit = 0;  // |T| > mu |N|; sliding with |N| > N^e

  void add(const shearcell::MeasuredContact& c, double mu) {
    contacts += 1;
    elastic += c.normal_elastic;
    viscous += std::abs(c.normal - c.normal_elastic);
    if (std::abs(c.tangential) > mu * std::abs(c.normal)) over_lammps_limit += 1;
    if (!c.sliding) return;
    sliding += 1;
    sliding_elastic += c.normal_elastic;
    sliding_total += std::abs(c.normal);
    if (std::abs(c.normal) > c.normal_elastic) higher_limit += 1;
  }
  void print() const {
    if (contacts == 0) return;
    std::printf("sliding_fraction %.4g\n", sliding / contacts);
    std::printf("viscous_over_elastic %.4g\n", viscous / elastic);
    if (sliding > 0) {
      // LAMMPS's limit over shearcell's on the sliding contacts, force-weighted.
      std::printf("sliding_limit_ratio %.4g\n", sliding_total / sliding_elastic);
      std::printf("sliding_with_higher_lammps_limit %.4g\n", higher_limit / sliding);
    }
    // Contacts whose tangential force LAMMPS's rule would clip.
    std::printf("contacts_over_lammps_limit %.4g\n", over_lammps_limit / contacts);
  }
};

int run_shearcell(const std::string& dir, std::uint64_t steps, std::uint64_t sample_every,
                  std::uint64_t burn_in) {
  const Env env = read_env(fs::path(dir) / "prepared.env");
  std::ifstream in(fs::path(dir) / "state.bin", std::ios::binary);
  if (!in) throw std::runtime_error("cannot read state.bin in " + dir);
  std::unique_ptr<Simulation> sim = Simulation::load(in);
  const std::uint64_t builds_before = sim->pairs().builds;
  std::vector<Sample> samples;
  if (sample_every > 0) samples.reserve(steps / sample_every + 1);
  // How LAMMPS's Coulomb rule, mu |N^e + N^v|, compares with shearcell's mu N^e on
  // shearcell's own contacts (sampled with the walls; not at all in the timing runs).
  ContactTally tally;
  std::vector<shearcell::MeasuredContact> contacts;
  const double mu = sim->contact_constants().friction;
  const auto start = std::chrono::steady_clock::now();
  for (std::uint64_t s = 1; s <= steps; ++s) {
    sim->step();
    if (sample_every > 0 && s % sample_every == 0 && s >= burn_in) {
      const auto& w = sim->walls();
      samples.push_back({w.height, w.velocity, w.top_force_x, w.top_force_y});
      shearcell::measure_contacts(*sim, contacts);
      for (const auto& c : contacts) tally.add(c, mu);
    }
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const double flowing = env_number(env, "FLOWING");
  std::printf(
      "loop_seconds %.6g\nsteps %llu\nparticle_steps_per_second %.6g\nneighbor_builds %llu\n",
      seconds, static_cast<unsigned long long>(steps),
      flowing * static_cast<double>(steps) / seconds,
      static_cast<unsigned long long>(sim->pairs().builds - builds_before));
  if (sample_every > 0) {
    print_averages(samples, env_number(env, "LENGTH"), env_number(env, "AREA"));
    tally.print();
  }
  return 0;
}

// ---------------------------------------------------------------------------------------
// log: a LAMMPS log of in.*.lammps.

std::vector<std::string> split(const std::string& line) {
  std::istringstream in(line);
  std::vector<std::string> out;
  for (std::string word; in >> word;) out.push_back(word);
  return out;
}

int read_lammps_log(const std::string& dir, const std::string& log_path, std::uint64_t burn_in) {
  const Env env = read_env(fs::path(dir) / "prepared.env");
  std::ifstream in(log_path);
  if (!in) throw std::runtime_error("cannot read " + log_path);
  const auto sample_every = static_cast<std::uint64_t>(env_number(env, "SAMPLE_EVERY"));
  std::vector<Sample> samples;
  std::map<std::string, double> breakdown;
  double loop_seconds = -1, steps = 0, mass_flow = -1;
  bool in_thermo = false, in_breakdown = false;
  std::string neighbor_builds = "?", dangerous = "?";
  for (std::string line; std::getline(in, line);) {
    const auto words = split(line);
    if (words.empty()) {
      in_breakdown = false;
      continue;
    }
    if (words[0] == "lammps_scene" && words.size() >= 3 && words[1] == "mass_flow")
      mass_flow = std::stod(words[2]);
    if (words[0] == "Step") {
      in_thermo = true;
      continue;
    }
    if (words[0] == "Loop" && words.size() > 8) {  // Loop time of T on P procs for S steps ...
      in_thermo = false;
      loop_seconds = std::stod(words[3]);
      steps = std::stod(words[8]);
      continue;
    }
    if (in_thermo && words.size() == 7 && std::all_of(words[0].begin(), words[0].end(), [](char c) {
          return c >= '0' && c <= '9';
        })) {
      // Only the steps shearcell's `run` samples too (LAMMPS also prints the last step).
      const auto step = std::stoull(words[0]);
      if (step > 0 && step >= burn_in && step % sample_every == 0)
        samples.push_back(
            {std::stod(words[1]), std::stod(words[2]), std::stod(words[3]), std::stod(words[4])});
      continue;
    }
    if (words[0] == "Section") in_breakdown = true;
    if (in_breakdown && words.size() >= 3 && words[1] == "|") {
      try {
        breakdown[words[0]] = std::stod(words.back());
      } catch (const std::exception&) {
      }
    }
    if (line.rfind("Neighbor list builds", 0) == 0) neighbor_builds = words.back();
    if (line.rfind("Dangerous builds", 0) == 0) dangerous = words.back();
  }
  if (loop_seconds <= 0) throw std::runtime_error(log_path + ": no \"Loop time of\" line");
  const double flowing = env_number(env, "FLOWING");
  const double expected_mass = env_number(env, "MASS_FLOW");
  if (mass_flow < 0 || std::abs(mass_flow / expected_mass - 1) > 1e-6)
    std::fprintf(stderr, "warning: LAMMPS's flowing mass %g differs from shearcell's %g\n",
                 mass_flow, expected_mass);
  std::printf("loop_seconds %.6g\nsteps %.0f\nparticle_steps_per_second %.6g\n", loop_seconds,
              steps, flowing * steps / loop_seconds);
  std::printf("neighbor_builds %s\ndangerous_builds %s\n", neighbor_builds.c_str(),
              dangerous.c_str());
  for (const char* section : {"Pair", "Neigh", "Comm", "Output", "Modify", "Other"})
    std::printf("percent_%s %.4g\n", section, breakdown.count(section) ? breakdown[section] : 0.0);
  if (burn_in > 0) print_averages(samples, env_number(env, "LENGTH"), env_number(env, "AREA"));
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"lammps_scene: one prepared plane-shear state for shearcell and for LAMMPS"};
  app.require_subcommand(1);

  PrepareOptions prepare;
  CLI::App* prepare_cmd = app.add_subcommand("prepare", "Prepare a scene, write LAMMPS inputs");
  prepare_cmd->add_option("--scene", prepare.scene_path, "Scene file")
      ->required()
      ->check(CLI::ExistingFile);
  prepare_cmd->add_option("--dir", prepare.dir, "Output directory")->required();
  prepare_cmd->add_option("--grains", prepare.grains, "Flowing grains (0: the scene's)");
  prepare_cmd->add_option("--steps", prepare.steps, "Steps of the timing runs")
      ->capture_default_str();
  prepare_cmd
      ->add_option("--physics-strain", prepare.physics_strain, "Shear strain of the physics runs")
      ->capture_default_str();
  prepare_cmd->add_option("--burn-in-strain", prepare.burn_in_strain, "Physics averages start here")
      ->capture_default_str();
  prepare_cmd->add_option("--sample-strain", prepare.sample_strain, "Physics sampling interval")
      ->capture_default_str();

  std::string dir, log_path;
  std::uint64_t steps = 0, sample_every = 0, burn_in = 0;
  CLI::App* run_cmd = app.add_subcommand("run", "Continue the prepared state with shearcell");
  run_cmd->add_option("--dir", dir, "Directory of prepare")->required();
  run_cmd->add_option("--steps", steps, "Steps")->required();
  run_cmd->add_option("--sample-every", sample_every, "Sample the walls every K steps (0: never)");
  run_cmd->add_option("--burn-in", burn_in, "Average samples from this step on");

  CLI::App* log_cmd = app.add_subcommand("log", "Summarise a LAMMPS log of the prepared inputs");
  log_cmd->add_option("--dir", dir, "Directory of prepare")->required();
  log_cmd->add_option("--log", log_path, "LAMMPS log file")->required();
  log_cmd->add_option("--burn-in", burn_in, "Average thermo rows from this step on (0: none)");

  CLI11_PARSE(app, argc, argv);
  try {
    if (*prepare_cmd) return run_prepare(prepare);
    if (*run_cmd) return run_shearcell(dir, steps, sample_every, burn_in);
    if (*log_cmd) return read_lammps_log(dir, log_path, burn_in);
  } catch (const shearcell::proto::SceneError& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
