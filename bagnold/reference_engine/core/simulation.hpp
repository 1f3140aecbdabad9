// The reference engine: chute-flow DEM with the contact law of Ertas et al. (2000),
// Eqs 1-7. This file composes the parts, one job a file:
//   particles.hpp        per-particle state, re-sorting, energies
//   neighbor_list.hpp    cell lists, the half Verlet list, the displacement trigger
//   contact_history.hpp  u_t per contact, carried across rebuilds, re-sorts and checkpoints
//   integrators.hpp      VelocityVerlet, GearFourValue (each with its own state)
//   force_loop.hpp       body force (Eq 7) and the pair loop
//   contact_law.hpp, tangential.hpp, force_laws.hpp   the contact law (Eqs 1-6)
//   run_status.hpp       how a run ended, as numbers (RunStatus), and its message
//
// Simulation<D, Law, Tangential, Integrator> is chosen once per scene (simulation.cpp
// lists every instantiation); SimulationBase is the interface the binding holds, so the
// only virtual calls are per run() or per query, never per step or per pair.
//
// A step (run): the integrator advances to the force time and measures the displacement
// since the last list build; if it exceeds skin/2 the list is rebuilt (positions wrapped,
// every sort_every builds the rows re-sorted, history carried over); forces are evaluated
// there with the integrator's velocities; the integrator completes the step. After each
// step the largest overlap is checked against max_overlap_bound, after the run the state
// is checked to be finite; a failed check ends run() with a RunStatus saying which check,
// the value, the bound and the step.
//
// Ownership and state: make_simulation returns a std::unique_ptr (the binding's Engine holds
// it). The settings are fixed at construction (validate_settings refuses a bad one, naming
// the key, the value and the allowed range); the counters a checkpoint restores (step, time,
// builds since the last re-sort) are set through restore_counters, which validates them;
// everything else is read through const accessors.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "contact_history.hpp"
#include "contact_law.hpp"
#include "force_loop.hpp"
#include "integrators.hpp"
#include "neighbor_list.hpp"
#include "particles.hpp"
#include "run_status.hpp"
#include "tangential.hpp"
#include "vec.hpp"

namespace bagnold {

enum class Integrator : int { velocity_verlet = 0, gear3 = 1 };
// The arithmetic of the pair loop: double throughout, or the float batch kernel of
// mixed_kernel.hpp (positions, velocities, accumulation and u_t stay double).
enum class Precision : int { double_ = 0, mixed = 1 };

struct EngineSettings {
    int dimension = 3;
    double lx = 10.0, ly = 10.0;  // periodic lengths (ly unused in 2D)
    double gravity_x = 0.0, gravity_z = -1.0;
    double dt = 1e-4;
    double skin = 0.3;
    Integrator integrator = Integrator::velocity_verlet;
    Precision precision = Precision::double_;
    int threads = 1;
    double max_overlap_bound = 0.1;  // in units of d; beyond it a run is stopped
    int sort_every = 20;             // spatial re-sort every this many list builds (0: never)
    ContactParameters contact;
};

// Throws std::invalid_argument naming the key, its value and the allowed range when a
// setting is outside what the engine can run (the Python scene validates the same keys
// first; this is the core's own guard, so no caller can hand it a nonsensical state).
inline void validate_settings(const EngineSettings& s) {
    auto refuse = [](const std::string& key, double value, const std::string& allowed) {
        char text[32];
        std::snprintf(text, sizeof text, "%.15g", value);  // 1e-09 stays 1e-09
        throw std::invalid_argument("engine setting " + key + " = " + text + ": must be " +
                                    allowed);
    };
    auto positive = [&](const std::string& key, double value) {
        if (!(std::isfinite(value) && value > 0.0)) refuse(key, value, "finite and > 0");
    };
    auto non_negative = [&](const std::string& key, double value) {
        if (!(std::isfinite(value) && value >= 0.0)) refuse(key, value, "finite and >= 0");
    };
    if (s.dimension != 2 && s.dimension != 3) refuse("dimension", s.dimension, "2 or 3");
    positive("lx", s.lx);
    if (s.dimension == 3) positive("ly", s.ly);
    if (!std::isfinite(s.gravity_x)) refuse("gravity_x", s.gravity_x, "finite");
    if (!std::isfinite(s.gravity_z)) refuse("gravity_z", s.gravity_z, "finite");
    positive("dt", s.dt);
    positive("skin", s.skin);
    if (s.threads < 1) refuse("threads", s.threads, ">= 1");
    positive("max_overlap_bound", s.max_overlap_bound);
    if (s.sort_every < 0) refuse("sort_every", s.sort_every, ">= 0 (0: never re-sort)");
    non_negative("contact.kn", s.contact.kn);
    non_negative("contact.ks", s.contact.ks);
    non_negative("contact.tau_n", s.contact.tau_n);
    non_negative("contact.tau_s", s.contact.tau_s);
    non_negative("contact.mu", s.contact.mu);
}

// Whether run() keeps the contacts of its last step (for snapshots).
enum class ContactRecording { off, last_step };

// Per-particle state and the interface every instantiation implements.
class SimulationBase {
public:
    explicit SimulationBase(const EngineSettings& s)
        : settings_((validate_settings(s), s)), builds_since_sort_(std::max(0, s.sort_every - 1)) {}
    virtual ~SimulationBase() = default;
    SimulationBase(const SimulationBase&) = delete;
    SimulationBase& operator=(const SimulationBase&) = delete;

