// The force stage: contact forces of every listed pair (da Cruz et al. 2005, Sec. II.B),
// summed on the grains, then on the walls.
//
// One thread: a single pass over the pairs that adds each pair's force to both grains.
// Several threads: each owns a range of grains and the pairs whose first grain is its own
// (detail::ThreadedPairs, simulation.h), and sums its grains' forces in one pass of its own.
// A pair that reaches another thread's grain (a cross pair) is computed by both owners, each
// reading the other's grain from the copy its owner made after the predictor: the first
// grain's owner adds it to the first grain among its own pairs, the second grain's owner to
// the second grain before its own pairs (such pairs come first in pair order, their first
// grains being numbered below its range). A pair with a wall grain is its flowing grain's;
// its share on the wall grain is kept and summed in pair order after the threads. Every
// grain's force is summed in the order of the single pass, and floating-point sums in the
// same order give the same bits, so a run's trajectory (and state_hash) does not depend on
// the number of threads. Computing a cross pair twice costs a few per cent of the pairs; it
// saves passing its force from core to core, and a second wait of the threads.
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

/// A grain of a pair as the contact law reads it: from the grain columns, or from a thread's
/// packed copy of another thread's grain (detail::HaloGrain).
struct ColumnGrain {
  const double* __restrict x_;
  const double* __restrict y_;
  const double* __restrict vx_;
  const double* __restrict vy_;
  const double* __restrict omega_;
  const double* __restrict radius_;
  std::uint32_t k;
  double x() const { return x_[k]; }
  double y() const { return y_[k]; }
  double vx() const { return vx_[k]; }
  double vy() const { return vy_[k]; }
  double omega() const { return omega_[k]; }
  double radius() const { return radius_[k]; }
};

struct CopiedGrain {
  const detail::HaloGrain* g;
  double x() const { return g->x; }
  double y() const { return g->y; }
  double vx() const { return g->vx; }
  double vy() const { return g->vy; }
  double omega() const { return g->omega; }
  double radius() const { return g->radius; }
};

/// The contact law on pair (i, j), both read through accessors: false when the grains do
/// not touch (an open contact forgets its tangential history). The same operations whatever
/// the accessors, hence the same bits.
template <bool kFriction, typename First, typename Other>
[[gnu::always_inline]] inline bool contribution_with(const First& self, const Other& other,
                                                     bool other_is_top_wall, double length,
                                                     double dt, const ContactConstants& law,
                                                     double damping, double& history,
                                                     PairContribution& out) {
  const double dx = periodic_dx(other.x() - self.x(), length);
  const double dy = other.y() - self.y();
  const double contact_distance = self.radius() + other.radius();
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
  const double dvx = self.vx() - other.vx(), dvy = self.vy() - other.vy();
  const double overlap_rate = nx * dvx + ny * dvy;  // dh/dt = V^N
  ContactForce force;                               // every field used below is set by the law
  normal_force_damped(law, overlap, overlap_rate, damping, force);  // eqs. (Ne), (Nv)
  // d(force on the top wall along y)/d(dH/dt), for the implicit pressure control.
  out.damps_wall = other_is_top_wall && force.normal != 0.0;
  out.wall_damping = out.damps_wall ? force.damping * ny * ny : 0.0;
  out.fx = force.normal * nx;
  out.fy = force.normal * ny;
  out.tangential = 0.0;
  if constexpr (kFriction) {
    const double vt =
        tx * dvx + ty * dvy + self.radius() * self.omega() + other.radius() * other.omega();
    tangential_force(law, vt, dt, history, force);  // eqs. (T1)-(T3)
    out.fx += force.tangential * tx;
    out.fy += force.tangential * ty;
    out.tangential = force.tangential;
  }
  out.relative_overlap = overlap / contact_distance;
  return true;
}

/// The contact law on pair (i, j), both read from the grain columns.
template <bool kFriction>
[[gnu::always_inline]] inline bool pair_contribution(
    const double* __restrict x, const double* __restrict y, const double* __restrict vx,
    const double* __restrict vy, const double* __restrict omega, const double* __restrict radius,
    std::uint32_t i, std::uint32_t j, double length, double dt, std::size_t top_begin,
    const ContactConstants& law, double damping, double& history, PairContribution& out) {
  return contribution_with<kFriction>(ColumnGrain{x, y, vx, vy, omega, radius, i},
                                      ColumnGrain{x, y, vx, vy, omega, radius, j},
                                      j >= top_begin, length, dt, law, damping, history, out);
}

