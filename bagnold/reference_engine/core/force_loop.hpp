// The force evaluation of one step: the body force (Eq 7) on every particle, then the
// contact law (contact_law.hpp, tangential.hpp) on every pair of the neighbour list.
//
//   F_i = m_i g + sum_j F_ij,   T_i = sum_j (-a_i n_ij) x F_t,ij                  (Eqs 5-7)
//
// with g = (gravity_x, 0, gravity_z) (the chute's tilt is in the direction of g), F_ij the
// contact force on i by j (Newton's third law gives F_ji = -F_ij; the torque on j is
// (-a_j n_ji) x F_t,ji = (-a_j n_ij) x F_t,ij) and a_i the lever arm of contact_law.hpp.
// A pair with |r12| >= (d1 + d2)/2 is not in contact: its u_t is discarded.
//
// The loop is a template over the dimension, the law, the tangential policy and whether
// contacts are recorded on this step, so it has no virtual call and no branch on any of
// them; the one runtime switch inside, clamp_attractive, compiles to a select.
//
// Threads (OpenMP): contiguous ranges of rows per thread, cut at each list build for even
// estimated work (NeighborList::first_row). Thread 0 accumulates into F, T
// themselves, threads 1..T-1 into their own buffers (each zeroes its own), summed
// afterwards in thread order, so results are bitwise reproducible for a fixed thread count.
// The list is a half list with partners j > i (neighbor_list.hpp), so thread t, whose rows
// start at b_t, writes only particles j >= b_t: it zeroes, and the reduction reads, only
// that window of its buffer (with two threads, half of the traffic of whole buffers).
//
// Mixed precision (`[run] precision = "mixed"`, the Mixed template flag): each thread's rows
// are walked in double to find the touching pairs, which are compacted, in list order, into
// a float batch (mixed_kernel.hpp); the batch kernel runs Eqs 1-6 in SIMD lanes, and its
// forces, torques and u_t are scattered back in double in the same order, so the reduction
// order, and so the bits, are fixed for a thread count. Only laws and tangential models with
// a float kernel (mixed_kernel_law, Tangential::mixed_kind) are compiled with it.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "contact_history.hpp"
#include "contact_law.hpp"
#include "integrators.hpp"
#include "mixed_kernel.hpp"
#include "neighbor_list.hpp"
#include "particles.hpp"
#include "vec.hpp"

namespace bagnold {

struct StepStats {
    double max_overlap = 0.0;  // NaN if some overlap was NaN
    long contacts = 0;
};

// Contacts of one force evaluation, in pair-loop order: rows i, j, force on i by j, branch
// r_i - r_j and overlap (vectors as rows of 3; y = 0 in 2D).
struct ContactRecords {
    std::vector<std::int64_t> i, j;
    std::vector<double> force, branch, overlap;

