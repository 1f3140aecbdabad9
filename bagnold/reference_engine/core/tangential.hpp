// Tangential force models of Ertas et al. (2000), Eqs 4 and 6 with the Coulomb limit, as
// compile-time policies: each one computes the tangential force of a touching pair and
// updates the pair's tangential displacement u_t (contact_history.hpp stores it). One more,
// IncrementalFriction (at the end of this file), is YADE's incremental Mindlin shear, the
// tangential part of HertzMindlinYadeLaw (not the paper's).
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
// contact; without it there is no tangential force and so no torque),
//   add_force(c, dt, f, damping_scale, normal_magnitude, geometry, now, step_avg, u_t, F_t,
//             total)
// which adds F_t to `total` and stores it in F_t (damping_scale: the law's factor on the
// relaxation times, contact_law.hpp; 1 for the paper's laws), and, with a history,
//   spring_energy(ks, f, u_t)   the elastic energy of the tangential spring.
// simulation.cpp picks the policy from the scene's constants and the law: Frictionless,
// ElasticFriction (Eqs 4, 6), or IncrementalFriction for a law with incremental_shear.
#pragma once

#include <cmath>

#include "contact_law.hpp"
#include "vec.hpp"

namespace bagnold {

// No tangential force (mu = 0 or ks = 0): nothing is stored, transferred or added.
struct Frictionless {
    static constexpr bool has_history = false;
    static constexpr int mixed_kind = 0;  // mixed_kernel.hpp: NONE
    static constexpr const char* name = "frictionless";

    template <int D>
    static void add_force(const ContactParameters&, double /*dt*/, double /*f*/,
                          double /*damping_scale*/, double /*normal_magnitude*/,
                          const ContactGeometry<D>&,
                          const PairVelocities<D>& /*now*/, const PairVelocities<D>& /*step_avg*/,
                          Vec<D>& /*tangential_displacement*/, Vec<D>& /*tangential_force*/,
                          Vec<D>& /*total*/) {}
};

// Elastic tangential displacement with Coulomb truncation, Eqs 4 and 6; Damped: tau_s != 0
// (the -tau_s v_t term of Eq 6 is compiled only then).
template <bool Damped>
struct ElasticFriction {
    static constexpr bool has_history = true;
    static constexpr int mixed_kind = Damped ? 2 : 1;  // mixed_kernel.hpp: ELASTIC(_DAMPED)
    static constexpr const char* name = Damped ? "elastic-damped" : "elastic";

