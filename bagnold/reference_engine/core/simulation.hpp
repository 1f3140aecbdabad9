// The reference engine: chute-flow DEM with the contact law of contact_law.hpp.
//
// Simulation<D, Law, Tangential> is chosen once per scene (simulation.cpp lists every
// instantiation). The pair loop is a template over those policies and over whether contacts
// are recorded on this step, so a scene pays for neither friction history, nor y, nor
// per-contact output unless it uses them. The only virtual calls are per run() / per query.
//
// Geometry: periodic in x (and y in 3D), open in z. Neighbour search: cell lists feeding a
// half Verlet list (pair stored once, under its lower index) with a skin, rebuilt when some
// particle has moved more than skin/2 since the last build. Positions are wrapped into the
// box only at rebuilds, and each list entry keeps the periodic image shift of its pair, so
// r12 is continuous between rebuilds. Contact history lives beside the list entries and is
// carried across rebuilds, spatial re-sorting and periodic wrapping by (i, j) matching.
//
// Integrators (dt fixed):
//  - velocity Verlet: v(t+dt/2) = v + dt/2 a(t); x(t+dt) = x + dt v(t+dt/2); forces at
//    x(t+dt) with the predicted velocity v(t+dt/2) + dt/2 a(t) for the damping terms (so the
//    scheme stays second order with velocity-dependent forces), then v(t+dt) = v(t+dt/2) +
//    dt/2 a(t+dt). The Eq 4 increment uses v(t+dt/2), the exact step-average velocity.
//  - Gear predictor-corrector with four values (x, v, a, da/dt), "third order" in Allen &
//    Tildesley's naming, corrector coefficients (1/6, 5/6, 1, 1/3) for second-order
//    equations. Forces use the predicted x and v; the Eq 4 increment uses the predicted
//    step-average velocity (x_p - x)/dt. Spins use the same corrector without an angle.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <stdexcept>
#include <string>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "contact_law.hpp"
#include "vec.hpp"

namespace bagnold {

enum class Integrator : int { velocity_verlet = 0, gear3 = 1 };

struct EngineSettings {
    int dimension = 3;
    double lx = 10.0, ly = 10.0;   // periodic lengths (ly unused in 2D)
    double gravity_x = 0.0, gravity_z = -1.0;
    double dt = 1e-4;
    double skin = 0.3;
    Integrator integrator = Integrator::velocity_verlet;
    int threads = 1;
    double max_overlap_bound = 0.1;  // in units of d; beyond it a run is stopped
    int sort_every = 20;             // spatial re-sort every this many list builds (0: never)
    ContactParameters contact;
};

struct RunStatus {
    long steps_done = 0;
    int code = 0;  // 0: ok, 1: non-finite state, 2: overlap beyond bound, 3: escaped particle
    std::string message;
};

struct StepStats {
    double max_overlap = 0.0;
    long contacts = 0;
};

// Per-particle state, common to every instantiation; arrays are (N, 3) row-major.
class SimulationBase {
public:
    explicit SimulationBase(const EngineSettings& s)
        : settings(s), builds_since_sort(std::max(0, s.sort_every - 1)) {}
    virtual ~SimulationBase() = default;

    EngineSettings settings;
    long count = 0;
    std::vector<double> position, velocity, omega, force, torque;
    std::vector<double> velocity_aux, omega_aux;  // VV: velocity at force time; Gear: step average
    std::vector<double> accel, jerk, angular_accel, angular_jerk;  // Gear state
    std::vector<double> diameter, radius, inv_radius, mass, inv_mass, inv_inertia, gravity_mass;
    std::vector<std::uint8_t> fixed;
    std::vector<std::int64_t> ids;

    long step = 0;
    double time = 0.0;
    long builds = 0;             // neighbour-list builds so far
    long builds_since_sort = 0;  // counted builds since the last spatial re-sort
    StepStats last_stats;

    // Contacts recorded on the last step of a run(record_last=true).
    std::vector<std::int64_t> record_i, record_j;
    std::vector<double> record_force, record_branch, record_overlap;

    void set_particles(const double* pos, const double* vel, const double* om, const double* diam,
                       const double* m, const double* inertia, const std::uint8_t* fix,
                       const std::int64_t* id, long n) {
        count = n;
        position.assign(pos, pos + 3 * n);
        velocity.assign(vel, vel + 3 * n);
        omega.assign(om, om + 3 * n);
        diameter.assign(diam, diam + n);
        fixed.assign(fix, fix + n);
        ids.assign(id, id + n);
        radius.resize(n);
        inv_radius.resize(n);
        mass.assign(m, m + n);
        inv_mass.resize(n);
        inv_inertia.resize(n);
        gravity_mass.resize(n);
        for (long i = 0; i < n; ++i) {
            radius[i] = 0.5 * diameter[i];
            inv_radius[i] = 2.0 / diameter[i];
            inv_mass[i] = fixed[i] ? 0.0 : 1.0 / mass[i];
            inv_inertia[i] = fixed[i] ? 0.0 : 1.0 / inertia[i];
            gravity_mass[i] = fixed[i] ? 0.0 : mass[i];
            if (fixed[i]) {  // fixed particles never move
                for (int a = 0; a < 3; ++a) velocity[3 * i + a] = omega[3 * i + a] = 0.0;
            }
            if (settings.dimension == 2) {  // motion confined to the x-z plane
                velocity[3 * i + 1] = 0.0;
                position[3 * i + 1] = 0.0;
                omega[3 * i] = omega[3 * i + 2] = 0.0;
            }
        }
        force.assign(3 * n, 0.0);
        torque.assign(3 * n, 0.0);
        velocity_aux.assign(3 * n, 0.0);
        omega_aux.assign(3 * n, 0.0);
        accel.assign(3 * n, 0.0);
        jerk.assign(3 * n, 0.0);
        angular_accel.assign(3 * n, 0.0);
        angular_jerk.assign(3 * n, 0.0);
        particles_changed();
    }

