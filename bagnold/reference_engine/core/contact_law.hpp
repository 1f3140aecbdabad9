// The contact law of Ertas et al. (2000), Eqs 1-3 and 5, as compile-time policies; the
// tangential part (Eqs 4, 6 and the Coulomb limit) is in tangential.hpp.
//
// Units: reduced, d = m = g = 1. kn, ks in units of mg/d; tau_n, tau_s in sqrt(d/g);
// mu dimensionless. For a pair (1, 2) with r12 = r1 - r2, n = r12/|r12|:
//
//   delta = (d1 + d2)/2 - |r12|                                        (Eq 1)
//   v_n   = v12 . n                                                    (Eq 2)
//   v_t   = v12 - v_n n - (a1 w1 + a2 w2) x n                          (Eq 3)
//   F_n   = kn f(delta/d_eff) (delta - tau_n v_n) n                    (Eq 5)
//   F_t   = ks f(delta/d_eff) (-u_t - tau_s v_t),  |F_t| <= mu |F_n|   (Eq 6, tangential.hpp)
//
// A force law is a policy struct that gives f(x) and the elastic energy of its normal
// spring: LinearLaw f(x) = 1, HertzLaw f(x) = sqrt(x). Every law the engine is compiled for
// is listed once, in force_laws.hpp (docs/reference_engine.md, "Adding a force law").
// Two laws that are not the paper's are built in as well: HookeMassDampedLaw (LIGGGHTS-style
// damping) and HertzMindlinYadeLaw (YADE's Hertz-Mindlin law, which also replaces Eqs 4 and
// 6 by its incremental shear; documented at the struct).
//
// Unequal diameters (our generalisation, reduces to the paper for d1 = d2 = d):
//   d_eff = 2 d1 d2 / (d1 + d2) (= 4 R_eff, so Hertz keeps F ~ sqrt(R_eff) delta^{3/2});
//   lever arms a_i = d_i/2 - delta/2, the distance from each centre to the middle of the
//   overlap (a1 = a2 = |r12|/2 for equal spheres, which is Eq 3's (w1 + w2) x r12/2).
//
// Discrete form: Eqs 1-3 and 5 are evaluated at the force time of the integrator
// (integrators.hpp), with the velocities it predicts for that time.
// Attractive normal forces (delta - tau_n v_n < 0 on fast separation) are kept, as Eq 5 is
// written; clamping them to zero exists only as the explicit `clamp_attractive` option.
#pragma once

#include <algorithm>
#include <cmath>
#include <type_traits>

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

// A force law policy has three static members:
//   name                              the scene's `contact.law` string, used for dispatch;
//   factor(overlap, inv_deff)         f(delta/d_eff) of Eqs 5 and 6;
//   normal_energy(kn, overlap, inv_deff)  the integral of kn f delta d(delta), for the
//                                     energy checks.
// and is listed in force_laws.hpp. A law whose damping depends on the pair's masses adds
//   damping_scale(reduced_mass, f)    the factor on tau_n for a pair of reduced mass m_eff
//                                     at the contact's f (this law's factor);
// only then does the pair loop compute m_eff = 1/(1/m1 + 1/m2) (a law without it pays
// nothing: `uses_reduced_mass` below is false and the loop never forms it; m_eff is the
// mobile particle's mass against a fixed one, whose inverse mass is 0). A law whose
// tangential force is not Eqs 4 and 6 but an incremental shear law adds
//   static constexpr bool incremental_shear = true
// and the engine runs it with the IncrementalFriction policy of tangential.hpp instead of
// ElasticFriction (simulation.cpp; `has_incremental_shear` below).

// f(x) = 1: damped linear springs.
struct LinearLaw {
    static constexpr const char* name = "linear";
    static constexpr bool mixed_factor_is_sqrt = false;  // float kernel: f = 1
    static double factor(double /*overlap*/, double /*inv_deff*/) { return 1.0; }
    // Elastic energy of the normal spring: integral of kn delta.
    static double normal_energy(double kn, double overlap, double /*inv_deff*/) {
        return 0.5 * kn * overlap * overlap;
    }
};

// f(x) = sqrt(x), x = delta / d_eff: Hertzian contacts.
struct HertzLaw {
    static constexpr const char* name = "hertz";
    static constexpr bool mixed_factor_is_sqrt = true;  // float kernel: f = sqrt(x)
    static double factor(double overlap, double inv_deff) { return std::sqrt(overlap * inv_deff); }
    // integral of kn sqrt(delta/d) delta = (2/5) kn delta^2 sqrt(delta/d)
    static double normal_energy(double kn, double overlap, double inv_deff) {
        return 0.4 * kn * overlap * overlap * std::sqrt(overlap * inv_deff);
    }
};

// f(x) = 1 with LIGGGHTS-style damping (its `hooke` model sets gamma_n ~ sqrt(m_eff kn)):
// F_n = kn (delta - tau_n sqrt(2 m_eff) v_n), tau_n being the paper's value for two unit
// spheres (m_eff = 1/2), so every pair of masses has the same restitution. Not the paper's
// law; the worked example of a law whose damping needs the pair's masses (docs/laws.md).
struct HookeMassDampedLaw {
    static constexpr const char* name = "hooke-mass-damped";
    static double factor(double /*overlap*/, double /*inv_deff*/) { return 1.0; }
    static double normal_energy(double kn, double overlap, double /*inv_deff*/) {
        return 0.5 * kn * overlap * overlap;
    }
    static double damping_scale(double reduced_mass, double /*factor*/) {
        return std::sqrt(2.0 * reduced_mass);
    }
};

