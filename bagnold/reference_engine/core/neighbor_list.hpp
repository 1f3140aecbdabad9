// Neighbour search of the reference engine: cell lists feeding a half Verlet list with a
// skin, rebuilt when some particle has moved more than skin/2 since the last build.
//
// Geometry: periodic in x (and y in 3D) with lengths lx (, ly), open in z.
//   1. CellGrid::bin wraps every position into the box, x <- x - lx floor(x/lx) (exact for
//      x in [lx, 2 lx): the subtraction has no rounding), and bins particles into cells of
//      side >= d_max + skin (counting sort). It refuses a non-finite position, a box
//      shorter than two cells, and a z span beyond 2^50 cells (an escaped particle: at
//      |z| ~ 2^50 d a double resolves only 1/4 d, so no contact can be resolved there).
//      When the z span holds more cell layers than 2 N + 16 (a particle far above or below
//      the pile), only the occupied layers are numbered, in z order: a cell's neighbours in
//      that numbering include every geometrically adjacent occupied layer (and perhaps
//      farther ones, which the distance test drops), so the list is the same, and the grid
//      costs O(N) memory instead of O(z span) — no crawl over a 1e6-high box. Dense piles
//      never reach that threshold, so their binning is unchanged.
//   2. Every `sort_every` builds the rows are re-sorted by cell (CellGrid::spatial_order,
//      applied by the caller to every per-particle array) for cache locality.
//   3. NeighborList::build lists each pair (i, j) with j > i once, under i, j sorted, when
//      |r_ij| < (d_i + d_j)/2 + skin with the minimum image; fixed-fixed pairs are never
//      listed (bases may overlap). Each entry keeps the periodic image shift of its pair.
//      With T threads, thread t lists rows [N t/T, N (t+1)/T) and the blocks are joined in
//      row order: the same list for every thread count.
// Positions are wrapped only at builds and r12 = x_i - x_j + shift * L is formed from the
// stored shift, so r12 is continuous between builds.
// Rebuild trigger: max_i |x_i - x_i(build)|^2 > (skin/2)^2, with the displacement
// accumulated by the integrator while it drifts (no extra pass over the particles).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <string>
#include <vector>

#include "particles.hpp"
#include "run_status.hpp"
#include "vec.hpp"

namespace bagnold {

struct PeriodicBox {
    double lx, ly;  // ly unused in 2D
};

template <int D>
class CellGrid {
public:
    std::vector<long> particle_cell;  // cell of each row
    long ncx = 1, ncy = 1, ncz = 1;

    // Wraps p.position into the box and bins it; on failure (a status that is not
    // completed, run_status.hpp) the positions may be partly wrapped (a harmless change of
    // image) and nothing else is touched.
    RunStatus bin(Particles& p, const PeriodicBox& box, double skin, long step) {
        const long n = p.count;
        const double lx = box.lx, ly = box.ly;
        double zmin = std::numeric_limits<double>::infinity(), zmax = -zmin, rmax = 0.0;
        for (long i = 0; i < n; ++i) {
            double* x = &p.position[3 * i];
            for (int k = 0; k < 3; ++k)
                if (!std::isfinite(x[k]))
                    return non_finite_failure(CheckedQuantity::position, x[k], p.ids[i], step);
            x[0] -= lx * std::floor(x[0] / lx);
            if (x[0] >= lx) x[0] = 0.0;
            if constexpr (D == 3) {
                x[1] -= ly * std::floor(x[1] / ly);
                if (x[1] >= ly) x[1] = 0.0;
            }
            zmin = std::min(zmin, x[2]);
            zmax = std::max(zmax, x[2]);
            rmax = std::max(rmax, p.radius[i]);
        }
        if (n == 0) zmin = zmax = 0.0;
        const double cell = 2.0 * rmax + skin;
        if (lx < 2.0 * cell)
            return box_failure(CheckedQuantity::lx, lx, 2.0 * cell, step);
        if (D == 3 && ly < 2.0 * cell)
            return box_failure(CheckedQuantity::ly, ly, 2.0 * cell, step);
        ncx = std::max(1L, static_cast<long>(std::floor(lx / cell)));
        ncy = D == 3 ? std::max(1L, static_cast<long>(std::floor(ly / cell))) : 1;
        const double zspan = zmax - zmin;
        constexpr double most_cells = 1125899906842624.0;  // 2^50
        if (zspan / cell > most_cells)
            return escape_failure(zspan, most_cells * cell, step);
        ncz = static_cast<long>(std::floor(zspan / cell)) + 1;
        const bool sparse = ncz > 2 * n + 16;
        std::vector<long> layers;  // occupied z layers, sorted (sparse grids only)
        if (sparse) {
            layers.resize(n);
            for (long i = 0; i < n; ++i)
                layers[i] = static_cast<long>((p.position[3 * i + 2] - zmin) / cell);
            std::sort(layers.begin(), layers.end());
            layers.erase(std::unique(layers.begin(), layers.end()), layers.end());
            ncz = static_cast<long>(layers.size());
        }
        const double wx = lx / ncx, wy = ly / ncy;
        particle_cell.resize(n);
        for (long i = 0; i < n; ++i) {
            const double* x = &p.position[3 * i];
            const long cx = std::min(ncx - 1, static_cast<long>(x[0] / wx));
            long cy = 0;
            if constexpr (D == 3) cy = std::min(ncy - 1, static_cast<long>(x[1] / wy));
            long cz = static_cast<long>((x[2] - zmin) / cell);
            if (sparse)
                cz = std::lower_bound(layers.begin(), layers.end(), cz) - layers.begin();
            cz = std::min(ncz - 1, cz);
            particle_cell[i] = (cz * ncy + cy) * ncx + cx;
        }
        return {};
    }

