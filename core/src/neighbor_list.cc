#include "shearcell/core/neighbor_list.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <string>

#include "thread_team.h"

namespace shearcell {

void NeighborList::build(const GrainState& grains, double length, double skin_width,
                         double shear_offset, double height) {
  skin = skin_width;
  reference_offset = shear_offset;
  reference_height = height;
  const std::size_t n = grains.size();
  if (n == 0) {
    first.clear(), second.clear(), tangential_displacement.clear();
    reference_x.clear(), reference_y.clear();
    ++builds;
    return;
  }
  double max_radius = 0, y_min = INFINITY, y_max = -INFINITY;
  for (std::size_t i = 0; i < n; ++i) {
    max_radius = std::max(max_radius, grains.radius[i]);
    y_min = std::min(y_min, grains.y[i]);
    y_max = std::max(y_max, grains.y[i]);
  }
  if (!std::isfinite(y_min) || !std::isfinite(y_max) || y_max - y_min > 1e3 * length + 1e6)
    throw std::range_error("grains are spread over y in [" + std::to_string(y_min) + ", " +
                           std::to_string(y_max) + "], too far apart for a neighbour grid");
  max_contact_distance = 2 * max_radius;
  // A cell at least as wide as the longest pair cutoff: neighbours lie in adjacent cells.
  const double cutoff = 2 * max_radius + skin;
  const int nx = static_cast<int>(std::floor(length / cutoff));
  if (nx < 3)
    throw std::invalid_argument("cell length " + std::to_string(length) +
                                " is too short for the neighbour grid (need 3 cutoffs)");
  const double cell_x = length / nx;
  const int ny = static_cast<int>(std::floor((y_max - y_min) / cutoff)) + 1;
  const std::size_t cells = static_cast<std::size_t>(nx) * ny;

  // Counting sort of grains into cells.
  grain_cell_.resize(n);
  cell_start_.assign(cells + 1, 0);
  for (std::size_t i = 0; i < n; ++i) {
    int cx = static_cast<int>(grains.x[i] / cell_x);
    cx = std::clamp(cx, 0, nx - 1);
    const int cy = std::min(static_cast<int>((grains.y[i] - y_min) / cutoff), ny - 1);
    grain_cell_[i] = static_cast<std::uint32_t>(cy * nx + cx);
    ++cell_start_[grain_cell_[i] + 1];
  }
  std::partial_sum(cell_start_.begin(), cell_start_.end(), cell_start_.begin());
  cell_grains_.resize(n);
  {
    std::vector<std::uint32_t>& cursor = order_;
    cursor.assign(cell_start_.begin(), cell_start_.end() - 1);
    for (std::size_t i = 0; i < n; ++i)
      cell_grains_[cursor[grain_cell_[i]]++] = static_cast<std::uint32_t>(i);
  }

  // Keep the old list's keys and history for the merge.
  old_keys_.resize(first.size());
  for (std::size_t p = 0; p < first.size(); ++p)
    old_keys_[p] = (std::uint64_t{first[p]} << 32) | second[p];
  old_history_.swap(tangential_displacement);

  keys_.clear();
  const std::size_t flowing = grains.flowing;
  auto consider = [&](std::uint32_t i, std::uint32_t j) {
    if (i >= flowing && j >= flowing) return;  // two wall grains never interact
    const double dx = periodic_dx(grains.x[j] - grains.x[i], length);
    const double dy = grains.y[j] - grains.y[i];
    const double reach = grains.radius[i] + grains.radius[j] + skin;
    if (dx * dx + dy * dy >= reach * reach) return;
    const auto [a, b] = std::minmax(i, j);
    keys_.push_back((std::uint64_t{a} << 32) | b);
  };
  // Half stencil: own cell (pairs once), then right, upper-left, up, upper-right.
  static constexpr int kStencil[4][2] = {{1, 0}, {-1, 1}, {0, 1}, {1, 1}};
  for (int cy = 0; cy < ny; ++cy) {
    for (int cx = 0; cx < nx; ++cx) {
      const std::size_t c = static_cast<std::size_t>(cy) * nx + cx;
      for (std::uint32_t a = cell_start_[c]; a < cell_start_[c + 1]; ++a) {
        const std::uint32_t i = cell_grains_[a];
        for (std::uint32_t b = a + 1; b < cell_start_[c + 1]; ++b) consider(i, cell_grains_[b]);
        for (const auto& s : kStencil) {
          const int ox = (cx + s[0] + nx) % nx;
          const int oy = cy + s[1];
          if (oy >= ny) continue;
          const std::size_t o = static_cast<std::size_t>(oy) * nx + ox;
          for (std::uint32_t b = cell_start_[o]; b < cell_start_[o + 1]; ++b)
            consider(i, cell_grains_[b]);
        }
      }
    }
  }
  std::sort(keys_.begin(), keys_.end());

  // Merge: old and new keys are both sorted.
  const std::size_t m = keys_.size();
  first.resize(m);
  second.resize(m);
  tangential_displacement.assign(m, 0.0);
  std::size_t q = 0;
  for (std::size_t p = 0; p < m; ++p) {
    const std::uint64_t key = keys_[p];
    first[p] = static_cast<std::uint32_t>(key >> 32);
    second[p] = static_cast<std::uint32_t>(key & 0xffffffffu);
    while (q < old_keys_.size() && old_keys_[q] < key) ++q;
    if (q < old_keys_.size() && old_keys_[q] == key) tangential_displacement[p] = old_history_[q];
  }

  reference_x.assign(grains.x.begin(), grains.x.end());
  reference_y.assign(grains.y.begin(), grains.y.end());
  ++builds;
}

namespace {

/// The largest squared displacement over grains [begin, end), net of the affine shear gamma y
/// along x. Branch-free (periodic_dx as selects, no early exit) so that it vectorises: with
/// an early exit the check was 8% of a step. A plain function with by-value constants: in a
/// lambda capturing by reference the loop reloaded them and spilled its maximum every pass.
double largest_displacement2(const double* __restrict x, const double* __restrict y,
                             const double* __restrict x0, const double* __restrict y0,
                             std::size_t begin, std::size_t end, double gamma, double length) {
  const double half_length = 0.5 * length;
  double largest = 0;
#pragma omp simd reduction(max : largest)
  for (std::size_t i = begin; i < end; ++i) {
    double dx = x[i] - x0[i] - gamma * y0[i];
    dx = dx > half_length ? dx - length : dx;
    dx = dx < -half_length ? dx + length : dx;
    const double dy = y[i] - y0[i];
    largest = std::max(largest, dx * dx + dy * dy);  // a NaN is left to the guard
  }
  return largest;
}

}  // namespace

bool NeighborList::needs_rebuild(const GrainState& grains, double length, double shear_offset,
                                 detail::ThreadTeam* team, const std::uint32_t* owned) const {
  if (reference_x.size() != grains.size()) return true;
  // The affine shear since the build, u = gamma y along x.
  const double gamma = reference_height > 0
                           ? periodic_dx(shear_offset - reference_offset, length) / reference_height
                           : 0.0;
  const double shrink = 1.0 - (std::sqrt(1.0 + 0.25 * gamma * gamma) - 0.5 * std::abs(gamma));
  const double margin = skin - shrink * (max_contact_distance + skin);
  if (margin <= 0) return true;
  const double limit2 = 0.25 * margin * margin;
  const std::size_t n = grains.size();
  const auto largest_move2 = [&](std::size_t begin, std::size_t end) {
    return largest_displacement2(grains.x.data(), grains.y.data(), reference_x.data(),
                                 reference_y.data(), begin, end, gamma, length);
  };
  if (team) {
    std::vector<double>& largest = chunk_largest_move2_;
    largest.assign(team->size(), 0.0);
    const int last = team->size() - 1;
    team->run(n, [&](int chunk, std::size_t begin, std::size_t end) {
      if (owned) begin = owned[chunk], end = chunk == last ? n : owned[chunk + 1];
      largest[chunk] = largest_move2(begin, end);
    });
    return *std::max_element(largest.begin(), largest.end()) > limit2;
  }
  return largest_move2(0, n) > limit2;
}

}  // namespace shearcell