    void clear() {
        i.clear();
        j.clear();
        force.clear();
        branch.clear();
        overlap.clear();
    }
    void append(const ContactRecords& o) {
        i.insert(i.end(), o.i.begin(), o.i.end());
        j.insert(j.end(), o.j.begin(), o.j.end());
        force.insert(force.end(), o.force.begin(), o.force.end());
        branch.insert(branch.end(), o.branch.begin(), o.branch.end());
        overlap.insert(overlap.end(), o.overlap.begin(), o.overlap.end());
    }
};

// What one force evaluation reads besides the particles, the list and the history.
struct ForceInputs {
    ContactParameters contact;
    PeriodicBox box;
    double gravity_x, gravity_z;
    double dt;  // of the Eq 4 increment; 0 when forces are evaluated without a time step
    ForceVelocities velocities;
    int threads;
};

// Whether a law has a float kernel (mixed_kernel.cpp): it says which factor it uses,
// `mixed_factor_is_sqrt` (false: f = 1).
template <class Law, class = void>
struct mixed_kernel_law : std::false_type {};
template <class Law>
struct mixed_kernel_law<Law, std::void_t<decltype(Law::mixed_factor_is_sqrt)>>
    : std::true_type {};
// Whether a tangential model has one (it gives its batch kind, `mixed_kind`).
template <class Tangential, class = void>
struct mixed_kernel_tangential : std::false_type {};
template <class Tangential>
struct mixed_kernel_tangential<Tangential, std::void_t<decltype(Tangential::mixed_kind)>>
    : std::true_type {};
template <class Law, class Tangential>
inline constexpr bool has_mixed_kernel =
    mixed_kernel_law<Law>::value && mixed_kernel_tangential<Tangential>::value;

// The arrays a pair loop reads, unpacked once per call (structured bindings below keep them
// as locals: force stores through double* could otherwise alias them and force a reload of
// each on every contact).
template <int D>
struct PairLoopArrays {
    const double *x, *rad, *inv_rad, *inv_m;
    const long* offsets;
    const std::int32_t* partner;
    const std::int8_t *shift_x, *shift_y;
    const double *v_now, *w_now, *v_avg, *w_avg;
    Vec<D>* history;
};

template <int D>
inline PairLoopArrays<D> pair_loop_arrays(const Particles& p, const NeighborList<D>& list,
                                          ContactHistory<D>& hist, const ForceInputs& in) {
    return {p.position.data(),  p.radius.data(),      p.inv_radius.data(),
            p.inv_mass.data(),  list.offsets.data(),  list.partner.data(),
            list.shift_x.data(), list.shift_y.data(), in.velocities.velocity_now,
            in.velocities.omega_now, in.velocities.velocity_step_mean,
            in.velocities.omega_step_mean, hist.displacement.data()};
}

// Touching pairs per mixed batch: the batch's float streams stay in the L1/L2 caches.
inline constexpr std::size_t MIXED_BATCH_PAIRS = 256;

template <int D, class Law, class Tangential, bool Mixed = false>
class ForceLoop {
    static constexpr bool has_history = Tangential::has_history;
    static_assert(!Mixed || has_mixed_kernel<Law, Tangential>,
                  "precision 'mixed' is compiled only for laws and tangential models with a "
                  "float kernel");

public:
    // Fills p.force, p.torque; with Record, also `records`.
    template <bool Record>
    StepStats compute(Particles& p, const NeighborList<D>& list, ContactHistory<D>& history,
                      const ForceInputs& in, ContactRecords& records) {
        const int nthreads = in.threads;
        const long n = p.count;
        const Vec<3> g{in.gravity_x, 0.0, in.gravity_z};
#pragma omp parallel for num_threads(nthreads) if (nthreads > 1) schedule(static)
        for (long i = 0; i < n; ++i) {  // body force, Eq 7 (gravity_mass = 0 when fixed)
            p.force[3 * i] = p.gravity_mass[i] * g.x;
            p.force[3 * i + 1] = 0.0;
            p.force[3 * i + 2] = p.gravity_mass[i] * g.z;
            p.torque[3 * i] = p.torque[3 * i + 1] = p.torque[3 * i + 2] = 0.0;
        }
        if constexpr (Record) records.clear();
        if constexpr (Mixed) {
            if (batches_.size() != static_cast<size_t>(nthreads)) batches_.resize(nthreads);
            if (kernel_ == nullptr) kernel_ = mixed_batch_function();
        }
        if (nthreads == 1)
            return ranges<Record>(p, list, history, in, 0, n, p.force.data(), p.torque.data(),
                                  records, 0);
        StepStats total;
#ifdef _OPENMP
        const long n3 = 3 * n;
        const size_t buffer_size = static_cast<size_t>(nthreads - 1) * n3;
        if (thread_force_.size() != buffer_size) {
            thread_force_.resize(buffer_size);
            thread_torque_.resize(buffer_size);
        }
        std::vector<StepStats> stats(nthreads);
        std::vector<ContactRecords> thread_records(nthreads);
#pragma omp parallel num_threads(nthreads)
        {
            const int t = omp_get_thread_num();
            const long begin = list.first_row(t, nthreads);
            const long end = list.first_row(t + 1, nthreads);
            double* f_out = p.force.data();
            double* t_out = p.torque.data();
            if (t > 0) {  // its window only: it never writes below its first row
                f_out = &thread_force_[size_t(t - 1) * n3];
                t_out = &thread_torque_[size_t(t - 1) * n3];
                std::fill(f_out + 3 * begin, f_out + n3, 0.0);
                std::fill(t_out + 3 * begin, t_out + n3, 0.0);
            }
            stats[t] = ranges<Record>(p, list, history, in, begin, end, f_out, t_out,
                                      thread_records[t], t);
        }
        // Only [b_1, N) can have a buffered part, and particle j only from the threads
        // whose first row b_t <= j: summed in thread order, as for every particle before.
        std::vector<long> window_start(nthreads);  // 3 b_t, formed once, not per element
        for (int t = 0; t < nthreads; ++t) window_start[t] = 3 * list.first_row(t, nthreads);
        const long* const window = window_start.data();
#pragma omp parallel for num_threads(nthreads) schedule(static)
        for (long k = window[1]; k < n3; ++k) {
            double fs = p.force[k], ts = p.torque[k];
            for (int t = 1; t < nthreads && window[t] <= k; ++t) {
                fs += thread_force_[size_t(t - 1) * n3 + k];
                ts += thread_torque_[size_t(t - 1) * n3 + k];
            }
            p.force[k] = fs;
            p.torque[k] = ts;
        }
        for (int t = 0; t < nthreads; ++t) {
            total.max_overlap = std::max(total.max_overlap, stats[t].max_overlap);
            if (!std::isfinite(stats[t].max_overlap)) total.max_overlap = stats[t].max_overlap;
            total.contacts += stats[t].contacts;
            if constexpr (Record) records.append(thread_records[t]);
        }
#endif
        return total;
    }

