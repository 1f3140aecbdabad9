"""Binary collisions on every engine, against closed forms, ODE oracles and the reference engine.

Each engine gets the same two-particle Scene through its adapter and writes a run directory;
exit velocities come from final_state.csv, contact durations from the ``contacts`` column of
series.csv (written every step). Tolerances follow from the time step: a contact's start and
end are resolved to one step each, so the dissipated fraction (1 - e) of the impact speed is
uncertain by about 2 (dt/t_c)(1 - e), and the contact time by about one step. Differences the
time step cannot explain must be explained by a listed deviation: the clamped normal force
(closed form), LAMMPS's lever arm and YADE's incremental Mindlin shear (an independent
two-sphere model with and without each deviation, :func:`contact_model`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from bagnold.adapters import get_adapter, mapping
from bagnold.rundir import read_series, read_snapshots, read_state_csv
from bagnold.scene import Scene, laws
from bagnold.scene import contact_physics as cp
from tests.engines import require_executable

pytestmark = pytest.mark.engines

ENGINES = ("lammps", "liggghts", "yade")
TAU_N = {law.name: law.defaults.tau_n for law in (laws.LINEAR, laws.HERTZ)}  # Table I
KN = laws.TABLE_I_KN
DT = 1e-4




def two_spheres(law: str, speed: float, tangential: float = 0.0, spin: tuple = (0, 0, 0),
                gap: float = 0.002, dt: float = DT, steps: int | None = None,
                clamp: bool = False, dimension: int = 3, inertia: str | None = None,
                sample_every: int = 100000) -> Scene:
    """Particle 0 moving +x, particle 1 moving -x (relative normal speed ``speed``), with
    relative tangential speed along y (z in 2D) and a spin on particle 0; no gravity."""
    t_contact = laws.get(law).collision(KN, TAU_N[law], 0.5, speed).contact_time
    duration = gap / speed + 1.6 * t_contact
    steps = steps or int(math.ceil(duration / dt))
    side = "y" if dimension == 3 else "z"
    v0 = {"vx": speed / 2, f"v{side}": tangential / 2}
    v1 = {"vx": -speed / 2, f"v{side}": -tangential / 2}
    w0 = dict(zip(("wx", "wy", "wz"), spin))
    z0 = 3.0
    data = {
        "name": f"collision-{law}", "dimension": dimension, "box": {"lx": 6.0, "ly": 6.0},
        "gravity": {"g": 0.0}, "contact": {"law": law, "tau_n": TAU_N[law],
                                           "clamp_attractive": clamp},
        "particles": [{"x": 2.0, "y": 3.0 if dimension == 3 else 0.0, "z": z0, **v0, **w0},
                      {"x": 3.0 + gap, "y": 3.0 if dimension == 3 else 0.0, "z": z0, **v1}],
        "run": {"dt": dt, "steps": steps, "sample_every": sample_every, "series_every": 1},
    }
    if inertia:
        data["inertia"] = inertia
    return Scene.from_dict(data)


@dataclass
class Outcome:
    velocities: np.ndarray  # (2, 3)
    spins: np.ndarray  # (2, 3)
    contact_time: float
    run_dir: Path

    def restitution(self, speed: float) -> float:
        return float((self.velocities[1, 0] - self.velocities[0, 0]) / speed)

    def surface_vector(self) -> np.ndarray:
        """Velocities and spins times the radius, comparable in one tolerance."""
        return np.concatenate([self.velocities.ravel(), 0.5 * self.spins.ravel()])


def collide(engine: str, scene: Scene, tmp_path: Path) -> Outcome:
    require_executable(engine)
    out = tmp_path / engine
    get_adapter(engine).run_scene(scene, out)
    state = read_state_csv(out / "final_state.csv")
    order = np.argsort(state["id"])
    vel = np.column_stack([state[k] for k in ("vx", "vy", "vz")])[order]
    spin = np.column_stack([state[k] for k in ("wx", "wy", "wz")])[order]
    series = read_series(out)
    steps_in_contact = int(np.sum(series["contacts"] > 0))
    return Outcome(vel, spin, steps_in_contact * scene.run.dt, out)


def step_tolerance(dt: float, contact_time: float, restitution: float, speed: float) -> float:
    """What a time step dt allows in an exit velocity: 2 (dt/t_c)(1 - e) of the speed, and
    the phase error pi dt/t_c of the tangential oscillation where it is larger."""
    return 2.0 * (dt / contact_time) * speed * max(1.0 - restitution, math.pi * dt / contact_time)


def test_step_tolerance_can_fail():
    """The helper rejects the free law's e as an approximation of the clamped law's at a fine
    step: the 0.13 % deviation is larger than what dt = 1e-5 allows."""
    free = cp.linear_collision(KN, TAU_N["linear"], 0.5)
    clamped = cp.clamped_linear_collision(KN, TAU_N["linear"], 0.5)
    tol = step_tolerance(1e-5, free.contact_time, free.restitution, 1.0)
    assert abs(clamped.restitution - free.restitution) > tol


# ---- head-on, linear law: closed forms ------------------------------------------------------
@pytest.mark.parametrize("dt", [1e-4, 5e-5])
@pytest.mark.parametrize("engine", ("reference",) + ENGINES)
def test_linear_head_on_restitution_and_contact_time(engine, dt, tmp_path):
    speed = 0.5
    require_executable(engine)
    scene = two_spheres("linear", speed, dt=dt)
    result = collide(engine, scene, tmp_path)
    free = cp.linear_collision(KN, TAU_N["linear"], 0.5)
    clamped = cp.clamped_linear_collision(KN, TAU_N["linear"], 0.5)
    deviations = {d["id"] for d in get_adapter(engine).deviations(scene)}
    # YADE clips the attractive end of the force (listed): its closed form is the clamped one
    expected = clamped if "clamped-normal-force" in deviations else free
    e = result.restitution(speed)
    tol = step_tolerance(dt, free.contact_time, free.restitution, 1.0)
    assert abs(e - expected.restitution) <= tol, (engine, e, expected.restitution, tol)
    assert abs(result.contact_time - expected.contact_time) <= 1.5 * dt


@pytest.mark.parametrize("engine", ["lammps", "liggghts", "reference"])
def test_clamp_option_matches_the_clamped_closed_form(engine, tmp_path):
    """clamp_attractive maps onto LAMMPS limit_damping / LIGGGHTS limitForce; YADE clamps
    always. With the clamp, e is the clamped closed form, not the free one."""
    speed = 0.5
    dt = 2.5e-5
    result = collide(engine, two_spheres("linear", speed, dt=dt, clamp=True), tmp_path)
    free = cp.linear_collision(KN, TAU_N["linear"], 0.5)
    clamped = cp.clamped_linear_collision(KN, TAU_N["linear"], 0.5)
    tol = step_tolerance(dt, free.contact_time, free.restitution, 1.0)
    e = result.restitution(speed)
    assert abs(e - clamped.restitution) <= tol, (e, clamped.restitution, tol)
    assert abs(e - free.restitution) > tol


def test_yade_without_clamp_deviation_when_scene_clamps():
    require_executable("yade")
    yade = get_adapter("yade")
    clamped = {d["id"] for d in yade.deviations(two_spheres("linear", 0.5, clamp=True))}
    free = {d["id"] for d in yade.deviations(two_spheres("linear", 0.5))}
    assert "clamped-normal-force" in free and "clamped-normal-force" not in clamped


# ---- head-on, Hertz: the reference engine and the ODE oracle --------------------------------
@pytest.mark.parametrize("engine", ENGINES)
def test_hertz_head_on_against_reference(engine, tmp_path):
    speed = mapping.HERTZ_MATCH_SPEED
    scene = two_spheres("hertz", speed)
    ref = collide("reference", scene, tmp_path)
    result = collide(engine, scene, tmp_path)
    oracle = cp.hertz_collision(KN, TAU_N["hertz"], 0.5, speed)
    tol = step_tolerance(DT, oracle.contact_time, oracle.restitution, 1.0)
    assert abs(result.restitution(speed) - ref.restitution(speed)) <= tol
    assert abs(result.restitution(speed) - oracle.restitution) <= tol
    assert abs(result.contact_time - oracle.contact_time) <= 1.5 * DT + 1e-12


def test_yade_hertz_restitution_is_speed_independent(tmp_path):
    """The listed deviation hertz-damping-exponent: YADE's e stays at its matched value
    when the impact is four times faster, while the paper's (reference engine) drops."""
    require_executable("yade")
    fast = 4.0 * mapping.HERTZ_MATCH_SPEED
    scene = two_spheres("hertz", fast)
    assert "hertz-damping-exponent" in {d["id"] for d in get_adapter("yade").deviations(scene)}
    yade = collide("yade", scene, tmp_path).restitution(fast)
    ref = collide("reference", scene, tmp_path).restitution(fast)
    matched = cp.hertz_collision(KN, TAU_N["hertz"], 0.5, mapping.HERTZ_MATCH_SPEED)
    oracle_fast = cp.hertz_collision(KN, TAU_N["hertz"], 0.5, fast)
    tol = step_tolerance(DT, oracle_fast.contact_time, oracle_fast.restitution, 1.0)
    assert abs(yade - matched.restitution) <= tol
    assert abs(ref - oracle_fast.restitution) <= tol
    assert abs(yade - ref) > 3 * tol