    long cells() const { return ncx * ncy * ncz; }

    // Rows ordered by cell (stable); empty when that order is the present one.
    std::vector<long> spatial_order() const {
        const long n = static_cast<long>(particle_cell.size());
        std::vector<long> order(n);
        std::iota(order.begin(), order.end(), 0L);
        std::stable_sort(order.begin(), order.end(),
                         [&](long a, long b) { return particle_cell[a] < particle_cell[b]; });
        for (long i = 0; i < n; ++i)
            if (order[i] != i) return order;
        return {};
    }

    void permute(const std::vector<long>& order) { apply_order(particle_cell, order, 1); }

    // Unique neighbour cells of cell c (periodic in x, y; open in z), sorted; returns count.
    int neighbour_cells(long c, long* out) const {
        const long cx = c % ncx, cy = (c / ncx) % ncy, cz = c / (ncx * ncy);
        int m = 0;
        for (long dz = -1; dz <= 1; ++dz) {
            const long z = cz + dz;
            if (z < 0 || z >= ncz) continue;
            for (long dy = (D == 3 ? -1 : 0); dy <= (D == 3 ? 1 : 0); ++dy) {
                const long y = ((cy + dy) % ncy + ncy) % ncy;
                for (long dx = -1; dx <= 1; ++dx) {
                    const long xx = ((cx + dx) % ncx + ncx) % ncx;
                    out[m++] = (z * ncy + y) * ncx + xx;
                }
            }
        }
        std::sort(out, out + m);
        return static_cast<int>(std::unique(out, out + m) - out);
    }
};

// The half Verlet list: for row i, entries [offsets[i], offsets[i + 1]) hold partners
// j > i in increasing order and the periodic image shift of each pair.
template <int D>
class NeighborList {
public:
    std::vector<long> offsets{0};
    std::vector<std::int32_t> partner;
    std::vector<std::int8_t> shift_x, shift_y;  // r12 = x_i - x_j + (shift_x lx, shift_y ly)

    long entries() const { return static_cast<long>(partner.size()); }

    // The force loop's first row of thread t of T (force_loop.hpp): the cuts of the last
    // build when it was made for T threads, else equal row counts. Rows are sorted by cell,
    // z-major, so equal row counts give the bottom thread the compressed, contact-dense
    // rows: in the 100 000-sphere pile of benchmarks/RESULTS.md, 57 400 of the 79 000
    // touching pairs lie in the lower half of the rows. The cuts balance the estimated work
    // instead (split_rows).
    long first_row(int t, int threads) const {
        const long n = static_cast<long>(offsets.size()) - 1;
        if (static_cast<int>(row_split_.size()) == threads + 1) return row_split_[t];
        return n * t / threads;
    }
    bool built() const { return !build_position_.empty(); }
    // Positions (wrapped) at the last build.
    const std::vector<double>& build_position() const { return build_position_; }
    // Where displacements are measured from: the last build, or `current` before any.
    const double* displacement_origin(const double* current) const {
        return build_position_.empty() ? current : build_position_.data();
    }
    bool needs_rebuild() const { return moved_beyond_half_skin_; }