    double kinetic_energy() const {
        double e = 0.0;
        for (long i = 0; i < count; ++i) {
            if (fixed[i]) continue;
            const double* v = &velocity[3 * i];
            e += 0.5 * mass[i] * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        }
        return e;
    }
    double rotational_energy() const {
        double e = 0.0;
        for (long i = 0; i < count; ++i) {
            if (fixed[i]) continue;
            const double* w = &omega[3 * i];
            e += 0.5 / inv_inertia[i] * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
        }
        return e;
    }
    double gravitational_energy() const {
        double e = 0.0;
        for (long i = 0; i < count; ++i) {
            e -= gravity_mass[i] * (settings.gravity_x * position[3 * i] +
                                    settings.gravity_z * position[3 * i + 2]);
        }
        return e;
    }

    virtual RunStatus run(long steps, bool record_last) = 0;
    // Forces at the current state without advancing the tangential history (initial state).
    virtual void initialise_forces() = 0;
    virtual void rebuild() = 0;
    // Positions at the last list build (wrapped), and a rebuild of the list from such saved
    // reference positions without touching the current ones: a resumed run then holds the
    // very list the checkpointed run had, so a checkpoint never perturbs a trajectory.
    virtual const std::vector<double>& build_reference() const = 0;
    virtual void restore_build_reference(const double* reference) = 0;
    virtual double contact_energy() const = 0;
    virtual long neighbor_entries() const = 0;
    virtual void neighbor_pairs(std::int64_t* i_out, std::int64_t* j_out) const = 0;
    // Tangential history as (i, j, u) of the active contacts, particle row indices.
    virtual long history_size() const = 0;
    virtual void get_history(std::int64_t* i_out, std::int64_t* j_out, double* u_out) const = 0;
    virtual void set_history(const std::int64_t* i_in, const std::int64_t* j_in,
                             const double* u_in, long n) = 0;
    virtual std::string description() const = 0;

protected:
    virtual void particles_changed() = 0;
};

template <int D, class Law, class Tangential>
class Simulation final : public SimulationBase {
    static constexpr bool has_history = Tangential::has_history;

    struct HistoryRecord {
        std::int64_t i, j;
        Vec<D> u;
    };

public:
    explicit Simulation(const EngineSettings& s) : SimulationBase(s) {
        if (s.dimension != D) throw std::invalid_argument("dimension does not match instantiation");
    }

    std::string description() const override {
        return std::string(D == 3 ? "3d" : "2d") + "/" + Law::name + "/" + Tangential::name;
    }

    void initialise_forces() override {
        rebuild_if_needed(true, nullptr, true);
        history_dt_ = 0.0;  // do not advance u_t: this is not a time step
        point_velocity_views();
        compute_forces<false>();
        if (settings.integrator == Integrator::gear3) initialise_gear();
        history_dt_ = settings.dt;
    }

