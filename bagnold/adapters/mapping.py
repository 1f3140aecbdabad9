"""The paper's contact constants mapped onto each engine's parameters, with the derivations.

Pure functions (no engine is run here). Every adapter takes its numbers from this module, and
``docs/adapters.md`` explains the same derivations in prose. Reduced units d = m = g = 1.

Each engine's mapping is a table per contact law (:data:`LAMMPS`, :data:`LIGGGHTS`,
:data:`YADE`, keyed by the registry's law names, :mod:`bagnold.scene.laws`) of
:class:`MappingRow` (our parameter -> the engine's, formula, reason); an engine without a
table for a scene's law refuses it with :class:`UnmappedLawError` (a ``SceneError``).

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
  YADE's own law is also a registered law, ``hertz-mindlin-yade`` (:mod:`bagnold.scene.laws`),
  which YADE's table maps exactly: beta_n = tau_n sqrt(kn/3), beta_s = tau_s sqrt(kt/2), the
  same for every pair (``mindlin_yade_betas``).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from bagnold._lazy import brentq
from bagnold.scene import contact_physics, laws
from bagnold.scene.model import Contact, Scene, SceneError
from bagnold.scene.state_file import read_state_csv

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
    ``damping_ratio`` = eta/sqrt(k m) only (not on the impact speed); integrated in those
    units (k = m = v = 1) with the package's collision ODE.
    """

    def force(delta: float, rate: float) -> float:
        return delta**1.5 + damping_ratio * delta**0.25 * rate

    # undamped contact time in these units: 3.2181 (m^2/(k^2 v))^(1/5) = 3.2181. At the
    # root bracket's damping_ratio 20 (e = 3e-3) the slow exit lasts 11 such times.
    time_scale = contact_physics.hertz_undamped_contact_time(1.0, 1.0, 1.0)
    return contact_physics.integrate_head_on_collision(force, 1.0, 1.0, time_scale,
                                                       clamp_attractive=True, rtol=1e-11,
                                                       horizon=20.0).restitution


@dataclass(frozen=True)
class MindlinDamping:
    """YADE Mindlin normal damping that reproduces the paper's Hertz restitution at one speed."""

    match_speed: float
    target_restitution: float
    damping_ratio: float  # eta / sqrt(k m_eff), see mindlin_restitution
    beta_n_mobile: float  # YADE betan for two mobile particles (mbar = m_eff)
    beta_n_fixed: float  # betan against a fixed body (YADE uses mbar = mobile mass there)


@lru_cache(maxsize=64)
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
    target = laws.HERTZ.restitution(kn, tau_n, m_eff, match_speed, d_eff)
    if tau_n == 0.0:
        ratio = 0.0
    else:
        ratio = brentq(lambda r: mindlin_restitution(r) - target, 0.0, 20.0, xtol=1e-12)
    eta = ratio * math.sqrt(k * m_eff)
    beta_mobile = eta / (2.0 * math.sqrt(1.5 * k * m_eff))
    beta_fixed = eta / (2.0 * math.sqrt(1.5 * k * m_frozen))
    return MindlinDamping(match_speed, target, ratio, beta_mobile, beta_fixed)


def mindlin_yade_betas(contact: Contact) -> tuple[float, float]:
    """(beta_n, beta_s) of YADE's Mindlin law for the law ``hertz-mindlin-yade``: exact at
    every contact. YADE: c_n = 2 beta_n sqrt(mbar 3/2 kno sqrt(delta)), c_s = 2 beta_s
    sqrt(mbar kso sqrt(delta)); the law: kn tau_n sqrt(2 m_eff f), kt tau_t sqrt(2 m_eff f),
    f = sqrt(delta/d_eff), kno sqrt(delta) = kn f, kso sqrt(delta) = kt f, mbar = m_eff (the
    mobile mass against a fixed body in both). So beta_n = tau_n sqrt(kn/3) and beta_s =
    tau_t sqrt(kt/2) (0 without friction: YADE would copy beta_n)."""
    beta_n = contact.tau_n * math.sqrt(contact.kn / 3.0)
    beta_s = contact.tau_t * math.sqrt(contact.kt / 2.0) if contact.has_friction else 0.0
    return beta_n, beta_s


