"""The paper's contact constants mapped onto each engine's parameters, with the derivations.

Pure functions (no engine is run here). Every adapter takes its numbers from this module, and
``docs/adapters.md`` explains the same derivations in prose. Reduced units d = m = g = 1.

The paper's law (Ertas et al. 2000, Eqs 5-6) for a pair with overlap delta, normal velocity v_n
and tangential displacement u_t, f = 1 (linear) or f = sqrt(delta/d_eff) (Hertz)::

    F_n = kn f (delta - tau_n v_n)            F_t = kt f (-u_t - tau_t v_t),  |F_t| <= mu |F_n|

Its damping kn tau_n v_n is a force per velocity, independent of the masses in contact. The
three engines write the same law differently:

* an engine that damps "per effective mass" (LAMMPS ``gran/*``, LIGGGHTS ``hertz/stiffness``)
  multiplies its gamma_n by m_eff = m_i m_j/(m_i + m_j), so gamma_n = kn tau_n / m_eff
  (Eq 5); with several masses in contact a single gamma_n is exact for one m_eff only;
* LAMMPS and LIGGGHTS Hertz multiply every term by sqrt(delta R_eff) with
  R_eff = R_i R_j/(R_i + R_j) = d_eff/4, while the paper uses sqrt(delta/d_eff); since
  sqrt(delta R_eff) = (d_eff/2) sqrt(delta/d_eff), every coefficient is scaled by 2/d_eff;
* YADE ``ViscElMat`` combines the two materials' constants in series, 1/(1/a + 1/b), so equal
  materials give a/2 at the contact: each material carries twice the contact value;
* YADE's Hertz-Mindlin law takes Young's modulus E and Poisson ratio nu: kn and kt/kn fix both
  (``mindlin_elastic_constants``); its damping grows as delta^(1/4), not delta^(1/2), and uses
  the mobile particle's mass against a fixed body ("frozen-partner" effective mass), so its
  coefficient is chosen to reproduce the paper's Hertz restitution at one impact speed.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from bagnold.rundir import read_state_csv
from bagnold.scene import contact_physics
from bagnold.scene.model import Contact, Scene

# Impact speed (units of sqrt(g d)) at which YADE's Hertz-Mindlin damping is matched to the
# paper's Hertz restitution. Relative normal speeds in the paper's dense chute flows are of
# order the velocity fluctuations, 0.1-1 sqrt(g d); the match is exact at this speed only.
HERTZ_MATCH_SPEED = 0.5


# ---- particle sizes and masses of a scene -------------------------------------------------
@dataclass(frozen=True)
class ParticleScales:
    """Sizes and masses that decide the per-pair factors of a mapping.

    ``mobile_diameter`` is the most common diameter among the flowing particles; a mapping with
    one global coefficient is exact for pairs of such particles (and, where stated, for their
    contacts with fixed particles).
    """

    dimension: int
    inertia: str
    mobile_diameters: tuple[float, ...]
    fixed_diameters: tuple[float, ...]
    mobile_diameter: float

    @property
    def mobile_mass(self) -> float:
        return contact_physics.sphere_mass(self.mobile_diameter, self.dimension, self.inertia)

    @property
    def effective_mass(self) -> float:
        """m_eff of two mobile particles of ``mobile_diameter``."""
        m = self.mobile_mass
        return contact_physics.effective_mass(m, m)

    @property
    def frozen_partner_mass(self) -> float:
        """m_eff an engine uses against a fixed body: the mobile particle's own mass."""
        return contact_physics.effective_mass(self.mobile_mass, None)

    @property
    def effective_diameter(self) -> float:
        return self.mobile_diameter

    def base_effective_diameters(self) -> tuple[float, ...]:
        d = self.mobile_diameter
        pairs = {contact_physics.effective_diameter(d, b) for b in self.fixed_diameters}
        return tuple(sorted(pairs))

    @property
    def uniform_mobile(self) -> bool:
        return len(self.mobile_diameters) <= 1

    @property
    def uniform_sizes(self) -> bool:
        """All particles, mobile and fixed, share one diameter."""
        return len(set(self.mobile_diameters) | set(self.fixed_diameters)) <= 1