    // Gear needs da/dt at t = 0 too: setting it to zero would cost the method its order
    // (a start-up error of O(dt^2) globally). It is differenced along the trajectory,
    // x(s) = x + s v + s^2/2 a with s = +-h, h = dt/1000: centrally, or one-sided on the side
    // where no contact opens or closes (a force that jumps has no derivative there).
    void initialise_gear() {
        const long n3 = 3 * count;
        for (long k = 0; k < n3; ++k) {
            accel[k] = force[k] * inv_mass[k / 3];
            angular_accel[k] = torque[k] * inv_inertia[k / 3];
        }
        const long contacts_now = last_stats.contacts;
        const std::vector<double> x0 = position, v0 = velocity, w0 = omega;
        const std::vector<Vec<D>> saved_history = history_;
        const double h = 1e-3 * settings.dt;
        std::vector<double> a_side[2], al_side[2];
        long contacts_side[2];
        for (int side = 0; side < 2; ++side) {
            const double s = side == 0 ? h : -h;
            for (long k = 0; k < n3; ++k) {
                position[k] = x0[k] + s * v0[k] + 0.5 * s * s * accel[k];
                velocity[k] = v0[k] + s * accel[k];
                omega[k] = w0[k] + s * angular_accel[k];
            }
            compute_forces<false>();
            contacts_side[side] = last_stats.contacts;
            a_side[side].resize(n3);
            al_side[side].resize(n3);
            for (long k = 0; k < n3; ++k) {
                a_side[side][k] = force[k] * inv_mass[k / 3];
                al_side[side][k] = torque[k] * inv_inertia[k / 3];
            }
        }
        const bool forward_ok = contacts_side[0] == contacts_now;
        const bool backward_ok = contacts_side[1] == contacts_now;
        for (long k = 0; k < n3; ++k) {
            if (forward_ok && backward_ok) {
                jerk[k] = (a_side[0][k] - a_side[1][k]) / (2.0 * h);
                angular_jerk[k] = (al_side[0][k] - al_side[1][k]) / (2.0 * h);
            } else if (forward_ok) {
                jerk[k] = (a_side[0][k] - accel[k]) / h;
                angular_jerk[k] = (al_side[0][k] - angular_accel[k]) / h;
            } else if (backward_ok) {
                jerk[k] = (accel[k] - a_side[1][k]) / h;
                angular_jerk[k] = (angular_accel[k] - al_side[1][k]) / h;
            } else {
                jerk[k] = angular_jerk[k] = 0.0;
            }
        }
        position = x0;
        velocity = v0;
        omega = w0;
        history_ = saved_history;
        compute_forces<false>();
    }

    // An extra build at the current state that neither sorts nor counts towards sorting, so
    // that a run that checkpoints here and one resumed from it build identical lists.
    void rebuild() override { rebuild_if_needed(true, nullptr, false); }

    const std::vector<double>& build_reference() const override { return build_position_; }

    void restore_build_reference(const double* reference) override {
        const std::vector<double> current = position;
        position.assign(reference, reference + 3 * count);
        rebuild_if_needed(true, nullptr, false);  // wraps nothing: the reference is wrapped
        position = current;
        build_position_.assign(reference, reference + 3 * count);
        moved_beyond_half_skin_ = false;
    }

    RunStatus run(long steps, bool record_last) override {
        RunStatus status;
        history_dt_ = settings.dt;
        for (long s = 0; s < steps; ++s) {
            const bool record = record_last && (s == steps - 1);
            if (settings.integrator == Integrator::velocity_verlet)
                verlet_first_half();
            else
                gear_predict();
            if (!rebuild_if_needed(false, &status, true)) return status;
            point_velocity_views();
            if (record)
                compute_forces<true>();
            else
                compute_forces<false>();
            if (settings.integrator == Integrator::velocity_verlet)
                verlet_second_half();
            else
                gear_correct();
            ++step;
            time += settings.dt;
            status.steps_done = s + 1;
            if (!(last_stats.max_overlap <= settings.max_overlap_bound)) {
                status.code = std::isfinite(last_stats.max_overlap) ? 2 : 1;
                status.message = "maximum overlap " + std::to_string(last_stats.max_overlap) +
                                 " exceeds the bound " +
                                 std::to_string(settings.max_overlap_bound) + " at step " +
                                 std::to_string(step);
                return status;
            }
        }
        for (long k = 0; k < 3 * count; ++k) {
            if (!std::isfinite(position[k]) || !std::isfinite(velocity[k]) ||
                !std::isfinite(omega[k])) {
                status.code = 1;
                status.message = "non-finite state of particle id " +
                                 std::to_string(ids[k / 3]) + " at step " + std::to_string(step);
                return status;
            }
        }
        return status;
    }

    double contact_energy() const override {
        double e = 0.0;
        for (long i = 0; i < count; ++i) {
            const Vec<D> xi = Vec<D>::load(position.data(), i);
            for (long k = offsets_[i]; k < offsets_[i + 1]; ++k) {
                const long j = partner_[k];
                const Vec<D> r12 = separation(xi, j, k);
                const double sum_r = radius[i] + radius[j];
                const double dist2 = norm2(r12);
                if (dist2 >= sum_r * sum_r) continue;
                const double overlap = sum_r - std::sqrt(dist2);
                const double inv_deff = (radius[i] + radius[j]) / (4.0 * radius[i] * radius[j]);
                e += Law::normal_energy(settings.contact.kn, overlap, inv_deff);
                if constexpr (has_history) {
                    const double f = Law::factor(overlap, inv_deff);
                    e += 0.5 * settings.contact.ks * f * norm2(history_[k]);
                }
            }
        }
        return e;
    }

    long neighbor_entries() const override { return static_cast<long>(partner_.size()); }

    void neighbor_pairs(std::int64_t* i_out, std::int64_t* j_out) const override {
        for (long i = 0; i < count; ++i)
            for (long k = offsets_[i]; k < offsets_[i + 1]; ++k) {
                i_out[k] = i;
                j_out[k] = partner_[k];
            }
    }

    long history_size() const override {
        if constexpr (!has_history) return 0;
        long n = 0;
        for (const auto& u : history_) n += u.is_zero() ? 0 : 1;
        return n;
    }

