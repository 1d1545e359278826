// The contact law of da Cruz et al. (2005), Sec. II.B, as a small inlined evaluator.
//
// Three typos of the paper's text are corrected here (dimensions and signs checked, and
// proved by tests/core/test_binary_collision.cc):
//  * eq. (restit) prints zeta = -2 ln e / sqrt(pi^2 + ln^2 e) * sqrt(m_ij / k_n); a damping
//    coefficient is a mass per time, so it must be sqrt(m_ij k_n).
//  * tau_c printed as sqrt(m (pi^2 + ln^2 e) / (4 k_n)); the half period of the damped
//    oscillator of reduced mass m/2 is sqrt(m (pi^2 + ln^2 e) / (2 k_n)).
//  * the pressure control dH/dt = (P - P_w) L / g_p has the wrong sign (it would run away);
//    see pressure control in simulation.cc.
#pragma once

#include <cmath>
#include <numbers>

namespace shearcell {

/// Constants of the contact law, derived once from the material and k_n.
struct ContactConstants {
  double normal_stiffness = 0;      // k_n
  double tangential_stiffness = 0;  // k_t
  double friction = 0;              // mu
  double damping_factor = 0;  // -2 ln e / sqrt(pi^2 + ln^2 e); zeta_ij = factor sqrt(m_ij k_n)
  bool clip_attractive = false;

  static ContactConstants make(double k_n, double stiffness_ratio, double mu, double e, bool clip) {
    const double log_e = std::log(e);
    return {k_n, stiffness_ratio * k_n, mu,
            -2.0 * log_e / std::sqrt(std::numbers::pi * std::numbers::pi + log_e * log_e), clip};
  }
};

/// Duration of a binary collision of two grains of reduced mass `reduced_mass` (m/2 for two
/// grains of mass m): half period of the damped linear oscillator.
inline double collision_time(double reduced_mass, double k_n, double e) {
  const double log_e = std::log(e);
  return std::sqrt(reduced_mass * (std::numbers::pi * std::numbers::pi + log_e * log_e) / k_n);
}

struct ContactForce {
  double normal;          // N = N^e + N^v, on grain j along n_ij (positive = repulsive)
  double normal_elastic;  // N^e
  double damping;         // zeta_ij of eq. (restit)
  double tangential;      // T, on grain j along t_ij
  bool sliding;           // |T| = mu N^e (Coulomb limit reached)
};

/// zeta_ij of eq. (restit) for a pair of reduced mass m_ij: a constant of the pair.
inline double pair_damping(const ContactConstants& c, double reduced_mass) {
  return c.damping_factor * std::sqrt(reduced_mass * c.normal_stiffness);
}

/// Normal part: eq. (Ne) N^e = k_n h and eq. (Nv) N^v = zeta_ij dh/dt, with zeta_ij given
/// (pair_damping, computed once per pair: the hot loop then needs no square root for it).
inline void normal_force_damped(const ContactConstants& c, double overlap, double overlap_rate,
                                double damping, ContactForce& out) {
  out.normal_elastic = c.normal_stiffness * overlap;
  out.damping = damping;
  out.normal = out.normal_elastic + out.damping * overlap_rate;
  if (c.clip_attractive && out.normal < 0.0) out.normal = 0.0, out.damping = 0.0;
}

inline void normal_force(const ContactConstants& c, double overlap, double overlap_rate,
                         double reduced_mass, ContactForce& out) {
  normal_force_damped(c, overlap, overlap_rate, pair_damping(c, reduced_mass), out);
}

/// Tangential part, eqs. (T1)-(T3): T = k_t delta^e with |T| <= mu N^e, applied with the
/// sole elastic part of the normal force. delta^e grows with V^T dt while the contact
/// rolls; at the Coulomb limit with T V^T > 0 it stops growing (sliding). Updating then
/// projecting back on the limit is that rule to first order in dt, and also keeps
/// |T| <= mu N^e when N^e decreases.
inline void tangential_force(const ContactConstants& c, double tangential_velocity, double dt,
                             double& elastic_displacement, ContactForce& out) {
  elastic_displacement += tangential_velocity * dt;
  const double elastic = c.tangential_stiffness * elastic_displacement;
  const double limit = c.friction * out.normal_elastic;
  out.sliding = std::abs(elastic) >= limit;
  // Selects, not a branch: where contacts stick and slip at random from step to step (a
  // dense packing that shears slowly in places) the branch is mispredicted, and the force
  // loop of a freshly prepared 16 000-grain cell ran 1.8 times slower with it
  // (docs/performance.md, "On packings prepared at their size"). Both values are computed
  // and one is kept, the same bits as the branch. The empty asm hides the values from the
  // optimiser, which otherwise sinks the division back behind a branch.
  double sliding_force = std::copysign(limit, elastic);
  double sliding_displacement = sliding_force / c.tangential_stiffness;
  double sticking_force = elastic, sticking_displacement = elastic_displacement;
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  asm("" : "+x"(sliding_force), "+x"(sliding_displacement), "+x"(sticking_force),
      "+x"(sticking_displacement));
#endif
  out.tangential = out.sliding ? sliding_force : sticking_force;
  elastic_displacement = out.sliding ? sliding_displacement : sticking_displacement;
}

}  // namespace shearcell