    const EngineSettings& settings() const { return settings_; }
    const Particles& particles() const { return particles_; }
    long step() const { return step_; }
    double time() const { return time_; }
    long builds() const { return builds_; }                        // list builds so far
    long builds_since_sort() const { return builds_since_sort_; }  // since the last re-sort
    const StepStats& last_stats() const { return last_stats_; }
    // contacts of the last step of run(..., last_step)
    const ContactRecords& recorded() const { return recorded_; }

    // The counters of a checkpointed run, so that a resumed one continues bit for bit:
    // step >= 0, time finite and >= 0, builds_since_sort >= 0.
    void restore_counters(long step, double time, long builds_since_sort) {
        if (step < 0)
            throw std::invalid_argument("restore_counters: step = " + std::to_string(step) +
                                        ": must be >= 0");
        if (!(std::isfinite(time) && time >= 0.0)) {
            char text[32];
            std::snprintf(text, sizeof text, "%.15g", time);
            throw std::invalid_argument("restore_counters: time = " + std::string(text) +
                                        ": must be finite and >= 0");
        }
        // no upper bound: with sort_every = 0, or one particle, the count only grows
        if (builds_since_sort < 0)
            throw std::invalid_argument("restore_counters: builds_since_sort = " +
                                        std::to_string(builds_since_sort) + ": must be >= 0");
        step_ = step;
        time_ = time;
        builds_since_sort_ = builds_since_sort;
    }

    // Forces and torques of a checkpoint, which the integrator's next half kick reads.
    void restore_forces(const double* force, const double* torque) {
        const long n3 = 3 * particles_.count;
        std::copy(force, force + n3, particles_.force.begin());
        std::copy(torque, torque + n3, particles_.torque.begin());
    }

    void set_particles(const double* pos, const double* vel, const double* om, const double* diam,
                       const double* m, const double* inertia, const std::uint8_t* fix,
                       const std::int64_t* id, long n) {
        particles_.assign(settings_.dimension, pos, vel, om, diam, m, inertia, fix, id, n);
        particles_changed();
    }

    double kinetic_energy() const { return particles_.kinetic_energy(); }
    double rotational_energy() const { return particles_.rotational_energy(); }
    double gravitational_energy() const {
        return particles_.gravitational_energy(settings_.gravity_x, settings_.gravity_z);
    }

    virtual RunStatus run(long steps, ContactRecording recording) = 0;
    // Forces at the current state without advancing the tangential history (initial state).
    virtual void initialise_forces() = 0;
    // An extra list build at the current state that neither sorts nor counts towards
    // sorting, so that a run that checkpoints here and one resumed from it build identical
    // lists.
    virtual void rebuild() = 0;
    // Positions at the last list build (wrapped), and a rebuild of the list from such saved
    // reference positions without touching the current ones: a resumed run then holds the
    // very list the checkpointed run had, so a checkpoint never perturbs a trajectory.
    virtual const std::vector<double>& build_reference() const = 0;
    virtual void restore_build_reference(const double* reference) = 0;
    virtual double contact_energy() const = 0;
    virtual long neighbor_entries() const = 0;
    // The pair loop's first row of each thread, and the row count last (T + 1 values).
    virtual std::vector<long> thread_rows() const = 0;
    virtual void neighbor_pairs(std::int64_t* i_out, std::int64_t* j_out) const = 0;
    // Tangential history as (i, j, u) of the active contacts, particle row indices.
    virtual long history_size() const = 0;
    virtual void get_history(std::int64_t* i_out, std::int64_t* j_out, double* u_out) const = 0;
    virtual void set_history(const std::int64_t* i_in, const std::int64_t* j_in,
                             const double* u_in, long n) = 0;
    // The integrator's own arrays that a checkpoint must hold, (N, 3) each, by name.
    virtual std::vector<NamedArray> integrator_state() = 0;
    virtual std::string description() const = 0;

protected:
    virtual void particles_changed() = 0;