    void get_history(std::int64_t* i_out, std::int64_t* j_out, double* u_out) const override {
        if constexpr (has_history) {
            long n = 0;
            for (long i = 0; i < count; ++i)
                for (long k = offsets_[i]; k < offsets_[i + 1]; ++k) {
                    if (history_[k].is_zero()) continue;
                    i_out[n] = i;
                    j_out[n] = partner_[k];
                    u_out[3 * n] = u_out[3 * n + 1] = u_out[3 * n + 2] = 0.0;
                    history_[k].store(u_out, n);
                    ++n;
                }
        }
    }

    void set_history(const std::int64_t* i_in, const std::int64_t* j_in, const double* u_in,
                     long n) override {
        if constexpr (has_history) {
            if (build_position_.empty()) rebuild_if_needed(true, nullptr, false);
            std::vector<HistoryRecord> records;
            records.reserve(n);
            for (long r = 0; r < n; ++r) {
                HistoryRecord rec{i_in[r], j_in[r], Vec<D>::load(u_in, r)};
                if (rec.i > rec.j) {  // stored under the lower index; u_t is odd in (1, 2)
                    std::swap(rec.i, rec.j);
                    rec.u = -rec.u;
                }
                records.push_back(rec);
            }
            std::sort(records.begin(), records.end(), record_order);
            std::fill(history_.begin(), history_.end(), Vec<D>{});
            const long matched = merge_history(records);
            if (matched != n)
                throw std::invalid_argument(
                    "set_history: " + std::to_string(n - matched) +
                    " contact(s) are not within the neighbour cutoff of the current positions");
        }
    }

protected:
    void particles_changed() override {
        offsets_.assign(count + 1, 0);
        partner_.clear();
        shift_x_.clear();
        shift_y_.clear();
        history_.clear();
        build_position_.clear();
        thread_force_.clear();
    }

private:
    std::vector<long> offsets_;
    std::vector<std::int32_t> partner_;
    std::vector<std::int8_t> shift_x_, shift_y_;
    std::vector<Vec<D>> history_;
    std::vector<double> build_position_;
    std::vector<double> thread_force_, thread_torque_;
    double history_dt_ = 0.0;
    const double* v_now_ = nullptr;
    const double* w_now_ = nullptr;
    const double* v_avg_ = nullptr;
    const double* w_avg_ = nullptr;

    static bool record_order(const HistoryRecord& a, const HistoryRecord& b) {
        return a.i != b.i ? a.i < b.i : a.j < b.j;
    }

    int threads() const {
#ifdef _OPENMP
        return std::max(1, settings.threads);
#else
        return 1;
#endif
    }

    Vec<D> separation(const Vec<D>& xi, long j, long k) const {
        Vec<D> r12 = xi - Vec<D>::load(position.data(), j);
        r12.x += shift_x_[k] * settings.lx;
        if constexpr (D == 3) r12.y += shift_y_[k] * settings.ly;
        return r12;
    }

    void point_velocity_views() {
        if (settings.integrator == Integrator::velocity_verlet) {
            v_now_ = velocity_aux.data();
            w_now_ = omega_aux.data();
            v_avg_ = velocity.data();
            w_avg_ = omega.data();
        } else {
            v_now_ = velocity.data();
            w_now_ = omega.data();
            v_avg_ = velocity_aux.data();
            w_avg_ = omega_aux.data();
        }
    }

    // ---- integrators -------------------------------------------------------------------
    // Components that move: (x, y, z) in 3D, (x, z) in 2D; spins: all three in 3D, y in 2D.
    static constexpr int n_translation = D == 3 ? 3 : 2;
    static constexpr int n_rotation = D == 3 ? 3 : 1;
    static constexpr int translation_axis(int c) { return D == 3 ? c : 2 * c; }
    static constexpr int rotation_axis(int c) { return D == 3 ? c : 1; }

    // Squared displacement since the last list build, accumulated while drifting so that
    // the rebuild test costs no extra pass over the particles.
    bool moved_beyond_half_skin_ = true;

    void note_displacement(double max_d2) {
        const double limit = 0.25 * settings.skin * settings.skin;  // (skin/2)^2
        moved_beyond_half_skin_ = build_position_.empty() || !(max_d2 <= limit);
    }

    void verlet_first_half() {
        const double dt = settings.dt, half = 0.5 * settings.dt;
        double* x = position.data();
        double* v = velocity.data();
        double* w = omega.data();
        const double* f = force.data();
        const double* t = torque.data();
        double* v_pred = velocity_aux.data();
        double* w_pred = omega_aux.data();
        const double* x_built = build_position_.empty() ? x : build_position_.data();
        double max_d2 = 0.0;
        bool nonfinite = false;
        const int nthreads = threads();
        (void)nthreads;
#pragma omp parallel for num_threads(nthreads) if (nthreads > 1) schedule(static) \
    reduction(max : max_d2) reduction(|| : nonfinite)
        for (long i = 0; i < count; ++i) {
            const double im = half * inv_mass[i], ii = half * inv_inertia[i];
            double d2 = 0.0;
            for (int c = 0; c < n_translation; ++c) {
                const long k = 3 * i + translation_axis(c);
                const double dv = im * f[k];
                v[k] += dv;             // v(t + dt/2)
                x[k] += dt * v[k];      // x(t + dt)
                v_pred[k] = v[k] + dv;  // predicted v(t + dt), for damping
                const double moved = x[k] - x_built[k];
                d2 += moved * moved;
            }
            for (int c = 0; c < n_rotation; ++c) {
                const long k = 3 * i + rotation_axis(c);
                const double dw = ii * t[k];
                w[k] += dw;
                w_pred[k] = w[k] + dw;
            }
            nonfinite = nonfinite || !(d2 == d2);
            max_d2 = std::max(max_d2, d2);
        }
        note_displacement(nonfinite ? std::numeric_limits<double>::quiet_NaN() : max_d2);
    }