// YADE's Hertz-Mindlin law (Law2_ScGeom_MindlinPhys_Mindlin with
// Ip2_FrictMat_FrictMat_MindlinPhys, its linear-damping branch: betan, betas given), written
// in the paper's parameters so that one scene runs on both engines. Not the paper's law: it
// replaces Eq 5's damping and Eqs 4 and 6 (the tangential part is IncrementalFriction,
// tangential.hpp). With f = sqrt(delta/d_eff), m_eff = 1/(1/m1 + 1/m2) (the mobile mass
// against a fixed particle, as YADE's mbar):
//
//   F_n   = kn f delta - kn tau_n sqrt(2 m_eff f) v_n                     (replaces Eq 5)
//   dF_e/dt = -ks f v_t  (+ the rotations of the contact frame),           (replaces Eq 4)
//   F_t   = F_e - ks tau_s sqrt(2 m_eff f) v_t   while |F_e| <= mu |F_n|,   (replaces Eq 6)
//   F_t   = F_e = mu |F_n| F_e/|F_e|             while sliding (damping dropped).
//
// Units: kn, ks in mg/d; tau_n, tau_s in sqrt(d/g) (Mindlin's damping times, not the
// paper's relaxation times: at m_eff = 1/2 and f = 1 the damping is kn tau_n v_n); mu
// dimensionless; m_eff in m; F_e (the elastic shear force) in mg.
// The damping coefficients are YADE's fractions of critical damping,
//   c_n = 2 beta_n sqrt(m_eff k_n'), k_n' = dF_n/d(delta) = 3/2 kn f, beta_n = tau_n sqrt(kn/3)
//   c_s = 2 beta_s sqrt(m_eff k_s'), k_s' = ks f,                      beta_s = tau_s sqrt(ks/2)
// so both grow as delta^(1/4) (the paper's as delta^(1/2)) and the head-on restitution
// depends on tau_n sqrt(kn) alone: not on the impact speed, the masses or d_eff. The
// shear stiffness is YADE's tangent one, kso sqrt(delta) = ks f; the stored elastic force
// keeps the stiffness it was loaded with when delta changes (the paper's F_t = -ks f u_t
// does not). YADE's E, nu from kn, ks/kn: bagnold/adapters/mapping.py (ks/kn = 2/7 gives
// nu = 17/19). Discrete update: IncrementalFriction (tangential.hpp); F_n as Eq 5 is, at
// the force time with the integrator's velocities (the damping_scale below).
struct HertzMindlinYadeLaw {
    static constexpr const char* name = "hertz-mindlin-yade";
    static constexpr bool incremental_shear = true;
    static double factor(double overlap, double inv_deff) { return std::sqrt(overlap * inv_deff); }
    // the Hertz spring's energy, (2/5) kn delta^2 sqrt(delta/d); the damping is not elastic
    static double normal_energy(double kn, double overlap, double inv_deff) {
        return 0.4 * kn * overlap * overlap * std::sqrt(overlap * inv_deff);
    }
    // kn f tau_n sqrt(2 m_eff / f) = kn tau_n sqrt(2 m_eff f)
    static double damping_scale(double reduced_mass, double factor) {
        return std::sqrt(2.0 * reduced_mass / factor);
    }
};

// Whether a law's damping depends on the pair's reduced mass (it has damping_scale).
template <class Law, class = void>
struct uses_reduced_mass : std::false_type {};
template <class Law>
struct uses_reduced_mass<Law, std::void_t<decltype(Law::damping_scale(1.0, 1.0))>>
    : std::true_type {};

// Whether a law's tangential force is incremental (it says incremental_shear = true).
template <class Law, class = void>
struct has_incremental_shear : std::false_type {};
template <class Law>
struct has_incremental_shear<Law, std::void_t<decltype(Law::incremental_shear)>>
    : std::bool_constant<Law::incremental_shear> {};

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

// Evaluate Eqs 2, 5 and, through the Tangential policy (tangential.hpp), Eqs 3, 4, 6 for
// one touching pair. `now` holds the velocities at the force time (used for damping),
// `step_avg` the step-averaged velocities (used for the Eq 4 increment); `reduced_mass` is
// m_eff of the pair, read only by a law that `uses_reduced_mass`. Returns the total
// force on particle 1; the policy updates the tangential displacement in place and stores
// the tangential force (for the torques) in `tangential_force`. The policy is handed the
// law's damping_scale (1 without one); only IncrementalFriction applies it to tau_s.
template <int D, class Law, class Tangential>
inline Vec<D> contact_force(const ContactParameters& c, double dt, const ContactGeometry<D>& g,
                            const PairVelocities<D>& now, const PairVelocities<D>& step_avg,
                            Vec<D>& tangential_displacement, Vec<D>& tangential_force,
                            double reduced_mass = 0.0) {
    const double f = Law::factor(g.overlap, g.inv_deff);
    const Vec<D> v12 = now.v1 - now.v2;
    const double normal_velocity = dot(v12, g.normal);                        // Eq 2
    double tau_n = c.tau_n;
    double damping_scale = 1.0;
    if constexpr (uses_reduced_mass<Law>::value) {
        damping_scale = Law::damping_scale(reduced_mass, f);
        tau_n *= damping_scale;
    }
    double normal_magnitude = c.kn * f * (g.overlap - tau_n * normal_velocity);  // Eq 5
    if (c.clamp_attractive) normal_magnitude = std::max(normal_magnitude, 0.0);
    Vec<D> total = g.normal * normal_magnitude;
    Tangential::add_force(c, dt, f, damping_scale, normal_magnitude, g, now, step_avg,
                          tangential_displacement, tangential_force, total);
    return total;
}

}  // namespace bagnold
