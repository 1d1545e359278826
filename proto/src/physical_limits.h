// The admissible range of each physical key, with the reason an error gives for each bound
// (internal to proto/; the rules of several keys are in shearcell/proto/physical_limits.h).
// Mirrored by minimum / maximum in scene.schema.json and control.schema.json (tests/proto
// check them).
#pragma once

#include "json_text.h"

namespace shearcell::proto::detail {

inline const Range kFrictionRange = Range::closed(0, 1e3).because(
    "", "the paper studies mu from 0 to 1; above 1e3 contacts hardly ever slide, so larger "
        "values change nothing but the odds of an overflow");
inline const Range kRestitutionRange = Range::closed(1e-3, 1).because(
    "below 0.001 a contact is all but critically damped and its duration grows as |ln e|; "
    "stability was measured down to e = 0.01 (docs/stability.md)",
    "");
inline const Range kKappaRange = Range::closed(10, 1e8).because(
    "grains overlap by about 1/kappa of a diameter: below 10 they are no longer the rigid "
    "grains of the model (Sec. III)",
    "the steps per unit strain grow as sqrt(kappa): at 1e8 one unit of strain already takes "
    "millions of steps");
inline constexpr std::string_view kPressureUnits =
    "the pressure's number sets the time unit sqrt(m/P); far from 1 the stiffness kappa P and "
    "the time step leave the range where doubles keep their precision: choose units where P "
    "is of order 1";
inline const Range kPressureRange =
    Range::closed(1e-12, 1e12).because(kPressureUnits, kPressureUnits);
inline const Range kInertialNumberRange = Range::closed(1e-6, 1).because(
    "below 1e-6 one unit of strain takes over 1e6 sqrt(m/P), about 1e9 steps",
    "above 1 the flow is no longer dense (the paper's laws hold up to I of about 0.3)");
inline const Range kPressureDampingRange = Range::closed(1e-3, 1e3).because(
    "g_p / sqrt(m k_n): far below 1 the wall jumps by many diameters in one step at the first "
    "pressure mismatch",
    "g_p / sqrt(m k_n): far above 1 the wall hardly moves and the pressure is not controlled");
inline const Range kWallMassRange = Range::open_closed(0, 1e4).because(
    "",
    "M in units of the wall's own grains (about L m): the wall follows a change of stress "
    "within a strain of about I H M / (b L m) (core/src/simulation.cc), some 1e4 at 1e4");
/// run.flow.runaway_inertial_number: the moving wall's (V/H) sqrt(m/P) past which a
/// stress-controlled run fails (core/flow_condition.h).
inline const Range kRunawayInertialNumberRange = Range::open_closed(0, 10).because(
    "",
    "past an inertial number of 10 the layer is a dilute collisional gas, far outside the "
    "dense-flow laws; a wall that fast only accelerates until the blow-up guard stops it");
inline const Range kBinWidthRange = Range::closed(0.05, 5).because(
    "narrower bins hold almost no grain centre, and their number, H / bin_width, sizes every "
    "profile",
    "");
inline const Range kShearStrainRange =
    Range::open_closed(0, 1e6).because("", "a million units of strain is beyond 1e10 steps");
inline const Range kMaxPreparationTimeRange = Range::open_closed(0, 1e7).because(
    "", "in sqrt(m/P): a compression that has not ended after 1e7 will not end");

}  // namespace shearcell::proto::detail