def particle_scales(scene: Scene) -> ParticleScales:
    """Diameters of a scene's mobile and fixed particles, without generating the packing."""
    mobile: list[float] = []
    fixed: list[float] = []
    if scene.fill.count:
        mobile.append(scene.fill.diameter)
    for p in scene.particles:
        (fixed if p.fixed else mobile).append(p.diameter)
    if scene.state_file is not None:
        path = scene.resolve_path(scene.state_file)
        if path.exists():
            cols = read_state_csv(path)
            for d, is_fixed in zip(cols["diameter"], cols["fixed"]):
                (fixed if is_fixed else mobile).append(float(d))
    if scene.bottom.kind != "none":
        fixed.append(scene.bottom.diameter)
    counts = Counter(mobile)
    typical = counts.most_common(1)[0][0] if counts else 1.0
    return ParticleScales(
        dimension=scene.dimension,
        inertia=scene.inertia,
        mobile_diameters=tuple(sorted(counts)),
        fixed_diameters=tuple(sorted(set(fixed))),
        mobile_diameter=float(typical),
    )


def hertz_scale(d_eff: float) -> float:
    """Factor by which a sqrt(delta R_eff) engine's coefficients exceed the paper's.

    sqrt(delta R_eff) = sqrt(delta d_eff/4) = (d_eff/2) sqrt(delta/d_eff), so the engine's
    k sqrt(delta R_eff) equals the paper's kn sqrt(delta/d_eff) (Eq 5) when k = kn 2/d_eff.
    """
    return 2.0 / d_eff


def damping_per_effective_mass(kn: float, tau: float, m_eff: float) -> float:
    """gamma = kn tau / m_eff, so that m_eff gamma v = kn tau v (Eq 5, mass independent)."""
    return contact_physics.damping_per_effective_mass(kn, tau, m_eff)


# ---- the linear law with a clamped normal force (closed form) -------------------------------
@dataclass(frozen=True)
class ClampedLinearCollision:
    """Head-on collision under Eq 5 (f = 1) with the normal force clamped at zero."""

    force_end_time: float  # the force reaches zero: delta + tau_n delta' = 0
    contact_time: float  # the overlap reaches zero (free flight after force_end_time)
    restitution: float


def clamped_linear_collision(kn: float, tau_n: float, m_eff: float) -> ClampedLinearCollision:
    """Closed form for engines that forbid attractive normal forces (YADE; LIGGGHTS
    ``limitForce``; LAMMPS ``limit_damping``).

    With delta(t) = (v0/w_d) exp(-g t) sin(w_d t), g = kn tau_n/(2 m_eff), the repulsive force
    kn (delta + tau_n delta') vanishes when tan(w_d t) = -tau_n w_d / (1 - tau_n g), i.e. at
    w_d t* = pi - atan(tau_n w_d/(1 - tau_n g)), before the overlap does. From then on the
    particles fly apart freely with delta'(t*), so e = -delta'(t*)/v0 and the overlap closes
    tau_n later (delta(t*) = -tau_n delta'(t*)).
    """
    free = contact_physics.linear_collision(kn, tau_n, m_eff)
    g, wd = free.decay_rate, free.omega_damped
    if tau_n == 0.0:
        return ClampedLinearCollision(free.contact_time, free.contact_time, free.restitution)
    if tau_n * g >= 1.0:
        raise ValueError(f"tau_n = {tau_n:g}: the clamped law needs kn tau_n^2/(2 m_eff) < 1")
    phase = math.pi - math.atan(tau_n * wd / (1.0 - tau_n * g))
    t_star = phase / wd
    exit_rate = math.exp(-g * t_star) * (math.cos(phase) - (g / wd) * math.sin(phase))
    return ClampedLinearCollision(t_star, t_star + tau_n, -exit_rate)