# ---- oblique frictional collisions ---------------------------------------------------------
# (normal speed, tangential speed): sticking at v_t/v_n = 0.4, sliding at 5
REGIMES = {"sticking": (0.5, 0.2), "sliding": (0.2, 1.0)}
SPIN = (0.2, 0.0, 0.3)


def lever_allowance(law: str, speed: float, surface_speed: float) -> float:
    """LAMMPS lever arm d/2 instead of (d - delta)/2 (deviation lever-arm-radius): relative
    error delta_max/d in the tangential impulse, bounded by the surface speed."""
    delta_max = laws.get(law).collision(KN, TAU_N[law], 0.5, speed).max_overlap
    return delta_max * surface_speed


def oblique_scene(law: str, regime: str, dimension: int = 3, inertia: str | None = None
                  ) -> Scene:
    vn, vt = REGIMES[regime]
    spin = SPIN if dimension == 3 else (0.0, 0.3, 0.0)
    return two_spheres(law, vn, vt, spin, dimension=dimension, inertia=inertia)


# YADE's Hertz sticking case differs by several per cent (incremental Mindlin shear): it is
# compared with the two-sphere model in test_yade_hertz_sticking_is_explained_by_mindlin
OBLIQUE_CASES = [(engine, law, regime) for engine in ENGINES for law in ("linear", "hertz")
                 for regime in REGIMES
                 if (engine, law, regime) != ("yade", "hertz", "sticking")]


