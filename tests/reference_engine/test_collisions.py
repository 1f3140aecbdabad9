"""Binary collisions against closed forms and an independent ODE oracle (Eqs 1-5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bagnold.reference_engine import ReferenceEngine
from bagnold.scene import contact_physics, laws
from tests.reference_engine.helpers import order_tolerance, particle_scene, row_of

TABLE_I_2D = {"law": laws.LINEAR.name, **laws.TABLE_I_LINEAR.as_dict()}
TABLE_I_3D = {"law": laws.HERTZ.name, **laws.TABLE_I_HERTZ.as_dict()}
KN, TAU_LINEAR, TAU_HERTZ = laws.TABLE_I_KN, laws.TABLE_I_LINEAR.tau_n, laws.TABLE_I_HERTZ.tau_n


def head_on(contact: dict, speed: float, dt: float, integrator: str = "velocity-verlet",
            precision: str = "double") -> tuple[float, float]:
    """Restitution and contact duration of two unit spheres approaching at ``speed``.

    The spheres touch at t = 0 so that the start of the contact lies on the step grid; the
    end is found by linear interpolation of the overlap between the last two steps.
    """
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": speed / 2},
         {"x": 6.0, "y": 5.0, "z": 5.0, "vx": -speed / 2}],
        contact=contact, run={"dt": dt, "integrator": integrator, "precision": precision},
    )
    engine = ReferenceEngine(scene)
    a, b = row_of(engine, 0), row_of(engine, 1)
    overlaps = [0.0]
    while True:
        engine.step(1)
        overlaps.append(1.0 - abs(engine.positions[b, 0] - engine.positions[a, 0]))
        if overlaps[-1] < 0.0:
            break
        assert len(overlaps) < 10**6
    before, after = overlaps[-2], overlaps[-1]
    duration = (len(overlaps) - 2 + before / (before - after)) * dt
    relative = engine.velocities[b, 0] - engine.velocities[a, 0]
    return relative / speed, duration


@pytest.mark.parametrize("integrator", ["velocity-verlet", "gear3"])
def test_linear_restitution_and_duration_table_i(integrator: str) -> None:
    exact = contact_physics.linear_collision(KN, TAU_LINEAR, 0.5)
    # the paper's 0.92 (Table I caption), given to two digits: half a unit of the last
    assert exact.restitution == pytest.approx(laws.TABLE_I_LINEAR_RESTITUTION, abs=0.005)
    dt = 1e-4
    e, t_c = head_on(TABLE_I_2D, 1.0, dt, integrator)
    # Eq 5 unclamped: at separation the force jumps from -kn tau_n v_n to 0, so one step of
    # it can be missing or extra: |de| <= kn tau_n dt/m_eff * e = 2 gamma dt e. On top, the
    # smooth integration error of an oscillator over half a period, (omega0 dt)^2 / 4.
    bound = 2 * exact.decay_rate * dt * exact.restitution + (exact.omega0 * dt) ** 2 / 4
    assert abs(e - exact.restitution) <= bound
    # The duration is interpolated: its error is the integrator's, O((omega dt)^2) t_c.
    assert abs(t_c - exact.contact_time) <= (exact.omega0 * dt) ** 2 * exact.contact_time


def test_linear_duration_error_falls_at_second_order() -> None:
    exact = contact_physics.linear_collision(KN, TAU_LINEAR, 0.5)
    dts = (1e-4, 5e-5, 2.5e-5)
    errors = [abs(head_on(TABLE_I_2D, 1.0, dt)[1] - exact.contact_time) for dt in dts]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # Richardson: the leading error is velocity Verlet's period error t_c (w0 dt)^2/24.
    # On top, of the same order, the linear interpolation of the last step: |delta''/delta'|
    # = kn tau_n/m_eff = 2 g at separation, so up to g dt^2/4, a fraction 6 g/(t_c w0^2) of
    # the leading term that changes with where the step grid falls; and the damping's odd
    # term (the scheme is time-symmetric without it), relative g dt at the coarsest step.
    g, w0, t_c = exact.decay_rate, exact.omega0, exact.contact_time
    relative = 6 * g / (t_c * w0**2) + g * dts[0]
    assert np.all(np.abs(orders - 2) <= order_tolerance(relative)), orders


def test_undamped_restitution_converges_to_one_at_second_order() -> None:
    contact = dict(TABLE_I_2D, tau_n=0.0)
    w0 = contact_physics.linear_collision(KN, 0.0, 0.5).omega0
    for dt in (5e-5, 2.5e-5, 1.25e-5):
        error = abs(head_on(contact, 1.0, dt)[0] - 1.0)
        # Without damping the force kn delta is continuous; velocity Verlet's shadow energy
        # is exact at the first touch (on the grid), so the error is the separation step's:
        # its kicks take dt/2 kn delta_n instead of the integral kn v s^2/2 over the s < dt
        # still in contact, |dv| = kn v s (dt - s)/(2 m_eff) <= v (w0 dt)^2/8; the next term
        # is O((w0 dt)^4). A first-order scheme would be off by O(w0 dt).
        assert error <= (w0 * dt) ** 2 / 8 + (w0 * dt) ** 4, (dt, error)


@pytest.mark.parametrize("speed", [0.1, 0.5, 2.0])
def test_hertz_restitution_against_ode_oracle(speed: float) -> None:
    oracle = contact_physics.hertz_collision(KN, TAU_HERTZ, 0.5, speed)
    kn_tau, m_eff = KN * TAU_HERTZ, 0.5
    for dt in (1e-4, 5e-5):
        e, _ = head_on(TABLE_I_3D, speed, dt)
        # Hertz forces vanish continuously at delta = 0, but sqrt(delta) is not smooth there:
        # the step that straddles the separation carries a damping impulse of order
        # kn tau_n sqrt(v dt / d) v dt, i.e. |de| <~ (kn tau_n / m_eff) sqrt(v dt) dt, on top of
        # the smooth integration error (dt / t_c)^2.
        bound = kn_tau / m_eff * math.sqrt(speed * dt) * dt + (dt / oracle.contact_time) ** 2
        assert abs(e - oracle.restitution) <= bound, (dt, e, oracle.restitution, bound)


def test_restitution_against_fixed_partner_uses_mobile_mass() -> None:
    """Against a fixed sphere m_eff = m: the paper's mass-independent damping then gives a
    different (larger) restitution than between two mobile spheres."""
    dt = 1e-4
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "fixed": True},
         {"x": 6.0, "y": 5.0, "z": 5.0, "vx": -1.0}],
        contact=dict(TABLE_I_2D), run={"dt": dt},
    )
    engine = ReferenceEngine(scene)
    engine.step(2000)
    exact = contact_physics.linear_collision(KN, TAU_LINEAR, 1.0)
    b = row_of(engine, 1)
    bound = 2 * exact.decay_rate * dt + (exact.omega0 * dt) ** 2 / 4
    assert engine.velocities[b, 0] == pytest.approx(exact.restitution, abs=bound)
    assert exact.restitution > contact_physics.linear_collision(KN, TAU_LINEAR, 0.5).restitution


def test_unequal_diameters_follow_stated_generalisation() -> None:
    """d_eff = 2 d1 d2/(d1 + d2) in f(delta/d_eff), masses ~ d^3: check a Hertz collision
    of a d = 2 sphere on a d = 1 sphere against the ODE oracle with those values."""
    speed, dt = 1.0, 5e-5
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "diameter": 2.0, "vx": 0.0},
         {"x": 6.5, "y": 5.0, "z": 5.0, "vx": -speed}],
        contact=dict(TABLE_I_3D), run={"dt": dt},
    )
    engine = ReferenceEngine(scene)
    engine.step(3000)
    m1, m2 = 8.0, 1.0
    oracle = contact_physics.hertz_collision(
        KN, TAU_HERTZ, contact_physics.effective_mass(m1, m2), speed,
        d_eff=contact_physics.effective_diameter(2.0, 1.0))
    v1, v2 = engine.velocities[row_of(engine, 0), 0], engine.velocities[row_of(engine, 1), 0]
    assert (v2 - v1) / speed == pytest.approx(oracle.restitution,
                                              abs=(dt / oracle.contact_time) ** 2)
    assert m1 * v1 + m2 * v2 == pytest.approx(-m2 * speed, rel=1e-12)
    assert math.isfinite(v1)


# ---- YADE's own law, hertz-mindlin-yade (not the paper's) ----------------------------------
MINDLIN = {"law": laws.HERTZ_MINDLIN_YADE.name, **laws.HERTZ_MINDLIN_YADE.defaults.as_dict()}
TAU_MINDLIN = laws.HERTZ_MINDLIN_YADE.defaults.tau_n


@pytest.mark.parametrize("speed", [0.1, 0.5, 2.0])
def test_mindlin_yade_restitution_against_ode_oracle(speed: float) -> None:
    law = laws.HERTZ_MINDLIN_YADE
    oracle = law.collision(KN, TAU_MINDLIN, 0.5, speed)
    for dt in (1e-4, 5e-5):
        e, _ = head_on(MINDLIN, speed, dt)
        # as for Hertz: the step that straddles the separation carries a damping impulse of
        # order kn tau_n sqrt(2 m_eff f) v dt with f <= sqrt(v dt / d), i.e. |de| <~
        # kn tau_n sqrt(2 m_eff)/m_eff (v dt)^(1/4) dt, on top of the smooth error (dt/t_c)^2
        bound = (KN * TAU_MINDLIN * math.sqrt(2 * 0.5) / 0.5 * (speed * dt) ** 0.25 * dt
                 + (dt / oracle.contact_time) ** 2)
        assert abs(e - oracle.restitution) <= bound, (dt, e, oracle.restitution, bound)


def _oblique(contact: dict, vn: float, vt: float, spin: tuple[float, float, float],
             fixed: bool, dt: float = 1e-4) -> np.ndarray:
    """Body 1 at x = 5 hitting body 2 (mobile, or fixed) 0.002 away along x; exit state as
    oracle.OracleResult.surface_vector."""
    from bagnold.check import cases

    imp = cases.Impact("x", vn, vt, spin, fixed)
    scene = cases.impact_scene(contact["law"], (imp,), dt=dt)
    engine = ReferenceEngine(scene)
    engine.step(scene.run.steps)
    a, b = row_of(engine, 0), row_of(engine, 1)
    v, w = engine.velocities, engine.angular_velocities
    return np.concatenate([v[a], v[b], 0.5 * w[a], 0.5 * w[b]])


@pytest.mark.parametrize("fixed", [False, True])
@pytest.mark.parametrize("vn,vt", [(0.5, 0.2), (0.2, 1.0)])
def test_mindlin_yade_oblique_impact_against_the_oracle(vn: float, vt: float,
                                                        fixed: bool) -> None:
    """Oblique impacts with spin (sticking at v_t/v_n = 0.4, sliding at 5), mobile and fixed
    partner: the engine's exit state is the ODE oracle's for the law (incremental shear,
    twist, Coulomb on the elastic part) within the check's step tolerance and the oracle's
    error; the paper's Hertz law with the same normal force but Eqs 4 and 6 would be off by
    more than that where the contact sticks."""
    from bagnold.check import cases, oracle
    from bagnold.scene.model import Contact

    spin = cases.SPIN
    contact = Contact(**MINDLIN)
    law = oracle.impact(contact, oracle.PAPER, vn, vt, spin, fixed, cases.GAP)
    measured = _oblique(MINDLIN, vn, vt, spin, fixed)
    m_eff = 1.0 if fixed else 0.5
    t_c = oracle.contact_duration(contact, vn, m_eff)
    e = oracle.head_on_restitution(contact, oracle.PAPER, vn, m_eff)
    surface = math.hypot(vn, vt) + 0.5 * math.hypot(*spin)
    tol = oracle.step_tolerance(1e-4, t_c, e, surface) + law.error
    vector = np.concatenate([law.velocities.ravel(), 0.5 * law.spins.ravel()])
    assert np.abs(measured - vector).max() <= tol
    if law.sticking_time > 0.5 * law.contact_time:
        hertz = Contact(law=laws.HERTZ.name, **laws.HERTZ.defaults.as_dict())
        eta = KN * TAU_MINDLIN * math.sqrt(2 * m_eff)
        total = oracle.impact(hertz, oracle.LawSwitches(mindlin_eta=eta), vn, vt, spin, fixed,
                              cases.GAP)
        other = np.concatenate([total.velocities.ravel(), 0.5 * total.spins.ravel()])
        assert np.abs(measured - other).max() > 10 * tol


def test_mindlin_yade_history_is_the_elastic_shear_force_over_ks() -> None:
    """Mid-contact in a sticking impact: the stored vector w is -F_t/ks (tau_t = 0, so F_t
    is the elastic force), and the engine's contact energy is the Hertz spring's plus
    |F_t|^2/(2 ks f), the energy of a spring of the current tangent stiffness ks f."""
    from bagnold.check import cases

    imp = cases.Impact("x", 0.5, 0.2, cases.SPIN)
    scene = cases.impact_scene(MINDLIN["law"], (imp,))
    engine = ReferenceEngine(scene)
    steps_to_touch = int(cases.GAP / 0.5 / scene.run.dt)
    engine.step(steps_to_touch + 60, record=True)  # a contact lasts ~210 steps
    rec = engine.contacts()
    i, j, w = engine.tangential_history()
    assert len(rec["i"]) == len(i) == 1
    force, branch, overlap = rec["force"][0], rec["branch"][0], float(rec["overlap"][0])
    n = branch / np.linalg.norm(branch)
    f_t = force - (force @ n) * n
    sign = 1.0 if (rec["i"][0], rec["j"][0]) == (i[0], j[0]) else -1.0
    ks = scene.contact.kt
    assert np.linalg.norm(f_t) > 1.0  # loaded, sticking (|F_t| < mu |F_n| ~ 50)
    assert np.allclose(sign * f_t, -ks * w[0], rtol=1e-12, atol=1e-12 * np.linalg.norm(f_t))
    f = math.sqrt(overlap)
    expected = (laws.HERTZ_MINDLIN_YADE.elastic_energy(overlap, KN, 1.0)
                + np.linalg.norm(f_t) ** 2 / (2 * ks * f))
    assert engine._core.contact_energy() == pytest.approx(expected, rel=1e-9)