# ---- YADE Hertz-Mindlin --------------------------------------------------------------------
def mindlin_poisson_ratio(kt_over_kn: float) -> float:
    """nu such that Mindlin's kt/kn = 3(1 - nu)/(2 - nu) equals the paper's ks/kn.

    Mindlin (YADE): kn_Hertz = 4/3 E* sqrt(R*) delta^(3/2) with E* = E/(2(1 - nu^2)) and
    tangent shear stiffness 2 sqrt(4 R*) G/(2 - nu) sqrt(delta), G = E/(2(1 + nu)). With
    d_eff = 4 R* both are the paper's (kn, kt) sqrt(delta/d_eff) when (derivation in
    docs/adapters.md) kt/kn = 3(1 - nu)/(2 - nu), i.e. nu = (3 - 2 r)/(3 - r); r = 2/7 gives
    nu = 17/19. Defined for 0 < r < 2 (nu in (-1, 1)).
    """
    r = kt_over_kn
    if not 0.0 < r < 2.0:
        raise ValueError(f"kt/kn = {r:g}: YADE's Mindlin law can express 0 < kt/kn < 2 only")
    return (3.0 - 2.0 * r) / (3.0 - r)


def mindlin_young_modulus(kn: float, nu: float, d_eff: float) -> float:
    """E with 4/3 E* sqrt(R*) = kn/sqrt(d_eff): E = 3 (1 - nu^2) kn / d_eff (equal materials)."""
    return 3.0 * (1.0 - nu * nu) * kn / d_eff


def mindlin_restitution(damping_ratio: float) -> float:
    """Restitution of YADE's Hertz-Mindlin head-on collision, clamped at zero force.

    m delta'' = -max(0, k delta^(3/2) + eta delta^(1/4) delta'), with YADE's
    eta = 2 beta_n sqrt(3/2 k m). Scaling delta and t shows that e depends on
    ``damping_ratio`` = eta/sqrt(k m) only (not on the impact speed). Integrated with DOP853.
    """

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        delta, rate = y
        x = max(delta, 0.0)
        force = x**1.5 + damping_ratio * x**0.25 * rate
        return [rate, -max(force, 0.0)]

    def separated(_t: float, y: np.ndarray) -> float:
        return y[0]

    separated.terminal = True  # type: ignore[attr-defined]
    separated.direction = -1  # type: ignore[attr-defined]
    sol = solve_ivp(rhs, (0.0, 50.0), [0.0, 1.0], method="DOP853", rtol=1e-11, atol=1e-14,
                    events=separated, first_step=1e-6)
    if sol.t_events[0].size == 0:
        raise RuntimeError("Mindlin collision did not end")
    return -float(sol.y_events[0][-1][1])


@dataclass(frozen=True)
class MindlinDamping:
    """YADE Mindlin normal damping that reproduces the paper's Hertz restitution at one speed."""

    match_speed: float
    target_restitution: float
    damping_ratio: float  # eta / sqrt(k m_eff), see mindlin_restitution
    beta_n_mobile: float  # YADE betan for two mobile particles (mbar = m_eff)
    beta_n_fixed: float  # betan against a fixed body (YADE uses mbar = mobile mass there)


def mindlin_damping(kn: float, tau_n: float, m_eff: float, m_frozen: float, d_eff: float = 1.0,
                    match_speed: float = HERTZ_MATCH_SPEED) -> MindlinDamping:
    """beta_n for Law2_ScGeom_MindlinPhys_Mindlin (linear-damping branch).

    YADE: c_n = 2 beta_n sqrt(mbar kn_tangent), kn_tangent = 3/2 kno sqrt(delta), so
    F_damp = eta delta^(1/4) v_n with eta = 2 beta_n sqrt(3/2 kno mbar). eta is fixed by the
    paper's restitution at ``match_speed`` (``contact_physics.hertz_collision``); beta_n then
    follows per pair kind. Against a fixed body YADE takes mbar = mobile mass, so beta_n is
    reduced by sqrt(m_eff/m_frozen) to give the same damping force law (Eq 5 is mass free).
    """
    k = kn / math.sqrt(d_eff)  # kno = paper's kn/sqrt(d_eff)
    target = contact_physics.hertz_collision(kn, tau_n, m_eff, match_speed, d_eff).restitution
    if tau_n == 0.0:
        ratio = 0.0
    else:
        ratio = brentq(lambda r: mindlin_restitution(r) - target, 0.0, 20.0, xtol=1e-12)
    eta = ratio * math.sqrt(k * m_eff)
    beta_mobile = eta / (2.0 * math.sqrt(1.5 * k * m_eff))
    beta_fixed = eta / (2.0 * math.sqrt(1.5 * k * m_frozen))
    return MindlinDamping(match_speed, target, ratio, beta_mobile, beta_fixed)


