// The force stage: contact forces of every listed pair (da Cruz et al. 2005, Sec. II.B),
// summed on the grains, then on the walls.
//
// One thread: a single pass over the pairs that adds each pair's force to both grains.
// Several threads: the pairs are split among threads, each pair's force stored in its own
// slot; then each grain gathers its pairs' forces in ascending pair order, the order in which
// the single pass adds them. Floating-point sums in the same order give the same bits, so a
// run's trajectory (and state_hash) does not depend on the number of threads.
#include <algorithm>
#include <cmath>

#include "shearcell/core/simulation.h"
#include "thread_team.h"

namespace shearcell {

namespace {

/// One pair's contribution, as both paths apply it.
struct PairContribution {
  double fx, fy;            // F_ij on grain j (-F_ij on i)
  double tangential;        // T, for the torques -r T on both grains
  double wall_damping;      // zeta n_y^2 when j is a top-wall grain and N != 0, else 0
  double relative_overlap;  // h / (r_i + r_j)
  bool damps_wall;
};

/// The contact law on pair (i, j): false when the grains do not touch (an open contact
/// forgets its tangential history).
template <bool kFriction>
[[gnu::always_inline]] inline bool pair_contribution(
    const double* __restrict x, const double* __restrict y, const double* __restrict vx,
    const double* __restrict vy, const double* __restrict omega, const double* __restrict radius,
    std::uint32_t i, std::uint32_t j, double length, double dt, std::size_t top_begin,
    const ContactConstants& law, double damping, double& history, PairContribution& out) {
  const double dx = periodic_dx(x[j] - x[i], length);
  const double dy = y[j] - y[i];
  const double contact_distance = radius[i] + radius[j];
  const double distance2 = dx * dx + dy * dy;
  if (distance2 >= contact_distance * contact_distance) {
    if constexpr (kFriction) history = 0.0;
    return false;
  }
  const double distance = std::sqrt(distance2);
  const double nx = dx / distance, ny = dy / distance;  // n_ij, from i to j
  const double tx = -ny, ty = nx;                       // (n, t) positively oriented
  const double overlap = contact_distance - distance;   // h_ij
  // Relative velocity at contact, V_ij = v_i - v_j + (d_i w_i + d_j w_j)/2 t_ij.
  const double dvx = vx[i] - vx[j], dvy = vy[i] - vy[j];
  const double overlap_rate = nx * dvx + ny * dvy;  // dh/dt = V^N
  ContactForce force;                               // every field used below is set by the law
  normal_force_damped(law, overlap, overlap_rate, damping, force);  // eqs. (Ne), (Nv)
  // d(force on the top wall along y)/d(dH/dt), for the implicit pressure control.
  out.damps_wall = j >= top_begin && force.normal != 0.0;
  out.wall_damping = out.damps_wall ? force.damping * ny * ny : 0.0;
  out.fx = force.normal * nx;
  out.fy = force.normal * ny;
  out.tangential = 0.0;
  if constexpr (kFriction) {
    const double vt = tx * dvx + ty * dvy + radius[i] * omega[i] + radius[j] * omega[j];
    tangential_force(law, vt, dt, history, force);  // eqs. (T1)-(T3)
    out.fx += force.tangential * tx;
    out.fy += force.tangential * ty;
    out.tangential = force.tangential;
  }
  out.relative_overlap = overlap / contact_distance;
  return true;
}

}  // namespace

void Simulation::refresh_pair_damping() {
  // zeta_ij depends on the pair's masses only: once per neighbour build, not per step.
  const GrainState& g = grains_;
  pair_damping_.resize(pairs_.size());
  for (std::size_t p = 0; p < pairs_.size(); ++p) {
    const std::uint32_t i = pairs_.first[p], j = pairs_.second[p];
    pair_damping_[p] = pair_damping(contact_, 1.0 / (g.inv_mass[i] + g.inv_mass[j]));
  }
  damping_build_ = pairs_.builds;
}

void Simulation::compute_forces() {
  if (damping_build_ != pairs_.builds || pair_damping_.size() != pairs_.size())
    refresh_pair_damping();
  // No friction work at all when mu = 0 or while friction is off (dense compaction).
  if (team_) {
    if (friction_enabled_)
      compute_contact_forces_threaded<true>();
    else
      compute_contact_forces_threaded<false>();
  } else {
    if (friction_enabled_)
      compute_contact_forces<true>();
    else
      compute_contact_forces<false>();
  }
  auto sum = [&](const std::vector<double>& f, std::size_t begin, std::size_t end) {
    double s = 0;
    for (std::size_t i = begin; i < end; ++i) s += f[i];
    return s;
  };
  walls_.bottom_force_x = sum(grains_.fx, grains_.bottom_begin, grains_.top_begin);
  walls_.bottom_force_y = sum(grains_.fy, grains_.bottom_begin, grains_.top_begin);
  walls_.top_force_x = sum(grains_.fx, grains_.top_begin, grains_.size());
  walls_.top_force_y = sum(grains_.fy, grains_.top_begin, grains_.size());
}

namespace {

/// The single pass over all pairs: each pair's force added to both grains at once. A plain
/// function with __restrict columns and by-value constants: in the member function the
/// compiler had to assume that the force columns alias everything else.
template <bool kFriction>
void contact_forces_single_pass(
    const double* __restrict x, const double* __restrict y, const double* __restrict vx,
    const double* __restrict vy, const double* __restrict omega, const double* __restrict radius,
    double* __restrict fx, double* __restrict fy, double* __restrict torque,
    const std::uint32_t* __restrict first, const std::uint32_t* __restrict second,
    const double* __restrict damping, double* __restrict history, std::size_t pair_count,
    double length, double dt, std::size_t top_begin, const ContactConstants law,
    std::size_t& contacts_out, double& max_overlap_out, double& top_wall_damping_out) {
  std::size_t contacts = 0;
  double max_overlap = 0, top_wall_damping = 0, overlap_sum = 0;
  PairContribution c;
  for (std::size_t p = 0; p < pair_count; ++p) {
    const std::uint32_t i = first[p], j = second[p];
    if (!pair_contribution<kFriction>(x, y, vx, vy, omega, radius, i, j, length, dt, top_begin,
                                      law, damping[p], history[p], c))
      continue;
    if (c.damps_wall) top_wall_damping += c.wall_damping;
    if constexpr (kFriction) {
      // Torque of F_ij = N n + T t on j (applied at -r_j n) and of -F_ij on i (at r_i n).
      torque[i] -= radius[i] * c.tangential;
      torque[j] -= radius[j] * c.tangential;
    }
    fx[j] += c.fx;
    fy[j] += c.fy;
    fx[i] -= c.fx;
    fy[i] -= c.fy;
    ++contacts;
    max_overlap = std::max(max_overlap, c.relative_overlap);
    overlap_sum += c.relative_overlap;  // std::max drops a NaN, a sum keeps it for the guard
  }
  contacts_out = contacts;
  max_overlap_out = std::isnan(overlap_sum) ? overlap_sum : max_overlap;
  top_wall_damping_out = top_wall_damping;
}

}  // namespace

template <bool kFriction>
void Simulation::compute_contact_forces() {
  GrainState& g = grains_;
  std::fill(g.fx.begin(), g.fx.end(), 0.0);
  std::fill(g.fy.begin(), g.fy.end(), 0.0);
  std::fill(g.torque.begin(), g.torque.end(), 0.0);
  contact_forces_single_pass<kFriction>(
      g.x.data(), g.y.data(), g.vx.data(), g.vy.data(), g.omega.data(), g.radius.data(),
      g.fx.data(), g.fy.data(), g.torque.data(), pairs_.first.data(), pairs_.second.data(),
      pair_damping_.data(), pairs_.tangential_displacement.data(), pairs_.size(), length_, dt_,
      g.top_begin, contact_, contacts_, max_overlap_, top_wall_damping_);
}

void Simulation::index_pairs_by_grain() {
  PairForces& s = pair_forces_;
  const std::size_t n = grains_.size(), m = pairs_.size();
  // Each grain's slots, one per pair it belongs to, in ascending pair order (a counting sort
  // of the pairs' ends filled in pair order): the order in which the single pass adds them.
  s.start.assign(n + 1, 0);
  for (std::size_t p = 0; p < m; ++p)
    ++s.start[pairs_.first[p] + 1], ++s.start[pairs_.second[p] + 1];
  for (std::size_t k = 0; k < n; ++k) s.start[k + 1] += s.start[k];
  s.cursor.assign(s.start.begin(), s.start.end() - 1);
  s.slot_first.resize(m), s.slot_second.resize(m);
  s.top_pairs.clear();
  for (std::size_t p = 0; p < m; ++p) {
    s.slot_first[p] = s.cursor[pairs_.first[p]]++;
    s.slot_second[p] = s.cursor[pairs_.second[p]]++;
    if (pairs_.second[p] >= grains_.top_begin) s.top_pairs.push_back(static_cast<std::uint32_t>(p));
  }
  s.fx.resize(2 * m), s.fy.resize(2 * m), s.torque.resize(2 * m), s.wall_damping.resize(m);
  s.indexed_build = pairs_.builds;
}

namespace {

/// Pass 1 of the threaded stage over pairs [begin, end): each pair writes what it adds to
/// each of its two grains into that grain's slot, exactly as the single pass adds it
/// (x - y is x + (-y) in IEEE arithmetic), and zeros when the grains do not touch: a sum that
/// starts at +0 is unchanged by adding +0 or -0. A plain function with by-value constants
/// (see gear_predict in simulation.cc for why).
template <bool kFriction>
void pair_forces_range(const GrainState& g, const std::uint32_t* __restrict first,
                       const std::uint32_t* __restrict second, const double* __restrict damping,
                       double* __restrict history, const std::uint32_t* __restrict slot_first,
                       const std::uint32_t* __restrict slot_second, double* __restrict fx,
                       double* __restrict fy, double* __restrict torque,
                       double* __restrict wall_damping, std::size_t begin, std::size_t end,
                       double length, double dt, std::size_t top_begin, const ContactConstants law,
                       std::size_t& contacts, double& max_overlap) {
  std::size_t count = 0;
  double largest = 0, overlap_sum = 0;
  PairContribution c;
  for (std::size_t p = begin; p < end; ++p) {
    const std::uint32_t i = first[p], j = second[p], si = slot_first[p], sj = slot_second[p];
    if (!pair_contribution<kFriction>(g.x.data(), g.y.data(), g.vx.data(), g.vy.data(),
                                      g.omega.data(), g.radius.data(), i, j, length, dt,
                                      top_begin, law, damping[p], history[p], c)) {
      fx[si] = fx[sj] = fy[si] = fy[sj] = torque[si] = torque[sj] = wall_damping[p] = 0.0;
      continue;
    }
    fx[si] = -c.fx, fy[si] = -c.fy, fx[sj] = c.fx, fy[sj] = c.fy;
    if constexpr (kFriction) {
      torque[si] = -(g.radius[i] * c.tangential);
      torque[sj] = -(g.radius[j] * c.tangential);
    } else {
      torque[si] = torque[sj] = 0.0;
    }
    wall_damping[p] = c.wall_damping;  // 0 unless damps_wall: adds nothing to the sum
    ++count;
    largest = std::max(largest, c.relative_overlap);
    overlap_sum += c.relative_overlap;  // keeps a NaN for the guard
  }
  contacts = count;
  max_overlap = std::isnan(overlap_sum) ? overlap_sum : largest;
}

/// Pass 2 over grains [begin, end): each sums its slots, contiguous and in pair order.
template <bool kFriction>
void gather_range(const std::uint32_t* __restrict start, const double* __restrict slot_fx,
                  const double* __restrict slot_fy, const double* __restrict slot_torque,
                  double* __restrict fx, double* __restrict fy, double* __restrict torque,
                  std::size_t begin, std::size_t end) {
  for (std::size_t k = begin; k < end; ++k) {
    double sx = 0.0, sy = 0.0, st = 0.0;
    for (std::uint32_t e = start[k]; e < start[k + 1]; ++e) {
      sx += slot_fx[e];
      sy += slot_fy[e];
      if constexpr (kFriction) st += slot_torque[e];
    }
    fx[k] = sx, fy[k] = sy, torque[k] = st;
  }
}

}  // namespace

template <bool kFriction>
void Simulation::compute_contact_forces_threaded() {
  if (pair_forces_.indexed_build != pairs_.builds ||
      pair_forces_.slot_first.size() != pairs_.size())
    index_pairs_by_grain();
  PairForces& s = pair_forces_;
  GrainState& g = grains_;
  const int chunks = team_->size();
  s.chunk_contacts.assign(chunks, 0);
  s.chunk_max_overlap.assign(chunks, 0.0);
  team_->run(pairs_.size(), [&](int chunk, std::size_t begin, std::size_t end) {
    pair_forces_range<kFriction>(g, pairs_.first.data(), pairs_.second.data(), pair_damping_.data(),
                                 pairs_.tangential_displacement.data(), s.slot_first.data(),
                                 s.slot_second.data(), s.fx.data(), s.fy.data(), s.torque.data(),
                                 s.wall_damping.data(), begin, end, length_, dt_, g.top_begin,
                                 contact_, s.chunk_contacts[chunk], s.chunk_max_overlap[chunk]);
  });
  // Integer sums and maxima do not depend on the order.
  std::size_t contacts = 0;
  double max_overlap = 0;
  bool nan_overlap = false;
  for (int k = 0; k < chunks; ++k) {
    contacts += s.chunk_contacts[k];
    const double m = s.chunk_max_overlap[k];
    if (std::isnan(m))
      nan_overlap = true;
    else
      max_overlap = std::max(max_overlap, m);
  }
  if (nan_overlap) max_overlap = std::nan("");
  team_->run(g.size(), [&](int, std::size_t begin, std::size_t end) {
    gather_range<kFriction>(s.start.data(), s.fx.data(), s.fy.data(), s.torque.data(), g.fx.data(),
                            g.fy.data(), g.torque.data(), begin, end);
  });
  // The top wall's damping, summed in pair order as well.
  double top_wall_damping = 0;
  for (const std::uint32_t p : s.top_pairs) top_wall_damping += s.wall_damping[p];
  contacts_ = contacts;
  max_overlap_ = max_overlap;
  top_wall_damping_ = top_wall_damping;
}

}  // namespace shearcell