    void verlet_second_half() {
        const double half = 0.5 * settings.dt;
        const int nthreads = threads();
        (void)nthreads;
#pragma omp parallel for num_threads(nthreads) if (nthreads > 1) schedule(static)
        for (long i = 0; i < count; ++i) {
            const double im = half * inv_mass[i], ii = half * inv_inertia[i];
            for (int c = 0; c < n_translation; ++c) {
                const long k = 3 * i + translation_axis(c);
                velocity[k] += im * force[k];
            }
            for (int c = 0; c < n_rotation; ++c) {
                const long k = 3 * i + rotation_axis(c);
                omega[k] += ii * torque[k];
            }
        }
    }

    void gear_predict() {
        const double dt = settings.dt, dt2 = dt * dt / 2.0, dt3 = dt * dt * dt / 6.0;
        const double* x_built = build_position_.empty() ? position.data() : build_position_.data();
        double max_d2 = 0.0;
        for (long i = 0; i < count; ++i) {
            double d2 = 0.0;
            for (int c = 0; c < n_translation; ++c) {
                const long k = 3 * i + translation_axis(c);
                const double a = accel[k], b = jerk[k];
                position[k] += dt * velocity[k] + dt2 * a + dt3 * b;
                velocity_aux[k] = velocity[k] + 0.5 * dt * a + dt * dt / 6.0 * b;  // step mean
                velocity[k] += dt * a + dt2 * b;
                accel[k] = a + dt * b;
                const double moved = position[k] - x_built[k];
                d2 += moved * moved;
            }
            for (int c = 0; c < n_rotation; ++c) {
                const long k = 3 * i + rotation_axis(c);
                const double aa = angular_accel[k], ab = angular_jerk[k];
                omega_aux[k] = omega[k] + 0.5 * dt * aa + dt * dt / 6.0 * ab;
                omega[k] += dt * aa + dt2 * ab;
                angular_accel[k] = aa + dt * ab;
            }
            if (!(d2 <= max_d2)) max_d2 = d2;
        }
        note_displacement(max_d2);
    }

    void gear_correct() {
        // Corrector for second-order equations, 4 values: c = (1/6, 5/6, 1, 1/3) applied to
        // the scaled values (x, dt v, dt^2/2 a, dt^3/6 b).
        const double dt = settings.dt;
        const double cx = dt * dt / 12.0, cv = 5.0 * dt / 12.0, cb = 1.0 / dt;
        for (long i = 0; i < count; ++i) {
            for (int c = 0; c < n_translation; ++c) {
                const long k = 3 * i + translation_axis(c);
                const double da = force[k] * inv_mass[i] - accel[k];  // corrected - predicted
                position[k] += cx * da;
                velocity[k] += cv * da;
                accel[k] += da;
                jerk[k] += cb * da;
            }
            for (int c = 0; c < n_rotation; ++c) {
                const long k = 3 * i + rotation_axis(c);
                const double dw = torque[k] * inv_inertia[i] - angular_accel[k];
                omega[k] += cv * dw;
                angular_accel[k] += dw;
                angular_jerk[k] += cb * dw;
            }
        }
    }

