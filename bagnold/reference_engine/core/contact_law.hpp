// The contact law of Ertas et al. (2000), Eqs 1-6, as compile-time policies.
//
// Units: reduced, d = m = g = 1. kn, ks in units of mg/d; tau_n, tau_s in sqrt(d/g);
// mu dimensionless. For a pair (1, 2) with r12 = r1 - r2, n = r12/|r12|:
//
//   delta = (d1 + d2)/2 - |r12|                                        (Eq 1)
//   v_n   = v12 . n                                                    (Eq 2)
//   v_t   = v12 - v_n n - (a1 w1 + a2 w2) x n                          (Eq 3)
//   du_t/dt = v_t - (u_t . v12) r12 / |r12|^2                          (Eq 4)
//   F_n   = kn f(delta/d_eff) (delta - tau_n v_n) n                    (Eq 5)
//   F_t   = ks f(delta/d_eff) (-u_t - tau_s v_t),  |F_t| <= mu |F_n|   (Eq 6)
//
// f(x) = 1 (LinearLaw) or sqrt(x) (HertzLaw).
//
// Unequal diameters (our generalisation, reduces to the paper for d1 = d2 = d):
//   d_eff = 2 d1 d2 / (d1 + d2) (= 4 R_eff, so Hertz keeps F ~ sqrt(R_eff) delta^{3/2});
//   lever arms a_i = d_i/2 - delta/2, the distance from each centre to the middle of the
//   overlap (a1 = a2 = |r12|/2 for equal spheres, which is Eq 3's (w1 + w2) x r12/2).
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
// Attractive normal forces (delta - tau_n v_n < 0 on fast separation) are kept, as Eq 5 is
// written; clamping them to zero exists only as the explicit `clamp_attractive` option.
#pragma once

#include <algorithm>
#include <cmath>

#include "vec.hpp"

namespace bagnold {

struct ContactParameters {
    double kn = 2e5;           // normal stiffness k_n
    double ks = 2e5 * 2 / 7.;  // tangential stiffness k_s
    double tau_n = 8.375e-5;   // normal viscoelastic relaxation time
    double tau_s = 0.0;        // tangential relaxation time
    double mu = 0.5;           // Coulomb friction coefficient
    bool clamp_attractive = false;
};

// f(x) = 1: damped linear springs.
struct LinearLaw {
    static constexpr const char* name = "linear";
    static double factor(double /*overlap*/, double /*inv_deff*/) { return 1.0; }
    // Elastic energy of the normal spring: integral of kn delta.
    static double normal_energy(double kn, double overlap, double /*inv_deff*/) {
        return 0.5 * kn * overlap * overlap;
    }
};

// f(x) = sqrt(x), x = delta / d_eff: Hertzian contacts.
struct HertzLaw {
    static constexpr const char* name = "hertz";
    static double factor(double overlap, double inv_deff) { return std::sqrt(overlap * inv_deff); }
    // integral of kn sqrt(delta/d) delta = (2/5) kn delta^2 sqrt(delta/d)
    static double normal_energy(double kn, double overlap, double inv_deff) {
        return 0.4 * kn * overlap * overlap * std::sqrt(overlap * inv_deff);
    }
};

// No tangential force (mu = 0 or ks = 0): no history is stored or transferred.
struct Frictionless {
    static constexpr bool has_history = false;
    static constexpr bool damped = false;
    static constexpr const char* name = "frictionless";
};

// Elastic tangential displacement with Coulomb truncation, Eq 4 and 6.
template <bool Damped>
struct ElasticFriction {
    static constexpr bool has_history = true;
    static constexpr bool damped = Damped;  // tau_s != 0
    static constexpr const char* name = Damped ? "elastic-damped" : "elastic";
};

// Contact geometry, computed once per pair and handed to the force evaluation.
template <int D>
struct ContactGeometry {
    Vec<D> normal;      // n = r12/|r12|, pointing from 2 to 1
    double distance;    // |r12|
    double overlap;     // delta, Eq 1
    double inv_deff;    // 1/d_eff
    double lever_1;     // a1: centre of 1 to contact point
    double lever_2;     // a2
};

template <int D>
struct PairVelocities {
    Vec<D> v1, v2;
    Spin<D> w1, w2;
};

// Relative surface velocity at the contact point, Eq 3.
template <int D>
inline Vec<D> tangential_velocity(const ContactGeometry<D>& g, const PairVelocities<D>& p) {
    const Vec<D> v12 = p.v1 - p.v2;
    const double vn = dot(v12, g.normal);
    const Spin<D> lever_spin = p.w1 * g.lever_1 + p.w2 * g.lever_2;
    return v12 - g.normal * vn - cross(lever_spin, g.normal);
}

struct PairResult {
    double normal_force;  // signed magnitude along n (positive repulsive)
};

// Evaluate Eqs 2-6 for one touching pair. `now` holds the velocities at the force time
// (used for damping), `step_avg` the step-averaged velocities (used for the Eq 4 increment).
// Returns the total force on particle 1 and updates the tangential displacement in place.
template <int D, class Law, class Tangential>
inline Vec<D> contact_force(const ContactParameters& c, double dt, const ContactGeometry<D>& g,
                            const PairVelocities<D>& now, const PairVelocities<D>& step_avg,
                            Vec<D>& tangential_displacement, Vec<D>& tangential_force) {
    const double f = Law::factor(g.overlap, g.inv_deff);
    const Vec<D> v12 = now.v1 - now.v2;
    const double normal_velocity = dot(v12, g.normal);                        // Eq 2
    double normal_magnitude = c.kn * f * (g.overlap - c.tau_n * normal_velocity);  // Eq 5
    if (c.clamp_attractive) normal_magnitude = std::max(normal_magnitude, 0.0);
    Vec<D> total = g.normal * normal_magnitude;
    if constexpr (Tangential::has_history) {
        Vec<D>& u = tangential_displacement;
        // Eq 4, rotation term: turn u rigidly into the current tangent plane.
        const double u_normal = dot(u, g.normal);
        if (u_normal != 0.0) {
            const double old_length2 = norm2(u);
            u -= g.normal * u_normal;
            const double new_length2 = norm2(u);
            if (new_length2 > 0.0) u *= std::sqrt(old_length2 / new_length2);
        }
        // Eq 4, increment with the step-averaged relative surface velocity (Eq 3).
        u += tangential_velocity(g, step_avg) * dt;
        const double ks_f = c.ks * f;
        Vec<D> ft = u * (-ks_f);                                             // Eq 6
        Vec<D> vt_now{};
        if constexpr (Tangential::damped) {
            vt_now = tangential_velocity(g, now);
            ft -= vt_now * (ks_f * c.tau_s);
        }
        // Coulomb truncation |F_t| <= mu |F_n|.
        const double limit = c.mu * std::abs(normal_magnitude);
        const double ft2 = norm2(ft);
        if (ft2 > limit * limit) {
            ft *= limit / std::sqrt(ft2);
            if (ks_f > 0.0) {
                u = ft * (-1.0 / ks_f);
                if constexpr (Tangential::damped) u -= vt_now * c.tau_s;
            }
        }
        tangential_force = ft;
        total += ft;
    }
    return total;
}

}  // namespace bagnold