    // max_displacement2: the integrator's largest squared displacement from
    // displacement_origin() (NaN when it met a non-finite one).
    void note_displacement(double max_displacement2, double skin) {
        const double limit = 0.25 * skin * skin;  // (skin/2)^2
        moved_beyond_half_skin_ = build_position_.empty() || !(max_displacement2 <= limit);
    }

    void clear(long count) {
        row_split_.clear();
        offsets.assign(count + 1, 0);
        partner.clear();
        shift_x.clear();
        shift_y.clear();
        build_position_.clear();
        moved_beyond_half_skin_ = true;
    }

    // After a build from `reference` (wrapped positions of an earlier build), measure
    // displacements from it rather than from the positions the build was given.
    void set_build_position(const double* reference, long count) {
        build_position_.assign(reference, reference + 3 * count);
        moved_beyond_half_skin_ = false;
    }

    // Rows [n t/T, n (t+1)/T) are listed by thread t of T into its own arrays and the
    // blocks concatenated in row order, so the list is the same for every thread count.
    void build(const CellGrid<D>& grid, const Particles& p, const PeriodicBox& box,
               double skin, int threads = 1) {
        const long n = p.count;
        const long ncells = grid.cells();
        // Cell binning (counting sort).
        std::vector<long> cell_start(ncells + 1, 0), cell_items(n);
        for (long i = 0; i < n; ++i) ++cell_start[grid.particle_cell[i] + 1];
        for (long c = 0; c < ncells; ++c) cell_start[c + 1] += cell_start[c];
        {
            std::vector<long> fill(cell_start.begin(), cell_start.end() - 1);
            for (long i = 0; i < n; ++i) cell_items[fill[grid.particle_cell[i]]++] = i;
        }
        offsets.assign(n + 1, 0);
        touching_.assign(n, 0);
        threads = std::max(1, threads);
        if (threads == 1) {  // straight into the list's own arrays (no second copy)
            RowBlock whole;
            whole.partner.swap(partner);
            whole.shift_x.swap(shift_x);
            whole.shift_y.swap(shift_y);
            whole.clear();
            list_rows(grid, p, box, skin, cell_start, cell_items, 0, n, whole);
            for (long i = 0; i < n; ++i) offsets[i + 1] += offsets[i];
            partner.swap(whole.partner);
            shift_x.swap(whole.shift_x);
            shift_y.swap(whole.shift_y);
            build_position_ = p.position;
            moved_beyond_half_skin_ = false;
            row_split_.clear();
            return;
        }
        std::vector<RowBlock> blocks(threads);
#pragma omp parallel for num_threads(threads) schedule(static, 1)
        for (int t = 0; t < threads; ++t)
            list_rows(grid, p, box, skin, cell_start, cell_items, n * t / threads,
                      n * (t + 1) / threads, blocks[t]);
        for (long i = 0; i < n; ++i) offsets[i + 1] += offsets[i];  // row sizes -> offsets
        const long total = offsets[n];
        partner.resize(total);
        shift_x.resize(total);
        shift_y.resize(total);
#pragma omp parallel for num_threads(threads) schedule(static, 1)
        for (int t = 0; t < threads; ++t) {
            const long at = offsets[n * t / threads];
            const RowBlock& b = blocks[t];
            std::copy(b.partner.begin(), b.partner.end(), partner.begin() + at);
            std::copy(b.shift_x.begin(), b.shift_x.end(), shift_x.begin() + at);
            std::copy(b.shift_y.begin(), b.shift_y.end(), shift_y.begin() + at);
        }
        build_position_ = p.position;
        moved_beyond_half_skin_ = false;
        split_rows(threads);
    }

    // r12 = x_i - x_j with the image shift of entry k.
    Vec<D> separation(const double* x, const Vec<D>& xi, long j, long k,
                      const PeriodicBox& box) const {
        Vec<D> r12 = xi - Vec<D>::load(x, j);
        r12.x += shift_x[k] * box.lx;
        if constexpr (D == 3) r12.y += shift_y[k] * box.ly;
        return r12;
    }