    // ---- forces ------------------------------------------------------------------------
    template <bool Record>
    void compute_forces() {
        const int nthreads = threads();
        const long n = count;
        const Vec<3> g{settings.gravity_x, 0.0, settings.gravity_z};
#pragma omp parallel for num_threads(nthreads) if (nthreads > 1) schedule(static)
        for (long i = 0; i < n; ++i) {  // body force, Eq 7 (gravity_mass = 0 when fixed)
            force[3 * i] = gravity_mass[i] * g.x;
            force[3 * i + 1] = 0.0;
            force[3 * i + 2] = gravity_mass[i] * g.z;
            torque[3 * i] = torque[3 * i + 1] = torque[3 * i + 2] = 0.0;
        }
        if constexpr (Record) {
            record_i.clear();
            record_j.clear();
            record_force.clear();
            record_branch.clear();
            record_overlap.clear();
        }
        if (nthreads == 1) {
            last_stats = pair_range<Record>(0, n, force.data(), torque.data(), record_i, record_j,
                                            record_force, record_branch, record_overlap);
            return;
        }
#ifdef _OPENMP
        // One force buffer per thread, summed in thread order: deterministic for a fixed
        // thread count.
        // Thread 0 accumulates into the force arrays themselves; threads 1..T-1 into their
        // own buffers (each zeroes its own, in parallel), summed afterwards in thread order.
        const long n3 = 3 * n;
        const size_t buffer_size = static_cast<size_t>(nthreads - 1) * n3;
        if (thread_force_.size() != buffer_size) {
            thread_force_.resize(buffer_size);
            thread_torque_.resize(buffer_size);
        }
        std::vector<StepStats> stats(nthreads);
        std::vector<std::vector<std::int64_t>> ri(nthreads), rj(nthreads);
        std::vector<std::vector<double>> rf(nthreads), rb(nthreads), ro(nthreads);
#pragma omp parallel num_threads(nthreads)
        {
            const int t = omp_get_thread_num();
            const long begin = n * t / nthreads, end = n * (t + 1) / nthreads;
            double* f_out = force.data();
            double* t_out = torque.data();
            if (t > 0) {
                f_out = &thread_force_[size_t(t - 1) * n3];
                t_out = &thread_torque_[size_t(t - 1) * n3];
                std::fill(f_out, f_out + n3, 0.0);
                std::fill(t_out, t_out + n3, 0.0);
            }
            stats[t] = pair_range<Record>(begin, end, f_out, t_out, ri[t], rj[t], rf[t], rb[t],
                                          ro[t]);
        }
#pragma omp parallel for num_threads(nthreads) schedule(static)
        for (long k = 0; k < n3; ++k) {
            double fs = force[k], ts = torque[k];
            for (int t = 1; t < nthreads; ++t) {
                fs += thread_force_[size_t(t - 1) * n3 + k];
                ts += thread_torque_[size_t(t - 1) * n3 + k];
            }
            force[k] = fs;
            torque[k] = ts;
        }
        last_stats = StepStats{};
        for (int t = 0; t < nthreads; ++t) {
            last_stats.max_overlap = std::max(last_stats.max_overlap, stats[t].max_overlap);
            if (!std::isfinite(stats[t].max_overlap)) last_stats.max_overlap = stats[t].max_overlap;
            last_stats.contacts += stats[t].contacts;
            if constexpr (Record) {
                record_i.insert(record_i.end(), ri[t].begin(), ri[t].end());
                record_j.insert(record_j.end(), rj[t].begin(), rj[t].end());
                record_force.insert(record_force.end(), rf[t].begin(), rf[t].end());
                record_branch.insert(record_branch.end(), rb[t].begin(), rb[t].end());
                record_overlap.insert(record_overlap.end(), ro[t].begin(), ro[t].end());
            }
        }
#endif
    }

    template <bool Record>
    StepStats pair_range(long begin, long end, double* f_out, double* t_out,
                         std::vector<std::int64_t>& ri, std::vector<std::int64_t>& rj,
                         std::vector<double>& rf, std::vector<double>& rb,
                         std::vector<double>& ro) {
        StepStats stats;
        // Local copies: force stores through double* could otherwise alias these members
        // and force a reload of each on every contact.
        const ContactParameters c = settings.contact;
        const double dt = history_dt_, lx = settings.lx, ly = settings.ly;
        const double* x = position.data();
        const double* rad = radius.data();
        const double* inv_rad = inv_radius.data();
        const std::int32_t* partner = partner_.data();
        const std::int8_t* shift_x = shift_x_.data();
        const std::int8_t* shift_y = shift_y_.data();
        const double* v_now = v_now_;
        const double* w_now = w_now_;
        const double* v_avg = v_avg_;
        const double* w_avg = w_avg_;
        Vec<D>* history = history_.data();
        for (long i = begin; i < end; ++i) {
            const long k_begin = offsets_[i], k_end = offsets_[i + 1];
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
                geo.overlap = sum_r - geo.distance;  // Eq 1
                geo.inv_deff = 0.25 * (inv_ri + inv_rad[j]);  // (R1 + R2)/(4 R1 R2)
                geo.lever_1 = ri_radius - 0.5 * geo.overlap;
                geo.lever_2 = rad[j] - 0.5 * geo.overlap;
                const PairVelocities<D> now{Vec<D>::load(v_now, i), Vec<D>::load(v_now, j),
                                            Spin<D>::load(w_now, i), Spin<D>::load(w_now, j)};
                PairVelocities<D> avg;
                if constexpr (has_history)
                    avg = {Vec<D>::load(v_avg, i), Vec<D>::load(v_avg, j),
                           Spin<D>::load(w_avg, i), Spin<D>::load(w_avg, j)};
                Vec<D> dummy_history{};
                Vec<D> tangential{};
                Vec<D>& u = has_history ? history[k] : dummy_history;
                const Vec<D> f12 = contact_force<D, Law, Tangential>(c, dt, geo, now, avg, u,
                                                                     tangential);
                force_i += f12;
                f12.sub_from(f_out, j);
                if constexpr (has_history) {
                    const Spin<D> n_cross_ft = cross_to_spin(geo.normal, tangential);
                    torque_i += n_cross_ft * (-geo.lever_1);  // (-a1 n) x F_t
                    (n_cross_ft * (-geo.lever_2)).add_to(t_out, j);  // (a2 n) x (-F_t)
                }
                ++stats.contacts;
                if (!(geo.overlap <= stats.max_overlap)) stats.max_overlap = geo.overlap;
                if constexpr (Record) {
                    ri.push_back(i);
                    rj.push_back(j);
                    const size_t m = ro.size();
                    ro.push_back(geo.overlap);
                    rf.resize(3 * (m + 1), 0.0);
                    rb.resize(3 * (m + 1), 0.0);
                    f12.store(rf.data(), static_cast<long>(m));
                    r12.store(rb.data(), static_cast<long>(m));
                }
            }
            force_i.add_to(f_out, i);
            torque_i.add_to(t_out, i);
        }
        return stats;
    }

