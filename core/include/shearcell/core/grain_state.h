// Grain state as a structure of arrays: the force loop and the integrators stream over
// contiguous columns. Flowing grains come first, [0, flowing); the wall grains follow,
// bottom wall then top wall. Wall grains are ordinary rows with zero inverse mass, so the
// contact loop treats every pair alike and the reduced mass of a grain-wall pair is the
// grain's own mass.
#pragma once

#include <cstddef>
#include <vector>

namespace shearcell {

struct GrainState {
  // Kinematics. theta is the rotation angle (kept because Gear's corrector integrates it).
  std::vector<double> x, y, theta;
  std::vector<double> vx, vy, omega;
  std::vector<double> ax, ay, alpha;        // accelerations (predicted/corrected)
  std::vector<double> jerk_x, jerk_y, jerk_theta;  // third derivatives, Gear only
  // Forces accumulated by the contact stage.
  std::vector<double> fx, fy, torque;
  // Constants.
  std::vector<double> radius, mass, inv_mass, inv_inertia;

  std::size_t flowing = 0;       // rows [0, flowing) move freely
  std::size_t bottom_begin = 0;  // rows [bottom_begin, top_begin) are the fixed wall
  std::size_t top_begin = 0;     // rows [top_begin, size()) are the moving wall

  std::size_t size() const { return x.size(); }
  /// What row i is, as the snapshots write it: 0 flowing, 1 fixed wall, 2 moving wall.
  int kind(std::size_t i) const { return i < flowing ? 0 : i < top_begin ? 1 : 2; }
  void resize(std::size_t n) {
    for (auto* column : columns()) column->assign(n, 0.0);
  }
  std::vector<std::vector<double>*> columns() {
    return {&x,      &y,      &theta,      &vx,     &vy,     &omega,  &ax,     &ay,
            &alpha,  &jerk_x, &jerk_y,     &jerk_theta,      &fx,     &fy,     &torque,
            &radius, &mass,   &inv_mass,   &inv_inertia};
  }
  std::vector<const std::vector<double>*> columns() const {
    auto* self = const_cast<GrainState*>(this);
    std::vector<const std::vector<double>*> out;
    for (auto* c : self->columns()) out.push_back(c);
    return out;
  }
};

}  // namespace shearcell