# ---- mapping tables: one structured row per engine parameter -------------------------------
class UnmappedLawError(SceneError):
    """The scene's contact law has no mapping table for this engine."""


@dataclass(frozen=True)
class MappingRow:
    """One engine parameter: which of our quantities it expresses, how, and why.

    ``ours`` is the Scene quantity in the paper's terms (a ``[contact]`` key or a derived
    quantity), ``theirs`` the engine's parameter (the key in the engine's parameter dict),
    ``formula`` how theirs follows from ours, ``reason`` the physics that makes it right.
    """

    ours: str
    theirs: str
    formula: str
    reason: str
    value: Callable[[Contact, ParticleScales], Any]


@dataclass(frozen=True)
class EngineMapping:
    """An engine's mapping tables, one per law it can express (keyed by law name)."""

    engine: str
    tables: dict[str, tuple[MappingRow, ...]]

    @property
    def laws(self) -> tuple[str, ...]:
        return tuple(self.tables)

    def rows(self, contact: Contact) -> tuple[MappingRow, ...]:
        """The table of the scene's law; :class:`UnmappedLawError` if there is none."""
        if contact.law not in self.tables:
            raise UnmappedLawError(
                f"scene key [contact] law = {contact.law!r}: engine {self.engine!r} cannot "
                f"express it (no mapping table for this law; {self.engine} maps "
                f"{list(self.tables)}); run it on the reference engine"
            )
        return self.tables[contact.law]

    def evaluate(self, contact: Contact, scales: ParticleScales) -> dict[str, Any]:
        return {row.theirs: row.value(contact, scales) for row in self.rows(contact)}


def _number_text(value: Any) -> str:
    if isinstance(value, bool) or isinstance(value, str):
        return str(value)
    if isinstance(value, list):
        return " / ".join(_number_text(v) for v in value)
    return f"{value:.10g}"


def derivation_text(header: str, rows: tuple[MappingRow, ...], params: dict[str, Any]) -> str:
    """One line per row, ``theirs = formula = value``, after a line of context."""
    lines = [header] + [f"{r.theirs} = {r.formula} = {_number_text(params[r.theirs])}"
                        for r in rows]
    return "\n".join(lines)


def _friction(contact: Contact) -> float:
    return contact.mu if contact.has_friction else 0.0


def _no_size_factor(scales: ParticleScales) -> float:
    return 1.0


def _mobile_size_factor(scales: ParticleScales) -> float:
    return hertz_scale(scales.effective_diameter)


# LAMMPS: F_n = K [kn delta - m_eff gamma_n v_n], F_t = K [-kt s - m_eff gamma_t v_t],
# K = 1 (gran/hooke/history) or sqrt(delta R_eff) (gran/hertz/history).
def _lammps_table(style: str, style_reason: str, size_factor: Callable[[ParticleScales], float],
                  factor_text: str, factor_reason: str) -> tuple[MappingRow, ...]:
    return (
        MappingRow("law", "pair_style", style, style_reason, lambda c, s: style),
        MappingRow("kn", "kn", f"kn{factor_text}", f"K kn delta = kn f delta (Eq 5){factor_reason}",
                   lambda c, s: c.kn * size_factor(s)),
        MappingRow("kt_over_kn", "kt", f"kn kt_over_kn{factor_text}",
                   f"K kt s = ks f u_t (Eq 6){factor_reason}",
                   lambda c, s: c.kt * size_factor(s)),
        MappingRow("tau_n", "gamma_n", f"kn tau_n / m_eff{factor_text}",
                   "LAMMPS damps per effective mass: m_eff gamma_n v_n = kn tau_n v_n (Eq 5 is "
                   "mass free); exact for m_eff = m/2, kept at base contacts by leaving the base "
                   "out of the integrator with the mobile mass",
                   lambda c, s: damping_per_effective_mass(c.kn, c.tau_n, s.effective_mass)
                   * size_factor(s)),
        MappingRow("tau_t_over_tau_n", "gamma_t", f"kn kt_over_kn tau_n tau_t_over_tau_n / m_eff"
                   f"{factor_text}", "m_eff gamma_t v_t = ks tau_s v_t (Eq 6), as gamma_n",
                   lambda c, s: damping_per_effective_mass(c.kt, c.tau_t, s.effective_mass)
                   * size_factor(s)),
        MappingRow("tau_t_over_tau_n", "dampflag", "1 if gamma_t > 0 else 0",
                   "dampflag 0 switches LAMMPS's tangential damping off (tau_s = 0, Table I)",
                   lambda c, s: 1 if c.tau_t > 0 else 0),
        MappingRow("mu", "xmu", "mu (0 if kt or mu is 0)",
                   "the Coulomb cap |F_t| <= xmu |F_n| on the total tangential force (Eq 6)",
                   lambda c, s: _friction(c)),
        MappingRow("clamp_attractive", "limit_damping", "clamp_attractive",
                   "limit_damping drops attractive normal forces; off keeps Eq 5 as written",
                   lambda c, s: c.clamp_attractive),
    )


