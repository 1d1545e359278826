// The control block's keys and their admissible ranges: one table for every reader of it
// (the scene's control section in scene.cc; control documents and merge patches in run.cc),
// mirrored by proto/control.schema.json (tests/proto check the two agree).
#pragma once

#include <string_view>
#include <vector>

#include "json_text.h"
#include "physical_limits.h"

namespace shearcell::proto::detail {

/// The keys of a control block, in the order the documents write them.
inline const std::vector<std::string_view> kControlKeys = {
    "pressure", "wall_velocity", "inertial_number", "gravity"};

// kPressureRange (m/T^2) and kInertialNumberRange: physical_limits.h. The wall velocity and
// gravity have no bound of their own: what they may be depends on the grains and the cell
// (control_limit_violation).
inline const Range kWallVelocityRange = Range::any();             ///< d/T
inline const Range kGravityRange = Range::at_least(0);            ///< d/T^2

}  // namespace shearcell::proto::detail
