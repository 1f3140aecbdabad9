// Python binding of the reference engine (nanobind). Thin: conversion and lifetime only;
// validation and documentation live in the Python package (bagnold.reference_engine), and
// the core's own guards (validate_settings, restore_counters) in simulation.hpp.
// Ownership: Engine owns its simulation through the std::unique_ptr make_simulation
// returns; every array view keeps the Engine alive (reference_internal). Nothing of the
// simulation is written from Python except through its validating methods.
#include <memory>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "core/simulation.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using bagnold::EngineSettings;
using bagnold::NamedArray;
using bagnold::RunStatus;
using bagnold::SimulationBase;

namespace {

using Rows3 = nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;
using Column = nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu>;
using Flags = nb::ndarray<const std::uint8_t, nb::shape<-1>, nb::c_contig, nb::device::cpu>;
using Ids = nb::ndarray<const std::int64_t, nb::shape<-1>, nb::c_contig, nb::device::cpu>;
using Rows3Out = nb::ndarray<nb::numpy, const double, nb::shape<-1, 3>>;
using ColumnOut = nb::ndarray<nb::numpy, const double, nb::shape<-1>>;
using IdsOut = nb::ndarray<nb::numpy, const std::int64_t, nb::shape<-1>>;
using FlagsOut = nb::ndarray<nb::numpy, const std::uint8_t, nb::shape<-1>>;

struct Engine {
    const std::unique_ptr<SimulationBase> sim;
    Engine(const EngineSettings& s, const std::string& law)
        : sim(bagnold::make_simulation(s, law)) {}
    SimulationBase& get() { return *sim; }
    const bagnold::Particles& particles() const { return sim->particles(); }
};

// Read-only views over engine memory; they keep the engine alive (reference_internal).
Rows3Out rows(const std::vector<double>& v, long n) {
    return Rows3Out(v.data(), {size_t(n), 3});
}
ColumnOut column(const std::vector<double>& v, long n) {
    return ColumnOut(v.data(), {size_t(n)});
}

// Checkpoint names of the integrator arrays, in set_integrator_state's argument order.
constexpr const char* checkpoint_names[] = {"accel", "jerk", "angular_accel", "angular_jerk"};

using bagnold::Particles;
Rows3Out particle_rows(Engine& e, std::vector<double> Particles::*array) {
    return rows(e.particles().*array, e.particles().count);
}
ColumnOut particle_column(Engine& e, std::vector<double> Particles::*array) {
    return column(e.particles().*array, e.particles().count);
}

template <class T>
nb::ndarray<nb::numpy, T> owned(std::vector<T>&& data, std::initializer_list<size_t> shape) {
    auto* heap = new std::vector<T>(std::move(data));
    nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
    return nb::ndarray<nb::numpy, T>(heap->data(), shape, owner);
}

}  // namespace