_HERTZ_FACTOR_REASON = (": sqrt(delta R_eff) = (d_eff/2) sqrt(delta/d_eff), so the paper's "
                        "coefficient times 2/d_eff")
LAMMPS = EngineMapping("lammps", {
    laws.LINEAR.name: _lammps_table(
        "gran/hooke/history", "K = 1: the linear law's f = 1", _no_size_factor, "", ", K = 1"),
    laws.HERTZ.name: _lammps_table(
        "gran/hertz/history", "K = sqrt(delta R_eff): the Hertz law's f = sqrt(delta/d_eff) up to "
        "the constant d_eff/2", _mobile_size_factor, " * 2/d_eff", _HERTZ_FACTOR_REASON),
})


def _per_type_pair(value_mobile: float, value_base: float) -> list[float]:
    """LIGGGHTS ``peratomtypepair 2`` order: (1,1) (1,2) (2,1) (2,2); type 1 mobile, 2 fixed."""
    return [value_mobile, value_base, value_base, value_mobile]


def _base_effective_diameter(scales: ParticleScales) -> float:
    base = scales.base_effective_diameters()
    return base[0] if base else scales.effective_diameter


def _liggghts_hertz_pair(scales: ParticleScales, coefficient: float) -> list[float]:
    return _per_type_pair(coefficient * hertz_scale(scales.effective_diameter),
                          coefficient * hertz_scale(_base_effective_diameter(scales)))