@pytest.mark.parametrize("engine,law,regime", OBLIQUE_CASES)
def test_oblique_collision_against_reference(engine, law, regime, tmp_path):
    require_executable(engine)
    vn, vt = REGIMES[regime]
    scene = oblique_scene(law, regime)
    ids = {d["id"] for d in get_adapter(engine).deviations(scene)}
    ref = collide("reference", scene, tmp_path)
    result = collide(engine, scene, tmp_path)
    surface = math.hypot(vn, vt) + 0.5 * np.linalg.norm(SPIN)
    oracle = laws.get(law).collision(KN, TAU_N[law], 0.5, vn)
    t_c, e = oracle.contact_time, oracle.restitution
    tol = step_tolerance(DT, t_c, e, surface)
    if "lever-arm-radius" in ids:
        tol += lever_allowance(law, vn, surface)
    if "clamped-normal-force" in ids and law == laws.LINEAR.name:
        clamped = laws.LINEAR.collision(KN, TAU_N[law], 0.5, vn, clamp_attractive=True)
        tol += abs(clamped.restitution - e) * vn
    if "hertz-damping-exponent" in ids:  # matched at HERTZ_MATCH_SPEED only
        matched = laws.HERTZ.collision(KN, TAU_N[law], 0.5, mapping.HERTZ_MATCH_SPEED)
        tol += abs(matched.restitution - e) * vn
    diff = np.abs(result.surface_vector() - ref.surface_vector()).max()
    assert diff <= tol, (engine, law, regime, diff, tol)


@pytest.mark.parametrize("engine,inertia", [("lammps", "disk"), ("yade", "disk"),
                                            ("liggghts", "sphere"), ("lammps", "sphere")])
def test_oblique_collision_2d(engine, inertia, tmp_path):
    """2D: motion in the x-z plane (LAMMPS maps it onto its x-y plane, YADE blocks DOFs,
    LIGGGHTS runs a slab); tangential relative velocity along z, spin about y."""
    scene = oblique_scene("linear", "sticking", dimension=2, inertia=inertia)
    ref = collide("reference", scene, tmp_path)
    result = collide(engine, scene, tmp_path)
    vn, vt = REGIMES["sticking"]
    free = cp.linear_collision(KN, TAU_N["linear"], 0.5)
    surface = math.hypot(vn, vt) + 0.5 * 0.3
    tol = step_tolerance(DT, free.contact_time, free.restitution, surface)
    tol += lever_allowance("linear", vn, surface)
    if engine == "yade":
        clamped = cp.clamped_linear_collision(KN, TAU_N["linear"], 0.5)
        tol += abs(clamped.restitution - free.restitution) * vn
    assert np.abs(result.surface_vector() - ref.surface_vector()).max() <= tol
    assert np.allclose(result.velocities[:, 1], 0.0) and np.allclose(result.spins[:, [0, 2]], 0)


