// The reference engine: chute-flow DEM with the contact law of Ertas et al. (2000),
// Eqs 1-7. This file composes the parts, one job a file:
//   particles.hpp        per-particle state, re-sorting, energies
//   neighbor_list.hpp    cell lists, the half Verlet list, the displacement trigger
//   contact_history.hpp  u_t per contact, carried across rebuilds, re-sorts and checkpoints
//   integrators.hpp      VelocityVerlet, GearFourValue (each with its own state)
//   force_loop.hpp       body force (Eq 7) and the pair loop
//   contact_law.hpp, tangential.hpp, force_laws.hpp   the contact law (Eqs 1-6)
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
// is checked to be finite.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "contact_history.hpp"
#include "contact_law.hpp"
#include "force_loop.hpp"
#include "integrators.hpp"
#include "neighbor_list.hpp"
#include "particles.hpp"
#include "tangential.hpp"
#include "vec.hpp"

namespace bagnold {

enum class Integrator : int { velocity_verlet = 0, gear3 = 1 };

struct EngineSettings {
    int dimension = 3;
    double lx = 10.0, ly = 10.0;  // periodic lengths (ly unused in 2D)
    double gravity_x = 0.0, gravity_z = -1.0;
    double dt = 1e-4;
    double skin = 0.3;
    Integrator integrator = Integrator::velocity_verlet;
    int threads = 1;
    double max_overlap_bound = 0.1;  // in units of d; beyond it a run is stopped
    int sort_every = 20;             // spatial re-sort every this many list builds (0: never)
    ContactParameters contact;
};

// How a run ended; the values are those the binding reports as `code`.
enum class RunOutcome : int {
    completed = 0,
    non_finite_state = 1,      // a position, velocity or spin (or an overlap) is not finite
    overlap_beyond_bound = 2,  // max overlap > max_overlap_bound
    particle_escaped = 3,      // the pile spans too many cells in z
    box_too_small = 4,         // the periodic box is shorter than two neighbour cells
};

struct RunStatus {
    long steps_done = 0;
    RunOutcome outcome = RunOutcome::completed;
    std::string message;
};

// Whether run() keeps the contacts of its last step (for snapshots).
enum class ContactRecording { off, last_step };

// Per-particle state and the interface every instantiation implements.
class SimulationBase {
public:
    explicit SimulationBase(const EngineSettings& s)
        : settings(s), builds_since_sort(std::max(0, s.sort_every - 1)) {}
    virtual ~SimulationBase() = default;

    EngineSettings settings;
    Particles particles;
    long step = 0;
    double time = 0.0;
    long builds = 0;             // neighbour-list builds so far
    long builds_since_sort = 0;  // counted builds since the last spatial re-sort
    StepStats last_stats;
    ContactRecords recorded;  // contacts of the last step of run(..., last_step)

    void set_particles(const double* pos, const double* vel, const double* om, const double* diam,
                       const double* m, const double* inertia, const std::uint8_t* fix,
                       const std::int64_t* id, long n) {
        particles.assign(settings.dimension, pos, vel, om, diam, m, inertia, fix, id, n);
        particles_changed();
    }

    double kinetic_energy() const { return particles.kinetic_energy(); }
    double rotational_energy() const { return particles.rotational_energy(); }
    double gravitational_energy() const {
        return particles.gravitational_energy(settings.gravity_x, settings.gravity_z);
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
};

// When rebuild_neighbor_list builds.
enum class RebuildTrigger { always, when_moved_beyond_half_skin };
// Whether a build counts towards the next spatial re-sort (and may re-sort): a build of a
// time step does; an extra build (initial state, checkpoint, restore) does not, so that it
// leaves the trajectory unchanged.
enum class SortCounting { counts, does_not_count };

template <int D, class Law, class Tangential, template <int> class Integrator>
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
            particles, settings.dt, last_stats.contacts,
            [&] {
                evaluate_forces<false>();
                return last_stats.contacts;
            },
            [&] {
                history_.displacement = saved_history;
                evaluate_forces<false>();
            });
        history_dt_ = settings.dt;
    }

    void rebuild() override {
        extra_build();
    }

    const std::vector<double>& build_reference() const override {
        return neighbors_.build_position();
    }

    void restore_build_reference(const double* reference) override {
        const std::vector<double> current = particles.position;
        particles.position.assign(reference, reference + 3 * particles.count);
        // wraps nothing: the reference is wrapped
        extra_build();
        particles.position = current;
        neighbors_.set_build_position(reference, particles.count);
    }

    RunStatus run(long steps, ContactRecording recording) override {
        RunStatus status;
        history_dt_ = settings.dt;
        const int nthreads = threads();
        for (long s = 0; s < steps; ++s) {
            const bool record = recording == ContactRecording::last_step && s == steps - 1;
            const double moved2 = integrator_.advance_to_force_time(
                particles, settings.dt,
                neighbors_.displacement_origin(particles.position.data()), nthreads);
            neighbors_.note_displacement(moved2, settings.skin);
            const BuildResult built = rebuild_neighbor_list(
                RebuildTrigger::when_moved_beyond_half_skin, SortCounting::counts);
            if (built.outcome != RunOutcome::completed) {
                status.outcome = built.outcome;
                status.message = built.message;
                return status;
            }
            if (record)
                evaluate_forces<true>();
            else
                evaluate_forces<false>();
            integrator_.complete_step(particles, settings.dt, nthreads);
            ++step;
            time += settings.dt;
            status.steps_done = s + 1;
            if (!(last_stats.max_overlap <= settings.max_overlap_bound)) {
                status.outcome = std::isfinite(last_stats.max_overlap)
                                     ? RunOutcome::overlap_beyond_bound
                                     : RunOutcome::non_finite_state;
                status.message = "maximum overlap " + std::to_string(last_stats.max_overlap) +
                                 " exceeds the bound " +
                                 std::to_string(settings.max_overlap_bound) + " at step " +
                                 std::to_string(step);
                return status;
            }
        }
        const Particles& p = particles;
        for (long k = 0; k < 3 * p.count; ++k) {
            if (!std::isfinite(p.position[k]) || !std::isfinite(p.velocity[k]) ||
                !std::isfinite(p.omega[k])) {
                status.outcome = RunOutcome::non_finite_state;
                status.message = "non-finite state of particle id " +
                                 std::to_string(p.ids[k / 3]) + " at step " + std::to_string(step);
                return status;
            }
        }
        return status;
    }

    double contact_energy() const override {
        return Forces::contact_energy(particles, neighbors_, history_, settings.contact, box());
    }

    long neighbor_entries() const override { return neighbors_.entries(); }

    void neighbor_pairs(std::int64_t* i_out, std::int64_t* j_out) const override {
        for (long i = 0; i < particles.count; ++i)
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
        neighbors_.clear(particles.count);
        history_.clear();
        forces_.release_buffers();
        integrator_.resize(particles.count);
    }