_LIGGGHTS_COMMON = (
    MappingRow("mu", "coefficientFriction", "mu (0 if kt or mu is 0), every type pair",
               "the Coulomb cap (Eq 6); LIGGGHTS tests the elastic part only (a listed deviation "
               "when tau_s > 0)", lambda c, s: _per_type_pair(_friction(c), _friction(c))),
    MappingRow("tau_t_over_tau_n", "tangential_damping", "tau_t > 0",
               "tangential_damping off drops ks tau_s v_t, zero in Table I",
               lambda c, s: c.tau_t > 0),
    MappingRow("clamp_attractive", "limitForce", "clamp_attractive",
               "limitForce drops attractive normal forces; off keeps Eq 5 as written",
               lambda c, s: c.clamp_attractive),
)
LIGGGHTS = EngineMapping("liggghts", {
    laws.LINEAR.name: (
        MappingRow("law", "model", "hooke/stiffness",
                   "Hookean stiffness model: F_n = kn delta - gamma v_n, f = 1",
                   lambda c, s: "hooke/stiffness"),
        MappingRow("kn", "kn", "kn, every type pair", "f = 1: LIGGGHTS's kn delta is Eq 5's",
                   lambda c, s: _per_type_pair(c.kn, c.kn)),
        MappingRow("kt_over_kn", "kt", "kn kt_over_kn, every type pair",
                   "f = 1: LIGGGHTS's kt u_t is Eq 6's elastic term",
                   lambda c, s: _per_type_pair(c.kt, c.kt)),
        MappingRow("tau_n", "gamman_abs", "kn tau_n, every type pair",
                   "absolute_damping on takes a force per velocity: kn tau_n v_n exactly (Eq 5, "
                   "mass free, exact at every contact)",
                   lambda c, s: _per_type_pair(c.kn * c.tau_n, c.kn * c.tau_n)),
        MappingRow("tau_t_over_tau_n", "gammat_abs", "kn kt_over_kn tau_n tau_t_over_tau_n",
                   "absolute damping, force per velocity: ks tau_s v_t exactly (Eq 6)",
                   lambda c, s: _per_type_pair(c.kt * c.tau_t, c.kt * c.tau_t)),
        MappingRow("tau_n", "absolute_damping", "on",
                   "the paper's damping is a force per velocity, independent of the masses",
                   lambda c, s: True),
    ) + _LIGGGHTS_COMMON,
    laws.HERTZ.name: (
        MappingRow("law", "model", "hertz/stiffness",
                   "K = sqrt(delta R_eff) times the coefficients, as LAMMPS",
                   lambda c, s: "hertz/stiffness"),
        MappingRow("kn", "kn", "kn * 2/d_eff per type pair (mobile, mobile-fixed d_eff)",
                   "sqrt(delta R_eff) = (d_eff/2) sqrt(delta/d_eff), exact per type pair",
                   lambda c, s: _liggghts_hertz_pair(s, c.kn)),
        MappingRow("kt_over_kn", "kt", "kn kt_over_kn * 2/d_eff per type pair",
                   "sqrt(delta R_eff) = (d_eff/2) sqrt(delta/d_eff) on Eq 6's elastic term",
                   lambda c, s: _liggghts_hertz_pair(s, c.kt)),
        MappingRow("tau_n", "gamman", "kn tau_n / m_eff * 2/d_eff per type pair",
                   "hertz/stiffness has no absolute damping and damps per effective mass; the "
                   "fixed particles carry the mobile mass, so m_eff = m/2 at every contact",
                   lambda c, s: _liggghts_hertz_pair(
                       s, damping_per_effective_mass(c.kn, c.tau_n, s.effective_mass))),
        MappingRow("tau_t_over_tau_n", "gammat",
                   "kn kt_over_kn tau_n tau_t_over_tau_n / m_eff * 2/d_eff",
                   "damping per effective mass with the Hertz size factor, for ks tau_s (Eq 6)",
                   lambda c, s: _liggghts_hertz_pair(
                       s, damping_per_effective_mass(c.kt, c.tau_t, s.effective_mass))),
        MappingRow("tau_n", "absolute_damping", "off",
                   "not available for hertz/stiffness: damping per effective mass instead",
                   lambda c, s: False),
    ) + _LIGGGHTS_COMMON,
})


# YADE ViscElMat combines two materials in series, 1/(1/a + 1/b): equal materials give a/2.
def _mindlin_poisson(contact: Contact) -> float:
    # Without friction nu only sets the (unused) shear stiffness: Table I's ratio keeps it valid.
    ratio = contact.kt_over_kn if contact.kt_over_kn > 0 else laws.TABLE_I_KT_OVER_KN
    return mindlin_poisson_ratio(ratio)


def _mindlin(contact: Contact, scales: ParticleScales) -> MindlinDamping:
    return mindlin_damping(contact.kn, contact.tau_n, scales.effective_mass,
                           scales.frozen_partner_mass, scales.effective_diameter)


def _mindlin_beta_s(contact: Contact, scales: ParticleScales, mbar: float) -> float:
    """Match kt sqrt(delta/d) tau_t = 2 beta_s sqrt(mbar kso) delta^(1/4) at the largest
    overlap of the matched collision (0 without tangential damping)."""
    if not (contact.tau_t > 0 and contact.has_friction):
        return 0.0
    d_eff = scales.effective_diameter
    delta_ref = laws.HERTZ.collision(contact.kn, contact.tau_n, scales.effective_mass,
                                     HERTZ_MATCH_SPEED, d_eff).max_overlap
    kso = contact.kt / math.sqrt(d_eff)
    wanted = contact.kt * contact.tau_t * math.sqrt(delta_ref / d_eff)
    return wanted / (2.0 * math.sqrt(mbar * kso) * delta_ref**0.25)


_YADE_FRICTION = MappingRow(
    "mu", "frictionAngle", "atan(mu) (0 if kt or mu is 0)",
    "YADE's Coulomb cap is tan(frictionAngle) |F_n|", lambda c, s: math.atan(_friction(c)))
