"""Closed forms of binary collisions under the paper's contact law (Eq 5), in one place.

Every engine and every adapter's mapping table uses these, so that "the paper's law" means
one set of numbers. The law registry (:mod:`bagnold.scene.laws`) wires them to each law;
this module knows no law by name. Reduced units: d = m = g = 1.

For a head-on collision of two particles (reduced mass ``m_eff``) the normal overlap obeys,
while ``delta > 0`` (Eq 5),

    m_eff delta'' = -kn f(delta/d_eff) (delta + tau_n delta')

Linear law (f = 1): a damped harmonic oscillator with
``omega0^2 = kn/m_eff``, decay rate ``gamma = kn tau_n / (2 m_eff)``,
``omega_d = sqrt(omega0^2 - gamma^2)``; the overlap returns to zero after ``t_c = pi/omega_d``
and the normal restitution is ``e = exp(-gamma t_c)``, independent of impact speed. Hertz
(f = sqrt(x)): no closed form; :func:`hertz_collision` integrates the ODE to 1e-12 with
the one collision integrator of the package, :func:`integrate_head_on_collision`.

With ``clamp_attractive`` the normal force is max(0, F_n): the linear law keeps a closed form
(:func:`clamped_linear_collision`); Hertz is integrated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bagnold._lazy import solve_ivp

# Undamped Hertz collision, m_eff delta'' = -k delta^(3/2): energy conservation gives the
# largest overlap delta_max = (5 m_eff v^2/(4 k))^(2/5) and the contact time
# t_c = 2 (delta_max/v) int_0^1 dx/sqrt(1 - x^(5/2)) = C (m_eff^2/(k^2 v))^(1/5), with
# C = 2 (5/4)^(2/5) sqrt(pi) Gamma(7/5)/Gamma(9/10) = 3.2181 (Johnson, Contact Mechanics, 11.2).
HERTZ_CONTACT_TIME_COEFFICIENT = (2.0 * (5.0 / 4.0) ** 0.4 * math.sqrt(math.pi)
                                  * math.gamma(1.4) / math.gamma(0.9))


def effective_mass(m1: float, m2: float | None) -> float:
    """Reduced mass m1 m2/(m1 + m2); ``m2=None`` is a fixed (infinitely heavy) partner."""
    if m2 is None or math.isinf(m2):
        return m1
    return m1 * m2 / (m1 + m2)


def effective_diameter(d1: float, d2: float) -> float:
    """d_eff = 2 d1 d2/(d1 + d2) (= d for equal spheres), used in f(delta/d_eff)."""
    return 2.0 * d1 * d2 / (d1 + d2)


def damping_per_effective_mass(kn: float, tau_n: float, m_eff: float) -> float:
    """gamma_n of engines that damp per effective mass: F = -m_eff gamma_n v_n = -kn tau_n v_n."""
    return kn * tau_n / m_eff


@dataclass(frozen=True)
class LinearCollision:
    omega0: float
    decay_rate: float
    omega_damped: float
    contact_time: float
    restitution: float


def linear_collision(kn: float, tau_n: float, m_eff: float) -> LinearCollision:
    """Head-on collision under the damped linear law (closed form, see module docstring)."""
    omega0 = math.sqrt(kn / m_eff)
    gamma = kn * tau_n / (2.0 * m_eff)
    if gamma >= omega0:
        raise ValueError(
            f"overdamped contact: kn tau_n/(2 m_eff) = {gamma:g} >= sqrt(kn/m_eff) = {omega0:g}"
        )
    omega_d = math.sqrt(omega0 * omega0 - gamma * gamma)
    t_c = math.pi / omega_d
    return LinearCollision(omega0, gamma, omega_d, t_c, math.exp(-gamma * t_c))


def linear_max_overlap(kn: float, tau_n: float, m_eff: float, impact_speed: float) -> float:
    """Largest overlap of the damped linear collision: delta(t) = (v/w_d) e^(-g t) sin(w_d t)
    peaks where tan(w_d t) = w_d/g (the clamp acts later, on separation)."""
    free = linear_collision(kn, tau_n, m_eff)
    t_peak = math.atan2(free.omega_damped, free.decay_rate) / free.omega_damped
    return (impact_speed / free.omega_damped * math.exp(-free.decay_rate * t_peak)
            * math.sin(free.omega_damped * t_peak))


@dataclass(frozen=True)
class ClampedLinearCollision:
    """Head-on collision under Eq 5 (f = 1) with the normal force clamped at zero."""

    force_end_time: float  # the force reaches zero: delta + tau_n delta' = 0
    contact_time: float  # the overlap reaches zero (free flight after force_end_time)
    restitution: float


def clamped_linear_collision(kn: float, tau_n: float, m_eff: float) -> ClampedLinearCollision:
    """Closed form of the linear law with ``clamp_attractive`` (also what YADE, LIGGGHTS
    ``limitForce`` and LAMMPS ``limit_damping`` do).

    With delta(t) = (v0/w_d) exp(-g t) sin(w_d t), g = kn tau_n/(2 m_eff), the repulsive force
    kn (delta + tau_n delta') vanishes when tan(w_d t) = -tau_n w_d / (1 - tau_n g), i.e. at
    w_d t* = pi - atan(tau_n w_d/(1 - tau_n g)), before the overlap does. From then on the
    particles fly apart freely with delta'(t*), so e = -delta'(t*)/v0 and the overlap closes
    tau_n later (delta(t*) = -tau_n delta'(t*)).
    """
    free = linear_collision(kn, tau_n, m_eff)
    g, wd = free.decay_rate, free.omega_damped
    if tau_n == 0.0:
        return ClampedLinearCollision(free.contact_time, free.contact_time, free.restitution)
    if tau_n * g >= 1.0:
        raise ValueError(f"tau_n = {tau_n:g}: the clamped law needs kn tau_n^2/(2 m_eff) < 1")
    phase = math.pi - math.atan(tau_n * wd / (1.0 - tau_n * g))
    t_star = phase / wd
    exit_rate = math.exp(-g * t_star) * (math.cos(phase) - (g / wd) * math.sin(phase))
    return ClampedLinearCollision(t_star, t_star + tau_n, -exit_rate)


@dataclass(frozen=True)
class HeadOnCollision:
    """A binary head-on collision from first touch to separation (delta back to 0)."""

    contact_time: float
    restitution: float  # exit speed / impact speed
    max_overlap: float


# A collision the ODE integrator has not ended within this many time scales is an error.
COLLISION_HORIZON = 10.0


def integrate_head_on_collision(
    normal_force: Callable[[float, float], float], m_eff: float, impact_speed: float,
    time_scale: float, clamp_attractive: bool = False, rtol: float = 1e-12,
    horizon: float = COLLISION_HORIZON,
) -> HeadOnCollision:
    """m_eff delta'' = -F(delta, delta') from delta = 0, delta' = impact_speed, until delta
    returns to 0: the one ODE oracle of the package (adaptive Runge-Kutta DOP853).

    ``normal_force(delta, rate)`` is the repulsive magnitude of Eq 5 for delta >= 0 (e.g.
    kn f(delta/d) (delta + tau_n rate)); with ``clamp_attractive`` it is cut at 0.
    ``time_scale`` (of order the contact time) sets the first step, the absolute tolerance and
    the horizon (``horizon`` time scales). Independent of every engine.
    """
    if not impact_speed > 0:
        raise ValueError(f"impact_speed = {impact_speed!r}: must be > 0")

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        delta, rate = y
        force = normal_force(max(delta, 0.0), rate)
        if clamp_attractive:
            force = max(force, 0.0)
        return [rate, -force / m_eff]

    def separated(_t: float, y: np.ndarray) -> float:
        return y[0]

    def peak(_t: float, y: np.ndarray) -> float:
        return y[1]

    separated.terminal = True  # type: ignore[attr-defined]
    separated.direction = -1  # type: ignore[attr-defined]
    peak.direction = -1  # type: ignore[attr-defined]
    overlap_scale = impact_speed * time_scale
    sol = solve_ivp(
        rhs,
        (0.0, horizon * time_scale),
        [0.0, impact_speed],
        method="DOP853",
        rtol=rtol,
        atol=1e-3 * rtol * overlap_scale,
        events=(separated, peak),
        first_step=time_scale * 1e-6,
    )
    if sol.t_events[0].size == 0:
        raise RuntimeError(f"collision did not end within {horizon:g} time scales "
                           f"({horizon * time_scale:g})")
    exit_speed = -float(sol.y_events[0][-1][1])
    max_overlap = float(sol.y_events[1][0][0]) if sol.t_events[1].size else float(sol.y[0].max())
    return HeadOnCollision(float(sol.t_events[0][-1]), exit_speed / impact_speed, max_overlap)


def hertz_undamped_contact_time(kn: float, m_eff: float, impact_speed: float,
                                d_eff: float = 1.0) -> float:
    """t_c = 3.2181 (m_eff^2/(k^2 v))^(1/5), k = kn/sqrt(d_eff) (f = sqrt(delta/d_eff))."""
    k_hertz = kn / math.sqrt(d_eff)
    return HERTZ_CONTACT_TIME_COEFFICIENT * (m_eff**2 / (k_hertz**2 * impact_speed)) ** 0.2


def linear_elastic_energy(delta: Any, kn: float) -> Any:
    """Energy stored in Eq 5's spring with f = 1: the integral of kn delta, kn delta^2/2
    (``delta`` a number or an array; the C++ ``LinearLaw::normal_energy``)."""
    return 0.5 * kn * np.square(delta)


def hertz_elastic_energy(delta: Any, kn: float, d_eff: Any = 1.0) -> Any:
    """Energy stored in Eq 5's spring with f = sqrt(delta/d_eff): the integral of
    kn sqrt(delta/d_eff) delta, 2/5 kn delta^(5/2)/sqrt(d_eff) (``delta``, ``d_eff`` numbers
    or arrays; the C++ ``HertzLaw::normal_energy``)."""
    delta = np.asarray(delta, dtype=float)
    return 0.4 * kn * delta**2 * np.sqrt(delta / np.asarray(d_eff, dtype=float))


def linear_normal_force(delta: float, rate: float, kn: float, tau_n: float) -> float:
    """Eq 5 with f = 1: kn (delta + tau_n delta'), delta' = -v_n (repulsive positive)."""
    return kn * (delta + tau_n * rate)


def hertz_normal_force(delta: float, rate: float, kn: float, tau_n: float,
                       d_eff: float = 1.0) -> float:
    """Eq 5 with f = sqrt(delta/d_eff): kn sqrt(delta/d_eff) (delta + tau_n delta')."""
    return kn * math.sqrt(delta / d_eff) * (delta + tau_n * rate)


HertzCollision = HeadOnCollision


def hertz_collision(
    kn: float, tau_n: float, m_eff: float, impact_speed: float, d_eff: float = 1.0,
    clamp_attractive: bool = False,
) -> HeadOnCollision:
    """Head-on Hertz collision (f = sqrt(delta/d_eff)), Eq 5, integrated to rtol 1e-12:
    an oracle independent of the engine."""

    def force(delta: float, rate: float) -> float:
        return hertz_normal_force(delta, rate, kn, tau_n, d_eff)

    t_scale = hertz_undamped_contact_time(kn, m_eff, impact_speed, d_eff)
    return integrate_head_on_collision(force, m_eff, impact_speed, t_scale, clamp_attractive)


# Impact speed (units of sqrt(g d)) at which a Hertz contact time is quoted for time-step
# checks; chute flows of the paper have relative speeds well below it.
HERTZ_REFERENCE_SPEED = 10.0


def sphere_mass(diameter: float, dimension: int, inertia: str) -> float:
    """Mass in units of m(d=1): d^3 for spheres, d^2 for disks (2D, ``inertia='disk'``)."""
    return diameter**2 if (dimension == 2 and inertia == "disk") else diameter**3


def moment_of_inertia(mass: float, diameter: float, inertia: str) -> float:
    """Solid sphere m d^2/10, or disk m d^2/8 (2D scenes with ``inertia='disk'``)."""
    return mass * diameter**2 / (8.0 if inertia == "disk" else 10.0)