    // ---- neighbour list ----------------------------------------------------------------
    // Returns false (and fills status) when the state cannot be binned.
    bool rebuild_if_needed(bool force_build, RunStatus* status, bool counted) {
        if (!force_build && !moved_beyond_half_skin_) return true;
        std::string error = build(counted);
        if (!error.empty()) {
            if (status) {
                status->code = error.rfind("non-finite", 0) == 0 ? 1 : 3;
                status->message = error;
                return false;
            }
            throw std::runtime_error(error);
        }
        return true;
    }

    std::string build(bool counted) {
        const long n = count;
        const double lx = settings.lx, ly = settings.ly, skin = settings.skin;
        // Old history as records (i, j, u), in list order: sorted by (i, j).
        std::vector<HistoryRecord> records;
        if constexpr (has_history) {
            if (!history_.empty()) {
                for (long i = 0; i < n; ++i)
                    for (long k = offsets_[i]; k < offsets_[i + 1]; ++k)
                        if (!history_[k].is_zero()) records.push_back({i, partner_[k], history_[k]});
            }
        }
        // Wrap into the periodic box (exact: x - lx for x in [lx, 2 lx) has no rounding).
        double zmin = std::numeric_limits<double>::infinity(), zmax = -zmin, rmax = 0.0;
        for (long i = 0; i < n; ++i) {
            double* p = &position[3 * i];
            if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2]))
                return "non-finite position of particle id " + std::to_string(ids[i]) +
                       " at step " + std::to_string(step);
            p[0] -= lx * std::floor(p[0] / lx);
            if (p[0] >= lx) p[0] = 0.0;
            if constexpr (D == 3) {
                p[1] -= ly * std::floor(p[1] / ly);
                if (p[1] >= ly) p[1] = 0.0;
            }
            zmin = std::min(zmin, p[2]);
            zmax = std::max(zmax, p[2]);
            rmax = std::max(rmax, radius[i]);
        }
        if (n == 0) {
            zmin = zmax = 0.0;
        }
        const double cell = 2.0 * rmax + skin;
        if (lx < 2.0 * cell || (D == 3 && ly < 2.0 * cell))
            return "box too small: lx = " + std::to_string(lx) + (D == 3 ? ", ly = " + std::to_string(ly) : std::string()) +
                   " must be at least 2 (d_max + skin) = " + std::to_string(2.0 * cell);
        const long ncx = std::max(1L, static_cast<long>(std::floor(lx / cell)));
        const long ncy = D == 3 ? std::max(1L, static_cast<long>(std::floor(ly / cell))) : 1;
        const double zspan = zmax - zmin;
        if (zspan / cell > 5e7)
            return "a particle escaped: the pile spans z = " + std::to_string(zmin) + " to " +
                   std::to_string(zmax) + " at step " + std::to_string(step);
        const long ncz = static_cast<long>(std::floor(zspan / cell)) + 1;
        const double wx = lx / ncx, wy = ly / ncy;
        auto cell_of = [&](long i) {
            const double* p = &position[3 * i];
            long cx = std::min(ncx - 1, static_cast<long>(p[0] / wx));
            long cy = 0;
            if constexpr (D == 3) cy = std::min(ncy - 1, static_cast<long>(p[1] / wy));
            long cz = std::min(ncz - 1, static_cast<long>((p[2] - zmin) / cell));
            return (cz * ncy + cy) * ncx + cx;
        };
        const long ncells = ncx * ncy * ncz;
        std::vector<long> particle_cell(n);
        for (long i = 0; i < n; ++i) particle_cell[i] = cell_of(i);

        // Spatial re-sort (cache locality) every sort_every builds.
        bool permuted = false;
        if (counted) ++builds_since_sort;
        if (counted && settings.sort_every > 0 && builds_since_sort >= settings.sort_every &&
            n > 1) {
            builds_since_sort = 0;
            std::vector<long> order(n);
            std::iota(order.begin(), order.end(), 0L);
            std::stable_sort(order.begin(), order.end(),
                             [&](long a, long b) { return particle_cell[a] < particle_cell[b]; });
            bool identity = true;
            for (long i = 0; i < n; ++i) identity = identity && order[i] == i;
            if (!identity) {
                permute(order);
                std::vector<long> new_index(n);
                for (long i = 0; i < n; ++i) new_index[order[i]] = i;
                std::vector<long> cells(n);
                for (long i = 0; i < n; ++i) cells[i] = particle_cell[order[i]];
                particle_cell.swap(cells);
                for (auto& rec : records) {
                    rec.i = new_index[rec.i];
                    rec.j = new_index[rec.j];
                    if (rec.i > rec.j) {
                        std::swap(rec.i, rec.j);
                        rec.u = -rec.u;
                    }
                }
                permuted = true;
            }
        }
        ++builds;

        // Cell binning (counting sort).
        std::vector<long> cell_start(ncells + 1, 0), cell_items(n);
        for (long i = 0; i < n; ++i) ++cell_start[particle_cell[i] + 1];
        for (long c = 0; c < ncells; ++c) cell_start[c + 1] += cell_start[c];
        {
            std::vector<long> fill(cell_start.begin(), cell_start.end() - 1);
            for (long i = 0; i < n; ++i) cell_items[fill[particle_cell[i]]++] = i;
        }
        // Unique neighbour cells of a cell (periodic in x, y; open in z).
        auto neighbour_cells = [&](long c, long* out) {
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
        };

        offsets_.assign(n + 1, 0);
        partner_.clear();
        shift_x_.clear();
        shift_y_.clear();
        const double half_lx = 0.5 * lx, half_ly = 0.5 * ly;
        long stencil[27];
        long stencil_cell = -1;
        int stencil_size = 0;
        struct Entry {
            std::int32_t j;
            std::int8_t sx, sy;
        };
        std::vector<Entry> row;
        for (long i = 0; i < n; ++i) {
            const long c = particle_cell[i];
            if (c != stencil_cell) {
                stencil_size = neighbour_cells(c, stencil);
                stencil_cell = c;
            }
            row.clear();
            const double* pi = &position[3 * i];
            for (int s = 0; s < stencil_size; ++s) {
                const long cc = stencil[s];
                for (long q = cell_start[cc]; q < cell_start[cc + 1]; ++q) {
                    const long j = cell_items[q];
                    if (j <= i) continue;
                    if (fixed[i] && fixed[j]) continue;  // fixed particles never interact
                    const double* pj = &position[3 * j];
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
                    const double cutoff = radius[i] + radius[j] + skin;
                    if (dx * dx + dy * dy + dz * dz < cutoff * cutoff)
                        row.push_back({static_cast<std::int32_t>(j), sx, sy});
                }
            }
            std::sort(row.begin(), row.end(), [](const Entry& a, const Entry& b) { return a.j < b.j; });
            for (const Entry& e : row) {
                partner_.push_back(e.j);
                shift_x_.push_back(e.sx);
                shift_y_.push_back(e.sy);
            }
            offsets_[i + 1] = static_cast<long>(partner_.size());
        }
        build_position_ = position;
        moved_beyond_half_skin_ = false;

        if constexpr (has_history) {
            history_.assign(partner_.size(), Vec<D>{});
            if (permuted) std::sort(records.begin(), records.end(), record_order);
            merge_history(records);
        }
        (void)permuted;
        return {};
    }

    // Copies records (sorted by (i, j)) into the matching list entries; returns matches.
    long merge_history(const std::vector<HistoryRecord>& records) {
        long matched = 0;
        size_t r = 0;
        for (long i = 0; i < count && r < records.size(); ++i) {
            while (r < records.size() && records[r].i < i) ++r;
            for (long k = offsets_[i]; k < offsets_[i + 1] && r < records.size(); ++k) {
                if (records[r].i != i) break;
                while (r < records.size() && records[r].i == i && records[r].j < partner_[k]) ++r;
                if (r < records.size() && records[r].i == i && records[r].j == partner_[k]) {
                    history_[k] = records[r].u;
                    ++matched;
                    ++r;
                }
            }
        }
        return matched;
    }

    template <class T>
    static void apply_order(std::vector<T>& v, const std::vector<long>& order, int stride) {
        if (v.empty()) return;
        std::vector<T> out(v.size());
        const long n = static_cast<long>(order.size());
        for (long i = 0; i < n; ++i)
            for (int a = 0; a < stride; ++a) out[stride * i + a] = v[stride * order[i] + a];
        v.swap(out);
    }

    void permute(const std::vector<long>& order) {
        for (auto* v : {&position, &velocity, &omega, &force, &torque, &velocity_aux, &omega_aux,
                        &accel, &jerk, &angular_accel, &angular_jerk})
            apply_order(*v, order, 3);
        for (auto* v : {&diameter, &radius, &inv_radius, &mass, &inv_mass, &inv_inertia,
                        &gravity_mass})
            apply_order(*v, order, 1);
        apply_order(fixed, order, 1);
        apply_order(ids, order, 1);
    }
};

// Creates the instantiation for a scene: dimension x law x tangential model (simulation.cpp).
SimulationBase* make_simulation(const EngineSettings& settings, const std::string& law);

}  // namespace bagnold
