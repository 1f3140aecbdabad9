"""The contact-law registry: every normal force law a Scene may name, in one place.

Contract: a :class:`ForceLaw` is one entry: its name (the value of ``[contact] law`` and the
string the reference engine's C++ dispatches on), the C++ policy that implements it
(``reference_engine/core/contact_law.hpp``), its default constants (Table I for the paper's
two laws), the Python form of its normal force (Eq 5), the elastic energy of its spring
(the C++ policy's ``normal_energy``) and its closed forms (head-on restitution, contact time;
m_eff from :func:`contact_physics.effective_mass`). From these the entry derives the rest:
the spring and damping at an overlap (:meth:`ForceLaw.linearised`) and the overlap under a
load (:meth:`ForceLaw.overlap_under_load`). The ``clamp_attractive`` variant,
F_n -> max(0, F_n), is an option of every entry, not a law.

Everything that depends on a law asks this registry: scene validation and defaults
(:mod:`bagnold.scene.model`), the time-step check, the adapters' mapping tables
(:mod:`bagnold.adapters.mapping`, which refuse a law they have no table for), the studies'
energies and stiffnesses. No other module branches on a law's name (``tests/scene/
test_laws.py`` greps the package for it). Adding a law is one C++ policy plus one
:func:`register` call (``docs/laws.md`` has a worked example).

>>> get("linear").defaults.tau_n, get("hertz").defaults.tau_n
(8.375e-05, 0.000125)
>>> round(get("linear").collision(2e5, 8.375e-5, 0.5, impact_speed=1.0).restitution, 4)
0.9201

Reduced units d = m = g = 1. Imports nothing from later stages.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bagnold._lazy import brentq
from bagnold.scene import contact_physics

# Impact speed (units of sqrt(g d)) at which a speed-dependent contact time is quoted
# (ForceLaw.contact_time); the paper's chute flows have relative speeds well below it.
REFERENCE_IMPACT_SPEED = contact_physics.HERTZ_REFERENCE_SPEED


class UnknownLawError(ValueError):
    """A contact-law name that is not registered."""


@dataclass(frozen=True)
class ContactDefaults:
    """Defaults of the ``[contact]`` keys for one law (Table I for the paper's laws)."""

    kn: float  # k_n, units mg/d
    kt_over_kn: float  # k_s/k_n
    tau_n: float  # normal relaxation time, units sqrt(d/g)
    tau_t_over_tau_n: float  # tau_s/tau_n
    mu: float  # Coulomb coefficient

    def as_dict(self) -> dict[str, float]:
        return {"kn": self.kn, "kt_over_kn": self.kt_over_kn, "tau_n": self.tau_n,
                "tau_t_over_tau_n": self.tau_t_over_tau_n, "mu": self.mu}


# Table I of Ertas et al. (2000): kn 2e5, ks/kn 2/7, tau_s/tau_n 0, mu 0.5 for both systems;
# tau_n 8.375e-5 (2D, linear: restitution 0.92) and 1.25e-4 (3D, Hertz).
TABLE_I_KN = 2e5
TABLE_I_KT_OVER_KN = 2.0 / 7.0
TABLE_I_TAU_T_OVER_TAU_N = 0.0
TABLE_I_MU = 0.5
TABLE_I_LINEAR = ContactDefaults(TABLE_I_KN, TABLE_I_KT_OVER_KN, 8.375e-5,
                                 TABLE_I_TAU_T_OVER_TAU_N, TABLE_I_MU)
TABLE_I_HERTZ = ContactDefaults(TABLE_I_KN, TABLE_I_KT_OVER_KN, 1.25e-4,
                                TABLE_I_TAU_T_OVER_TAU_N, TABLE_I_MU)
# Table I's caption: the normal restitution of the 2D (linear) simulations.
TABLE_I_LINEAR_RESTITUTION = 0.92


@dataclass(frozen=True)
class ForceLaw:
    """One registered contact law.

    ``normal_force(delta, rate, kn, tau_n, m_eff, d_eff)`` is the repulsive magnitude of the
    normal force for overlap delta >= 0 and overlap rate delta' = -v_n (Eq 2, 5); for the
    paper's laws kn f(delta/d_eff) (delta + tau_n delta') with f(x) = 1 or sqrt(x) (the
    paper's laws do not use m_eff; laws that damp per effective mass do).
    ``stiffness_factor(x)`` is f(x) of Eqs 5-6, x = delta/d_eff (the tangential force, Eq 6,
    is ks f (-u_t - tau_s v_t) for every law).
    ``elastic_energy(delta, kn, d_eff)`` is the energy stored in the normal spring at
    overlap delta, the integral of ``normal_force`` at zero rate from 0 to delta (linear
    kn delta^2/2, Hertz 2/5 kn delta^(5/2)/sqrt(d_eff)); delta and d_eff may be arrays. It is
    the Python twin of the C++ policy's ``normal_energy`` (the engine's ``contact_energy``),
    and what the studies count as elastic energy.
    ``closed_form`` (optional) gives the exact head-on collision
    ``(kn, tau_n, m_eff, impact_speed, d_eff, clamp_attractive) -> HeadOnCollision``; without
    it :meth:`collision` integrates the ODE (:func:`contact_physics.integrate_head_on_collision`).
    ``time_scale(kn, tau_n, m_eff, impact_speed, d_eff)`` is the collision's duration scale (the
    ODE's horizon, and at :data:`REFERENCE_IMPACT_SPEED` :meth:`contact_time`; the time-step
    check uses :attr:`normal_force` itself, :mod:`bagnold.scene.stability`).
    ``incremental_shear`` (default False: Eqs 4 and 6) says the law's tangential force is
    YADE's Hertz-Mindlin one instead (the C++ ``IncrementalFriction``): the elastic shear
    force is integrated, dF_e/dt = -ks f v_t, and turned with the contact frame, including
    about the normal with the mean spin (w1 + w2) . n / 2; the Coulomb test takes F_e
    against mu |F_n|, and the tangential damping, the normal damping's form with (ks, tau_s)
    for (kn, tau_n), is dropped while the contact slides.
    ``mixed_kernel`` (default False) says the reference engine has a float batch kernel for
    it (``[run] precision = "mixed"``; the C++ law's ``mixed_factor_is_sqrt``).
    ``runs_clamped`` (default False) says the engine whose law it is always clips the normal
    force at zero: a study runs it with ``clamp_attractive = true`` on every engine alike.
    """

    name: str
    cpp_policy: str  # struct in reference_engine/core/contact_law.hpp whose `name` is `name`
    summary: str
    defaults: ContactDefaults
    stiffness_factor: Callable[[float], float]
    normal_force: Callable[[float, float, float, float, float, float], float]
    elastic_energy: Callable[[Any, float, Any], Any]
    time_scale: Callable[[float, float, float, float, float], float]
    closed_form: Callable[..., contact_physics.HeadOnCollision] | None = None
    speed_dependent_restitution: bool = False
    incremental_shear: bool = False
    runs_clamped: bool = False
    mixed_kernel: bool = False

    def collision(self, kn: float, tau_n: float, m_eff: float, impact_speed: float,
                  d_eff: float = 1.0, clamp_attractive: bool = False
                  ) -> contact_physics.HeadOnCollision:
        """Head-on collision of two bodies of reduced mass ``m_eff`` meeting at
        ``impact_speed``: closed form where the law has one, else the ODE oracle."""
        if self.closed_form is not None:
            return self.closed_form(kn, tau_n, m_eff, impact_speed, d_eff, clamp_attractive)
        return self.integrated_collision(kn, tau_n, m_eff, impact_speed, d_eff,
                                         clamp_attractive)

    def integrated_collision(self, kn: float, tau_n: float, m_eff: float, impact_speed: float,
                             d_eff: float = 1.0, clamp_attractive: bool = False
                             ) -> contact_physics.HeadOnCollision:
        """The same collision from the ODE of :attr:`normal_force` (checks a closed form)."""

        def force(delta: float, rate: float) -> float:
            return self.normal_force(delta, rate, kn, tau_n, m_eff, d_eff)

        scale = self.time_scale(kn, tau_n, m_eff, impact_speed, d_eff)
        return contact_physics.integrate_head_on_collision(force, m_eff, impact_speed, scale,
                                                           clamp_attractive)

    def restitution(self, kn: float, tau_n: float, m_eff: float, impact_speed: float,
                    d_eff: float = 1.0, clamp_attractive: bool = False) -> float:
        return self.collision(kn, tau_n, m_eff, impact_speed, d_eff, clamp_attractive).restitution

    def contact_time(self, kn: float, tau_n: float, m_eff: float, d_eff: float = 1.0) -> float:
        """The binary-collision duration a time step must resolve: exact where it does not
        depend on the impact speed, else at :data:`REFERENCE_IMPACT_SPEED` (shorter at faster
        impacts)."""
        return self.time_scale(kn, tau_n, m_eff, REFERENCE_IMPACT_SPEED, d_eff)

    def linearised(self, kn: float, tau_n: float, m_eff: float, d_eff: float,
                   overlap: float) -> tuple[float, float, float]:
        """(k, eta, f) of this law's contact at overlap δ > 0: the spring dF/dδ and the
        damping coefficient dF/dδ' of :attr:`normal_force` (central differences, exact to
        ~1e-10 for the paper's laws: linear k = kn, eta = kn τ_n; Hertz k = 3/2 kn f,
        eta = kn f τ_n), and f(δ/d_eff) of Eq 6. The time-step bound
        (:mod:`bagnold.scene.stability`) and the stability study's oscillators use it."""
        if not overlap > 0:
            raise ValueError(f"overlap = {overlap!r}: must be > 0 (a contact linearised "
                             "at a positive overlap)")

        def force(delta: float, rate: float) -> float:
            return self.normal_force(delta, rate, kn, tau_n, m_eff, d_eff)

        h = 1e-6 * overlap
        spring = (force(overlap + h, 0.0) - force(overlap - h, 0.0)) / (2.0 * h)
        rate = 1e-6 * overlap / max(tau_n, 1e-300)  # a rate whose damping term is ~1e-6 δ
        damping = (force(overlap, rate) - force(overlap, -rate)) / (2.0 * rate) if tau_n else 0.0
        return spring, damping, self.stiffness_factor(overlap / d_eff)

    def overlap_under_load(self, load: float, kn: float, m_eff: float = 0.5,
                           d_eff: float = 1.0) -> float:
        """The static overlap δ at which the spring of :attr:`normal_force` carries
        ``load`` (F_n(δ, δ' = 0) = load; linear load/kn, Hertz (load/kn)^(2/3) d_eff^(1/3)),
        by bracketing and Brent's method to 1e-14 relative."""
        if not (math.isfinite(load) and load > 0):
            raise ValueError(f"load = {load!r}: must be finite and > 0")

        def excess(delta: float) -> float:
            return self.normal_force(delta, 0.0, kn, 0.0, m_eff, d_eff) - load

        high = load / kn  # the linear answer; a stiffening spring needs less, a softening more
        while excess(high) <= 0.0:
            high *= 2.0
        return float(brentq(excess, 0.0, high, xtol=1e-300, rtol=1e-14))


# ---- the registry ---------------------------------------------------------------------------
_REGISTRY: dict[str, ForceLaw] = {}


def register(law: ForceLaw) -> ForceLaw:
    """Add ``law``; its name must be new (a law is never silently replaced)."""
    if not law.name or law.name != law.name.lower() or any(c.isspace() for c in law.name):
        raise ValueError(f"law name {law.name!r}: must be non-empty, lower case, no spaces")
    if law.name in _REGISTRY:
        raise ValueError(f"contact law {law.name!r} is already registered")
    _REGISTRY[law.name] = law
    return law


def unregister(name: str) -> None:
    """Remove a law registered with :func:`register` (test fixtures; never a built-in one)."""
    if name in _BUILT_IN:
        raise ValueError(f"contact law {name!r} is built in and cannot be unregistered")
    _REGISTRY.pop(name, None)


def names() -> tuple[str, ...]:
    """Registered law names, in registration order."""
    return tuple(_REGISTRY)


def get(name: str) -> ForceLaw:
    """The entry of law ``name``; :class:`UnknownLawError` lists the registered names."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise UnknownLawError(f"contact law {name!r} is not registered; registered laws: "
                              f"{list(_REGISTRY)}") from None


# ---- the paper's two laws (Eqs 5-6, f(x) = 1 or sqrt(x)) -----------------------------------
def _linear_closed_form(kn: float, tau_n: float, m_eff: float, impact_speed: float,
                        d_eff: float, clamp_attractive: bool) -> contact_physics.HeadOnCollision:
    # f = 1: a damped oscillator, e and t_c independent of the impact speed and of d_eff.
    peak = contact_physics.linear_max_overlap(kn, tau_n, m_eff, impact_speed)
    if clamp_attractive:
        clamped = contact_physics.clamped_linear_collision(kn, tau_n, m_eff)
        return contact_physics.HeadOnCollision(clamped.contact_time, clamped.restitution, peak)
    free = contact_physics.linear_collision(kn, tau_n, m_eff)
    return contact_physics.HeadOnCollision(free.contact_time, free.restitution, peak)


LINEAR = register(ForceLaw(
    name="linear",
    cpp_policy="LinearLaw",
    summary="damped linear springs, f(x) = 1 in Eqs 5-6 (the paper's 2D law)",
    defaults=TABLE_I_LINEAR,
    stiffness_factor=lambda x: 1.0,
    normal_force=lambda delta, rate, kn, tau_n, m_eff, d_eff: contact_physics.linear_normal_force(
        delta, rate, kn, tau_n),
    elastic_energy=lambda delta, kn, d_eff: contact_physics.linear_elastic_energy(delta, kn),
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.linear_collision(
        kn, tau_n, m_eff).contact_time,
    closed_form=_linear_closed_form,
    mixed_kernel=True,
))

HERTZ = register(ForceLaw(
    name="hertz",
    cpp_policy="HertzLaw",
    summary="Hertzian contacts, f(x) = sqrt(x) in Eqs 5-6 (the paper's 3D law)",
    defaults=TABLE_I_HERTZ,
    stiffness_factor=math.sqrt,
    normal_force=lambda delta, rate, kn, tau_n, m_eff, d_eff: contact_physics.hertz_normal_force(
        delta, rate, kn, tau_n, d_eff),
    elastic_energy=contact_physics.hertz_elastic_energy,
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.hertz_undamped_contact_time(
        kn, m_eff, v, d_eff),
    closed_form=lambda kn, tau_n, m_eff, v, d_eff, clamp: contact_physics.hertz_collision(
        kn, tau_n, m_eff, v, d_eff, clamp),
    speed_dependent_restitution=True,
    mixed_kernel=True,
))


# ---- a third law: Hookean springs with LIGGGHTS-style damping -------------------------------
def mass_damped_relaxation_time(tau_n: float, m_eff: float) -> float:
    """The linear law's τ_n with the same damping force as ``hooke-mass-damped`` for a pair
    of reduced mass ``m_eff``: τ_n √(2 m_eff) (equal to τ_n for two unit spheres)."""
    return tau_n * math.sqrt(2.0 * m_eff)


def _mass_damped_closed_form(kn: float, tau_n: float, m_eff: float, impact_speed: float,
                             d_eff: float, clamp_attractive: bool
                             ) -> contact_physics.HeadOnCollision:
    # the linear law's damped oscillator at τ_n √(2 m_eff): e = exp(-π γ/ω_d) with
    # γ/ω_0 = τ_n √(kn/2), the same for every pair of masses
    return _linear_closed_form(kn, mass_damped_relaxation_time(tau_n, m_eff), m_eff,
                               impact_speed, d_eff, clamp_attractive)


# Not the paper's law: LIGGGHTS's `hooke` model sets γ_n = √(4 m_eff kn/(1 + (π/ln e)²)), a
# damping that grows as √(m_eff kn), so a sphere bouncing on the fixed bottom (m_eff = m)
# has the restitution of a pair of flowing spheres (m_eff = m/2), which the paper's law
# (damping kn τ_n, mass free) does not. F_n = kn (δ + τ_n √(2 m_eff) δ'), τ_n the paper's
# value at m_eff = 1/2. The worked example of docs/laws.md: its C++ policy reads the pair's
# reduced mass (`HookeMassDampedLaw::damping_scale`).
HOOKE_MASS_DAMPED = register(ForceLaw(
    name="hooke-mass-damped",
    cpp_policy="HookeMassDampedLaw",
    summary="Hookean springs with LIGGGHTS-style damping ~ sqrt(m_eff kn): e independent of "
            "the masses (not the paper's law)",
    defaults=TABLE_I_LINEAR,
    stiffness_factor=lambda x: 1.0,
    normal_force=lambda delta, rate, kn, tau_n, m_eff, d_eff: kn * (
        delta + mass_damped_relaxation_time(tau_n, m_eff) * rate),
    # the damping is not elastic: the spring is the linear law's
    elastic_energy=lambda delta, kn, d_eff: contact_physics.linear_elastic_energy(delta, kn),
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.linear_collision(
        kn, mass_damped_relaxation_time(tau_n, m_eff), m_eff).contact_time,
    closed_form=_mass_damped_closed_form,
))


# ---- a fourth law: YADE's Hertz-Mindlin, as YADE computes it ---------------------------------
def mindlin_damping_force(delta: float, rate: float, kn: float, tau_n: float, m_eff: float,
                          d_eff: float) -> float:
    """The damping of ``hertz-mindlin-yade``: kn τ_n √(2 m_eff f) δ', f = √(δ/d_eff), i.e.
    YADE's 2 β_n √(m_eff · 3/2 kn f) δ' (a fraction β_n = τ_n √(kn/3) of critical damping at
    the tangent stiffness), growing as δ^(1/4)."""
    return kn * tau_n * math.sqrt(2.0 * m_eff * math.sqrt(delta / d_eff)) * rate


def mindlin_normal_force(delta: float, rate: float, kn: float, tau_n: float, m_eff: float,
                         d_eff: float) -> float:
    """``hertz-mindlin-yade``'s normal force: kn √(δ/d_eff) δ + kn τ_n √(2 m_eff f) δ'."""
    return (kn * math.sqrt(delta / d_eff) * delta
            + mindlin_damping_force(delta, rate, kn, tau_n, m_eff, d_eff))


# τ_n of hertz-mindlin-yade whose (speed independent) restitution with the normal force
# clamped at zero, as YADE always clamps it, is the paper's Hertz one at v_n = 0.5 for Table I
# (0.978429271216; 0.978334 unclamped): the head-on collision depends on τ_n √(2 kn) alone
# (bagnold.adapters.mapping.mindlin_restitution; tests/scene/test_laws.py derives this value
# again). YADE's β_n = τ_n √(kn/3) = 0.0063646, the β_n the YADE adapter matches to the
# paper's Hertz law for two mobile spheres.
MINDLIN_YADE_TAU_N = 2.4650062617e-05
MINDLIN_YADE_MATCH_SPEED = 0.5  # the impact speed of that match (mapping.HERTZ_MATCH_SPEED)

# Not the paper's law: YADE's Law2_ScGeom_MindlinPhys_Mindlin with
# Ip2_FrictMat_FrictMat_MindlinPhys (betan, betas given), in the paper's parameters so that
# one scene runs on the reference engine and on YADE (bagnold.adapters.mapping.YADE maps it
# exactly: E, ν from kn, ks/kn; β_n = τ_n √(kn/3), β_s = τ_s √(ks/2)). Hertz spring; damping
# growing as δ^(1/4) and with √m_eff (m_eff the mobile mass against a fixed particle, as
# YADE's), so the restitution is the same at every speed and for every pair of masses;
# incremental shear (``incremental_shear``; C++ HertzMindlinYadeLaw and IncrementalFriction).
# The law the tilt study's YADE runs are judged against.
HERTZ_MINDLIN_YADE = register(ForceLaw(
    name="hertz-mindlin-yade",
    cpp_policy="HertzMindlinYadeLaw",
    summary="YADE's Hertz-Mindlin law: Hertz spring, damping kn tau_n sqrt(2 m_eff f) ~ "
            "delta^(1/4) (e the same at every speed), incremental shear (not the paper's law)",
    defaults=ContactDefaults(TABLE_I_KN, TABLE_I_KT_OVER_KN, MINDLIN_YADE_TAU_N,
                             TABLE_I_TAU_T_OVER_TAU_N, TABLE_I_MU),
    stiffness_factor=math.sqrt,
    normal_force=mindlin_normal_force,
    # the damping is not elastic: the spring is the Hertz law's
    elastic_energy=contact_physics.hertz_elastic_energy,
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.hertz_undamped_contact_time(
        kn, m_eff, v, d_eff),
    incremental_shear=True,
    runs_clamped=True,  # YADE always clamps; MINDLIN_YADE_TAU_N is the clamped match
))

_BUILT_IN = frozenset({LINEAR.name, HERTZ.name, HOOKE_MASS_DAMPED.name,
                       HERTZ_MINDLIN_YADE.name})