    const EngineSettings settings_;
    Particles particles_;
    long step_ = 0;
    double time_ = 0.0;
    long builds_ = 0;
    long builds_since_sort_ = 0;
    StepStats last_stats_;
    ContactRecords recorded_;
};

// When rebuild_neighbor_list builds.
enum class RebuildTrigger { always, when_moved_beyond_half_skin };
// Whether a build counts towards the next spatial re-sort (and may re-sort): a build of a
// time step does; an extra build (initial state, checkpoint, restore) does not, so that it
// leaves the trajectory unchanged.
enum class SortCounting { counts, does_not_count };

template <int D, class Law, class Tangential, template <int> class Integrator,
          bool Mixed = false>
class Simulation final : public SimulationBase {
    static constexpr bool has_history = Tangential::has_history;

public:
    explicit Simulation(const EngineSettings& s) : SimulationBase(s) {
        if (s.dimension != D) throw std::invalid_argument("dimension does not match instantiation");
    }

    std::string description() const override {
        return std::string(D == 3 ? "3d" : "2d") + "/" + Law::name + "/" + Tangential::name;
    }

    void initialise_forces() override {
        throw_on_failure(rebuild_neighbor_list(RebuildTrigger::always, SortCounting::counts));
        history_dt_ = 0.0;  // do not advance u_t: this is not a time step
        evaluate_forces<false>();
        const std::vector<Vec<D>> saved_history = history_.displacement;
        integrator_.start(
            particles_, settings_.dt, last_stats_.contacts,
            [&] {
                evaluate_forces<false>();
                return last_stats_.contacts;
            },
            [&] {
                history_.displacement = saved_history;
                evaluate_forces<false>();
            });
        history_dt_ = settings_.dt;
    }

    void rebuild() override {
        extra_build();
    }

    const std::vector<double>& build_reference() const override {
        return neighbors_.build_position();
    }

    void restore_build_reference(const double* reference) override {
        const std::vector<double> current = particles_.position;
        particles_.position.assign(reference, reference + 3 * particles_.count);
        // wraps nothing: the reference is wrapped
        extra_build();
        particles_.position = current;
        neighbors_.set_build_position(reference, particles_.count);
    }

    RunStatus run(long steps, ContactRecording recording) override {
        RunStatus status;
        history_dt_ = settings_.dt;
        const int nthreads = threads();
        for (long s = 0; s < steps; ++s) {
            const bool record = recording == ContactRecording::last_step && s == steps - 1;
            const double moved2 = integrator_.advance_to_force_time(
                particles_, settings_.dt,
                neighbors_.displacement_origin(particles_.position.data()), nthreads);
            neighbors_.note_displacement(moved2, settings_.skin);
            const RunStatus built = rebuild_neighbor_list(
                RebuildTrigger::when_moved_beyond_half_skin, SortCounting::counts);
            if (!built.completed()) {
                status = built;
                status.steps_done = s;
                return status;
            }
            if (record)
                evaluate_forces<true>();
            else
                evaluate_forces<false>();
            integrator_.complete_step(particles_, settings_.dt, nthreads);
            ++step_;
            time_ += settings_.dt;
            status.steps_done = s + 1;
            if (!(last_stats_.max_overlap <= settings_.max_overlap_bound)) {
                const long done = status.steps_done;
                status = overlap_failure(last_stats_.max_overlap, settings_.max_overlap_bound,
                                         step_);
                status.steps_done = done;
                return status;
            }
        }
        const Particles& p = particles_;
        for (long k = 0; k < 3 * p.count; ++k) {
            // the first non-finite component, position before velocity before spin
            const std::pair<CheckedQuantity, double> components[] = {
                {CheckedQuantity::position, p.position[k]},
                {CheckedQuantity::velocity, p.velocity[k]},
                {CheckedQuantity::angular_velocity, p.omega[k]}};
            for (const auto& [quantity, value] : components) {
                if (!std::isfinite(value)) {
                    const long done = status.steps_done;
                    status = non_finite_failure(quantity, value, p.ids[k / 3], step_);
                    status.steps_done = done;
                    return status;
                }
            }
        }
        return status;
    }

    double contact_energy() const override {
        return Forces::contact_energy(particles_, neighbors_, history_, settings_.contact, box());
    }

    long neighbor_entries() const override { return neighbors_.entries(); }

    std::vector<long> thread_rows() const override {
        const int count = threads();
        std::vector<long> rows(count + 1);
        for (int t = 0; t <= count; ++t) rows[t] = neighbors_.first_row(t, count);
        return rows;
    }

