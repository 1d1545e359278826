// What the model can bear, beyond each key's own range: rules that tie several keys together
// (a time step against the stability limit of the integrator at the scene's restitution, a
// pressure change against the stiffness fixed at the start, a wall velocity against the
// inertial number it implies). The scene reader applies scene_limit_violation to every scene;
// the daemon applies control_limit_violation to every live control change, so that no value
// reaches an invariant inside the simulation. Each violation names its key and says why.
#pragma once

#include <optional>
#include <string>

#include "shearcell/proto/scene.h"

namespace shearcell::proto {

struct LimitViolation {
  std::string key_path;  ///< "numerics.time_step", "control.pressure"
  std::string message;   ///< the whole sentence, starting with key_path
};

/// The first rule `scene` breaks, or nullopt. Its own control block is checked too.
std::optional<LimitViolation> scene_limit_violation(const Scene& scene);

/// The first rule that setpoints `control` break on a run of `scene`, or nullopt. The
/// stiffness k_n = kappa P stays what the scene's own pressure made it; the height of the
/// layer is bounded from the grains and the cell (it is not known before the preparation).
std::optional<LimitViolation> control_limit_violation(const Scene& scene, const ControlDef& control);

/// The largest dt / tau_c measured stable for `integrator` at restitution `e` with the
/// standard material (docs/stability.md, interpolated linearly in e between the measured e).
double measured_stable_time_step(IntegratorKind integrator, double restitution);

/// Steps above this many times measured_stable_time_step are refused: every step measured
/// above 1.15 times the largest stable one blew up.
inline constexpr double kTimeStepMargin = 1.25;

}  // namespace shearcell::proto
