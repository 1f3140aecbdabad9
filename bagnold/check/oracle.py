"""An oracle of the paper's contact law (Eqs 1-7) for one- and two-body impacts, with each
engine's documented deviations as switches.

Contract: :func:`impact` takes two spheres (the second may be fixed: infinitely heavy, never
moving) a moment before contact and returns their velocities and spins after it, for the
paper's law or for an engine's documented variant of it (:class:`LawSwitches`, built from the
deviation ids the adapters list by :func:`switches_for`). Head-on restitution comes from the
law registry's closed forms (:mod:`bagnold.scene.laws`, :mod:`bagnold.scene.contact_physics`)
and :mod:`bagnold.adapters.mapping` (:func:`head_on_restitution`); everything else is
integrated here, with the registered law's f(x) and normal force (Eqs 5-6).

The oracle integrates the continuum law (dt -> 0) of Eqs 1-6: contact onset is found
exactly from the free flight, the contact is integrated with the explicit midpoint rule at
``t_c / substeps`` and the exit is located by bisection; its own error is estimated by step
halving (``OracleResult.error``) and goes into every tolerance. Integrator-level deviations
(LAMMPS/LIGGGHTS half-step velocities, YADE leapfrog) are not values of the law but errors of
the time discretisation: they enter the tolerance (:func:`step_tolerance`), not the oracle.

A registered law that is not the paper's is integrated as its registry entry states it
(:mod:`bagnold.scene.laws`): its normal force (with the pair's m_eff: 1/2, or 1 against a
fixed sphere) and, for a law with ``incremental_shear`` (``hertz-mindlin-yade``, YADE's own
law), its incremental shear, twist and Coulomb test on the elastic part; an engine that runs
such a law as written lists no deviation for them.

Units d = m = g = 1; for two spheres of diameter 1, Eq 1 delta = 1 - |r12|, Eq 2
v_n = v12 . n, Eq 3 v_t = v12 - v_n n - (w1 + w2) x r12/2, Eq 4
du_t/dt = v_t - (u_t . v12) r12/|r12|^2, Eq 5 F_n = kn f (delta - tau_n v_n) n, Eq 6
F_t = kt f (-u_t - tau_t v_t) truncated to |F_t| <= mu |F_n|, f = 1 or sqrt(delta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from bagnold.adapters import mapping
from bagnold.scene import laws
from bagnold.scene.model import Contact


@dataclass(frozen=True)
class LawSwitches:
    """Which documented deviations from Eqs 1-7 the oracle applies (all off: the paper).

    ``clamp_normal``: F_n clipped at zero (YADE always; LAMMPS ``limit_damping``, LIGGGHTS
    ``limitForce`` when the scene clamps). ``mindlin_eta``: YADE Hertz-Mindlin damping
    eta delta^(1/4) v_n instead of kn tau_n sqrt(delta) v_n (None: the paper's).
    ``incremental_shear``: dF_t = -kt f(delta) v_t dt (Mindlin) instead of F_t = -kt f u_t.
    ``lever_arm_radius``: lever arm d/2 instead of |r12|/2 in Eq 3 and the torque (LAMMPS).
    ``history_projection``: u_t incremented by v_t dt, then projected onto the new tangent
    plane without restoring its length (LAMMPS, LIGGGHTS; YADE's incremental rotation) instead
    of Eq 4's rotation term; identical in the continuum limit, so its effect is O(substep).
    ``history_twist``: the stored shear is also rotated about the normal with the mean spin
    component along it, (w1 + w2) . n / 2 (YADE's ScGeom::rotate, "history-incremental-
    rotation"); Eq 4 has no such term, so a spin about the normal changes the exit state.
    ``coulomb_elastic``: the Coulomb test on the elastic part only, tangential damping dropped
    while sliding (LIGGGHTS, YADE); no effect when tau_t = 0.
    """

    clamp_normal: bool = False
    mindlin_eta: float | None = None
    incremental_shear: bool = False
    lever_arm_radius: bool = False
    history_projection: bool = False
    history_twist: bool = False
    coulomb_elastic: bool = False

    def active(self) -> list[str]:
        return [name for name, value in self.__dict__.items() if value not in (False, None)]


PAPER = LawSwitches()

# Deviation ids (Adapter.deviations) that are time-discretisation effects, handled by the
# tolerance, and ids that concern output or sizes the check scenes do not have.
INTEGRATOR_DEVIATIONS = frozenset({"half-step-velocities", "leapfrog-half-step-velocities",
                                   "integrator"})
# An incremental shear law integrated with the stiffness at the end of each step (YADE's
# Mindlin running the law ``hertz-mindlin-yade``): a first-order time-discretisation error,
# also handled by the tolerance (:func:`incremental_shear_tolerance`).
FIRST_ORDER_SHEAR = "incremental-shear-end-of-step"
NOT_IN_IMPACTS = frozenset({"contact-output-end-of-step", "contact-output-recomputed",
                            "hertz-single-size-factor", "hertz-size-factor-two-sizes",
                            "single-effective-mass-damping", "mobile-sizes-one-type",
                            "hertz-unequal-sizes", "planar-slab", "coulomb-total-force"})


def mindlin_eta(contact: Contact) -> float:
    """YADE's Mindlin damping coefficient eta (force / (delta^(1/4) velocity)), the same for
    mobile and fixed pairs by the mapping's construction (``mapping.mindlin_damping``)."""
    damping = mapping.mindlin_damping(contact.kn, contact.tau_n, 0.5, 1.0)
    return damping.damping_ratio * math.sqrt(contact.kn * 0.5)


def switches_for(deviation_ids: set[str] | list[str], contact: Contact) -> LawSwitches:
    """The oracle switches for an engine's listed deviation ids (``Adapter.deviations``);
    raises ValueError for an id the oracle does not know, so a new deviation cannot pass
    unmodelled."""
    ids = set(deviation_ids)
    known = INTEGRATOR_DEVIATIONS | NOT_IN_IMPACTS | {
        "clamped-normal-force", "hertz-damping-exponent", "hertz-incremental-shear",
        "lever-arm-radius", "history-projection", "history-incremental-rotation",
        "coulomb-elastic-force", FIRST_ORDER_SHEAR}
    unknown = ids - known
    if unknown:
        raise ValueError(f"deviation ids {sorted(unknown)} are not modelled by the check oracle")
    return LawSwitches(
        clamp_normal=("clamped-normal-force" in ids) or contact.clamp_attractive,
        mindlin_eta=mindlin_eta(contact) if "hertz-damping-exponent" in ids else None,
        incremental_shear="hertz-incremental-shear" in ids,
        lever_arm_radius="lever-arm-radius" in ids,
        history_projection=bool(ids & {"history-projection", "history-incremental-rotation"}),
        history_twist="history-incremental-rotation" in ids,
        coulomb_elastic="coulomb-elastic-force" in ids,
    )


# ---- head-on restitution: the closed forms ------------------------------------------------
def head_on_restitution(contact: Contact, switches: LawSwitches, speed: float,
                        m_eff: float) -> float:
    """Normal restitution of a head-on impact (Eq 5): the registered law's closed form or ODE
    (:mod:`bagnold.scene.laws`: linear closed form, free or clamped; Hertz ODE), or YADE's
    Mindlin ODE (``mapping.mindlin_restitution``) when its damping switch is on."""
    if switches.mindlin_eta is not None:
        return mapping.mindlin_restitution(switches.mindlin_eta / math.sqrt(contact.kn * m_eff))
    return laws.get(contact.law).restitution(contact.kn, contact.tau_n, m_eff, speed,
                                             clamp_attractive=switches.clamp_normal)


def contact_duration(contact: Contact, speed: float, m_eff: float) -> float:
    """Duration of a head-on contact under the paper's law (the registry's closed form or
    ODE)."""
    return laws.get(contact.law).collision(contact.kn, contact.tau_n, m_eff,
                                           speed).contact_time


def step_tolerance(dt: float, contact_time: float, restitution: float,
                   surface_speed: float) -> float:
    """What a time step allows in an exit velocity, for a velocity-Verlet or leapfrog engine
    (the listed half-step and leapfrog deviations): the contact's start and end are resolved
    to one step each and the damping is evaluated with velocities up to half a step old, so
    the dissipated fraction (1 - e) of the speed is uncertain by 2 (dt/t_c)(1 - e); the phase
    of the tangential oscillation by pi dt/t_c where that is larger."""
    return 2.0 * (dt / contact_time) * surface_speed * max(1.0 - restitution,
                                                           math.pi * dt / contact_time)


def incremental_shear_tolerance(contact: Contact, dt: float, speed: float, m_eff: float,
                                tangential_surface_speed: float, sticking_time: float
                                ) -> float:
    """The first-order error of an incremental shear law (dF_t = -k_t(delta) v_t dt, YADE's
    Mindlin) in a surface velocity: each step's increment takes the stiffness at one end of
    the step instead of its middle, wrong by |dk_t/dt| dt/2. While k_t rises (first half of
    the contact) the stored force is off by at most (dt/2) |v_t|max k_t(delta_max), and it
    falls back as k_t falls; while the contact slides the force is the Coulomb limit in both
    and the error is wiped out. The impulse error is at most
    t_stick (dt/2) |v_t|max k_t(delta_max), t_stick the time spent sticking (from the oracle),
    which moves a velocity by J/m and a spin x d/2 by J (d/2)^2/I = 2.5 J for a unit sphere.
    ``tangential_surface_speed`` bounds |v_t| (Eq 3 at impact). Velocity Verlet with the
    total law of Eq 6 (LAMMPS, LIGGGHTS, reference) has no such term."""
    law = laws.get(contact.law)
    overlap = law.collision(contact.kn, contact.tau_n, m_eff, speed).max_overlap
    stiffness = contact.kt * law.stiffness_factor(overlap)
    return 2.5 * sticking_time * 0.5 * dt * tangential_surface_speed * stiffness


# ---- the two-body integrator -------------------------------------------------------------------
@dataclass(frozen=True)
class OracleResult:
    """Exit state of an impact: ``velocities``, ``spins`` (2, 3) of both bodies,
    ``restitution`` (-v_n after / v_n before), ``contact_time``, ``error`` (the step-halving
    estimate of the oracle's own error in velocities and spins x d/2), ``sticking_time``."""

    velocities: np.ndarray
    spins: np.ndarray
    restitution: float
    contact_time: float
    error: float
    sticking_time: float = 0.0  # time in contact below the Coulomb limit

    def surface_vector(self) -> np.ndarray:
        return np.concatenate([self.velocities.ravel(), 0.5 * self.spins.ravel()])


def _cross(a: list[float], b: list[float]) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a: list[float], b: list[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class _Pair:
    """Two unit spheres (m = 1, I = 1/10), the second optionally fixed, under Eqs 1-6."""

    def __init__(self, contact: Contact, switches: LawSwitches, fixed: bool) -> None:
        self.c, self.s, self.fixed = contact, switches, fixed
        self.law = laws.get(contact.law)
        self.m_eff = 1.0 if fixed else 0.5
        # a law with incremental shear (YADE's Mindlin) has the twist and the Coulomb test
        # of the elastic part in it; a switch adds them to a law without them
        own = self.law.incremental_shear
        self.incremental = switches.incremental_shear or own
        self.twist = switches.history_twist or own
        self.coulomb_elastic = switches.coulomb_elastic or own
        self.inertia = 0.1
        self.sliding = False  # whether the last force evaluation hit the Coulomb limit

    def tangential_damping(self, overlap: float, kt_f: float) -> float:
        """The coefficient of -v_t in F_t: ks f tau_s (Eq 6); for an incremental-shear law
        the normal damping's form with (ks, tau_s) for (kn, tau_n) (laws.ForceLaw)."""
        c = self.c
        if not self.law.incremental_shear:
            return kt_f * c.tau_t
        if c.kn == 0.0:
            return 0.0
        per_rate = (self.law.normal_force(overlap, 1.0, c.kn, c.tau_t, self.m_eff, 1.0)
                    - self.law.normal_force(overlap, 0.0, c.kn, c.tau_t, self.m_eff, 1.0))
        return c.kt / c.kn * per_rate

    def forces(self, x: list[float], history: list[float], advance: float
               ) -> tuple[list[float], list[float], list[float], bool]:
        """(force on 1, torque on 1 (= torque on 2), history after ``advance``, in contact).
        x = r12 (3), v1 (3), w1 (3), v2 (3), w2 (3)."""
        c, s = self.c, self.s
        r = x[0:3]
        v12 = [x[3] - x[9], x[4] - x[10], x[5] - x[11]]
        wsum = [x[6] + x[12], x[7] + x[13], x[8] + x[14]]
        dist = math.sqrt(_dot(r, r))
        overlap = 1.0 - dist  # Eq 1
        if overlap <= 0.0:
            return [0.0] * 3, [0.0] * 3, [0.0] * 3, False
        n = [r[0] / dist, r[1] / dist, r[2] / dist]
        f = self.law.stiffness_factor(overlap)  # f(delta/d), d = 1
        arm = 0.5 if s.lever_arm_radius else 0.5 * dist
        v_n = _dot(v12, n)  # Eq 2
        rot = _cross(wsum, n)
        v_t = [v12[k] - v_n * n[k] - arm * rot[k] for k in range(3)]  # Eq 3
        if s.mindlin_eta is not None:
            f_n = c.kn * f * overlap - s.mindlin_eta * overlap**0.25 * v_n
        else:  # Eq 5, or the registered law's own normal force
            f_n = self.law.normal_force(overlap, -v_n, c.kn, c.tau_n, self.m_eff, 1.0)
        if s.clamp_normal:
            f_n = max(f_n, 0.0)
        kt_f = c.kt * f
        h = history
        if self.twist and advance:
            angle = 0.5 * advance * _dot(wsum, n)
            turn = _cross(n, h)
            h = [h[k] + angle * turn[k] for k in range(3)]
        if self.incremental:  # h is the elastic shear force
            proj = _dot(h, n)
            h = [h[k] - proj * n[k] - kt_f * v_t[k] * advance for k in range(3)]
            elastic = h
        else:  # h is u_t (Eq 4)
            if s.history_projection:
                h = [h[k] + v_t[k] * advance for k in range(3)]
                proj = _dot(h, n)
                h = [h[k] - proj * n[k] for k in range(3)]
            else:
                rate = _dot(h, v12) / (dist * dist)
                h = [h[k] + advance * (v_t[k] - rate * r[k]) for k in range(3)]
            elastic = [-kt_f * h[k] for k in range(3)]
        eta_t = self.tangential_damping(overlap, kt_f)
        damping = [-eta_t * v_t[k] for k in range(3)]
        f_t = [elastic[k] + damping[k] for k in range(3)]  # Eq 6
        limit = c.mu * abs(f_n)
        tested = elastic if self.coulomb_elastic else f_t
        size = math.sqrt(_dot(tested, tested))
        self.sliding = size > limit
        if size > limit:  # Coulomb: truncate the stored history so that |F_t| = mu |F_n|
            scale = limit / size
            if self.coulomb_elastic:
                f_t = [elastic[k] * scale for k in range(3)]
                elastic = f_t
            else:
                f_t = [f_t[k] * scale for k in range(3)]
                elastic = [f_t[k] - damping[k] for k in range(3)]
            if self.incremental:
                h = elastic
            elif kt_f > 0:
                h = [-elastic[k] / kt_f for k in range(3)]
        force = [f_n * n[k] + f_t[k] for k in range(3)]
        torque = _cross([-arm * n[k] for k in range(3)], f_t)
        return force, torque, h, True

    def rates(self, x: list[float], force: list[float], torque: list[float]) -> list[float]:
        inv_i = 1.0 / self.inertia
        if self.fixed:
            a2 = [0.0] * 3
            b2 = [0.0] * 3
        else:
            a2 = [-force[k] for k in range(3)]
            b2 = [torque[k] * inv_i for k in range(3)]
        v12 = [x[3] - x[9], x[4] - x[10], x[5] - x[11]]
        return v12 + force + [torque[k] * inv_i for k in range(3)] + a2 + b2

    def run(self, x0: list[float], substep: float, max_time: float
            ) -> tuple[list[float], float, float]:
        """Integrate from contact onset to separation; returns the exit state, the contact
        duration and the time spent sticking (below the Coulomb limit)."""
        x, h = list(x0), [0.0, 0.0, 0.0]
        t = sticking = 0.0
        touched = False
        while t < max_time:
            state, hist, on, step = self._step(x, h, substep)
            if on and not self.sliding:
                sticking += step
            if touched and not on:  # separated inside this substep: bisect the exit time
                lo, hi = 0.0, substep
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    _, _, on_mid, _ = self._step(x, h, mid)
                    lo, hi = (mid, hi) if on_mid else (lo, mid)
                exit_state, _, _, _ = self._step(x, h, hi)
                return exit_state, t + hi, sticking
            touched = touched or on
            x, h, t = state, hist, t + step
        raise RuntimeError("oracle impact did not end within its time horizon")

    def _step(self, x: list[float], h: list[float], dt: float
              ) -> tuple[list[float], list[float], bool, float]:
        f0, tq0, _, _ = self.forces(x, h, 0.0)
        k0 = self.rates(x, f0, tq0)
        mid = [x[k] + 0.5 * dt * k0[k] for k in range(15)]
        f1, tq1, h1, _ = self.forces(mid, h, dt)
        sliding = self.sliding
        k1 = self.rates(mid, f1, tq1)
        new = [x[k] + dt * k1[k] for k in range(15)]
        _, _, _, on = self.forces(new, h1, 0.0)
        self.sliding = sliding
        return new, h1 if on else [0.0, 0.0, 0.0], on, dt


def _onset(r12: np.ndarray, v12: np.ndarray) -> float:
    """Time until |r12 + v12 t| = 1 (free flight), 0 if already touching."""
    a, b, c = v12 @ v12, 2 * r12 @ v12, r12 @ r12 - 1.0
    if c <= 0:
        return 0.0
    disc = b * b - 4 * a * c
    if a == 0 or disc < 0:
        raise ValueError("the bodies never touch")
    return (-b - math.sqrt(disc)) / (2 * a)


@lru_cache(maxsize=256)
def impact(contact: Contact, switches: LawSwitches, normal_speed: float,
           tangential_speed: float, spin: tuple[float, float, float], fixed_partner: bool,
           gap: float = 0.0, substeps: int = 4000) -> OracleResult:
    """Body 1 hits body 2 (fixed or free) along x with relative normal speed ``normal_speed``
    and relative tangential speed ``tangential_speed`` along y; body 1 spins with ``spin``.
    The bodies start ``gap`` apart along x (centres 1 + gap apart), so that the contact
    begins where it does in a scene started that way (the tangential motion during the
    approach tilts the normal).

    Free pair: v1 = (vn/2, vt/2, 0), v2 = -v1; fixed: v1 = (vn, vt, 0). Returns the exit
    state (the free flight before contact is exact) with the step-halving error estimate.
    """
    if fixed_partner:
        v1, v2 = np.array([normal_speed, tangential_speed, 0.0]), np.zeros(3)
    else:
        v1 = np.array([normal_speed, tangential_speed, 0.0]) / 2
        v2 = -v1
    w1 = np.array(spin, dtype=float)
    # start exactly at onset, body 1 on the -x side of body 2 (r12 = r1 - r2), after the
    # free flight over the gap
    r12 = np.array([-(1.0 + gap), 0.0, 0.0])
    r12 = r12 + (v1 - v2) * _onset(r12, v1 - v2)
    m_eff = 1.0 if fixed_partner else 0.5
    t_c = contact_duration(contact, normal_speed, m_eff)
    x0 = [*r12, *v1, *w1, *v2, 0.0, 0.0, 0.0]
    pair = _Pair(contact, switches, fixed_partner)
    coarse, _, _ = pair.run(x0, t_c / substeps, 20 * t_c)
    fine, duration, sticking = pair.run(x0, t_c / (2 * substeps), 20 * t_c)

    def surface(x: list[float]) -> np.ndarray:
        return np.array(x[3:6] + x[9:12] + [0.5 * w for w in x[6:9]]
                        + [0.5 * w for w in x[12:15]])

    error = float(np.abs(surface(fine) - surface(coarse)).max())
    velocities = np.array([fine[3:6], fine[9:12]])
    spins = np.array([fine[6:9], fine[12:15]])
    e = float((velocities[1, 0] - velocities[0, 0]) / normal_speed)
    return OracleResult(velocities, spins, e, duration, error, sticking)


@lru_cache(maxsize=16)
def verlet_collision_energy_error(kn: float, m_eff: float, dt: float, phases: int = 64) -> float:
    """Largest relative energy error of one undamped linear head-on collision integrated by
    velocity Verlet at ``dt``, over ``phases`` positions of the contact onset within a step
    (second order: 8.9e-4 at dt = 1e-4, 2.3e-4 at 5e-5 for Table I kn and m_eff = 1/2)."""
    worst = 0.0
    for p in range(phases):
        overlap, rate = -(p / phases) * dt, 1.0
        accel = 0.0
        touched = False
        for _ in range(1_000_000):
            rate += 0.5 * dt * accel
            overlap += dt * rate
            accel = -kn * max(overlap, 0.0) / m_eff
            rate += 0.5 * dt * accel
            touched = touched or overlap > 0
            if touched and overlap <= 0 and rate < 0:
                break
        worst = max(worst, abs(rate * rate - 1.0))
    return worst