_YADE_MINDLIN_ELASTIC = (
    MappingRow("law", "law", "Mindlin", "FrictMat + Ip2_FrictMat_FrictMat_MindlinPhys + "
               "Law2_ScGeom_MindlinPhys_Mindlin: Hertz-Mindlin, f = sqrt(x) elastically",
               lambda c, s: "Mindlin"),
    MappingRow("kt_over_kn", "poisson", "(3 - 2 kt/kn)/(3 - kt/kn)",
               "Mindlin's kt/kn = 3(1 - nu)/(2 - nu) equals the paper's ks/kn (Eq 6)",
               lambda c, s: _mindlin_poisson(c)),
    MappingRow("kn", "young", "3 (1 - nu^2) kn / d_eff",
               "4/3 E* sqrt(R*) = kn/sqrt(d_eff), E* = E/(2(1 - nu^2)) for equal materials",
               lambda c, s: mindlin_young_modulus(c.kn, _mindlin_poisson(c),
                                                  s.effective_diameter)),
)
_YADE_OWN_LAW_REASON = ("YADE's c = 2 beta sqrt(mbar k_tangent) is the law's k tau sqrt(2 m_eff "
                        "f) at every overlap; mbar is the law's m_eff (the mobile mass against "
                        "a fixed body in both), so one beta for every pair")
YADE = EngineMapping("yade", {
    laws.LINEAR.name: (
        MappingRow("law", "law", "ViscElMat", "Ip2_ViscElMat_ViscElMat_ViscElPhys + "
                   "Law2_ScGeom_ViscElPhys_Basic: linear spring-dashpot, f = 1",
                   lambda c, s: "ViscElMat"),
        MappingRow("kn", "kn", "2 kn", "series combination of two equal materials halves it",
                   lambda c, s: 2.0 * c.kn),
        MappingRow("kt_over_kn", "ks", "2 kn kt_over_kn",
                   "series combination of two equal materials halves it (Eq 6)",
                   lambda c, s: 2.0 * c.kt),
        MappingRow("tau_n", "cn", "2 kn tau_n", "explicit cn is a force per velocity (mass free, "
                   "exact at base contacts), halved by the series combination",
                   lambda c, s: 2.0 * c.kn * c.tau_n),
        MappingRow("tau_t_over_tau_n", "cs", "2 kn kt_over_kn tau_n tau_t_over_tau_n",
                   "force per velocity, halved by the series combination (Eq 6)",
                   lambda c, s: 2.0 * c.kt * c.tau_t),
        _YADE_FRICTION,
    ),
    laws.HERTZ.name: _YADE_MINDLIN_ELASTIC + (
        MappingRow("tau_n", "betan_mobile", "root of e_Mindlin(beta_n) = e_Eq5(v = 0.5)",
                   "Mindlin damping grows as delta^(1/4): restitution matched at one speed "
                   "(listed deviation)", lambda c, s: _mindlin(c, s).beta_n_mobile),
        MappingRow("tau_n", "betan_fixed", "betan_mobile sqrt(m_eff / m_mobile)",
                   "against a fixed body YADE takes mbar = the mobile mass; this keeps the "
                   "damping force of Eq 5", lambda c, s: _mindlin(c, s).beta_n_fixed),
        MappingRow("tau_t_over_tau_n", "betas_mobile",
                   "kt tau_t sqrt(delta/d) / (2 sqrt(m_eff kso) delta^(1/4)) at delta_max(v=0.5)",
                   "tangential damping matched at the matched collision's largest overlap",
                   lambda c, s: _mindlin_beta_s(c, s, s.effective_mass)),
        MappingRow("tau_t_over_tau_n", "betas_fixed", "as betas_mobile with mbar = m_mobile",
                   "YADE's mbar is the mobile mass against a fixed body, as for betan_fixed",
                   lambda c, s: _mindlin_beta_s(c, s, s.frozen_partner_mass)),
        _YADE_FRICTION,
        MappingRow("tau_n", "match_speed", f"{HERTZ_MATCH_SPEED:g}",
                   "relative normal speeds in dense chute flow are 0.1-1 sqrt(g d)",
                   lambda c, s: HERTZ_MATCH_SPEED),
        MappingRow("tau_n", "matched_restitution", "e of Eq 5 (Hertz) at v = match_speed",
                   "the restitution betan_mobile reproduces (not a YADE input)",
                   lambda c, s: _mindlin(c, s).target_restitution),
    ),
    # YADE's own law: every row exact (no matched speed, no deviation of the damping)
    laws.HERTZ_MINDLIN_YADE.name: _YADE_MINDLIN_ELASTIC + (
        MappingRow("tau_n", "betan_mobile", "tau_n sqrt(kn/3)", _YADE_OWN_LAW_REASON,
                   lambda c, s: mindlin_yade_betas(c)[0]),
        MappingRow("tau_n", "betan_fixed", "tau_n sqrt(kn/3)", _YADE_OWN_LAW_REASON,
                   lambda c, s: mindlin_yade_betas(c)[0]),
        MappingRow("tau_t_over_tau_n", "betas_mobile", "tau_t sqrt(kt/2) (0 without friction)",
                   _YADE_OWN_LAW_REASON, lambda c, s: mindlin_yade_betas(c)[1]),
        MappingRow("tau_t_over_tau_n", "betas_fixed", "tau_t sqrt(kt/2) (0 without friction)",
                   _YADE_OWN_LAW_REASON, lambda c, s: mindlin_yade_betas(c)[1]),
        _YADE_FRICTION,
    ),
})