    void release_buffers() {
        thread_force_.clear();
        thread_torque_.clear();
        batches_.clear();
    }

    // Elastic energy stored in the contacts: normal springs and, with history, the
    // tangential spring (Tangential::spring_energy: (ks f/2) |u_t|^2 for Eqs 4, 6).
    static double contact_energy(const Particles& p, const NeighborList<D>& list,
                                 const ContactHistory<D>& history, const ContactParameters& c,
                                 const PeriodicBox& box) {
        double e = 0.0;
        const double* x = p.position.data();
        for (long i = 0; i < p.count; ++i) {
            const Vec<D> xi = Vec<D>::load(x, i);
            for (long k = list.offsets[i]; k < list.offsets[i + 1]; ++k) {
                const long j = list.partner[k];
                const Vec<D> r12 = list.separation(x, xi, j, k, box);
                const double sum_r = p.radius[i] + p.radius[j];
                const double dist2 = norm2(r12);
                if (dist2 >= sum_r * sum_r) continue;
                const double overlap = sum_r - std::sqrt(dist2);
                const double inv_deff =
                    (p.radius[i] + p.radius[j]) / (4.0 * p.radius[i] * p.radius[j]);
                e += Law::normal_energy(c.kn, overlap, inv_deff);
                if constexpr (has_history) {
                    const double f = Law::factor(overlap, inv_deff);
                    e += Tangential::spring_energy(c.ks, f, history.displacement[k]);
                }
            }
        }
        return e;
    }

private:
    std::vector<double> thread_force_, thread_torque_;  // threads 1..T-1

    // Mixed precision: one batch per thread, and the kernel of this build's processor.
    struct MixedScratch {
        mixed::Batch batch;
        std::vector<long> entry;                 // list entry k of each batch pair
        std::vector<std::int32_t> first, second;  // rows i, j
    };
    std::vector<MixedScratch> batches_;
    mixed::BatchFunction kernel_ = nullptr;

    static mixed::BatchFunction mixed_batch_function() {
        if constexpr (Mixed) {
            return mixed::batch_function(D, Law::mixed_factor_is_sqrt,
                                         static_cast<mixed::Tangential>(Tangential::mixed_kind),
                                         mixed::portable_requested());
        } else {
            return nullptr;
        }
    }