/// Adds pair (i, j)'s contribution to its first grain i: -F_ij, and the torque of -F_ij
/// applied at r_i n. Every path adds a pair to its grains through these two.
template <bool kFriction>
[[gnu::always_inline]] inline void add_to_first(const PairContribution& c, std::uint32_t i,
                                                const double* __restrict radius,
                                                double* __restrict fx, double* __restrict fy,
                                                double* __restrict torque) {
  if constexpr (kFriction) torque[i] -= radius[i] * c.tangential;
  fx[i] -= c.fx;
  fy[i] -= c.fy;
}

/// Adds pair (i, j)'s contribution to its second grain j: F_ij = N n + T t, and its torque
/// applied at -r_j n.
template <bool kFriction>
[[gnu::always_inline]] inline void add_to_second(const PairContribution& c, std::uint32_t j,
                                                 const double* __restrict radius,
                                                 double* __restrict fx, double* __restrict fy,
                                                 double* __restrict torque) {
  if constexpr (kFriction) torque[j] -= radius[j] * c.tangential;
  fx[j] += c.fx;
  fy[j] += c.fy;
}

template <bool kFriction>
[[gnu::always_inline]] inline void add_to_both(const PairContribution& c, std::uint32_t i,
                                               std::uint32_t j, const double* __restrict radius,
                                               double* __restrict fx, double* __restrict fy,
                                               double* __restrict torque) {
  add_to_second<kFriction>(c, j, radius, fx, fy, torque);
  add_to_first<kFriction>(c, i, radius, fx, fy, torque);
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
  detail::OverlapTally tally;
  double top_wall_damping = 0;
  PairContribution c;
  for (std::size_t p = 0; p < pair_count; ++p) {
    const std::uint32_t i = first[p], j = second[p];
    if (!pair_contribution<kFriction>(x, y, vx, vy, omega, radius, i, j, length, dt, top_begin,
                                      law, damping[p], history[p], c))
      continue;
    if (c.damps_wall) top_wall_damping += c.wall_damping;
    add_to_both<kFriction>(c, i, j, radius, fx, fy, torque);
    tally.add(c.relative_overlap);
  }
  contacts_out = tally.contacts;
  max_overlap_out = tally.max_overlap();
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

void Simulation::plan_threaded_pairs() {
  detail::ThreadedPairs& s = threaded_pairs_;
  constexpr std::uint32_t kNone = detail::ThreadedPairs::kNone;
  const int threads = team_->size();
  const std::size_t n = grains_.size(), m = pairs_.size();
  const auto flowing = static_cast<std::uint32_t>(grains_.flowing);
  const std::uint32_t* first = pairs_.first.data();
  const std::uint32_t* second = pairs_.second.data();
  // Owned ranges with equal shares of the force stage's cost, each grain's run of pairs (the
  // list is sorted by first grain, and a first grain is always a flowing one) kept in one
  // thread. A pair whose grains touch costs kTouchingCost times one that does not (the
  // contact law, and the velocities and forces of both grains): in the 64 000-grain cell
  // sheared to strain 20, the upper half holds 1.5 times the contacts of the lower half, and
  // equal numbers of pairs gave its thread a 1.33 times longer force stage.
  constexpr double kTouchingCost = 10;
  {
    const GrainState& g = grains_;
    s.cost.resize(m + 1);
    s.cost[0] = 0;
    for (std::size_t p = 0; p < m; ++p) {
      const std::uint32_t i = first[p], j = second[p];
      const double dx = periodic_dx(g.x[j] - g.x[i], length_), dy = g.y[j] - g.y[i];
      const double reach = g.radius[i] + g.radius[j];
      s.cost[p + 1] = s.cost[p] + (dx * dx + dy * dy < reach * reach ? kTouchingCost : 1.0);
    }
  }
  s.grain_begin.assign(threads + 1, flowing);
  s.pair_begin.assign(threads + 1, static_cast<std::uint32_t>(m));
  s.grain_begin[0] = s.pair_begin[0] = 0;
  for (int t = 1; t < threads; ++t) {
    const double share = s.cost[m] * t / threads;
    const auto target = static_cast<std::size_t>(
        std::lower_bound(s.cost.begin() + 1, s.cost.end(), share) - (s.cost.begin() + 1));
    const std::uint32_t grain = std::max(target < m ? first[target] : flowing, s.grain_begin[t - 1]);
    s.grain_begin[t] = grain;
    s.pair_begin[t] = static_cast<std::uint32_t>(std::lower_bound(first, first + m, grain) - first);
  }
  s.cross.clear();
  s.cross_begin.assign(threads + 1, 0);
  for (int t = 0; t < threads; ++t) {
    s.cross_begin[t] = static_cast<std::uint32_t>(s.cross.size());
    for (std::uint32_t p = s.pair_begin[t]; p < s.pair_begin[t + 1]; ++p)
      if (second[p] >= s.grain_begin[t + 1]) s.cross.push_back(p);
  }
  const auto cross_count = static_cast<std::uint32_t>(s.cross.size());
  s.cross_begin[threads] = cross_count;
  s.contribution.resize(cross_count);
  // The owner of a flowing grain: the last range starting at or below it (empty ranges
  // start where the next one does).
  const auto owner = [&](std::uint32_t grain) {
    return static_cast<int>(std::upper_bound(s.grain_begin.begin(), s.grain_begin.end(), grain) -
                            s.grain_begin.begin()) - 1;
  };
  // Mirrored pairs by the second grain's owner, in pair order (a counting sort by thread);
  // the copies: every flowing grain that another thread reads, in grain order, hence
  // grouped by owner.
  s.mirror_begin.assign(threads + 1, 0);
  s.scratch.assign(n, 0);
  for (const std::uint32_t p : s.cross) {
    const std::uint32_t j = second[p];
    if (j >= flowing) continue;
    ++s.mirror_begin[owner(j) + 1];
    s.scratch[j] = s.scratch[first[p]] = 1;
  }
  for (int t = 0; t < threads; ++t) s.mirror_begin[t + 1] += s.mirror_begin[t];
  s.halo_grain.clear();
  for (std::uint32_t k = 0; k < flowing; ++k)
    if (s.scratch[k]) s.halo_grain.push_back(k);
  s.halo.resize(s.halo_grain.size());
  s.scratch.assign(n, kNone);
  for (std::uint32_t h = 0; h < s.halo_grain.size(); ++h) s.scratch[s.halo_grain[h]] = h;
  const std::uint32_t mirrored = s.mirror_begin[threads];
  s.mirror.resize(mirrored);
  s.mirror_halo.resize(mirrored);
  s.mirror_history.resize(mirrored);
  s.cross_halo.resize(cross_count);
  std::vector<std::uint32_t> cursor(s.mirror_begin.begin(), s.mirror_begin.end() - 1);
  for (std::uint32_t c = 0; c < cross_count; ++c) {
    const std::uint32_t p = s.cross[c], j = second[p];
    s.cross_halo[c] = j < flowing ? s.scratch[j] : kNone;
    if (j >= flowing) continue;
    const std::uint32_t k = cursor[owner(j)]++;
    s.mirror[k] = c;
    s.mirror_halo[k] = s.scratch[first[p]];
    s.mirror_history[k] = pairs_.tangential_displacement[p];
  }
  s.halo_begin.resize(threads + 1);
  for (int t = 0; t <= threads; ++t)
    s.halo_begin[t] = static_cast<std::uint32_t>(
        std::lower_bound(s.halo_grain.begin(), s.halo_grain.end(), s.grain_begin[t]) -
        s.halo_grain.begin());
  // Each wall grain's cross pairs in pair order: a counting sort by wall grain.
  const std::size_t walls = n - flowing;
  s.wall_start.assign(walls + 1, 0);
  for (const std::uint32_t p : s.cross)
    if (second[p] >= flowing) ++s.wall_start[second[p] - flowing + 1];
  for (std::size_t w = 0; w < walls; ++w) s.wall_start[w + 1] += s.wall_start[w];
  cursor.assign(s.wall_start.begin(), s.wall_start.end() - 1);
  s.wall_cross.resize(s.wall_start[walls]);
  s.top_cross.clear();
  for (std::uint32_t c = 0; c < cross_count; ++c) {
    const std::uint32_t j = second[s.cross[c]];
    if (j < flowing) continue;
    s.wall_cross[cursor[j - flowing]++] = c;
    if (j >= grains_.top_begin) s.top_cross.push_back(c);
  }
  s.tally.resize(threads);
  s.planned_build = pairs_.builds;
  s.planned_threads = threads;
  s.halo_copied = false;
}

const std::uint32_t* Simulation::owned_ranges() const {
  return team_ && threaded_pairs_.planned_threads == team_->size()
             ? threaded_pairs_.grain_begin.data()
             : nullptr;
}

void Simulation::copy_halo(int chunk) {
  detail::ThreadedPairs& s = threaded_pairs_;
  const GrainState& g = grains_;
  for (std::uint32_t h = s.halo_begin[chunk]; h < s.halo_begin[chunk + 1]; ++h) {
    const std::uint32_t k = s.halo_grain[h];
    s.halo[h] = {g.x[k], g.y[k], g.vx[k], g.vy[k], g.omega[k], g.radius[k]};
  }
}

namespace {

/// The mirrored pairs [begin, end) of one thread: each pair's share on its second grain, one
/// of the thread's own, from the first grain's copy and the thread's copy of the history,
/// added in pair order onto forces that start from +0. Not counted: the pair's owner counts
/// it.
template <bool kFriction>
void mirrored_pair_forces(
    const double* __restrict x, const double* __restrict y, const double* __restrict vx,
    const double* __restrict vy, const double* __restrict omega, const double* __restrict radius,
    double* __restrict fx, double* __restrict fy, double* __restrict torque,
    const std::uint32_t* __restrict second, const double* __restrict damping,
    const std::uint32_t* __restrict cross, const std::uint32_t* __restrict mirror,
    const std::uint32_t* __restrict mirror_halo, double* __restrict mirror_history,
    const detail::HaloGrain* __restrict halo, std::size_t begin, std::size_t end,
    double length, double dt, const ContactConstants law) {
  PairContribution c;
  for (std::size_t k = begin; k < end; ++k) {
    const std::uint32_t p = cross[mirror[k]], j = second[p];
    if (!contribution_with<kFriction>(CopiedGrain{&halo[mirror_halo[k]]},
                                      ColumnGrain{x, y, vx, vy, omega, radius, j}, false, length,
                                      dt, law, damping[p], mirror_history[k], c))
      continue;
    add_to_second<kFriction>(c, j, radius, fx, fy, torque);
  }
}

/// One thread's owned grains [.., grain_end) and their pairs [pair_begin, pair_end), whose
/// cross pairs are [cross_begin, ...): the single pass's loop, where a cross pair reads its
/// second grain from the copy (or a wall grain from the columns, its share kept for the
/// walls' sums) and adds to its first grain only. Every column a plain __restrict
/// parameter, as in contact_forces_single_pass: with the columns reached through structures
/// the loop ran 26% slower.
template <bool kFriction>
void owned_pair_forces(
    const double* __restrict x, const double* __restrict y, const double* __restrict vx,
    const double* __restrict vy, const double* __restrict omega, const double* __restrict radius,
    double* __restrict fx, double* __restrict fy, double* __restrict torque,
    const std::uint32_t* __restrict first, const std::uint32_t* __restrict second,
    const double* __restrict damping, double* __restrict history,
    const std::uint32_t* __restrict cross_halo, const detail::HaloGrain* __restrict halo,
    detail::CrossContribution* __restrict contribution, std::uint32_t grain_end,
    std::size_t pair_begin, std::size_t pair_end, std::size_t cross_begin, double length,
    double dt, std::size_t top_begin, const ContactConstants law,
    detail::OverlapTally& tally_out) {
  constexpr std::uint32_t kNone = detail::ThreadedPairs::kNone;
  std::size_t next_cross = cross_begin;
  detail::OverlapTally tally;  // local: the threads' tallies share a cache line
  PairContribution c;
  for (std::size_t p = pair_begin; p < pair_end; ++p) {
    const std::uint32_t i = first[p], j = second[p];
    if (j >= grain_end) {  // a cross pair
      const std::size_t k = next_cross++;
      const std::uint32_t h = cross_halo[k];
      const ColumnGrain self{x, y, vx, vy, omega, radius, i};
      bool touching;
      if (h != kNone) {
        touching = contribution_with<kFriction>(self, CopiedGrain{&halo[h]}, false, length, dt,
                                                law, damping[p], history[p], c);
      } else {
        touching = contribution_with<kFriction>(self, ColumnGrain{x, y, vx, vy, omega, radius, j},
                                                j >= top_begin, length, dt, law, damping[p],
                                                history[p], c);
        // Zeros where the grains do not touch: a sum from +0 never holds -0, so adding a
        // zero changes no bit. wall_damping is 0 unless damps_wall.
        contribution[k] = touching ? detail::CrossContribution{c.fx, c.fy, c.tangential,
                                                               c.wall_damping}
                                   : detail::CrossContribution{0.0, 0.0, 0.0, 0.0};
      }
      if (!touching) continue;
      add_to_first<kFriction>(c, i, radius, fx, fy, torque);
      tally.add(c.relative_overlap);
      continue;
    }
    if (!pair_contribution<kFriction>(x, y, vx, vy, omega, radius, i, j, length, dt, top_begin,
                                      law, damping[p], history[p], c))
      continue;
    add_to_both<kFriction>(c, i, j, radius, fx, fy, torque);
    tally.add(c.relative_overlap);
  }
  tally_out.merge(tally);
}

}  // namespace

template <bool kFriction>
void Simulation::compute_contact_forces_threaded() {
  detail::ThreadedPairs& s = threaded_pairs_;
  if (s.planned_build != pairs_.builds || s.planned_threads != team_->size()) plan_threaded_pairs();
  // The predictor copies each thread's grains for the others; after a new plan (or with no
  // predictor before, as for the initial accelerations), they are copied here.
  if (!s.halo_copied)
    for (int t = 0; t < team_->size(); ++t) copy_halo(t);
  s.halo_copied = false;  // the next step's predictor copies them again
  GrainState& g = grains_;
  const int chunks = team_->size();
  team_->run(chunks, [&](int chunk, std::size_t, std::size_t) {
    const std::uint32_t begin = s.grain_begin[chunk], end = s.grain_begin[chunk + 1];
    std::fill(g.fx.begin() + begin, g.fx.begin() + end, 0.0);
    std::fill(g.fy.begin() + begin, g.fy.begin() + end, 0.0);
    std::fill(g.torque.begin() + begin, g.torque.begin() + end, 0.0);
    mirrored_pair_forces<kFriction>(
        g.x.data(), g.y.data(), g.vx.data(), g.vy.data(), g.omega.data(), g.radius.data(),
        g.fx.data(), g.fy.data(), g.torque.data(), pairs_.second.data(), pair_damping_.data(),
        s.cross.data(), s.mirror.data(), s.mirror_halo.data(), s.mirror_history.data(),
        s.halo.data(), s.mirror_begin[chunk], s.mirror_begin[chunk + 1], length_, dt_, contact_);
    s.tally[chunk] = {};
    owned_pair_forces<kFriction>(
        g.x.data(), g.y.data(), g.vx.data(), g.vy.data(), g.omega.data(), g.radius.data(),
        g.fx.data(), g.fy.data(), g.torque.data(), pairs_.first.data(), pairs_.second.data(),
        pair_damping_.data(), pairs_.tangential_displacement.data(), s.cross_halo.data(),
        s.halo.data(), s.contribution.data(), end, s.pair_begin[chunk], s.pair_begin[chunk + 1],
        s.cross_begin[chunk], length_, dt_, g.top_begin, contact_, s.tally[chunk]);
  });
  // The wall grains are nobody's: their shares, summed in pair order from +0.
  for (std::size_t w = g.flowing; w < g.size(); ++w) {
    double sx = 0.0, sy = 0.0, st = 0.0;
    for (std::uint32_t e = s.wall_start[w - g.flowing]; e < s.wall_start[w - g.flowing + 1];
         ++e) {
      const detail::CrossContribution& c = s.contribution[s.wall_cross[e]];
      sx += c.fx;
      sy += c.fy;
      if constexpr (kFriction) st -= g.radius[w] * c.tangential;
    }
    g.fx[w] = sx, g.fy[w] = sy, g.torque[w] = st;
  }
  // Counts and maxima do not depend on the order (nor whether the overlaps' sum is a NaN).
  detail::OverlapTally total;
  for (const detail::OverlapTally& tally : s.tally) total.merge(tally);
  // The top wall's damping, summed in pair order as the single pass does.
  double top_wall_damping = 0;
  for (const std::uint32_t k : s.top_cross) top_wall_damping += s.contribution[k].wall_damping;
  contacts_ = total.contacts;
  max_overlap_ = total.max_overlap();
  top_wall_damping_ = top_wall_damping;
}

}  // namespace shearcell
