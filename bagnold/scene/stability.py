"""The time-step bound of a scene: the stiffest and most damped contact it can produce.

A contact of Eqs 5-6 between particles of effective mass ``m_eff`` obeys, in its normal
and tangential relative coordinates (δ the overlap, u the tangential displacement),

    m_eff δ'' = -kn f (δ + τ_n δ'),        m_t u'' = -ks f (u + τ_s u'),

with f = 1 (linear) or f = sqrt(δ/d_eff) (Hertz). Linearised about an overlap δ, each is a
damped oscillator x'' = -ω² x - c x' with

    normal:      ω_n² = k_n(δ)/m_eff,  k_n(δ) = d(kn f δ)/dδ = kn (linear), 3/2 kn f (Hertz);
                 c_n  = kn f τ_n/m_eff
    tangential:  ω_t² = ks f/m_t,      c_t = ks f τ_s/m_t,
                 1/m_t = 1/m1 + 1/m2 + a1²/I1 + a2²/I2 (the contact point also turns with
                 the spins; a = d/2): m_t = 2/7 m_eff for equal solid spheres, 1/3 m_eff for
                 equal disks.

Each law's k_n(δ) and damping coefficient are taken from its registry entry
(:mod:`bagnold.scene.laws`, ``ForceLaw.linearised`` of its ``normal_force``), so a registered
law gets its own bound.
The stiffest and most damped contact is the pair of the two smallest mobile particles
(smallest m_eff = m_min/2; d_eff = d_min for Hertz) at the largest overlap a run tolerates,
δ_max = min([run] max_overlap, d_min) (Hertz only; the linear law's ω and c do not depend on
δ). A particle against a fixed one has m_eff = m: softer, so it never sets the bound.

Each integrator is a linear map on (x, v, a[, b]) for x'' = -ω² x - c x', and it is stable
(gains no energy) while its spectral radius is <= 1. Computed from the maps of
``core/integrators.hpp`` (the damping term reads the velocity each predicts):

    velocity Verlet:  ω dt < 2 (undamped),  c dt < 1 (damping alone, predicted velocity)
    Gear 4-value:     ω dt < sqrt(2),        c dt < 0.545

(:func:`spectral_radius` reproduces these maps; ``tests/scene/test_stability.py`` checks the
limits and that the engine itself gains no energy at the bound.) A time step must be a
factor :data:`MARGIN` inside both limits of its integrator. MARGIN = 4 is measured, not
folklore: it puts velocity Verlet's undamped bound at ω dt = 0.5 (about 6 steps per contact
time π/ω), where the linear law's head-on restitution, averaged over where in a step the
contact begins, is still within 1 % of the closed form (``bagnold study accuracy``, quick
preset: 2D linear, k_n = 2·10⁵, within 1 % up to dt = 8·10⁻⁴, ω dt = 0.51; one collision
starting at one phase may be off by up to one step's damping impulse, 2 γ dt ≈ 2.6 %)
and 1.6× below the first dt at which a velocity-Verlet collision creates energy
(``bagnold study stability``, quick preset: ω dt ≈ 0.82). The rule used before, 10 steps
per contact time (MARGIN = 20/π), refused many dt that both studies show to be stable and
accurate.

So, per integrator I with limits (Ω_I, C_I):

    dt_max = min(Ω_I/ω_n, Ω_I/ω_t, C_I/c_n, C_I/c_t) / MARGIN

Only the scales present count (no tangential spring when μ = 0 or ks = 0, no damping when
τ = 0). A critically damped linear contact (c_n = 2 ω_n) is therefore bounded by its damping
rate, not by its (infinite) contact time.

**The per-step displacement (CFL-like) bound.** The bound above resolves a contact once it
has begun; it says nothing about how far a grain travels in one step. Two grains approaching
head-on at speed v each close 2 v dt per step, and a contact is first seen at an overlap of
up to that much; a run stops at the first overlap beyond ``[run] max_overlap`` (δ/d). So a
step may move a grain at most

    v dt <= max_overlap d_min / 2                (:func:`max_step_displacement`)

(0.05 d at the default max_overlap = 0.1): beyond it the first contact of a grain at that
speed may already be past the bound, or (many diameters per step) the grain passes through
its neighbours without ever touching them. It is checked on the initial velocities (explicit
particles, a state file), joins the dt guard, and is lifted only by ``[run] allow_large_dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bagnold.scene import contact_physics, integrators, laws

# Stability limits (ω dt, c dt) of each integrator's map (see the module docstring).
STABILITY_LIMITS: dict[str, tuple[float, float]] = {
    i.name: (i.omega_dt_limit, i.damping_dt_limit) for i in integrators.REGISTRY.values()}
MARGIN = 4.0


@dataclass(frozen=True)
class TimeStepBound:
    """The largest stable dt and the time scale that sets it."""

    dt_max: float
    limiting: str  # e.g. "normal damping rate c_n = 1.2e5"

    def describe(self) -> str:
        return f"dt <= {self.dt_max:.4g}, set by the {self.limiting}"


def time_step_bound(*, law: str, kn: float, ks: float, tau_n: float, tau_s: float,
                    has_friction: bool, d_min: float, dimension: int, inertia: str,
                    integrator: str, max_overlap: float) -> TimeStepBound:
    """The dt bound of the module docstring for the smallest particle pair (diameter d_min)."""
    m = contact_physics.sphere_mass(d_min, dimension, inertia)
    m_eff = m / 2.0
    moment = contact_physics.moment_of_inertia(m, d_min, inertia)
    m_t = 1.0 / (2.0 / m + 2.0 * (0.5 * d_min) ** 2 / moment)
    overlap = min(max_overlap, d_min)
    spring, eta, f = laws.get(law).linearised(kn, tau_n, m_eff, d_min, overlap)
    omega_limit, damping_limit = STABILITY_LIMITS[integrator]
    scales: list[tuple[float, str]] = []
    omega_n = math.sqrt(spring / m_eff)
    scales.append((omega_limit / omega_n, f"normal stiffness omega_n = {omega_n:.4g}"))
    c_n = eta / m_eff
    if c_n > 0:
        scales.append((damping_limit / c_n, f"normal damping rate c_n = {c_n:.4g}"))
    if has_friction and ks > 0:
        omega_t = math.sqrt(ks * f / m_t)
        scales.append((omega_limit / omega_t, f"tangential stiffness omega_t = {omega_t:.4g}"))
        c_t = ks * f * tau_s / m_t
        if c_t > 0:
            scales.append((damping_limit / c_t, f"tangential damping rate c_t = {c_t:.4g}"))
    dt, which = min(scales)
    return TimeStepBound(dt / MARGIN, which)


def spectral_radius(integrator: str, omega: float, damping: float, dt: float) -> float:
    """Spectral radius of one step of ``integrator`` on x'' = -ω² x - c x' (the maps of
    core/integrators.hpp, damping read from each one's predicted velocity)."""
    if integrator == integrators.VELOCITY_VERLET.name:
        size = 3
    elif integrator == integrators.GEAR3.name:
        size = 4
    else:
        raise ValueError(f"integrator {integrator!r}")
    h = dt
    matrix = np.zeros((size, size))
    for k in range(size):
        s = np.zeros(size)
        s[k] = 1.0
        if integrator == integrators.VELOCITY_VERLET.name:
            x, v, a = s
            v_half = v + 0.5 * h * a
            x1 = x + h * v_half
            v_pred = v_half + 0.5 * h * a
            a1 = -omega**2 * x1 - damping * v_pred
            matrix[:, k] = [x1, v_half + 0.5 * h * a1, a1]
        else:
            x, v, a, b = s
            xp = x + h * v + h * h / 2 * a + h**3 / 6 * b
            vp = v + h * a + h * h / 2 * b
            ap = a + h * b
            da = -omega**2 * xp - damping * vp - ap
            matrix[:, k] = [xp + h * h / 12 * da, vp + 5 * h / 12 * da, ap + da, b + da / h]
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


