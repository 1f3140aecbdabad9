"""Closed forms derived from the paper's contact constants (Table I), in one place.

Every engine and every adapter's mapping table uses these, so that "the paper's law" means
one set of numbers. Reduced units: d = m = g = 1.

For a head-on collision of two particles (reduced mass ``m_eff``) the normal overlap obeys,
while ``delta > 0`` (Eq 5),

    m_eff delta'' = -kn f(delta/d_eff) (delta + tau_n delta')

Linear law (f = 1): a damped harmonic oscillator with
``omega0^2 = kn/m_eff``, decay rate ``gamma = kn tau_n / (2 m_eff)``,
``omega_d = sqrt(omega0^2 - gamma^2)``; the overlap returns to zero after ``t_c = pi/omega_d``
and the normal restitution is ``e = exp(-gamma t_c)``, independent of impact speed. Hertz
(f = sqrt(x)): no closed form; :func:`hertz_collision` integrates the ODE to 1e-12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp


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


@dataclass(frozen=True)
class HertzCollision:
    contact_time: float
    restitution: float
    max_overlap: float


def hertz_collision(
    kn: float, tau_n: float, m_eff: float, impact_speed: float, d_eff: float = 1.0
) -> HertzCollision:
    """Head-on Hertz collision (f = sqrt(delta/d_eff)) integrated with an adaptive
    Runge-Kutta (DOP853) to rtol 1e-12: an oracle independent of the engine."""

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        delta, rate = y
        f = math.sqrt(max(delta, 0.0) / d_eff)
        return [rate, -kn * f * (delta + tau_n * rate) / m_eff]

    def separated(_t: float, y: np.ndarray) -> float:
        return y[0]

    separated.terminal = True  # type: ignore[attr-defined]
    separated.direction = -1  # type: ignore[attr-defined]
    # Undamped Hertz contact time sets the integration horizon.
    k_hertz = kn / math.sqrt(d_eff)
    t_scale = 3.2181 * (m_eff**2 / (k_hertz**2 * impact_speed)) ** 0.2
    sol = solve_ivp(
        rhs,
        (0.0, 10.0 * t_scale),
        [0.0, impact_speed],
        method="DOP853",
        rtol=1e-12,
        atol=1e-15,
        events=separated,
        first_step=t_scale * 1e-6,
        dense_output=False,
    )
    if sol.t_events[0].size == 0:
        raise RuntimeError("Hertz collision did not end within 10 contact times")
    t_end = float(sol.t_events[0][-1])
    exit_speed = -float(sol.y_events[0][-1][1])
    return HertzCollision(t_end, exit_speed / impact_speed, float(np.max(sol.y[0])))


# Impact speed (units of sqrt(g d)) at which a Hertz contact time is quoted for time-step
# checks; chute flows of the paper have relative speeds well below it.
HERTZ_REFERENCE_SPEED = 10.0


def contact_time(law: str, kn: float, tau_n: float, m_eff: float, d_eff: float = 1.0) -> float:
    """Binary-collision duration: exact for the linear law; for Hertz at the reference speed
    (shorter at faster impacts, as t_c ~ v^-1/5)."""
    if law == "linear":
        return linear_collision(kn, tau_n, m_eff).contact_time
    if law == "hertz":
        k_hertz = kn / math.sqrt(d_eff)
        return 3.2181 * (m_eff**2 / (k_hertz**2 * HERTZ_REFERENCE_SPEED)) ** 0.2
    raise ValueError(f"contact law {law!r} is not one of 'linear', 'hertz'")


def sphere_mass(diameter: float, dimension: int, inertia: str) -> float:
    """Mass in units of m(d=1): d^3 for spheres, d^2 for disks (2D, ``inertia='disk'``)."""
    return diameter**2 if (dimension == 2 and inertia == "disk") else diameter**3


def moment_of_inertia(mass: float, diameter: float, inertia: str) -> float:
    """Solid sphere m d^2/10, or disk m d^2/8 (2D scenes with ``inertia='disk'``)."""
    return mass * diameter**2 / (8.0 if inertia == "disk" else 10.0)