NB_MODULE(_core, m) {
    m.doc() = "Compiled core of the bagnold reference engine (see bagnold.reference_engine).";

    nb::enum_<bagnold::RunOutcome>(m, "RunOutcome", nb::is_arithmetic(),
                                   "Which check ended a run; `run().outcome` (0: completed).")
        .value("completed", bagnold::RunOutcome::completed)
        .value("non_finite_state", bagnold::RunOutcome::non_finite_state)
        .value("overlap_beyond_bound", bagnold::RunOutcome::overlap_beyond_bound)
        .value("particle_escaped", bagnold::RunOutcome::particle_escaped)
        .value("box_too_small", bagnold::RunOutcome::box_too_small);

    nb::enum_<bagnold::CheckedQuantity>(m, "CheckedQuantity", nb::is_arithmetic(),
                                        "The quantity a failed check measured; its name is "
                                        "the key a RunFailure records.")
        .value("none", bagnold::CheckedQuantity::none)
        .value("max_overlap", bagnold::CheckedQuantity::max_overlap)
        .value("position", bagnold::CheckedQuantity::position)
        .value("velocity", bagnold::CheckedQuantity::velocity)
        .value("angular_velocity", bagnold::CheckedQuantity::angular_velocity)
        .value("z_span", bagnold::CheckedQuantity::z_span)
        .value("lx", bagnold::CheckedQuantity::lx)
        .value("ly", bagnold::CheckedQuantity::ly);

    nb::class_<RunStatus>(m, "RunStatus",
                          "How a run() call ended: the check that stopped it (outcome), the "
                          "quantity it measured, the value found, the bound, the step and the "
                          "particle id (-1: none); message is made from these fields.")
        .def_ro("steps_done", &RunStatus::steps_done)
        .def_ro("outcome", &RunStatus::outcome)
        .def_ro("quantity", &RunStatus::quantity)
        .def_ro("value", &RunStatus::value)
        .def_ro("limit", &RunStatus::limit)
        .def_ro("step", &RunStatus::step)
        .def_ro("particle_id", &RunStatus::particle_id)
        .def_prop_ro("completed", &RunStatus::completed)
        .def_prop_ro("message", [](const RunStatus& s) { return bagnold::describe(s); })
        .def("__repr__", [](const RunStatus& s) {
            return "RunStatus(steps_done=" + std::to_string(s.steps_done) + ", outcome=" +
                   std::to_string(int(s.outcome)) + ", message='" + bagnold::describe(s) + "')";
        });

    nb::class_<bagnold::ContactParameters>(m, "ContactParameters")
        .def(nb::init<>())
        .def_rw("kn", &bagnold::ContactParameters::kn)
        .def_rw("ks", &bagnold::ContactParameters::ks)
        .def_rw("tau_n", &bagnold::ContactParameters::tau_n)
        .def_rw("tau_s", &bagnold::ContactParameters::tau_s)
        .def_rw("mu", &bagnold::ContactParameters::mu)
        .def_rw("clamp_attractive", &bagnold::ContactParameters::clamp_attractive);

    nb::class_<EngineSettings>(m, "EngineSettings")
        .def(nb::init<>())
        .def_rw("dimension", &EngineSettings::dimension)
        .def_rw("lx", &EngineSettings::lx)
        .def_rw("ly", &EngineSettings::ly)
        .def_rw("gravity_x", &EngineSettings::gravity_x)
        .def_rw("gravity_z", &EngineSettings::gravity_z)
        .def_rw("dt", &EngineSettings::dt)
        .def_rw("skin", &EngineSettings::skin)
        .def_prop_rw(
            "integrator",
            [](const EngineSettings& s) {
                return s.integrator == bagnold::Integrator::gear3 ? "gear3" : "velocity-verlet";
            },
            [](EngineSettings& s, const std::string& name) {
                if (name == "velocity-verlet") s.integrator = bagnold::Integrator::velocity_verlet;
                else if (name == "gear3") s.integrator = bagnold::Integrator::gear3;
                else throw std::invalid_argument("integrator '" + name +
                                                 "' is not 'velocity-verlet' or 'gear3'");
            })
        .def_prop_rw(
            "precision",
            [](const EngineSettings& s) {
                return s.precision == bagnold::Precision::mixed ? "mixed" : "double";
            },
            [](EngineSettings& s, const std::string& name) {
                if (name == "double") s.precision = bagnold::Precision::double_;
                else if (name == "mixed") s.precision = bagnold::Precision::mixed;
                else throw std::invalid_argument("precision '" + name +
                                                 "' is not 'double' or 'mixed'");
            })
        .def_rw("threads", &EngineSettings::threads)
        .def_rw("max_overlap_bound", &EngineSettings::max_overlap_bound)
        .def_rw("sort_every", &EngineSettings::sort_every)
        .def_rw("contact", &EngineSettings::contact);

    nb::class_<Engine>(m, "Engine")
        .def(nb::init<const EngineSettings&, const std::string&>(), "settings"_a, "law"_a)
        .def_prop_ro("description", [](Engine& e) { return e.get().description(); })
        .def(
            "set_particles",
            [](Engine& e, Rows3 pos, Rows3 vel, Rows3 om, Column diam, Column mass,
               Column inertia, Flags fixed, Ids ids) {
                const size_t n = pos.shape(0);
                if (vel.shape(0) != n || om.shape(0) != n || diam.shape(0) != n ||
                    mass.shape(0) != n || inertia.shape(0) != n || fixed.shape(0) != n ||
                    ids.shape(0) != n)
                    throw std::invalid_argument("set_particles: all arrays need the same length");
                e.get().set_particles(pos.data(), vel.data(), om.data(), diam.data(), mass.data(),
                                      inertia.data(), fixed.data(), ids.data(), long(n));
            },
            "positions"_a, "velocities"_a, "angular_velocities"_a, "diameters"_a, "masses"_a,
            "inertia"_a, "fixed"_a, "ids"_a)
        .def("initialise_forces", [](Engine& e) { e.get().initialise_forces(); })
        .def("rebuild", [](Engine& e) { e.get().rebuild(); })
        .def("build_reference",
             [](Engine& e) {
                 std::vector<double> copy = e.get().build_reference();
                 const size_t n = copy.size() / 3;
                 return owned(std::move(copy), {n, 3});
             })
        .def(
            "restore_build_reference",
            [](Engine& e, Rows3 reference) {
                if (reference.shape(0) != size_t(e.particles().count))
                    throw std::invalid_argument(
                        "restore_build_reference: " + std::to_string(reference.shape(0)) +
                        " rows, the engine holds " + std::to_string(e.particles().count));
                e.get().restore_build_reference(reference.data());
            },
            "reference"_a)
        .def(
            "run",
            [](Engine& e, long steps, bool record_last) {
                if (steps < 0)
                    throw std::invalid_argument("run: steps = " + std::to_string(steps) +
                                                ": must be >= 0");
                const auto recording = record_last ? bagnold::ContactRecording::last_step
                                                   : bagnold::ContactRecording::off;
                nb::gil_scoped_release release;
                return e.get().run(steps, recording);
            },
            "steps"_a, "record_last"_a = false,
            "Advance `steps` steps; returns a RunStatus. With record_last, contacts() holds the "
            "contacts of the last step.")
        .def_prop_ro("count", [](Engine& e) { return e.particles().count; })
        .def_prop_ro("step", [](Engine& e) { return e.get().step(); })
        .def_prop_ro("time", [](Engine& e) { return e.get().time(); })
        .def_prop_ro("builds_since_sort", [](Engine& e) { return e.get().builds_since_sort(); })
        .def(
            "restore_counters",
            [](Engine& e, long step, double time, long builds_since_sort) {
                e.get().restore_counters(step, time, builds_since_sort);
            },
            "step"_a, "time"_a, "builds_since_sort"_a,
            "A checkpoint's step, time and list builds since the last re-sort (validated: "
            "step >= 0, time finite and >= 0, builds_since_sort >= 0).")
        .def_prop_ro("builds", [](Engine& e) { return e.get().builds(); })
        .def_prop_ro("max_overlap", [](Engine& e) { return e.get().last_stats().max_overlap; })
        .def_prop_ro("contact_count", [](Engine& e) { return e.get().last_stats().contacts; })
        .def("kinetic_energy", [](Engine& e) { return e.get().kinetic_energy(); })
        .def("rotational_energy", [](Engine& e) { return e.get().rotational_energy(); })
        .def("gravitational_energy", [](Engine& e) { return e.get().gravitational_energy(); })
        .def("contact_energy", [](Engine& e) { return e.get().contact_energy(); })
        .def_prop_ro("positions", [](Engine& e) { return particle_rows(e, &Particles::position); },
                     nb::rv_policy::reference_internal)
        .def_prop_ro("velocities", [](Engine& e) { return particle_rows(e, &Particles::velocity); },
                     nb::rv_policy::reference_internal)
        .def_prop_ro("angular_velocities",
                     [](Engine& e) { return particle_rows(e, &Particles::omega); },
                     nb::rv_policy::reference_internal)
        .def_prop_ro("forces", [](Engine& e) { return particle_rows(e, &Particles::force); },
                     nb::rv_policy::reference_internal)
        .def_prop_ro("torques", [](Engine& e) { return particle_rows(e, &Particles::torque); },
                     nb::rv_policy::reference_internal)
        .def_prop_ro("diameters",
                     [](Engine& e) { return particle_column(e, &Particles::diameter); },
                     nb::rv_policy::reference_internal)
        .def_prop_ro("masses", [](Engine& e) { return particle_column(e, &Particles::mass); },
                     nb::rv_policy::reference_internal)
        .def_prop_ro("ids",
                     [](Engine& e) {
                         return IdsOut(e.particles().ids.data(), {size_t(e.particles().count)});
                     },
                     nb::rv_policy::reference_internal)
        .def_prop_ro(
            "fixed",
            [](Engine& e) {
                return FlagsOut(e.particles().fixed.data(), {size_t(e.particles().count)});
            },
            nb::rv_policy::reference_internal)
        // The integrator's checkpoint arrays under the names the checkpoint file uses. An
        // integrator without one of them (velocity Verlet has none) reports zeros for it,
        // and set_integrator_state ignores what it does not hold.
        .def("integrator_state",
             [](Engine& e) {
                 SimulationBase& s = e.get();
                 const long n = s.particles().count;
                 nb::dict out;
                 for (const char* name : checkpoint_names)
                     out[name] = owned(std::vector<double>(3 * size_t(n), 0.0), {size_t(n), 3});
                 for (const NamedArray& a : s.integrator_state()) out[a.name] = rows(*a.values, n);
                 return out;
             },
             nb::rv_policy::reference_internal,
             nb::sig("def integrator_state(self) -> "
                     "dict[str, numpy.typing.NDArray[numpy.float64]]"))
        .def(
            "set_integrator_state",
            [](Engine& e, Rows3 force, Rows3 torque, Rows3 accel, Rows3 jerk, Rows3 ang_accel,
               Rows3 ang_jerk) {
                SimulationBase& s = e.get();
                const size_t n = size_t(s.particles().count), n3 = 3 * n;
                const Rows3* given[] = {&accel, &jerk, &ang_accel, &ang_jerk};
                for (auto* a : {&force, &torque, &accel, &jerk, &ang_accel, &ang_jerk})
                    if (a->shape(0) != n)
                        throw std::invalid_argument(
                            "set_integrator_state: an array of " + std::to_string(a->shape(0)) +
                            " rows, the engine holds " + std::to_string(n));
                s.restore_forces(force.data(), torque.data());
                for (const NamedArray& a : s.integrator_state())
                    for (int k = 0; k < 4; ++k)
                        if (std::string(a.name) == checkpoint_names[k])
                            std::copy(given[k]->data(), given[k]->data() + n3, a.values->begin());
            },
            "forces"_a, "torques"_a, "accel"_a, "jerk"_a, "angular_accel"_a, "angular_jerk"_a)
        .def("contacts",
             [](Engine& e) {
                 // Contacts recorded on the last step of run(record_last=True).
                 const bagnold::ContactRecords& r = e.get().recorded();
                 const size_t m = r.i.size();
                 nb::dict out;
                 out["i"] = IdsOut(r.i.data(), {m});
                 out["j"] = IdsOut(r.j.data(), {m});
                 out["force"] = Rows3Out(r.force.data(), {m, 3});
                 out["branch"] = Rows3Out(r.branch.data(), {m, 3});
                 out["overlap"] = ColumnOut(r.overlap.data(), {m});
                 return out;
             },
             nb::rv_policy::reference_internal,
             nb::sig("def contacts(self) -> "
                     "dict[str, numpy.typing.NDArray[numpy.int64] | "
                     "numpy.typing.NDArray[numpy.float64]]"),
             "Contacts of the last step of run(record_last=True): i, j (rows), force (on i by "
             "j), branch (r_i - r_j), overlap.")
        .def("neighbor_pairs",
             [](Engine& e) {
                 SimulationBase& s = e.get();
                 const long m = s.neighbor_entries();
                 std::vector<std::int64_t> i(m), j(m);
                 s.neighbor_pairs(i.data(), j.data());
                 return nb::make_tuple(owned(std::move(i), {size_t(m)}),
                                       owned(std::move(j), {size_t(m)}));
             },
             nb::sig("def neighbor_pairs(self) -> "
                     "tuple[numpy.typing.NDArray[numpy.int64], numpy.typing.NDArray[numpy.int64]]"),
             "Rows (i, j) of every neighbour-list entry, j > i.")
        .def("thread_rows", [](Engine& e) { return e.get().thread_rows(); },
             "The pair loop's first row of each thread and the row count last: the cuts of "
             "the last list build, balanced by estimated pair work.")
        .def("history",
             [](Engine& e) {
                 SimulationBase& s = e.get();
                 const long m = s.history_size();
                 std::vector<std::int64_t> i(m), j(m);
                 std::vector<double> u(3 * size_t(m));
                 s.get_history(i.data(), j.data(), u.data());
                 return nb::make_tuple(owned(std::move(i), {size_t(m)}),
                                       owned(std::move(j), {size_t(m)}),
                                       owned(std::move(u), {size_t(m), 3}));
             },
             nb::sig("def history(self) -> "
                     "tuple[numpy.typing.NDArray[numpy.int64], numpy.typing.NDArray[numpy.int64], "
                     "numpy.typing.NDArray[numpy.float64]]"),
             "Active contacts' rows (i, j) and tangential displacement u_t of i (Eq 4).")
        .def(
            "set_history",
            [](Engine& e, Ids i, Ids j, Rows3 u) {
                if (i.shape(0) != j.shape(0) || i.shape(0) != u.shape(0))
                    throw std::invalid_argument("set_history: i, j, u need the same length");
                e.get().set_history(i.data(), j.data(), u.data(), long(i.shape(0)));
            },
            "i"_a, "j"_a, "u"_a);

    // The force laws compiled in (force_laws.hpp): the values `Engine(settings, law)` takes.
    m.attr("force_laws") = nb::tuple(nb::cast(bagnold::force_law_names()));
    // which build of the mixed-precision batch kernel runs here: "avx2" or "portable"
    m.def("mixed_kernel_build", []() {
        return bagnold::mixed::avx2_in_use() && !bagnold::mixed::portable_requested()
                   ? "avx2" : "portable";
    });

    m.attr("openmp") =
#ifdef _OPENMP
        true;
#else
        false;
#endif
}
