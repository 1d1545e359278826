// The control block's keys and their admissible ranges: one table for every reader of it
// (the scene's control section in scene.cc; control documents and merge patches in run.cc),
// mirrored by proto/control.schema.json (tests/proto check the two agree).
#pragma once

#include <string_view>
#include <vector>

#include "json_text.h"

namespace shearcell::proto::detail {

/// The keys of a control block, in the order the documents write them.
inline const std::vector<std::string_view> kControlKeys = {
    "pressure", "wall_velocity", "inertial_number", "gravity"};

inline const Range kPressureRange = Range::above(0);              ///< m/T^2
inline const Range kWallVelocityRange = Range::any();             ///< d/T
inline const Range kInertialNumberRange = Range::open_closed(0, 10);
inline const Range kGravityRange = Range::at_least(0);            ///< d/T^2

}  // namespace shearcell::proto::detail