    // f: the law's factor f(delta/d_eff); normal_magnitude: signed |F_n| of Eq 5 (with its
    // damping), the Coulomb limit's reference. Eq 6's damping is ks f tau_s whatever the
    // law's damping_scale (hooke-mass-damped scales its normal damping only).
    template <int D>
    static void add_force(const ContactParameters& c, double dt, double f,
                          double /*damping_scale*/, double normal_magnitude,
                          const ContactGeometry<D>& g,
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

    // (ks f/2) |u_t|^2
    template <int D>
    static double spring_energy(double ks, double f, const Vec<D>& u) {
        return 0.5 * ks * f * norm2(u);
    }
};

// The incremental shear law of YADE's Hertz-Mindlin (HertzMindlinYadeLaw, contact_law.hpp;
// Law2_ScGeom_MindlinPhys_Mindlin), replacing Eqs 4 and 6. The stored vector is
//   w = -F_e / ks   (units d; F_e the elastic shear force, zero when a contact starts)
// and, with Omega = (w1 + w2) . n / 2 the mean spin about the normal,
//   dw/dt = f v_t + (the turn of the tangent plane) + Omega n x w
//   F_t   = -ks w - ks f tau_s s v_t                    if ks |w| <= mu |F_n|
//   F_t   = -ks w, w rescaled to ks |w| = mu |F_n|      otherwise (sliding: no damping)
// f the law's factor, s its damping_scale (ks f tau_s s = ks tau_s sqrt(2 m_eff f)), F_n the
// normal force with its damping (clamped where the scene clamps). YADE rotates the stored
// force about n with Omega dt, "twist", and about n_old x n_new, both to first order
// (ScGeom::rotate); its stiffness is the tangent ks f at the end of the step and its
// velocities leapfrog half-step ones (first-order in dt, listed for YADE).
// Discrete form, every step, in this order (second order in dt, as ElasticFriction):
//   1. rotation: w projected onto the current tangent plane and rescaled to its old length
//      (as ElasticFriction), then turned about n by the angle Omega dt, exactly, with the
//      step-averaged spins;
//   2. increment: w += dt f(delta_mid) v_t(step-averaged velocities), delta_mid =
//      delta + (dt/2) v_n(step-averaged) the overlap at the middle of the step (0 if that is
//      before the contact began), so that the stiffness of each increment is the one
//      it was loaded at;
//   3. Coulomb on the elastic part: if ks |w| > mu |F_n|, w is scaled to ks |w| = mu |F_n|
//      and F_t = -ks w; else F_t = -ks w - ks f tau_s s v_t(now) (Damped only).
// Its spring energy is |F_e|^2 / (2 ks f) = ks |w|^2 / (2 f).
template <class Law, bool Damped>
struct IncrementalFriction {
    static constexpr bool has_history = true;
    static constexpr const char* name = Damped ? "incremental-damped" : "incremental";

    template <int D>
    static void add_force(const ContactParameters& c, double dt, double f, double damping_scale,
                          double normal_magnitude, const ContactGeometry<D>& g,
                          const PairVelocities<D>& now, const PairVelocities<D>& step_avg,
                          Vec<D>& tangential_displacement, Vec<D>& tangential_force,
                          Vec<D>& total) {
        Vec<D>& w = tangential_displacement;
        // step 1: into the current tangent plane, then the twist about n (3D only: in 2D
        // the spins are normal to the plane of motion, so (w1 + w2) . n = 0)
        const double w_normal = dot(w, g.normal);
        if (w_normal != 0.0) {
            const double old_length2 = norm2(w);
            w -= g.normal * w_normal;
            const double new_length2 = norm2(w);
            if (new_length2 > 0.0) w *= std::sqrt(old_length2 / new_length2);
        }
        if constexpr (D == 3) {
            const double angle = 0.5 * dt * dot(step_avg.w1 + step_avg.w2, g.normal);
            if (angle != 0.0 && !w.is_zero()) {
                const Vec<3> turned = cross(Spin<3>(g.normal), w);  // n x w
                w = w * std::cos(angle) + turned * std::sin(angle);
            }
        }
        // step 2: the increment at the stiffness of the middle of the step
        const double mid_overlap =
            g.overlap + 0.5 * dt * dot(step_avg.v1 - step_avg.v2, g.normal);
        const double f_mid = mid_overlap > 0.0 ? Law::factor(mid_overlap, g.inv_deff) : 0.0;
        w += tangential_velocity(g, step_avg) * (dt * f_mid);
        Vec<D> ft = w * (-c.ks);
        // step 3: Coulomb on the elastic part, damping only while sticking
        const double limit = c.mu * std::abs(normal_magnitude);
        const double ft2 = norm2(ft);
        if (ft2 > limit * limit) {
            ft *= limit / std::sqrt(ft2);
            if (c.ks > 0.0) w = ft * (-1.0 / c.ks);
        } else if constexpr (Damped) {
            ft -= tangential_velocity(g, now) * (c.ks * f * c.tau_s * damping_scale);
        }
        tangential_force = ft;
        total += ft;
    }

    // |F_e|^2 / (2 ks f) with F_e = -ks w
    template <int D>
    static double spring_energy(double ks, double f, const Vec<D>& w) {
        return 0.5 * ks * norm2(w) / f;
    }
};

}  // namespace bagnold