    template <bool Record>
    StepStats ranges(const Particles& p, const NeighborList<D>& list, ContactHistory<D>& hist,
                     const ForceInputs& in, long begin, long end, double* f_out, double* t_out,
                     ContactRecords& records, int thread) {
        if constexpr (Mixed)
            return mixed_range<Record>(p, list, hist, in, begin, end, f_out, t_out, records,
                                       batches_[thread], kernel_);
        else
            return pair_range<Record>(p, list, hist, in, begin, end, f_out, t_out, records);
    }

    // The mixed-precision rows [begin, end): touching pairs gathered in double, rounded into
    // the batch's float streams, run by `kernel`, scattered back in double in list order.
    template <bool Record>
    static StepStats mixed_range(const Particles& p, const NeighborList<D>& list,
                                 ContactHistory<D>& hist, const ForceInputs& in, long begin,
                                 long end, double* f_out, double* t_out, ContactRecords& records,
                                 MixedScratch& scratch, mixed::BatchFunction kernel) {
        using namespace mixed;
        StepStats stats;
        const ContactParameters& c = in.contact;
        const Parameters params{static_cast<float>(c.kn),    static_cast<float>(c.ks),
                                static_cast<float>(c.tau_n), static_cast<float>(c.tau_s),
                                static_cast<float>(c.mu),    static_cast<float>(in.dt),
                                c.clamp_attractive};
        constexpr bool damped = Tangential::mixed_kind == ELASTIC_DAMPED;
        const double lx = in.box.lx, ly = in.box.ly;
        // named, not bound: the batch's lambdas capture it (C++17 cannot capture a binding)
        const PairLoopArrays<D> a = pair_loop_arrays(p, list, hist, in);
        Batch& b = scratch.batch;
        b.count = 0;

        auto flush = [&]() {
            if (b.count == 0) return;
            kernel(b, params);
            const float* fx = b.stream(FX);
            const float* fy = b.stream(FY);
            const float* fz = b.stream(FZ);
            const float* tx = b.stream(TX);
            const float* ty = b.stream(TY);
            const float* tz = b.stream(TZ);
            const float* ux = b.stream(UX);
            const float* uy = b.stream(UY);
            const float* uz = b.stream(UZ);
            const float* ov = b.stream(OVERLAP);
            long row = -1;
            Vec<D> force_i{};
            Spin<D> torque_i{};
            for (size_t e = 0; e < b.count; ++e) {
                const long i = scratch.first[e], j = scratch.second[e];
                if (i != row) {  // pairs come grouped by row, in list order
                    if (row >= 0) {
                        force_i.add_to(f_out, row);
                        torque_i.add_to(t_out, row);
                    }
                    row = i;
                    force_i = Vec<D>{};
                    torque_i = Spin<D>{};
                }
                Vec<D> f12;
                f12.x = fx[e];
                f12.z = fz[e];
                if constexpr (D == 3) f12.y = fy[e];
                force_i += f12;
                f12.sub_from(f_out, j);
                const double overlap = ov[e];
                if constexpr (has_history) {
                    Spin<D> n_cross_ft;
                    n_cross_ft.y = ty[e];
                    if constexpr (D == 3) {
                        n_cross_ft.x = tx[e];
                        n_cross_ft.z = tz[e];
                    }
                    torque_i += n_cross_ft * (-(a.rad[i] - 0.5 * overlap));
                    (n_cross_ft * (-(a.rad[j] - 0.5 * overlap))).add_to(t_out, j);
                    Vec<D>& u = a.history[scratch.entry[e]];
                    u.x = ux[e];
                    u.z = uz[e];
                    if constexpr (D == 3) u.y = uy[e];
                }
                ++stats.contacts;
                if (!(overlap <= stats.max_overlap)) stats.max_overlap = overlap;
                if constexpr (Record) {
                    records.i.push_back(i);
                    records.j.push_back(j);
                    const size_t m = records.overlap.size();
                    records.overlap.push_back(overlap);
                    records.force.resize(3 * (m + 1), 0.0);
                    records.branch.resize(3 * (m + 1), 0.0);
                    f12.store(records.force.data(), static_cast<long>(m));
                    Vec<D> r12;
                    r12.x = b.stream(RX)[e];
                    r12.z = b.stream(RZ)[e];
                    if constexpr (D == 3) r12.y = b.stream(RY)[e];
                    r12.store(records.branch.data(), static_cast<long>(m));
                }
            }
            if (row >= 0) {
                force_i.add_to(f_out, row);
                torque_i.add_to(t_out, row);
            }
            b.count = 0;
        };

        for (long i = begin; i < end; ++i) {
            const long k_begin = a.offsets[i], k_end = a.offsets[i + 1];
            if (k_begin == k_end) continue;
            const size_t row_length = static_cast<size_t>(k_end - k_begin);
            if (b.count + row_length > b.capacity) {
                flush();
                b.reserve(std::max(MIXED_BATCH_PAIRS, row_length) + MIXED_BATCH_PAIRS / 8);
                scratch.entry.resize(b.capacity);
                scratch.first.resize(b.capacity);
                scratch.second.resize(b.capacity);
            }
            const Vec<D> xi = Vec<D>::load(a.x, i);
            const double ri_radius = a.rad[i], inv_ri = a.inv_rad[i];
            for (long k = k_begin; k < k_end; ++k) {
                const long j = a.partner[k];
                Vec<D> r12 = xi - Vec<D>::load(a.x, j);
                r12.x += a.shift_x[k] * lx;
                if constexpr (D == 3) r12.y += a.shift_y[k] * ly;
                const double sum_r = ri_radius + a.rad[j];
                if (norm2(r12) >= sum_r * sum_r) {
                    if constexpr (has_history) a.history[k] = Vec<D>{};  // contact ended
                    continue;
                }
                const size_t e = b.count++;
                scratch.entry[e] = k;
                scratch.first[e] = static_cast<std::int32_t>(i);
                scratch.second[e] = static_cast<std::int32_t>(j);
                auto put = [&](int stream, double value) {
                    b.stream(stream)[e] = static_cast<float>(value);
                };
                put(RX, r12.x);
                put(RZ, r12.z);
                if constexpr (D == 3) put(RY, r12.y);
                put(SUM_R, sum_r);
                put(INV_DEFF, 0.25 * (inv_ri + a.inv_rad[j]));
                const Vec<D> v12 = Vec<D>::load(a.v_now, i) - Vec<D>::load(a.v_now, j);
                put(VX, v12.x);
                put(VZ, v12.z);
                if constexpr (D == 3) put(VY, v12.y);
                if constexpr (has_history) {
                    const Vec<D> a12 = Vec<D>::load(a.v_avg, i) - Vec<D>::load(a.v_avg, j);
                    put(AX, a12.x);
                    put(AZ, a12.z);
                    if constexpr (D == 3) put(AY, a12.y);
                    // S = (d1/2) w1 + (d2/2) w2 and W = w1 + w2 (mixed_kernel.hpp)
                    auto spins = [&](const double* w, int s_first, int w_first) {
                        const Spin<D> w1 = Spin<D>::load(w, i), w2 = Spin<D>::load(w, j);
                        const Spin<D> s = w1 * ri_radius + w2 * a.rad[j];
                        const Spin<D> sum = w1 + w2;
                        put(s_first + 1, s.y);
                        put(w_first + 1, sum.y);
                        if constexpr (D == 3) {
                            put(s_first, s.x);
                            put(s_first + 2, s.z);
                            put(w_first, sum.x);
                            put(w_first + 2, sum.z);
                        }
                    };
                    spins(a.w_avg, SX, WX);
                    if constexpr (damped) spins(a.w_now, NSX, NWX);
                    const Vec<D>& u = a.history[k];
                    put(UX, u.x);
                    put(UZ, u.z);
                    if constexpr (D == 3) put(UY, u.y);
                }
            }
            if (b.count >= MIXED_BATCH_PAIRS) flush();
        }
        flush();
        return stats;
    }

