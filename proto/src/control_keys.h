// The control block's keys and their admissible ranges: one table for every reader of it
// (the scene's control section in scene.cc; control documents and merge patches in run.cc),
// mirrored by proto/control.schema.json (tests/proto check the two agree).
#pragma once

#include <string_view>
#include <vector>

#include "json_text.h"
#include "physical_limits.h"

namespace shearcell::proto::detail {

/// The keys of a control block (the stress control's two last: they came later), and
/// `protocol`, a live S/P protocol, which only a control document or patch has (a scene's is
/// run.protocol).
inline const std::vector<std::string_view> kControlKeys = {
    "pressure",     "wall_velocity", "inertial_number", "gravity",
    "shear_stress", "stress_ratio",  "protocol"};
/// The keys of an S/P protocol (core/stress_protocol.h): the scene's run.protocol and a
/// control block's protocol.
inline const std::vector<std::string_view> kProtocolKeys = {"kind", "from", "to", "rate", "hold"};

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

/// A protocol's ramp rate |d(S/P)/dt|, per sqrt(m/P) of the scene's P.
inline const Range kProtocolRateRange = Range::open_closed(0, 1).because(
    "", "S/P is of order 1: a rate of 1 per sqrt(m/P) already crosses it within the grains' "
        "own response time, so a faster ramp is a step (kind step)");
/// A protocol's hold at `from`, in sqrt(m/P).
inline const Range kProtocolHoldRange = Range::closed(0, 1e7);

}  // namespace shearcell::proto::detail
