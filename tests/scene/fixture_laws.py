"""A third contact law, registered only by the tests: the worked example of docs/laws.md.

``hooke-mass-damped``: a Hookean spring (f = 1) with LIGGGHTS-style damping. LIGGGHTS's
``hooke`` model sets gamma_n = sqrt(4 m_eff kn/(1 + (pi/ln e)^2)): a damping coefficient that
grows as sqrt(m_eff kn), so every pair of masses has the same restitution. Written in the
paper's parameters, with tau_n the paper's value at the reduced mass of two unit spheres
(m_eff = 1/2)::

    F_n = kn (delta + tau_n sqrt(2 m_eff) delta')

It is the linear law's damped oscillator with tau_n -> tau_n sqrt(2 m_eff), so its closed
form is the linear one at that relaxation time, and e = exp(-pi g/w_d) with
g/w_0 = tau_n sqrt(kn/2): independent of m_eff.
"""

from __future__ import annotations

import math

from bagnold.scene import contact_physics, laws

NAME = "hooke-mass-damped"


def relaxation_time(tau_n: float, m_eff: float) -> float:
    """The linear law's tau_n with the same damping force: tau_n sqrt(2 m_eff)."""
    return tau_n * math.sqrt(2.0 * m_eff)


def _closed_form(kn: float, tau_n: float, m_eff: float, impact_speed: float, d_eff: float,
                 clamp_attractive: bool) -> contact_physics.HeadOnCollision:
    return laws.LINEAR.collision(kn, relaxation_time(tau_n, m_eff), m_eff, impact_speed,
                                 d_eff, clamp_attractive)


HOOKE_MASS_DAMPED = laws.ForceLaw(
    name=NAME,
    cpp_policy="HookeMassDampedLaw",
    summary="Hookean spring, LIGGGHTS-style damping ~ sqrt(m_eff kn): e independent of masses",
    defaults=laws.TABLE_I_LINEAR,
    stiffness_factor=lambda x: 1.0,
    normal_force=lambda delta, rate, kn, tau_n, m_eff, d_eff: kn * (
        delta + relaxation_time(tau_n, m_eff) * rate),
    time_scale=lambda kn, tau_n, m_eff, v, d_eff: contact_physics.linear_collision(
        kn, relaxation_time(tau_n, m_eff), m_eff).contact_time,
    closed_form=_closed_form,
)