# ---- per-engine parameter sets ----------------------------------------------------------
def _lines(*rows: str) -> str:
    return "\n".join(rows)


def lammps_parameters(contact: Contact, scales: ParticleScales) -> dict[str, Any]:
    """``pair_style gran/hooke/history | gran/hertz/history kn kt gamma_n gamma_t xmu
    dampflag [limit_damping]`` (LAMMPS GRANULAR).

    LAMMPS: F_n = K [kn delta - m_eff gamma_n v_n], F_t = K [-kt s - m_eff gamma_t v_t] with
    K = 1 (hooke) or sqrt(delta R_eff) (hertz) and s the integrated shear displacement (Eqs 4-6).
    Base particles are kept out of the integrator (not ``fix freeze``) and given the mobile mass,
    so m_eff = m/2 at every contact.
    """
    m_eff = scales.effective_mass
    d_eff = scales.effective_diameter
    scale = hertz_scale(d_eff) if contact.law == "hertz" else 1.0
    kn = contact.kn * scale
    kt = contact.kt * scale
    gamma_n = damping_per_effective_mass(contact.kn, contact.tau_n, m_eff) * scale
    gamma_t = damping_per_effective_mass(contact.kt, contact.tau_t, m_eff) * scale
    style = "gran/hertz/history" if contact.law == "hertz" else "gran/hooke/history"
    damp_flag = 1 if gamma_t > 0 else 0
    factor = (f"2/d_eff = {scale:g} (sqrt(delta R_eff) = (d_eff/2) sqrt(delta/d_eff))"
              if contact.law == "hertz" else "1 (linear)")
    derivation = _lines(
        f"pair_style {style}; m_eff = {m_eff:g} (two mobile particles; base particles carry "
        "the mobile mass and are not integrated, so the same m_eff holds at base contacts)",
        f"size factor = {factor}",
        f"kn = kn_paper * factor = {contact.kn:g} * {scale:g} = {kn:.10g}",
        f"kt = kt_paper * factor = {contact.kt:g} * {scale:g} = {kt:.10g}",
        f"gamma_n = kn tau_n / m_eff * factor = {contact.kn:g} * {contact.tau_n:g} / {m_eff:g}"
        f" * {scale:g} = {gamma_n:.10g}",
        f"gamma_t = kt tau_t / m_eff * factor = {gamma_t:.10g} (dampflag {damp_flag})",
        f"xmu = mu = {contact.mu:g}; limit_damping {'on' if contact.clamp_attractive else 'off'}"
        " (the paper keeps attractive normal forces)",
    )
    return {
        "pair_style": style,
        "kn": kn,
        "kt": kt,
        "gamma_n": gamma_n,
        "gamma_t": gamma_t,
        "xmu": contact.mu if contact.has_friction else 0.0,
        "dampflag": damp_flag,
        "limit_damping": contact.clamp_attractive,
        "effective_mass": m_eff,
        "base_particle_mass": scales.mobile_mass,
        "derivation": derivation,
    }