ENGINE_MAPPINGS: dict[str, EngineMapping] = {m.engine: m for m in (LAMMPS, LIGGGHTS, YADE)}


def require_mapping(engine: str, contact: Contact) -> None:
    """Raise :class:`UnmappedLawError` (a SceneError) if ``engine`` cannot express the law."""
    ENGINE_MAPPINGS[engine].rows(contact)


# ---- per-engine parameter sets (the tables evaluated, with context) ------------------------
def lammps_parameters(contact: Contact, scales: ParticleScales) -> dict[str, Any]:
    """``pair_style gran/hooke/history | gran/hertz/history kn kt gamma_n gamma_t xmu
    dampflag [limit_damping]`` (LAMMPS GRANULAR), from :data:`LAMMPS`.

    Base particles are kept out of the integrator (not ``fix freeze``) and given the mobile
    mass, so m_eff = m/2 at every contact.
    """
    rows = LAMMPS.rows(contact)
    params = LAMMPS.evaluate(contact, scales)
    header = (f"m_eff = {scales.effective_mass:g} (two mobile particles; base particles carry "
              "the mobile mass and are not integrated, so the same m_eff holds at base "
              f"contacts); d_eff = {scales.effective_diameter:g}")
    params.update(effective_mass=scales.effective_mass, base_particle_mass=scales.mobile_mass,
                  derivation=derivation_text(header, rows, params))
    return params


def liggghts_parameters(contact: Contact, scales: ParticleScales) -> dict[str, Any]:
    """``pair_style gran model hooke/stiffness | hertz/stiffness tangential history``, from
    :data:`LIGGGHTS`; per-type-pair values in ``peratomtypepair 2`` order (1,1) (1,2) (2,1)
    (2,2), type 1 mobile, type 2 fixed."""
    rows = LIGGGHTS.rows(contact)
    params = LIGGGHTS.evaluate(contact, scales)
    header = (f"m_eff = {scales.effective_mass:g}; d_eff = {scales.effective_diameter:g} "
              f"(mobile), {_base_effective_diameter(scales):g} (mobile-fixed)")
    params.update(effective_mass=scales.effective_mass, base_particle_mass=scales.mobile_mass,
                  derivation=derivation_text(header, rows, params))
    return params


def yade_parameters(contact: Contact, scales: ParticleScales) -> dict[str, Any]:
    """YADE: ``ViscElMat`` (linear) or ``FrictMat`` + Mindlin (Hertz, hertz-mindlin-yade) per
    material, from :data:`YADE`."""
    rows = YADE.rows(contact)
    params = YADE.evaluate(contact, scales)
    header = (f"m_eff = {scales.effective_mass:g}; d_eff = {scales.effective_diameter:g}; "
              "contact values are the series combination 1/(1/a + 1/a) = a/2 of two materials")
    params["derivation"] = derivation_text(header, rows, params)
    return params