    void neighbor_pairs(std::int64_t* i_out, std::int64_t* j_out) const override {
        for (long i = 0; i < particles_.count; ++i)
            for (long k = neighbors_.offsets[i]; k < neighbors_.offsets[i + 1]; ++k) {
                i_out[k] = i;
                j_out[k] = neighbors_.partner[k];
            }
    }

    long history_size() const override {
        if constexpr (!has_history) return 0;
        return history_.active();
    }

    void get_history(std::int64_t* i_out, std::int64_t* j_out, double* u_out) const override {
        if constexpr (has_history) history_.export_to(neighbors_, i_out, j_out, u_out);
    }

    void set_history(const std::int64_t* i_in, const std::int64_t* j_in, const double* u_in,
                     long n) override {
        if constexpr (has_history) {
            if (!neighbors_.built()) extra_build();
            std::vector<typename ContactHistory<D>::Record> records;
            records.reserve(n);
            for (long r = 0; r < n; ++r)
                records.push_back({i_in[r], j_in[r], Vec<D>::load(u_in, r)});
            const long matched = history_.carry_over(std::move(records), neighbors_);
            if (matched != n)
                throw std::invalid_argument(
                    "set_history: " + std::to_string(n - matched) +
                    " contact(s) are not within the neighbour cutoff of the current positions");
        }
    }

    std::vector<NamedArray> integrator_state() override { return integrator_.checkpoint_state(); }

protected:
    void particles_changed() override {
        neighbors_.clear(particles_.count);
        history_.clear();
        forces_.release_buffers();
        integrator_.resize(particles_.count);
    }

private:
    using Forces = ForceLoop<D, Law, Tangential, Mixed>;

    NeighborList<D> neighbors_;
    ContactHistory<D> history_;
    Integrator<D> integrator_;
    Forces forces_;
    double history_dt_ = 0.0;  // dt of the Eq 4 increment; 0 outside time steps

    static void throw_on_failure(const RunStatus& r) {
        if (!r.completed()) throw std::runtime_error(describe(r));
    }

    // A build outside a time step (see rebuild()).
    void extra_build() {
        throw_on_failure(
            rebuild_neighbor_list(RebuildTrigger::always, SortCounting::does_not_count));
    }

    int threads() const {
#ifdef _OPENMP
        return std::max(1, settings_.threads);
#else
        return 1;
#endif
    }

    PeriodicBox box() const { return {settings_.lx, settings_.ly}; }

    template <bool Record>
    void evaluate_forces() {
        const ForceInputs in{settings_.contact, box(), settings_.gravity_x, settings_.gravity_z,
                             history_dt_, integrator_.force_velocities(particles_), threads()};
        last_stats_ =
            forces_.template compute<Record>(particles_, neighbors_, history_, in, recorded_);
    }

    // Bins, maybe re-sorts, builds the list and carries the contact history over.
    RunStatus rebuild_neighbor_list(RebuildTrigger trigger, SortCounting counting) {
        if (trigger == RebuildTrigger::when_moved_beyond_half_skin && !neighbors_.needs_rebuild())
            return {};
        CellGrid<D> grid;
        const RunStatus binned = grid.bin(particles_, box(), settings_.skin, step_);
        if (!binned.completed()) return binned;
        std::vector<typename ContactHistory<D>::Record> records;
        if constexpr (has_history) records = history_.records(neighbors_);

        const long n = particles_.count;
        const bool counted = counting == SortCounting::counts;
        if (counted) ++builds_since_sort_;
        if (counted && settings_.sort_every > 0 && builds_since_sort_ >= settings_.sort_every &&
            n > 1) {
            builds_since_sort_ = 0;
            const std::vector<long> order = grid.spatial_order();
            if (!order.empty()) {
                particles_.permute(order);
                integrator_.permute(order);
                grid.permute(order);
                std::vector<long> new_index(n);
                for (long i = 0; i < n; ++i) new_index[order[i]] = i;
                ContactHistory<D>::renumber(records, new_index);
            }
        }
        ++builds_;
        neighbors_.build(grid, particles_, box(), settings_.skin, threads());
        if constexpr (has_history) history_.carry_over(std::move(records), neighbors_);
        return {};
    }
};

// Creates the instantiation for a scene: dimension x law x tangential model x integrator
// (simulation.cpp). `law` is the scene's contact.law, one of the names in force_laws.hpp.
std::unique_ptr<SimulationBase> make_simulation(const EngineSettings& settings,
                                                const std::string& law);

// The names of the force laws the engine is compiled for (force_laws.hpp).
std::vector<std::string> force_law_names();

}  // namespace bagnold
