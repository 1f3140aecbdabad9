// Tangential force models of Ertas et al. (2000), Eqs 4 and 6 with the Coulomb limit, as
// compile-time policies: each one computes the tangential force of a touching pair and
// updates the pair's tangential displacement u_t (contact_history.hpp stores it).
//
//   du_t/dt = v_t - (u_t . v12) r12 / |r12|^2                          (Eq 4)
//   F_t     = ks f(delta/d_eff) (-u_t - tau_s v_t),  |F_t| <= mu |F_n|   (Eq 6)
//
// with v_t the relative surface velocity at the contact point (Eq 3, contact_law.hpp) and
// f the force law's factor. Units: ks in mg/d, tau_s in sqrt(d/g), mu dimensionless.
//
// Discrete form of Eq 4 used every step, in this order:
//   1. rotation: the stored u_t is turned rigidly into the current tangent plane
//      (projected, then rescaled to its old length). This integrates Eq 4's second term
//      over the step exactly to first order and keeps u_t tangent and |u_t| unchanged by
//      rotation, as the continuous Eq 4 does.
//   2. increment: u_t += dt * v_t(step-averaged velocities), i.e. the relative tangential
//      displacement of the contact points over the step (second-order accurate).
//   3. Coulomb truncation: if |F_t| > mu |F_n| (F_n including its damping, as Eq 5),
//      F_t is scaled to mu |F_n| and u_t is reset to the value that gives that force,
//      u_t = -F_t/(ks f) - tau_s v_t.
//   u_t is zero when a contact starts and is discarded when delta <= 0.
//
// A policy has `name` (the engine variant), `has_history` (whether u_t is stored per
// contact; without it there is no tangential force and so no torque) and
//   add_force(c, dt, f, normal_magnitude, geometry, now, step_avg, u_t, F_t, total)
// which adds F_t to `total` and stores it in F_t. simulation.cpp picks the policy from the
// scene's constants.
#pragma once

#include <cmath>

#include "contact_law.hpp"
#include "vec.hpp"

namespace bagnold {

// No tangential force (mu = 0 or ks = 0): nothing is stored, transferred or added.
struct Frictionless {
    static constexpr bool has_history = false;
    static constexpr const char* name = "frictionless";

    template <int D>
    static void add_force(const ContactParameters&, double /*dt*/, double /*f*/,
                          double /*normal_magnitude*/, const ContactGeometry<D>&,
                          const PairVelocities<D>& /*now*/, const PairVelocities<D>& /*step_avg*/,
                          Vec<D>& /*tangential_displacement*/, Vec<D>& /*tangential_force*/,
                          Vec<D>& /*total*/) {}
};

// Elastic tangential displacement with Coulomb truncation, Eqs 4 and 6; Damped: tau_s != 0
// (the -tau_s v_t term of Eq 6 is compiled only then).
template <bool Damped>
struct ElasticFriction {
    static constexpr bool has_history = true;
    static constexpr const char* name = Damped ? "elastic-damped" : "elastic";

    // f: the law's factor f(delta/d_eff); normal_magnitude: signed |F_n| of Eq 5 (with its
    // damping), the Coulomb limit's reference.
    template <int D>
    static void add_force(const ContactParameters& c, double dt, double f,
                          double normal_magnitude, const ContactGeometry<D>& g,
                          const PairVelocities<D>& now, const PairVelocities<D>& step_avg,
                          Vec<D>& tangential_displacement, Vec<D>& tangential_force,
                          Vec<D>& total) {
        Vec<D>& u = tangential_displacement;
        // Eq 4, step 1: turn u rigidly into the current tangent plane.
        const double u_normal = dot(u, g.normal);
        if (u_normal != 0.0) {
            const double old_length2 = norm2(u);
            u -= g.normal * u_normal;
            const double new_length2 = norm2(u);
            if (new_length2 > 0.0) u *= std::sqrt(old_length2 / new_length2);
        }
        // Eq 4, step 2: increment with the step-averaged relative surface velocity (Eq 3).
        u += tangential_velocity(g, step_avg) * dt;
        const double ks_f = c.ks * f;
        Vec<D> ft = u * (-ks_f);  // Eq 6
        Vec<D> vt_now{};
        if constexpr (Damped) {
            vt_now = tangential_velocity(g, now);
            ft -= vt_now * (ks_f * c.tau_s);
        }
        // Step 3: Coulomb truncation |F_t| <= mu |F_n|, u_t set to the value that gives it.
        const double limit = c.mu * std::abs(normal_magnitude);
        const double ft2 = norm2(ft);
        if (ft2 > limit * limit) {
            ft *= limit / std::sqrt(ft2);
            if (ks_f > 0.0) {
                u = ft * (-1.0 / ks_f);
                if constexpr (Damped) u -= vt_now * c.tau_s;
            }
        }
        tangential_force = ft;
        total += ft;
    }
};

}  // namespace bagnold