def test_liggghts_refuses_2d_disks():
    from bagnold.scene import SceneError

    require_executable("liggghts")
    with pytest.raises(SceneError, match="inertia"):
        get_adapter("liggghts").run_scene(oblique_scene("linear", "sticking", 2, "disk"),
                                          "/nonexistent/never-written")


# ---- an independent two-sphere model, with and without each deviation -----------------------
def contact_model(law: str, vn: float, vt: float, spin_z: float, *, lever: str = "contact",
                  shear: str = "total", damping: str = "paper", dt: float = 2e-6,
                  mindlin: mapping.MindlinDamping | None = None) -> np.ndarray:
    """Two unit spheres (m = 1, I = 1/10) in the x-y plane, fine explicit integration.

    law ``linear`` or ``hertz`` (f = sqrt(delta)); ``lever`` "contact" ((d - delta)/2, the
    paper) or "radius" (d/2, LAMMPS); ``shear`` "total" (F_t = -kt f u_t, Eqs 4, 6) or
    "incremental" (dF_t = -kt f v_t dt, YADE Mindlin); ``damping`` "paper" (Eq 5) or
    "mindlin" (eta delta^(1/4) v_n, clipped at zero). Returns the exit (v0x, v0y, v1x, v1y,
    w0/2, w1/2) like :meth:`Outcome.surface_vector`'s planar part.
    """
    kn, tau_n, mu = KN, TAU_N[law], laws.TABLE_I_MU
    kt = kn * laws.TABLE_I_KT_OVER_KN
    r = [np.array([0.0, 0.0]), np.array([1.0 + 1e-9, 0.0])]
    v = [np.array([vn / 2, vt / 2]), np.array([-vn / 2, -vt / 2])]
    w = [spin_z, 0.0]
    inertia = 0.1
    tangential = np.zeros(2)  # u_t ("total") or the elastic shear force ("incremental")
    eta = 0.0
    if damping == "mindlin":
        assert mindlin is not None
        eta = mindlin.damping_ratio * math.sqrt(kn * 0.5)

    def forces(r, v, w, tangential, advance):
        d = r[0] - r[1]
        dist = math.hypot(*d)
        overlap = 1.0 - dist
        if overlap <= 0:
            return np.zeros(2), 0.0, np.zeros(2), False
        n = d / dist
        f = laws.get(law).stiffness_factor(overlap)
        arm = 0.5 - 0.5 * overlap if lever == "contact" else 0.5
        v12 = v[0] - v[1]
        v_n = float(v12 @ n)
        ez_cross_n = np.array([-n[1], n[0]])
        v_t = v12 - v_n * n - arm * (w[0] + w[1]) * ez_cross_n
        if damping == "paper":
            f_n = kn * f * (overlap - tau_n * v_n)
        else:
            f_n = max(0.0, kn * f * overlap - eta * overlap**0.25 * v_n)
        t = tangential - (tangential @ n) * n  # keep it in the tangent plane
        if shear == "total":
            t = t + v_t * advance
            f_t = -kt * f * t
        else:
            t = t - kt * f * v_t * advance
            f_t = t.copy()
        limit = mu * abs(f_n)
        norm = math.hypot(*f_t)
        if norm > limit:
            f_t *= limit / norm
            t = f_t / (-kt * f) if shear == "total" else f_t.copy()
        torque = -arm * float(n[0] * f_t[1] - n[1] * f_t[0])
        return f_n * n + f_t, torque, t, True

    touched = False
    for _ in range(200000):
        # midpoint (RK2) step; the history advances once per step
        f0, tq0, _, on = forces(r, v, w, tangential, 0.0)
        r_mid = [r[0] + 0.5 * dt * v[0], r[1] + 0.5 * dt * v[1]]
        v_mid = [v[0] + 0.5 * dt * f0, v[1] - 0.5 * dt * f0]
        w_mid = [w[0] + 0.5 * dt * tq0 / inertia, w[1] + 0.5 * dt * tq0 / inertia]
        f1, tq1, tangential_new, on = forces(r_mid, v_mid, w_mid, tangential, dt)
        r = [r[0] + dt * v_mid[0], r[1] + dt * v_mid[1]]
        v = [v[0] + dt * f1, v[1] - dt * f1]
        w = [w[0] + dt * tq1 / inertia, w[1] + dt * tq1 / inertia]
        tangential = tangential_new if on else np.zeros(2)
        touched = touched or on
        if touched and not on:
            break
    return np.array([v[0][0], v[0][1], v[1][0], v[1][1], 0.5 * w[0], 0.5 * w[1]])