    template <bool Record>
    static StepStats pair_range(const Particles& p, const NeighborList<D>& list,
                                ContactHistory<D>& hist, const ForceInputs& in, long begin,
                                long end, double* f_out, double* t_out,
                                ContactRecords& records) {
        StepStats stats;
        // Local copies: force stores through double* could otherwise alias these and force
        // a reload of each on every contact.
        const ContactParameters c = in.contact;
        const double dt = in.dt, lx = in.box.lx, ly = in.box.ly;
        const auto [x, rad, inv_rad, inv_m, offsets, partner, shift_x, shift_y, v_now, w_now,
                    v_avg, w_avg, history] = pair_loop_arrays(p, list, hist, in);
        for (long i = begin; i < end; ++i) {
            const long k_begin = offsets[i], k_end = offsets[i + 1];
            if (k_begin == k_end) continue;
            const Vec<D> xi = Vec<D>::load(x, i);
            const double ri_radius = rad[i], inv_ri = inv_rad[i];
            Vec<D> force_i{};
            Spin<D> torque_i{};
            for (long k = k_begin; k < k_end; ++k) {
                const long j = partner[k];
                Vec<D> r12 = xi - Vec<D>::load(x, j);
                r12.x += shift_x[k] * lx;
                if constexpr (D == 3) r12.y += shift_y[k] * ly;
                const double sum_r = ri_radius + rad[j];
                const double dist2 = norm2(r12);
                if (dist2 >= sum_r * sum_r) {
                    if constexpr (has_history) history[k] = Vec<D>{};  // contact ended
                    continue;
                }
                ContactGeometry<D> geo;
                geo.distance = std::sqrt(dist2);
                geo.normal = r12 * (1.0 / geo.distance);
                geo.overlap = sum_r - geo.distance;            // Eq 1
                geo.inv_deff = 0.25 * (inv_ri + inv_rad[j]);  // (R1 + R2)/(4 R1 R2)
                geo.lever_1 = ri_radius - 0.5 * geo.overlap;
                geo.lever_2 = rad[j] - 0.5 * geo.overlap;
                const PairVelocities<D> now{Vec<D>::load(v_now, i), Vec<D>::load(v_now, j),
                                            Spin<D>::load(w_now, i), Spin<D>::load(w_now, j)};
                PairVelocities<D> avg;
                if constexpr (has_history)
                    avg = {Vec<D>::load(v_avg, i), Vec<D>::load(v_avg, j),
                           Spin<D>::load(w_avg, i), Spin<D>::load(w_avg, j)};
                Vec<D> no_history{};
                Vec<D> tangential{};
                Vec<D>& u = has_history ? history[k] : no_history;
                double reduced_mass = 0.0;  // formed only for a law that reads it
                if constexpr (uses_reduced_mass<Law>::value)
                    reduced_mass = 1.0 / (inv_m[i] + inv_m[j]);
                const Vec<D> f12 = contact_force<D, Law, Tangential>(c, dt, geo, now, avg, u,
                                                                     tangential, reduced_mass);
                force_i += f12;
                f12.sub_from(f_out, j);
                if constexpr (has_history) {
                    const Spin<D> n_cross_ft = cross_to_spin(geo.normal, tangential);
                    torque_i += n_cross_ft * (-geo.lever_1);         // (-a1 n) x F_t
                    (n_cross_ft * (-geo.lever_2)).add_to(t_out, j);  // (a2 n) x (-F_t)
                }
                ++stats.contacts;
                if (!(geo.overlap <= stats.max_overlap)) stats.max_overlap = geo.overlap;
                if constexpr (Record) {
                    records.i.push_back(i);
                    records.j.push_back(j);
                    const size_t m = records.overlap.size();
                    records.overlap.push_back(geo.overlap);
                    records.force.resize(3 * (m + 1), 0.0);
                    records.branch.resize(3 * (m + 1), 0.0);
                    f12.store(records.force.data(), static_cast<long>(m));
                    r12.store(records.branch.data(), static_cast<long>(m));
                }
            }
            force_i.add_to(f_out, i);
            torque_i.add_to(t_out, i);
        }
        return stats;
    }
};

}  // namespace bagnold