private:
    using Forces = ForceLoop<D, Law, Tangential>;

    NeighborList<D> neighbors_;
    ContactHistory<D> history_;
    Integrator<D> integrator_;
    Forces forces_;
    double history_dt_ = 0.0;  // dt of the Eq 4 increment; 0 outside time steps

    struct BuildResult {
        RunOutcome outcome = RunOutcome::completed;
        std::string message;
    };

    static void throw_on_failure(const BuildResult& r) {
        if (r.outcome != RunOutcome::completed) throw std::runtime_error(r.message);
    }

    // A build outside a time step (see rebuild()).
    void extra_build() {
        throw_on_failure(
            rebuild_neighbor_list(RebuildTrigger::always, SortCounting::does_not_count));
    }

    int threads() const {
#ifdef _OPENMP
        return std::max(1, settings.threads);
#else
        return 1;
#endif
    }

    PeriodicBox box() const { return {settings.lx, settings.ly}; }

    template <bool Record>
    void evaluate_forces() {
        const ForceInputs in{settings.contact, box(), settings.gravity_x, settings.gravity_z,
                             history_dt_, integrator_.force_velocities(particles), threads()};
        last_stats =
            forces_.template compute<Record>(particles, neighbors_, history_, in, recorded);
    }

    // Bins, maybe re-sorts, builds the list and carries the contact history over.
    BuildResult rebuild_neighbor_list(RebuildTrigger trigger, SortCounting counting) {
        if (trigger == RebuildTrigger::when_moved_beyond_half_skin && !neighbors_.needs_rebuild())
            return {};
        CellGrid<D> grid;
        const auto binned = grid.bin(particles, box(), settings.skin, step);
        switch (binned.failure) {
            case BinningFailure::none: break;
            case BinningFailure::non_finite_position:
                return {RunOutcome::non_finite_state, binned.message};
            case BinningFailure::particle_escaped:
                return {RunOutcome::particle_escaped, binned.message};
            case BinningFailure::box_too_small:
                return {RunOutcome::box_too_small, binned.message};
        }
        std::vector<typename ContactHistory<D>::Record> records;
        if constexpr (has_history) records = history_.records(neighbors_);

        const long n = particles.count;
        const bool counted = counting == SortCounting::counts;
        if (counted) ++builds_since_sort;
        if (counted && settings.sort_every > 0 && builds_since_sort >= settings.sort_every &&
            n > 1) {
            builds_since_sort = 0;
            const std::vector<long> order = grid.spatial_order();
            if (!order.empty()) {
                particles.permute(order);
                integrator_.permute(order);
                grid.permute(order);
                std::vector<long> new_index(n);
                for (long i = 0; i < n; ++i) new_index[order[i]] = i;
                ContactHistory<D>::renumber(records, new_index);
            }
        }
        ++builds;
        neighbors_.build(grid, particles, box(), settings.skin, threads());
        if constexpr (has_history) history_.carry_over(std::move(records), neighbors_);
        return {};
    }
};

// Creates the instantiation for a scene: dimension x law x tangential model x integrator
// (simulation.cpp). `law` is the scene's contact.law, one of the names in force_laws.hpp.
SimulationBase* make_simulation(const EngineSettings& settings, const std::string& law);

// The names of the force laws the engine is compiled for (force_laws.hpp).
std::vector<std::string> force_law_names();

}  // namespace bagnold
