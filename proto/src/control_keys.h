// The control block's keys and their admissible ranges: one table for every reader of it
// (the scene's control section in scene.cc; control documents and merge patches in run.cc),
// mirrored by proto/control.schema.json (tests/proto check the two agree).
#pragma once

#include <string_view>
#include <vector>

#include "json_text.h"
#include "physical_limits.h"

namespace shearcell::proto::detail {

/// The keys of a control block (the stress control's two last: they came later).
inline const std::vector<std::string_view> kControlKeys = {
    "pressure", "wall_velocity", "inertial_number", "gravity", "shear_stress", "stress_ratio"};

/// The drives of the moving wall along x, of which a control block holds exactly one: two of
/// velocity control, two of stress control (definition.h, WallDrive).
inline const std::vector<std::string_view> kDriveKeys = {"wall_velocity", "inertial_number",
                                                         "shear_stress", "stress_ratio"};

// kPressureRange (m/T^2) and kInertialNumberRange: physical_limits.h. The wall velocity and
// gravity have no bound of their own: what they may be depends on the grains and the cell
// (control_limit_violation).
inline const Range kWallVelocityRange = Range::any();             ///< d/T
inline const Range kGravityRange = Range::at_least(0);            ///< d/T^2
/// m/T^2; S / P is bounded as stress_ratio is (control_limit_violation).
inline const Range kShearStressRange = Range::at_least(0);
/// The applied friction coefficient S/P.
inline const Range kStressRatioRange = Range::closed(0, 10).because(
    "", "S/P is an applied friction coefficient: a dense layer resists at most about 1 (mu* "
        "at I = 1), so far above it the wall only accelerates without bound");

}  // namespace shearcell::proto::detail
