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
// Threads (OpenMP): contiguous ranges of rows per thread. Thread 0 accumulates into F, T
// themselves, threads 1..T-1 into their own buffers (each zeroes its own), summed
// afterwards in thread order, so results are bitwise reproducible for a fixed thread count.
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

template <int D, class Law, class Tangential>
class ForceLoop {
    static constexpr bool has_history = Tangential::has_history;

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
        if (nthreads == 1)
            return pair_range<Record>(p, list, history, in, 0, n, p.force.data(),
                                      p.torque.data(), records);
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
            const long begin = n * t / nthreads, end = n * (t + 1) / nthreads;
            double* f_out = p.force.data();
            double* t_out = p.torque.data();
            if (t > 0) {
                f_out = &thread_force_[size_t(t - 1) * n3];
                t_out = &thread_torque_[size_t(t - 1) * n3];
                std::fill(f_out, f_out + n3, 0.0);
                std::fill(t_out, t_out + n3, 0.0);
            }
            stats[t] = pair_range<Record>(p, list, history, in, begin, end, f_out, t_out,
                                          thread_records[t]);
        }
#pragma omp parallel for num_threads(nthreads) schedule(static)
        for (long k = 0; k < n3; ++k) {
            double fs = p.force[k], ts = p.torque[k];
            for (int t = 1; t < nthreads; ++t) {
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
        const double* x = p.position.data();
        const double* rad = p.radius.data();
        const double* inv_rad = p.inv_radius.data();
        const double* inv_m = p.inv_mass.data();
        const long* offsets = list.offsets.data();
        const std::int32_t* partner = list.partner.data();
        const std::int8_t* shift_x = list.shift_x.data();
        const std::int8_t* shift_y = list.shift_y.data();
        const double* v_now = in.velocities.velocity_now;
        const double* w_now = in.velocities.omega_now;
        const double* v_avg = in.velocities.velocity_step_mean;
        const double* w_avg = in.velocities.omega_step_mean;
        Vec<D>* history = hist.displacement.data();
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