def planar(outcome: Outcome) -> np.ndarray:
    v, s = outcome.velocities, outcome.spins
    return np.array([v[0, 0], v[0, 1], v[1, 0], v[1, 1], 0.5 * s[0, 2], 0.5 * s[1, 2]])


def test_yade_hertz_sticking_is_explained_by_mindlin(tmp_path):
    """YADE's Hertz-Mindlin shear is incremental (deviation hertz-incremental-shear): in a
    sticking oblique collision its tangential exit differs from the paper's by several per
    cent. The model with the paper's law reproduces the reference engine; with Mindlin's
    incremental shear and damping it reproduces YADE, and the difference between the two
    models accounts for the difference between the engines."""
    require_executable("yade")
    vn, vt = REGIMES["sticking"]
    scene = two_spheres("hertz", vn, vt, (0.0, 0.0, 0.3))
    ids = {d["id"] for d in get_adapter("yade").deviations(scene)}
    assert {"hertz-incremental-shear", "hertz-damping-exponent"} <= ids
    ref = planar(collide("reference", scene, tmp_path))
    yade = planar(collide("yade", scene, tmp_path))
    damping = mapping.mindlin_damping(KN, TAU_N["hertz"], 0.5, 1.0)
    paper_model = contact_model("hertz", vn, vt, 0.3)
    mindlin_model = contact_model("hertz", vn, vt, 0.3, shear="incremental",
                                  damping="mindlin", mindlin=damping)
    engine_gap = np.abs(yade - ref).max()
    assert engine_gap > 0.01 * vn  # a real difference, not time-step noise
    tol = 0.1 * engine_gap
    assert np.abs(paper_model - ref).max() <= tol
    assert np.abs(mindlin_model - yade).max() <= tol
    assert np.abs((yade - ref) - (mindlin_model - paper_model)).max() <= tol


def test_lammps_lever_arm_is_explained(tmp_path):
    """LAMMPS's residual in the Hertz sticking collision does not shrink with dt; the model
    with the lever arm d/2 (deviation lever-arm-radius) reproduces it."""
    require_executable("lammps")
    vn, vt = REGIMES["sticking"]
    scene = two_spheres("hertz", vn, vt, (0.0, 0.0, 0.3))
    assert "lever-arm-radius" in {d["id"] for d in get_adapter("lammps").deviations(scene)}
    ref = planar(collide("reference", scene, tmp_path))
    lammps = planar(collide("lammps", scene, tmp_path))
    paper_model = contact_model("hertz", vn, vt, 0.3)
    radius_model = contact_model("hertz", vn, vt, 0.3, lever="radius")
    engine_gap = lammps - ref
    model_gap = radius_model - paper_model
    assert np.abs(engine_gap).max() > 1e-4
    assert np.abs(engine_gap - model_gap).max() <= 0.2 * np.abs(engine_gap).max()


# ---- contact forces read back ---------------------------------------------------------------
@pytest.mark.parametrize("engine", ENGINES)
def test_contact_force_and_branch_read_back(engine, tmp_path):
    """Mid-collision snapshot: the force on i by j and the branch r_i - r_j agree with the
    reference engine's (Eq 5-6 evaluated by each engine)."""
    vn, vt = REGIMES["sticking"]
    scene = two_spheres("linear", vn, vt, SPIN, sample_every=30)
    collide("reference", scene, tmp_path)
    collide(engine, scene, tmp_path)
    step = 60  # the contact starts at step 40 and lasts about 50 steps
    snaps = {name: next(s for s in read_snapshots(tmp_path / name) if s.step == step)
             for name in ("reference", engine)}
    ref, got = snaps["reference"], snaps[engine]
    assert got.contact_count == ref.contact_count == 1

    def oriented(s):  # force on particle 0, branch r_0 - r_1
        sign = 1.0 if s.ids[s.contact_i[0]] == 0 else -1.0
        return sign * s.contact_force[0], sign * s.contact_branch[0]

    f_ref, b_ref = oriented(ref)
    f_got, b_got = oriented(got)
    assert np.allclose(b_got, b_ref, atol=1e-6)
    # normal force ~ 150: damping evaluated with velocities half a step apart differs by
    # kn tau_n |dv_n| ~ 16.75 * a dt, a ~ 300
    assert np.abs(f_got - f_ref).max() <= 16.75 * 300 * DT + 1e-3 * np.linalg.norm(f_ref)


