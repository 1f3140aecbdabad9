"""The contact-law registry: every normal force law a Scene may name, in one place.

Contract: a :class:`ForceLaw` is one entry: its name (the value of ``[contact] law`` and the
string the reference engine's C++ dispatches on), the C++ policy that implements it
(``reference_engine/core/contact_law.hpp``), its default constants (Table I for the paper's
two laws), the Python form of its normal force (Eq 5) and its closed forms (head-on
restitution, contact time; m_eff from :func:`contact_physics.effective_mass`). The
``clamp_attractive`` variant, F_n -> max(0, F_n), is an option of every entry, not a law.

Everything that depends on a law asks this registry: scene validation and defaults
(:mod:`bagnold.scene.model`), the time-step check, the adapters' mapping tables
(:mod:`bagnold.adapters.mapping`, which refuse a law they have no table for). Adding a law is
one C++ policy plus one :func:`register` call (``docs/laws.md`` has a worked example).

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
    ``closed_form`` (optional) gives the exact head-on collision
    ``(kn, tau_n, m_eff, impact_speed, d_eff, clamp_attractive) -> HeadOnCollision``; without
    it :meth:`collision` integrates the ODE (:func:`contact_physics.integrate_head_on_collision`).
    ``time_scale(kn, tau_n, m_eff, impact_speed, d_eff)`` is the collision's duration scale (the
    ODE's horizon, and at :data:`REFERENCE_IMPACT_SPEED` :meth:`contact_time`; the time-step
    check uses :attr:`normal_force` itself, :mod:`bagnold.scene.stability`).
    """

    name: str
    cpp_policy: str  # struct in reference_engine/core/contact_law.hpp whose `name` is `name`
    summary: str
    defaults: ContactDefaults
    stiffness_factor: Callable[[float], float]
    normal_force: Callable[[float, float, float, float, float, float], float]
    time_scale: Callable[[float, float, float, float, float], float]
    closed_form: Callable[..., contact_physics.HeadOnCollision] | None = None
    speed_dependent_restitution: bool = False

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
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.linear_collision(
        kn, tau_n, m_eff).contact_time,
    closed_form=_linear_closed_form,
))

HERTZ = register(ForceLaw(
    name="hertz",
    cpp_policy="HertzLaw",
    summary="Hertzian contacts, f(x) = sqrt(x) in Eqs 5-6 (the paper's 3D law)",
    defaults=TABLE_I_HERTZ,
    stiffness_factor=math.sqrt,
    normal_force=lambda delta, rate, kn, tau_n, m_eff, d_eff: contact_physics.hertz_normal_force(
        delta, rate, kn, tau_n, d_eff),
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.hertz_undamped_contact_time(
        kn, m_eff, v, d_eff),
    closed_form=lambda kn, tau_n, m_eff, v, d_eff, clamp: contact_physics.hertz_collision(
        kn, tau_n, m_eff, v, d_eff, clamp),
    speed_dependent_restitution=True,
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
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.linear_collision(
        kn, mass_damped_relaxation_time(tau_n, m_eff), m_eff).contact_time,
    closed_form=_mass_damped_closed_form,
))

_BUILT_IN = frozenset({LINEAR.name, HERTZ.name, HOOKE_MASS_DAMPED.name})
