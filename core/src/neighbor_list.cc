#include "shearcell/core/neighbor_list.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <string>

#include "thread_team.h"

namespace shearcell {

void NeighborList::build(const GrainState& grains, double length, double skin_width,
                         double shear_offset, double height, detail::ThreadTeam* team) {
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

  // Each flowing grain i's pairs (i, j > i), from the 3 x 3 cells around its own, sorted by
  // j: grains in index order give the list in (first, second) order without sorting it. A
  // pair whose first grain is a wall's would join two wall grains, which never interact.
  // The candidates' positions and radii are read from copies in cell order, one scan per row
  // of three cells, and kept without a branch: which candidates are numbered above i, and
  // which are in reach, follow no pattern a branch predictor could learn. At 16 000 grains
  // (bench_stages): with branches, cell by cell, 2.8 ms a build; without, 2.2 ms; by rows,
  // 1.2 ms (2.6 ms for the former half stencil and sort of all keys).
  // With a team, each thread lists the pairs of one range of first grains, and merges them
  // with the old list: the same list as one thread's.
  cell_x_.resize(n), cell_y_.resize(n), cell_radius_.resize(n);
  std::uint32_t fullest = 0;
  for (std::size_t c = 0; c < cells; ++c)
    fullest = std::max(fullest, cell_start_[c + 1] - cell_start_[c]);
  for (std::size_t b = 0; b < n; ++b) {
    const std::uint32_t k = cell_grains_[b];
    cell_x_[b] = grains.x[k], cell_y_[b] = grains.y[k], cell_radius_[b] = grains.radius[k];
  }
  const int chunks = team ? team->size() : 1;
  chunk_keys_.resize(chunks);
  chunk_found_.resize(chunks);
  const auto flowing = static_cast<std::uint32_t>(grains.flowing);
  const double half_length = 0.5 * length;
  const auto list_range = [&](int chunk, std::size_t range_begin, std::size_t range_end) {
    // Local vectors: the threads' vectors lie side by side, and a push_back on each would
    // bounce their shared cache line between cores.
    std::vector<std::uint64_t> keys;
    keys.swap(chunk_keys_[chunk]);
    keys.clear();
    std::vector<std::uint32_t>& found_buffer = chunk_found_[chunk];
    found_buffer.resize(9 * std::size_t{fullest} + 1);
    std::uint32_t* found = found_buffer.data();
    for (auto i = static_cast<std::uint32_t>(range_begin); i < range_end; ++i) {
      const std::uint32_t cell = grain_cell_[i];
      const int cx = static_cast<int>(cell % nx), cy = static_cast<int>(cell / nx);
      const double xi = grains.x[i], yi = grains.y[i], ri = grains.radius[i];
      std::size_t count = 0;
      const auto scan = [&](std::uint32_t begin, std::uint32_t end) {
        for (std::uint32_t b = begin; b < end; ++b) {
          const std::uint32_t j = cell_grains_[b];
          const double dx = periodic_dx_selects(cell_x_[b] - xi, half_length, length);
          const double dy = cell_y_[b] - yi;
          const double reach = ri + cell_radius_[b] + skin;
          found[count] = j;
          count += static_cast<std::size_t>((j > i) & (dx * dx + dy * dy < reach * reach));
        }
      };
      // The three cells of a row are contiguous in cell order but where the row wraps.
      for (int oy = std::max(cy - 1, 0); oy <= std::min(cy + 1, ny - 1); ++oy) {
        const std::size_t row = static_cast<std::size_t>(oy) * nx;
        if (cx == 0) {
          scan(cell_start_[row], cell_start_[row + 2]);
          scan(cell_start_[row + nx - 1], cell_start_[row + nx]);
        } else if (cx == nx - 1) {
          scan(cell_start_[row], cell_start_[row + 1]);
          scan(cell_start_[row + nx - 2], cell_start_[row + nx]);
        } else {
          scan(cell_start_[row + cx - 1], cell_start_[row + cx + 2]);
        }
      }
      std::sort(found, found + count);
      for (std::size_t k = 0; k < count; ++k) keys.push_back((std::uint64_t{i} << 32) | found[k]);
    }
    keys.swap(chunk_keys_[chunk]);
  };
  if (team)
    team->run(flowing, list_range);
  else
    list_range(0, 0, flowing);

  // Merge: old and new keys are both sorted.
  chunk_offset_.assign(chunks + 1, 0);
  for (int c = 0; c < chunks; ++c) chunk_offset_[c + 1] = chunk_offset_[c] + chunk_keys_[c].size();
  const std::size_t m = chunk_offset_[chunks];
  first.resize(m);
  second.resize(m);
  tangential_displacement.resize(m);
  const auto merge_range = [&](int chunk, std::size_t, std::size_t) {
    const std::vector<std::uint64_t>& keys = chunk_keys_[chunk];
    if (keys.empty()) return;
    std::size_t q = static_cast<std::size_t>(
        std::lower_bound(old_keys_.begin(), old_keys_.end(), keys.front()) - old_keys_.begin());
    for (std::size_t k = 0, p = chunk_offset_[chunk]; k < keys.size(); ++k, ++p) {
      const std::uint64_t key = keys[k];
      first[p] = static_cast<std::uint32_t>(key >> 32);
      second[p] = static_cast<std::uint32_t>(key & 0xffffffffu);
      while (q < old_keys_.size() && old_keys_[q] < key) ++q;
      tangential_displacement[p] =
          q < old_keys_.size() && old_keys_[q] == key ? old_history_[q] : 0.0;
    }
  };
  if (team)
    team->run(chunks, merge_range);
  else
    merge_range(0, 0, 1);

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
    const double dx = periodic_dx_selects(x[i] - x0[i] - gamma * y0[i], half_length, length);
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