def liggghts_parameters(contact: Contact, scales: ParticleScales) -> dict[str, Any]:
    """``pair_style gran model hooke/stiffness | hertz/stiffness tangential history``.

    Linear: ``absolute_damping on`` takes gamma as a force per velocity: gamman_abs = kn tau_n
    (exact for any masses). Hertz: no absolute damping; LIGGGHTS multiplies by
    sqrt(delta R_eff) m_eff. Coefficients are per atom-type pair (type 1 mobile, 2 fixed), so
    the Hertz factor 2/d_eff is exact for mobile-fixed pairs too.
    Values are listed in LIGGGHTS ``peratomtypepair 2`` order: (1,1) (1,2) (2,1) (2,2).
    """
    m_eff = scales.effective_mass
    d_mm = scales.effective_diameter
    base_deff = scales.base_effective_diameters()
    d_mb = base_deff[0] if base_deff else d_mm

    def per_pair(value_mm: float, value_mb: float) -> list[float]:
        return [value_mm, value_mb, value_mb, value_mm]

    if contact.law == "linear":
        model = "hooke/stiffness"
        kn = per_pair(contact.kn, contact.kn)
        kt = per_pair(contact.kt, contact.kt)
        gamma_n = per_pair(contact.kn * contact.tau_n, contact.kn * contact.tau_n)
        gamma_t = per_pair(contact.kt * contact.tau_t, contact.kt * contact.tau_t)
        damping_names = ("gamman_abs", "gammat_abs")
        derivation_damping = (f"gamman_abs = kn tau_n = {contact.kn * contact.tau_n:.10g}; "
                              f"gammat_abs = kt tau_t = {contact.kt * contact.tau_t:.10g} "
                              "(absolute_damping on: force per velocity, mass independent)")
    else:
        model = "hertz/stiffness"
        s_mm, s_mb = hertz_scale(d_mm), hertz_scale(d_mb)
        kn = per_pair(contact.kn * s_mm, contact.kn * s_mb)
        kt = per_pair(contact.kt * s_mm, contact.kt * s_mb)
        gn = damping_per_effective_mass(contact.kn, contact.tau_n, m_eff)
        gt = damping_per_effective_mass(contact.kt, contact.tau_t, m_eff)
        gamma_n = per_pair(gn * s_mm, gn * s_mb)
        gamma_t = per_pair(gt * s_mm, gt * s_mb)
        damping_names = ("gamman", "gammat")
        derivation_damping = (f"gamman = kn tau_n / m_eff * 2/d_eff = {gamma_n[0]:.10g} "
                              f"(mobile pairs), {gamma_n[1]:.10g} (mobile-fixed; the fixed "
                              "particles carry the mobile mass so m_eff = m/2 there too)")
    tangential_damping = contact.tau_t > 0
    derivation = _lines(
        f"pair_style gran model {model} tangential history; m_eff = {m_eff:g}; "
        f"d_eff = {d_mm:g} (mobile), {d_mb:g} (mobile-fixed)",
        f"kn = {kn[0]:.10g} / {kn[1]:.10g}; kt = {kt[0]:.10g} / {kt[1]:.10g}"
        + (" (x 2/d_eff for sqrt(delta R_eff))" if contact.law == "hertz" else ""),
        derivation_damping,
        f"coefficientFriction = mu = {contact.mu:g}; tangential_damping "
        f"{'on' if tangential_damping else 'off'}; limitForce "
        f"{'on' if contact.clamp_attractive else 'off'}",
    )
    return {
        "model": model,
        "kn": kn,
        "kt": kt,
        damping_names[0]: gamma_n,
        damping_names[1]: gamma_t,
        "coefficientFriction": per_pair(*(2 * [contact.mu if contact.has_friction else 0.0])),
        "tangential_damping": tangential_damping,
        "absolute_damping": contact.law == "linear",
        "limitForce": contact.clamp_attractive,
        "effective_mass": m_eff,
        "base_particle_mass": scales.mobile_mass,
        "derivation": derivation,
    }