    // Estimated cost of a row in the pair loop, in units of one list entry that does not
    // touch: a touching pair costs TOUCHING_COST entries (the force law, the Eq 4 history,
    // Coulomb's cut and the scatter to j), a row ROW_COST (its loads and sums). Measured on
    // the 100 000-sphere pile, 3D Hertz, two threads, the pair-loop time of each thread:
    // thread 0 / thread 1 = 1.5-1.7 with the cut by entries alone, 0.88-0.91 at a touching
    // cost of 10, so about 8 balances them (benchmarks/RESULTS.md).
    static constexpr long TOUCHING_COST = 8, ROW_COST = 2;

private:
    std::vector<double> build_position_;
    std::vector<long> row_split_;           // the force loop's T + 1 row cuts
    std::vector<std::int32_t> touching_;    // touching pairs per row at the build

    // Cuts the rows into `threads` contiguous blocks of even estimated pair work (the
    // touching pairs counted at the build's positions, so that a checkpoint's rebuild from
    // them cuts the same rows and a resumed run keeps its bits).
    void split_rows(int threads) {
        const long n = static_cast<long>(offsets.size()) - 1;
        auto cost = [&](long i) {
            return ROW_COST + (offsets[i + 1] - offsets[i]) + TOUCHING_COST * touching_[i];
        };
        long total = 0;
        for (long i = 0; i < n; ++i) total += cost(i);
        row_split_.assign(threads + 1, n);
        row_split_[0] = 0;
        long done = 0;
        int t = 1;
        for (long i = 0; i < n && t < threads; ++i) {
            // thread t starts at the first row whose preceding work reaches t/T of the total
            while (t < threads && done * threads >= total * t) row_split_[t++] = i;
            done += cost(i);
        }
    }

    // The entries of a block of consecutive rows.
    struct RowBlock {
        std::vector<std::int32_t> partner;
        std::vector<std::int8_t> shift_x, shift_y;
        void clear() {
            partner.clear();
            shift_x.clear();
            shift_y.clear();
        }
    };

    // Lists rows [begin, end) into `out`; stores each row's size in offsets[i + 1].
    void list_rows(const CellGrid<D>& grid, const Particles& p, const PeriodicBox& box,
                   double skin, const std::vector<long>& cell_start,
                   const std::vector<long>& cell_items, long begin, long end,
                   RowBlock& out) {
        const double lx = box.lx, ly = box.ly;
        const double half_lx = 0.5 * lx, half_ly = 0.5 * ly;
        long stencil[27];
        long stencil_cell = -1;
        int stencil_size = 0;
        struct Entry {
            std::int32_t j;
            std::int8_t sx, sy;
        };
        std::vector<Entry> row;
        for (long i = begin; i < end; ++i) {
            const long c = grid.particle_cell[i];
            if (c != stencil_cell) {
                stencil_size = grid.neighbour_cells(c, stencil);
                stencil_cell = c;
            }
            row.clear();
            std::int32_t touching = 0;
            const double* pi = &p.position[3 * i];
            for (int s = 0; s < stencil_size; ++s) {
                const long cc = stencil[s];
                for (long q = cell_start[cc]; q < cell_start[cc + 1]; ++q) {
                    const long j = cell_items[q];
                    if (j <= i) continue;
                    if (p.fixed[i] && p.fixed[j]) continue;  // fixed particles never interact
                    const double* pj = &p.position[3 * j];
                    double dx = pi[0] - pj[0];
                    std::int8_t sx = 0, sy = 0;
                    if (dx > half_lx) sx = -1;
                    else if (dx < -half_lx) sx = 1;
                    dx += sx * lx;
                    double dy = 0.0;
                    if constexpr (D == 3) {
                        dy = pi[1] - pj[1];
                        if (dy > half_ly) sy = -1;
                        else if (dy < -half_ly) sy = 1;
                        dy += sy * ly;
                    }
                    const double dz = pi[2] - pj[2];
                    const double sum_r = p.radius[i] + p.radius[j];
                    const double cutoff = sum_r + skin;
                    const double dist2 = dx * dx + dy * dy + dz * dz;
                    if (dist2 < cutoff * cutoff) {
                        row.push_back({static_cast<std::int32_t>(j), sx, sy});
                        touching += dist2 < sum_r * sum_r;
                    }
                }
            }
            std::sort(row.begin(), row.end(),
                      [](const Entry& a, const Entry& b) { return a.j < b.j; });
            for (const Entry& e : row) {
                out.partner.push_back(e.j);
                out.shift_x.push_back(e.sx);
                out.shift_y.push_back(e.sy);
            }
            offsets[i + 1] = static_cast<long>(row.size());
            touching_[i] = touching;
        }
    }
    bool moved_beyond_half_skin_ = true;
};

}  // namespace bagnold
