#include "shearcell/core/contact_measurement.h"

#include <cmath>

namespace shearcell {

void measure_contacts(const Simulation& sim, std::vector<MeasuredContact>& out) {
  out.clear();
  const GrainState& g = sim.grains();
  const NeighborList& pairs = sim.pairs();
  const ContactConstants& law = sim.contact_constants();
  const double length = sim.length();
  constexpr double kSlidingTolerance = 1e-3;
  for (std::size_t p = 0; p < pairs.size(); ++p) {
    const std::uint32_t i = pairs.first[p], j = pairs.second[p];
    const double dx = periodic_dx(g.x[j] - g.x[i], length), dy = g.y[j] - g.y[i];
    const double contact_distance = g.radius[i] + g.radius[j];
    const double distance2 = dx * dx + dy * dy;
    if (distance2 >= contact_distance * contact_distance) continue;
    const double distance = std::sqrt(distance2);
    MeasuredContact c;
    c.first = i;
    c.second = j;
    c.branch_x = dx;
    c.branch_y = dy;
    c.nx = dx / distance;
    c.ny = dy / distance;
    const double overlap_rate = c.nx * (g.vx[i] - g.vx[j]) + c.ny * (g.vy[i] - g.vy[j]);
    ContactForce force{};
    normal_force(law, contact_distance - distance, overlap_rate,
                 1.0 / (g.inv_mass[i] + g.inv_mass[j]), force);
    c.normal = force.normal;
    c.normal_elastic = force.normal_elastic;
    if (law.friction > 0) {
      c.tangential = law.tangential_stiffness * pairs.tangential_displacement[p];
      c.sliding = std::abs(c.tangential) >=
                  (1.0 - kSlidingTolerance) * law.friction * force.normal_elastic;
    }
    out.push_back(c);
  }
}

}  // namespace shearcell
