// Principal values and directions of a symmetric 2x2 tensor (stress, fabric), computed with
// Eigen (src/principal_axes.cc): per block of the observables, not in the per-step loops.
#pragma once

namespace shearcell {

struct PrincipalAxes {
  double major = 0, minor = 0;  ///< eigenvalues, major >= minor
  /// Angle of the major eigenvector to the flow direction x, counterclockwise, in degrees
  /// in [0, 180) (a direction, not a vector: theta and theta + 180 are the same axis).
  double major_angle_degrees = 0;
};

/// The axes of [[xx, xy], [xy, yy]]; NaN throughout when an entry is not finite.
PrincipalAxes principal_axes(double xx, double xy, double yy);

}  // namespace shearcell