def yade_parameters(contact: Contact, scales: ParticleScales,
                    match_speed: float = HERTZ_MATCH_SPEED) -> dict[str, Any]:
    """YADE: ``ViscElMat`` + ``Law2_ScGeom_ViscElPhys_Basic`` (linear) or ``FrictMat`` +
    ``Law2_ScGeom_MindlinPhys_Mindlin`` (Hertz).

    Linear: the contact value is the series combination 1/(1/a + 1/b) of the two materials'
    (measured: i.phys.kn = a/2 for equal materials), so each material gets twice the paper's
    kn, kt, kn tau_n and kt tau_t; cn, cs given explicitly are forces per velocity (mass free).
    Hertz: E, nu from ``mindlin_poisson_ratio`` and ``mindlin_young_modulus``; betan from
    ``mindlin_damping`` (matched restitution at ``match_speed``); betas likewise matches the
    paper's tangential damping at the overlap of that collision.
    """
    friction_angle = math.atan(contact.mu) if contact.has_friction else 0.0
    m_eff = scales.effective_mass
    d_eff = scales.effective_diameter
    if contact.law == "linear":
        kn_mat, ks_mat = 2.0 * contact.kn, 2.0 * contact.kt
        cn_mat, cs_mat = 2.0 * contact.kn * contact.tau_n, 2.0 * contact.kt * contact.tau_t
        derivation = _lines(
            "ViscElMat, Ip2_ViscElMat_ViscElMat_ViscElPhys, Law2_ScGeom_ViscElPhys_Basic; "
            "explicit kn, ks, cn, cs per material; contact value = 1/(1/a + 1/a) = a/2",
            f"kn_material = 2 kn = {kn_mat:.10g}; ks_material = 2 kt = {ks_mat:.10g}",
            f"cn_material = 2 kn tau_n = {cn_mat:.10g}; cs_material = 2 kt tau_t = {cs_mat:.10g}"
            " (force per velocity: mass independent, exact at base contacts)",
            f"frictionAngle = atan(mu) = {friction_angle:.10g} rad",
        )
        return {
            "law": "ViscElMat",
            "kn": kn_mat,
            "ks": ks_mat,
            "cn": cn_mat,
            "cs": cs_mat,
            "frictionAngle": friction_angle,
            "derivation": derivation,
        }
    ratio = contact.kt_over_kn if contact.kt_over_kn > 0 else 2.0 / 7.0
    nu = mindlin_poisson_ratio(ratio)
    young = mindlin_young_modulus(contact.kn, nu, d_eff)
    damping = mindlin_damping(contact.kn, contact.tau_n, m_eff, scales.frozen_partner_mass,
                              d_eff, match_speed)
    beta_s_mobile = beta_s_fixed = 0.0
    if contact.tau_t > 0 and contact.has_friction:
        # Match kt sqrt(delta/d) tau_t = 2 beta_s sqrt(mbar kso) delta^(1/4) at the largest
        # overlap of the matched collision.
        delta_ref = contact_physics.hertz_collision(contact.kn, contact.tau_n, m_eff,
                                                    match_speed, d_eff).max_overlap
        kso = contact.kt / math.sqrt(d_eff)
        wanted = contact.kt * contact.tau_t * math.sqrt(delta_ref / d_eff)
        beta_s_mobile = wanted / (2.0 * math.sqrt(m_eff * kso) * delta_ref**0.25)
        beta_s_fixed = wanted / (2.0 * math.sqrt(scales.frozen_partner_mass * kso)
                                 * delta_ref**0.25)
    derivation = _lines(
        "FrictMat, Ip2_FrictMat_FrictMat_MindlinPhys, Law2_ScGeom_MindlinPhys_Mindlin "
        "(preventGranularRatcheting off: relative velocity at the contact point, Eq 3)",
        f"nu = (3 - 2 kt/kn)/(3 - kt/kn) = {nu:.10g} (Mindlin kt/kn = 3(1-nu)/(2-nu))",
        f"E = 3 (1 - nu^2) kn / d_eff = {young:.10g} (4/3 E* sqrt(R*) = kn/sqrt(d_eff))",
        f"betan = {damping.beta_n_mobile:.10g} (mobile pairs), {damping.beta_n_fixed:.10g} "
        f"(against fixed bodies, YADE mbar = mobile mass): reproduces the paper's Hertz "
        f"restitution e = {damping.target_restitution:.6f} at v_n = {match_speed:g}",
        f"betas = {beta_s_mobile:.10g} / {beta_s_fixed:.10g}; frictionAngle = atan(mu) = "
        f"{friction_angle:.10g} rad",
    )
    return {
        "law": "Mindlin",
        "young": young,
        "poisson": nu,
        "betan_mobile": damping.beta_n_mobile,
        "betan_fixed": damping.beta_n_fixed,
        "betas_mobile": beta_s_mobile,
        "betas_fixed": beta_s_fixed,
        "frictionAngle": friction_angle,
        "match_speed": match_speed,
        "matched_restitution": damping.target_restitution,
        "derivation": derivation,
    }
