#include "shearcell/core/principal_axes.h"

#include <Eigen/Eigenvalues>
#include <cmath>
#include <numbers>

namespace shearcell {

PrincipalAxes principal_axes(double xx, double xy, double yy) {
  const double nan = std::nan("");
  if (!std::isfinite(xx) || !std::isfinite(xy) || !std::isfinite(yy)) return {nan, nan, nan};
  Eigen::Matrix2d t;
  t << xx, xy, xy, yy;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> solver(t);
  if (solver.info() != Eigen::Success) return {nan, nan, nan};
  // Eigenvalues come in increasing order: the major axis is the last column.
  const Eigen::Vector2d axis = solver.eigenvectors().col(1);
  double degrees = std::atan2(axis.y(), axis.x()) * 180.0 / std::numbers::pi;
  if (degrees < 0) degrees += 180.0;
  if (degrees >= 180.0) degrees -= 180.0;
  return {solver.eigenvalues()(1), solver.eigenvalues()(0), degrees};
}

}  // namespace shearcell