# ---- YADE's own law: the reference engine runs it too ----------------------------------------
def _exit_vectors(state: dict[str, np.ndarray], rows: list[int]) -> np.ndarray:
    """Velocities and spins x d/2 of ``rows``, as oracle.OracleResult.surface_vector."""
    v = np.column_stack([state["vx"], state["vy"], state["vz"]])[rows]
    w = np.column_stack([state["wx"], state["wy"], state["wz"]])[rows]
    return np.concatenate([v.ravel(), 0.5 * w.ravel()])


def _restitution(vector: np.ndarray, imp) -> float:
    """-v_n after / v_n before from an exit vector (body 2's v_x is 0 when fixed)."""
    v2x = 0.0 if imp.fixed_partner else vector[3]
    return float((v2x - vector[0]) / imp.normal_speed)


def test_yade_and_reference_run_hertz_mindlin_yade_alike(tmp_path):
    """The law ``hertz-mindlin-yade`` on one scene (the check's eight impacts: head on at
    v_n = 0.1, 0.5, 2 and on a fixed sphere; oblique sticking and sliding with spin, mobile
    and fixed partner), clamped as YADE always is: YADE's restitutions and exit velocities
    are the reference engine's within the check's tolerances (the time step's, and for the
    oblique ones the oracle's error and YADE's first-order shear increment,
    oracle.incremental_shear_tolerance), with no deviation of the damping or the shear
    listed."""
    from bagnold.check import cases, oracle

    require_executable("yade")
    law = laws.HERTZ_MINDLIN_YADE.name
    scene = cases.impact_scene(law, contact_changes={"clamp_attractive": True})
    ids = {d["id"] for d in get_adapter("yade").deviations(scene)}
    assert ids == {"leapfrog-half-step-velocities", "history-incremental-rotation",
                   oracle.FIRST_ORDER_SHEAR}
    state = {}
    for engine in ("reference", "yade"):
        get_adapter(engine).run_scene(scene, tmp_path / engine)
        state[engine] = cases.final_state(tmp_path / engine)
    c = scene.contact
    clamped = oracle.LawSwitches(clamp_normal=True)
    for k, imp in enumerate(cases.IMPACTS):
        ref, yade = (_exit_vectors(state[name], [2 * k, 2 * k + 1])
                     for name in ("reference", "yade"))
        m_eff = 1.0 if imp.fixed_partner else 0.5
        t_c = oracle.contact_duration(c, imp.normal_speed, m_eff)
        e = oracle.head_on_restitution(c, clamped, imp.normal_speed, m_eff)
        if imp.head_on:  # the check's head-on tolerance, on e
            e_ref, e_yade = (_restitution(v, imp) for v in (ref, yade))
            tol = oracle.step_tolerance(DT, t_c, e, 1.0)
            assert abs(e_ref - e) <= tol, (imp.label, e_ref, e)
            diff = abs(e_yade - e_ref)
        else:  # the check's oblique tolerance, on every exit velocity and spin x d/2
            spin = 0.5 * math.sqrt(sum(w * w for w in imp.spin))
            surface = math.hypot(imp.normal_speed, imp.tangential_speed) + spin
            result = oracle.impact(c, clamped, imp.normal_speed, imp.tangential_speed,
                                   imp.spin, imp.fixed_partner, cases.GAP)
            tol = (oracle.step_tolerance(DT, t_c, e, surface) + result.error
                   + oracle.incremental_shear_tolerance(c, DT, imp.normal_speed, m_eff,
                                                        imp.tangential_speed + spin,
                                                        result.sticking_time))
            diff = float(np.abs(yade - ref).max())
        assert diff <= tol, (imp.label, diff, tol)