# ---- the energy a run may gain: the run-time guard's bound ---------------------------------
# A run is stopped when E_kin + E_rot exceeds this factor times gravity_energy_bound: 40 times
# the energy error of a stable step at the dt bound, while an unstable step passes it within
# a few of its growth times. The reference engine's EnergyGuard stops runs with it, and the
# stability study judges any engine's run directory with it.
ENERGY_GUARD_FACTOR = 2.0
# The name under which the guard's measured quantity, E_kin + E_rot, is recorded (RunFailure
# quantity; the stability study's outcome).
ENERGY_QUANTITY = "kinetic_and_rotational_energy"


def gravity_energy_bound(k0: float, mobile_mass: float, g: float,
                         elapsed: float | np.ndarray) -> float | np.ndarray:
    """The most kinetic + rotational energy a dissipative packing can hold ``elapsed`` time
    units after it held K0 (kinetic + rotational + stored elastic energy of the mobile
    particles), gravity g acting on mobile mass M:

        E_kin + E_rot <= K(t) <= (sqrt(K0) + g t sqrt(M/2))^2

    Contacts only store or dissipate energy (Eqs 5-6: damping and Coulomb sliding
    dissipate; a clamped attraction releases the elastic energy into nothing), and fixed
    particles do no work, so dK/dt <= P_gravity = g . p, with p = sum m v the momentum,
    |p| <= sqrt(2 M K_kin) <= sqrt(2 M K) (Cauchy-Schwarz). Hence d sqrt(K)/dt <=
    g sqrt(M/2): an exact bound for the continuous system (free fall of the whole mobile
    mass is its equality case). A stable step within the dt bound errs in energy by
    O((omega dt)^2/4) <= 2.5 % of the contact energy; an unstable one grows geometrically.
    ``elapsed`` may be an array (one bound per time)."""
    root = math.sqrt(k0) + g * np.asarray(elapsed, dtype=float) * math.sqrt(0.5 * mobile_mass)
    bound = root * root
    return float(bound) if np.ndim(bound) == 0 else bound


def max_step_displacement(max_overlap: float, d_min: float) -> float:
    """The most a grain may move in one step: max_overlap d_min / 2 (module docstring)."""
    return 0.5 * max_overlap * d_min
