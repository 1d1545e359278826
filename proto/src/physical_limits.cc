#include "shearcell/proto/physical_limits.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <utility>

#include "control_keys.h"
#include "json_text.h"
#include "physical_limits.h"

namespace shearcell::proto {

namespace {

using detail::format_number;

// docs/stability.md's table at the standard material (mu = 0.4, kappa = 1e4, I_g = 0.1):
// (e, largest stable dt / tau_c). mu = 0 and kappa = 1e6 lower it by 8%, within the margin.
constexpr std::array<std::pair<double, double>, 5> kGear3Stable = {
    {{0.01, 0.0238}, {0.1, 0.05}, {0.5, 0.225}, {0.9, 0.3}, {0.99, 0.325}}};
constexpr std::array<std::pair<double, double>, 5> kVerletStable = {
    {{0.01, 0.0425}, {0.1, 0.0875}, {0.5, 0.35}, {0.9, 0.4}, {0.99, 0.45}}};

// The solid fractions between which any sheared layer lies: the contact-free deposit's 0.5
// at most loose, hexagonal packing's 0.9069 at most dense.
constexpr double kLoosestSolidFraction = 0.5;
constexpr double kDensestSolidFraction = 0.9069;
// More rows than this in one time series is a mistake (gigabytes of CSV).
constexpr double kMaxSamples = 1e7;

LimitViolation violation(std::string key, const std::string& what) {
  return {key, key + ": " + what};
}

// The area of the flowing grains, in d^2: diameters uniform in [1 - p, 1 + p] (definition.h).
double grain_area(const SimulationDef& sim) {
  const double p = sim.grains.polydispersity;
  return static_cast<double>(sim.grains.count) * std::numbers::pi / 4 * (1 + p * p / 3);
}

std::string g3(double x) {  // three significant digits, for messages
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g", x);
  return buf;
}

}  // namespace

double measured_stable_time_step(IntegratorKind integrator, double e) {
  const auto& table = integrator == IntegratorKind::gear3 ? kGear3Stable : kVerletStable;
  if (e <= table.front().first) return table.front().second;
  if (e >= table.back().first) return table.back().second;
  for (std::size_t i = 1; i < table.size(); ++i) {
    const auto [e0, dt0] = table[i - 1];
    const auto [e1, dt1] = table[i];
    if (e <= e1) return dt0 + (dt1 - dt0) * (e - e0) / (e1 - e0);
  }
  return table.back().second;
}

std::optional<LimitViolation> control_limit_violation(const Scene& scene,
                                                      const ControlDef& control) {
  const SimulationDef& sim = scene.simulation;
  const double stiffness = sim.material.kappa * sim.control.pressure;  // k_n, fixed at the start
  const double kappa = stiffness / control.pressure;
  const detail::Range& kappa_range = detail::kKappaRange;
  if (!kappa_range.contains(kappa)) {
    return violation(
        "control.pressure",
        format_number(control.pressure) + " would make kappa = k_n / P = " + g3(kappa) +
            " (k_n = " + g3(stiffness) +
            " is fixed by the scene's material.kappa and control.pressure); for this run P "
            "must be in [" + g3(stiffness / kappa_range.hi) + ", " + g3(stiffness / kappa_range.lo) +
            "] since kappa " + kappa_range.violation(kappa, g3(kappa)));
  }
  if (control.wall_velocity) {
    const double v = std::abs(*control.wall_velocity);
    const double area = grain_area(sim);
    const double thickest = area / (sim.cell.length * kLoosestSolidFraction);
    const double thinnest = area / (sim.cell.length * kDensestSolidFraction);
    const double root_p = std::sqrt(control.pressure);
    const double least = v / (thickest * root_p), most = v / (thinnest * root_p);
    const auto& range = detail::kInertialNumberRange;
    if (least > range.hi || most < range.lo) {
      return violation(
          "control.wall_velocity",
          format_number(*control.wall_velocity) + " d/T would shear this layer (H from " +
              g3(thinnest) + " to " + g3(thickest) +
              " d for any solid fraction it can have) at an inertial number I = (V/H) "
              "sqrt(m/P) from " + g3(least) + " to " + g3(most) + "; I " +
              range.violation(most < range.lo ? most : least, g3(most < range.lo ? most : least)) +
              (most < range.lo ? " (to stop the shear for a while, pause the run)" : ""));
    }
  }
  if (control.shear_stress) {
    // As the stress ratio's own range: S/P is the friction coefficient the wall applies.
    const double ratio = *control.shear_stress / control.pressure;
    const auto& range = detail::kStressRatioRange;
    if (!range.contains(ratio)) {
      return violation("control.shear_stress",
                       format_number(*control.shear_stress) + " m/T^2 at P = " +
                           format_number(control.pressure) + " is S/P = " + g3(ratio) +
                           "; S/P " + range.violation(ratio, g3(ratio)));
    }
  }
  // The bottom layer carries the wall's pressure and the weight of the layer above it: its
  // overlap, (P + n m g / L) / k_n, must stay that of grains the model can call rigid.
  const double bottom_pressure =
      control.pressure + static_cast<double>(sim.grains.count) * control.gravity / sim.cell.length;
  if (stiffness / bottom_pressure < kappa_range.lo) {
    const double most = (stiffness / kappa_range.lo - control.pressure) * sim.cell.length /
                        static_cast<double>(sim.grains.count);
    return violation("control.gravity",
                     format_number(control.gravity) +
                         " presses the bottom of the layer with P + n m g / L = " +
                         g3(bottom_pressure) + ", which k_n = " + g3(stiffness) +
                         " resists with kappa = " + g3(stiffness / bottom_pressure) +
                         ", below " + g3(kappa_range.lo) + ": " + std::string(kappa_range.why_low) +
                         "; at most " + g3(std::max(most, 0.0)) + " for this run");
  }
  return std::nullopt;
}

std::optional<LimitViolation> scene_limit_violation(const Scene& scene) {
  const SimulationDef& sim = scene.simulation;
  const NumericsDef& n = sim.numerics;
  const double stable = measured_stable_time_step(n.integrator, sim.material.restitution);
  if (n.time_step > kTimeStepMargin * stable) {
    const char* name = n.integrator == IntegratorKind::gear3 ? "gear3" : "velocity_verlet";
    return violation(
        "numerics.time_step",
        format_number(n.time_step) + " is beyond the stability limit of " + name + " at e = " +
            format_number(sim.material.restitution) + ": the largest stable step measured "
            "there is " + g3(stable) +
            " and every step measured above 1.15 times it blew up (docs/stability.md); at "
            "most " + g3(kTimeStepMargin * stable) +
            " is accepted, and the blow-up guard stops what still blows up");
  }
  const RunDef& run = scene.run;
  if (run.shear_strain / run.sample_every_strain > kMaxSamples) {
    return violation("run.sample_every_strain",
                     format_number(run.sample_every_strain) + " over run.shear_strain " +
                         format_number(run.shear_strain) + " makes " +
                         g3(run.shear_strain / run.sample_every_strain) +
                         " samples, more than " + g3(kMaxSamples) + "; at least " +
                         g3(run.shear_strain / kMaxSamples));
  }
  const PreparationDef& prep = sim.preparation;
  if (prep.max_time / run.sample_every_time > kMaxSamples) {
    return violation("run.sample_every_time",
                     format_number(run.sample_every_time) + " over preparation.max_time " +
                         format_number(prep.max_time) + " makes up to " +
                         g3(prep.max_time / run.sample_every_time) + " samples, more than " +
                         g3(kMaxSamples) + "; at least " + g3(prep.max_time / kMaxSamples));
  }
  if (prep.window > prep.max_time) {
    return violation("preparation.window",
                     format_number(prep.window) + " is longer than preparation.max_time " +
                         format_number(prep.max_time) +
                         ": the compression would give up before its first average");
  }
  const SteadyStateDef& steady = scene.steady_state;
  if (steady.block_strain < run.sample_every_strain) {
    return violation("steady_state.block_strain",
                     format_number(steady.block_strain) +
                         " is shorter than run.sample_every_strain " +
                         format_number(run.sample_every_strain) + ": a block would hold no sample");
  }
  return control_limit_violation(scene, sim.control);
}

}  // namespace shearcell::proto
