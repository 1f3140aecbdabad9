// Per-particle state of the reference engine, shared by every instantiation.
//
// Vectors are (N, 3) row-major doubles, the layout numpy sees, the same in 2D and 3D: a 2D
// scene moves in the x-z plane and never touches y (see vec.hpp). Columns are (N).
// Quantities derived from the input (radius, 1/radius, 1/m, 1/I, the gravitational mass)
// are computed once here. A fixed particle gets 1/m = 1/I = 0 and gravitational mass 0, so
// that the integrators and the body force (Eq 7) treat it without a branch: it never moves.
//
// Rows are re-ordered now and then for cache locality (neighbor_list.hpp decides when);
// `ids` maps each row to the particle's id.
#pragma once

#include <cstdint>
#include <vector>

namespace bagnold {

// out[row i] = v[row order[i]], for rows of `stride` values.
template <class T>
void apply_order(std::vector<T>& v, const std::vector<long>& order, int stride) {
    if (v.empty()) return;
    std::vector<T> out(v.size());
    const long n = static_cast<long>(order.size());
    for (long i = 0; i < n; ++i)
        for (int a = 0; a < stride; ++a) out[stride * i + a] = v[stride * order[i] + a];
    v.swap(out);
}

struct Particles {
    long count = 0;
    std::vector<double> position, velocity, omega, force, torque;  // (N, 3)
    std::vector<double> diameter, radius, inv_radius, mass, inv_mass, inv_inertia,
        gravity_mass;  // (N)
    std::vector<std::uint8_t> fixed;
    std::vector<std::int64_t> ids;

    void assign(int dimension, const double* pos, const double* vel, const double* om,
                const double* diam, const double* m, const double* inertia,
                const std::uint8_t* fix, const std::int64_t* id, long n) {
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
            if (fixed[i]) {
                for (int a = 0; a < 3; ++a) velocity[3 * i + a] = omega[3 * i + a] = 0.0;
            }
            if (dimension == 2) {  // motion confined to the x-z plane
                velocity[3 * i + 1] = 0.0;
                position[3 * i + 1] = 0.0;
                omega[3 * i] = omega[3 * i + 2] = 0.0;
            }
        }
        force.assign(3 * n, 0.0);
        torque.assign(3 * n, 0.0);
    }

    // Row i becomes row order[i] (a spatial re-sort); every per-particle array moves.
    void permute(const std::vector<long>& order) {
        for (auto* v : {&position, &velocity, &omega, &force, &torque}) apply_order(*v, order, 3);
        for (auto* v : {&diameter, &radius, &inv_radius, &mass, &inv_mass, &inv_inertia,
                        &gravity_mass})
            apply_order(*v, order, 1);
        apply_order(fixed, order, 1);
        apply_order(ids, order, 1);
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

    // -sum m g.x, for gravity (gravity_x, 0, gravity_z) (Eq 7); fixed particles excluded.
    double gravitational_energy(double gravity_x, double gravity_z) const {
        double e = 0.0;
        for (long i = 0; i < count; ++i)
            e -= gravity_mass[i] * (gravity_x * position[3 * i] + gravity_z * position[3 * i + 2]);
        return e;
    }
};

}  // namespace bagnold
