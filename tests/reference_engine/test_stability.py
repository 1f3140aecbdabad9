"""The stability guard: the dt bound from the stiffest and most damped contact a scene can
produce (bagnold.scene.stability), re-checked for particles read from a state file; and the
energy guard that stops an unstable run lifted past it (allow_large_dt, huge max_overlap)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bagnold.reference_engine import BlowUpError, ReferenceEngine, run_scene
from bagnold.reference_engine.engine import GUARD_EVERY
from bagnold.rundir import FINAL_STATE_COLUMNS
from bagnold.scene import Scene, SceneError, build_initial_state, contact_physics, stability
from tests.reference_engine.helpers import particle_scene, row_of

INTEGRATORS = ("velocity-verlet", "gear3")


# ---- the integrators' stability limits quoted in the module docstring ------------------------
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_quoted_stability_limits_are_those_of_the_integrator_maps(integrator: str) -> None:
    omega_limit, damping_limit = stability.STABILITY_LIMITS[integrator]
    # Undamped: stable just inside omega dt = limit, unstable just outside.
    assert stability.spectral_radius(integrator, omega_limit * 0.99, 0.0, 1.0) <= 1 + 1e-9
    assert stability.spectral_radius(integrator, omega_limit * 1.01, 0.0, 1.0) > 1 + 1e-6
    # Damping alone (a very soft spring): the same at c dt = limit.
    assert stability.spectral_radius(integrator, 1e-6, damping_limit * 0.99, 1.0) <= 1 + 1e-9
    assert stability.spectral_radius(integrator, 1e-6, damping_limit * 1.01, 1.0) > 1 + 1e-6


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_both_limits_divided_by_the_margin_at_once_are_stable(integrator: str) -> None:
    omega_limit, damping_limit = stability.STABILITY_LIMITS[integrator]
    worst = 0.0
    for omega in np.logspace(-2, 3, 40):
        for damping in np.logspace(-2, 4, 40):
            dt = min(omega_limit / omega, damping_limit / damping) / stability.MARGIN
            worst = max(worst, stability.spectral_radius(integrator, omega, damping, dt))
    assert worst <= 1.0 + 1e-9


def test_undamped_linear_bound_is_omega_dt_one_half() -> None:
    scene = particle_scene([{"x": 5.0, "y": 5.0, "z": 5.0}],
                           contact={"law": "linear", "tau_n": 0.0, "mu": 0.0})
    omega0 = math.sqrt(2e5 / 0.5)
    assert scene.time_step_bound().dt_max == pytest.approx(
        stability.STABILITY_LIMITS["velocity-verlet"][0] / stability.MARGIN / omega0, rel=1e-9)
    assert omega0 * scene.time_step_bound().dt_max == pytest.approx(0.5, rel=1e-9)


# ---- the bound in the engine: a collision at the bound gains no energy -----------------------
def _head_on(contact: dict[str, Any], dt: float, integrator: str, dimension: int,
             allow: bool = False, speed: float = 1.0) -> float:
    """Restitution of two unit particles that touch at t = 0 approaching at ``speed``."""
    y = 0.0 if dimension == 2 else 5.0
    scene = particle_scene(
        [{"x": 5.0, "y": y, "z": 5.0, "vx": speed / 2},
         {"x": 6.0, "y": y, "z": 5.0, "vx": -speed / 2}],
        dimension=dimension, contact=contact,
        run={"dt": dt, "integrator": integrator, "allow_large_dt": allow})
    engine = ReferenceEngine(scene)
    a, b = row_of(engine, 0), row_of(engine, 1)
    for _ in range(100_000):
        engine.step(1)
        if abs(engine.positions[b, 0] - engine.positions[a, 0]) > 1.0:
            break
    return float(engine.velocities[b, 0] - engine.velocities[a, 0]) / speed


def _critical_tau(kn: float, m_eff: float, fraction: float) -> float:
    """tau_n at which gamma = kn tau/(2 m_eff) is ``fraction`` of omega0 = sqrt(kn/m_eff)."""
    return fraction * 2.0 * m_eff * math.sqrt(kn / m_eff) / kn


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_near_critical_linear_damping_old_rule_gained_energy_new_rule_refuses(
        integrator: str) -> None:
    # The case: two disks damped near critically. The old rule (10 steps per damped
    # contact time pi/omega_d, huge here) accepted a dt at which the collision gains energy.
    contact = {"law": "linear", "kn": 2e5, "tau_n": _critical_tau(2e5, 0.5, 0.999), "mu": 0.0}
    exact = contact_physics.linear_collision(2e5, contact["tau_n"], 0.5)
    old_dt = exact.contact_time / 10
    assert _head_on(contact, old_dt, integrator, 2, allow=True) > 1.0  # energy gained
    with pytest.raises(SceneError) as info:
        particle_scene([{"x": 5.0, "y": 0.0, "z": 5.0}], dimension=2, contact=contact,
                       run={"dt": old_dt, "integrator": integrator})
    message = str(info.value)
    assert "[run] dt" in message and "normal damping rate" in message
    # At the new bound the collision sticks, as the closed form says (e = exp(-gamma t_c)).
    bound = particle_scene([{"x": 5.0, "y": 0.0, "z": 5.0}], dimension=2, contact=contact,
                           run={"integrator": integrator, "dt": 1e-7}).time_step_bound()
    e = _head_on(contact, bound.dt_max, integrator, 2)
    assert 0.0 <= e <= 1.0
    # One step of the unclamped force at separation, kn tau_n v dt/m_eff, bounds the error.
    assert abs(e - exact.restitution) <= 2.0 * exact.decay_rate * bound.dt_max


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("law", ["linear", "hertz"])
def test_collision_at_the_bound_gains_no_energy(integrator: str, law: str) -> None:
    # Stiffness-limited (Table I damping) and damping-limited (heavy damping) contacts.
    for tau_n in (8.375e-5, 5e-3):
        contact = {"law": law, "kn": 2e5, "tau_n": tau_n, "mu": 0.0}
        scene = particle_scene([{"x": 5.0, "y": 5.0, "z": 5.0}], contact=contact,
                               run={"integrator": integrator, "dt": 1e-7})
        e = _head_on(contact, scene.time_step_bound().dt_max, integrator, 3)
        assert 0.0 <= e <= 1.0, (tau_n, e)


def test_hertz_bound_counts_the_damping() -> None:
    # tau_n = 1 at the paper's dt: the Hertz damping rate at the overlap bound,
    # kn sqrt(0.1) tau_n/m_eff = 1.26e5, needs c dt < 1/MARGIN.
    with pytest.raises(SceneError, match=r"\[run\] dt = 0.0001.*normal damping rate"):
        particle_scene([{"x": 5.0, "y": 5.0, "z": 5.0}],
                       contact={"law": "hertz", "kn": 2e5, "tau_n": 1.0, "mu": 0.0},
                       run={"dt": 1e-4})


def test_tangential_scales_count_when_friction_acts() -> None:
    # A tangential spring far stiffer than the normal one sets the bound; without friction
    # it is absent.
    contact = {"law": "linear", "kn": 2e5, "kt_over_kn": 20.0, "tau_n": 0.0, "mu": 0.5}
    bound = particle_scene([{"x": 5.0, "y": 5.0, "z": 5.0}], contact=contact,
                           run={"dt": 1e-6}).time_step_bound()
    assert "tangential stiffness" in bound.limiting
    # omega_t^2 = ks/m_t with m_t = 2/7 m_eff for equal solid spheres.
    omega_t = math.sqrt(20.0 * 2e5 / (2.0 / 7.0 * 0.5))
    assert bound.dt_max == pytest.approx(2.0 / omega_t / stability.MARGIN, rel=1e-9)
    frictionless = particle_scene([{"x": 5.0, "y": 5.0, "z": 5.0}],
                                  contact=dict(contact, mu=0.0),
                                  run={"dt": 1e-6}).time_step_bound()
    assert "normal stiffness" in frictionless.limiting


# ---- the smallest particle pair, also when it comes from a state file ------------------------
def _small_particles(d: float) -> list[dict[str, Any]]:
    return [{"x": 2.0, "y": 0.0, "z": 2.0, "diameter": d},
            {"x": 4.0, "y": 0.0, "z": 2.0, "diameter": d}]


def test_small_listed_particles_are_refused() -> None:
    # d = 0.1 disks: m_eff = 0.005, omega0 = sqrt(2e5/0.005) = 6325, bound 0.5/omega0 = 7.9e-5.
    with pytest.raises(SceneError, match=r"\[run\] dt.*d = 0.1"):
        particle_scene(_small_particles(0.1), dimension=2, run={"dt": 1e-4})


def test_small_particles_from_a_state_file_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "small.csv"
    rows = [",".join(FINAL_STATE_COLUMNS)]
    for k, p in enumerate(_small_particles(0.1)):
        rows.append(f"{k},{p['x']},0.0,{p['z']},0,0,0,0,0,0,{p['diameter']},0")
    path.write_text("\n".join(rows) + "\n")
    scene = Scene.from_dict({"dimension": 2, "box": {"lx": 10.0},
                             "init": {"state_file": str(path)}, "run": {"dt": 1e-4}})
    with pytest.raises(SceneError) as info:
        build_initial_state(scene)
    message = str(info.value)
    assert "[run] dt" in message and "state_file" in message and "d = 0.1" in message
    # The same state at a dt within the bound is accepted.
    ok = Scene.from_dict({"dimension": 2, "box": {"lx": 10.0},
                          "init": {"state_file": str(path)}, "run": {"dt": 1e-5}})
    assert build_initial_state(ok).count == 2


# ---- velocity Verlet's forces at t = 0 carry the damping term --------------------------------
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_initial_forces_use_the_initial_velocities(integrator: str) -> None:
    kn, tau_n, overlap, speed = 2e5, 1e-3, 0.01, 0.4
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": speed / 2},
         {"x": 6.0 - overlap, "y": 5.0, "z": 5.0, "vx": -speed / 2}],
        contact={"law": "linear", "kn": kn, "tau_n": tau_n, "mu": 0.0},
        run={"dt": 1e-5, "integrator": integrator})
    engine = ReferenceEngine(scene)
    a = row_of(engine, 0)
    # Eq 5: F_n = kn (delta - tau_n v_n), v_n = v12 . n = -speed (approaching); on particle 0
    # (the left one) it points in -x.
    expected = kn * (overlap + tau_n * speed)
    assert -engine.forces[a, 0] == pytest.approx(expected, rel=1e-9)


# ---- with the guard lifted, an unstable run stops quickly with a diagnostic -----------------
def _pile(dt: float, **run: Any) -> Scene:
    return Scene.from_dict({
        "name": "unstable", "dimension": 3, "seed": 1, "box": {"lx": 8.0, "ly": 8.0},
        "contact": {"law": "linear", "kn": 2e5, "tau_n": 8.375e-5, "mu": 0.5},
        "bottom": {"kind": "rough-rcp"}, "fill": {"count": 100},
        "run": {"dt": dt, "steps": 200_000, "allow_large_dt": True, "max_overlap": 1e6,
                "sample_every": 100_000, **run},
    })


def test_exploding_run_stops_within_one_guard_interval(tmp_path: Path) -> None:
    # dt = 10 x the bound (omega0 dt = 3.2 > 2: velocity Verlet unstable).
    scene = _pile(5e-3)
    t0 = time.perf_counter()
    with pytest.raises(BlowUpError, match=r"energy runaway at step \d+") as info:
        run_scene(scene, tmp_path)
    elapsed = time.perf_counter() - t0
    failure = json.loads((tmp_path / "failure.json").read_text())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] is False
    assert failure["step"] <= 2 * GUARD_EVERY  # the first or second check
    assert "[run] dt = 0.005" in str(info.value) and "stable bound" in str(info.value)
    # Stopped after at most 2 000 steps of 100 particles: seconds, not minutes.
    assert elapsed < 60.0


def test_a_particle_far_above_the_pile_costs_no_cell_grid_over_the_gap() -> None:
    # A ballistic particle 1e9 d above a pile (legitimate: it has the energy). The cell grid
    # numbers only occupied layers, so a step is as cheap as without it, and the pile's
    # neighbour pairs are the same.
    base = _pile(1e-4).with_run(max_overlap=0.1, allow_large_dt=False)
    state = build_initial_state(base)
    alone = ReferenceEngine(base, state=state)
    far = state.concatenate([state, _single(z=1e9, vz=1.0)])
    engine = ReferenceEngine(base, state=far)
    t0 = time.perf_counter()
    engine.step(20)
    assert time.perf_counter() - t0 < 5.0
    alone.step(20)

    def pairs(e: ReferenceEngine) -> set[tuple[int, int]]:
        i, j = e.neighbor_pairs()
        ids = np.asarray(e.ids)
        return {tuple(sorted((int(ids[a]), int(ids[b])))) for a, b in zip(i, j)}

    assert pairs(engine) == pairs(alone)


def _single(z: float, vz: float) -> Any:
    from bagnold.scene.generate import ParticleState

    return ParticleState(ids=np.array([0]), positions=np.array([[1.0, 1.0, z]]),
                         velocities=np.array([[0.0, 0.0, vz]]),
                         angular_velocities=np.zeros((1, 3)), diameters=np.ones(1),
                         fixed=np.zeros(1, dtype=bool))
