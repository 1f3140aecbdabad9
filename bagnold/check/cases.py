"""The check cases: each runs a small scene on the engine under test and compares it with an
independent truth.

Contract: a case is a function ``(engine, workdir) -> list[CaseResult]``. Every result has
``expected`` (what the engine's own documented law gives: the oracle with its deviations
switched on, a conservation law, a brute-force count), ``measured``, ``tolerance`` (derived
from dt, the integrator's order, rounding or counting statistics, with the derivation in
``tolerance_basis``), ``paper`` (what the paper's law gives, where it differs) and
``deviation_from_paper`` = |measured - paper| (shown, never a failure). ``passed`` means
|measured - expected| <= tolerance.

Scenes use Table I constants from the law registry (:mod:`bagnold.scene.laws`: kn = 2e5,
kt/kn = 2/7, mu = 0.5, tau_n = 8.375e-5 linear, 1.25e-4 Hertz, tau_t = 0; an engine's own law,
``hertz-mindlin-yade``, its registry defaults) and dt = 1e-4. For a law that is not the
paper's, ``paper`` is that law as registered, without the engine's deviations.

``bagnold check --input`` runs the same scenes with a user's constants and dt instead
(:class:`Setting`: ``contact_changes`` over the law's defaults, ``dt``, ``run_changes``);
the scenes keep their physical durations, so their step counts scale with 1/dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.check import oracle
from bagnold.rundir import read_series, read_snapshots, read_state_csv
from bagnold.scene import Scene, laws

DT = 1e-4
EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class Setting:
    """What a check scene takes from outside its own definition: ``[contact]`` keys over the
    law's Table I defaults, the time step, and ``[run]`` keys (``allow_large_dt``); the
    default is bagnold's own (Table I, dt = 1e-4)."""

    contact_changes: tuple[tuple[str, Any], ...] = ()
    dt: float = DT
    run_changes: tuple[tuple[str, Any], ...] = ()

    def contact(self, law: str, **more: Any) -> dict[str, Any]:
        return contact(law, **{**dict(self.contact_changes), **more})

    def run(self, steps: int, sample_every: int, series_every: int) -> dict[str, Any]:
        return {"dt": self.dt, "steps": steps, "sample_every": sample_every,
                "series_every": series_every, **dict(self.run_changes)}

    def steps(self, steps_at_dt: int) -> int:
        """``steps_at_dt`` steps of dt = 1e-4 as steps of this setting's dt (the same
        physical time, at least one step)."""
        return max(1, round(steps_at_dt * DT / self.dt))

    def tag(self) -> str:
        """A short name for run folders that depend on the setting ('' for the default)."""
        if self == DEFAULT_SETTING:
            return ""
        import hashlib

        text = repr((self.contact_changes, self.dt, self.run_changes)).encode()
        return "-" + hashlib.sha256(text).hexdigest()[:10]


DEFAULT_SETTING = Setting()


@dataclass
class CaseResult:
    name: str
    quantity: str
    expected: float
    measured: float
    tolerance: float
    tolerance_basis: str
    paper: float | None = None
    deviation: float | None = None  # |measured - paper| where the paper's value is a vector
    details: dict[str, Any] = field(default_factory=dict)
    error: str | None = None  # the case could not be evaluated (engine failure)
    # what ``expected`` is (the default: the oracle or invariant of the engine's own law;
    # the paper-conformance cases of ``--input`` compare with the paper's Table I)
    reference: str = "engine's documented law"
    note: str | None = None  # a plain-words reading of the result, shown with its message

    @property
    def difference(self) -> float:
        return abs(self.measured - self.expected)

    @property
    def deviation_from_paper(self) -> float | None:
        if self.deviation is not None:
            return self.deviation
        return None if self.paper is None else abs(self.measured - self.paper)

    @property
    def passed(self) -> bool:
        return self.error is None and math.isfinite(self.measured) and (
            self.difference <= self.tolerance)

    def message(self) -> str:
        if self.error is not None:
            return f"{self.name}: could not run: {self.error}"
        text = (f"{self.name}: {self.quantity} expected {self.expected:.8g} "
                f"({self.reference}), measured {self.measured:.8g}, |difference| "
                f"{self.difference:.3g} {'<=' if self.passed else '>'} tolerance "
                f"{self.tolerance:.3g} ({self.tolerance_basis})")
        return text + (f"; {self.note}" if self.note else "")

    def to_dict(self) -> dict[str, Any]:
        def finite(value: float | None) -> float | None:
            return value if value is None or math.isfinite(value) else None

        return {"name": self.name, "quantity": self.quantity, "expected": self.expected,
                "measured": finite(self.measured), "difference": finite(self.difference),
                "tolerance": self.tolerance, "tolerance_basis": self.tolerance_basis,
                "paper": self.paper, "deviation_from_paper": self.deviation_from_paper,
                "passed": self.passed, "error": self.error, "details": self.details,
                "reference": self.reference, "note": self.note}


def contact(law: str, **changes: Any) -> dict[str, Any]:
    """The ``[contact]`` table of a check scene: the law's Table I defaults (the registry)."""
    return {"law": law, **laws.get(law).defaults.as_dict(), **changes}


def deviation_ids(engine: Any, scene: Scene) -> set[str]:
    return {d["id"] for d in engine.deviations(scene)}


def run(engine: Any, scene: Scene, out: Path) -> Path:
    """Run ``scene`` into ``out``, the check's own scratch directory (``--keep DIR`` may
    hold the same case's run from an earlier check: it is replaced)."""
    engine.run_scene(scene, out, overwrite=True)
    return out


def final_state(out: Path) -> dict[str, np.ndarray]:
    state = read_state_csv(out / "final_state.csv")
    order = np.argsort(state["id"])
    return {k: v[order] for k, v in state.items()}


# ---- impacts: one scene, several independent pairs --------------------------------------------
@dataclass(frozen=True)
class Impact:
    label: str
    normal_speed: float
    tangential_speed: float = 0.0
    spin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fixed_partner: bool = False

    @property
    def head_on(self) -> bool:
        return self.tangential_speed == 0.0 and self.spin == (0.0, 0.0, 0.0)


SPIN = (0.2, 0.0, 0.3)
IMPACTS = (
    Impact("head-on v_n=0.1", 0.1), Impact("head-on v_n=0.5", 0.5),
    Impact("head-on v_n=2", 2.0),
    Impact("head-on on a fixed sphere v_n=0.5", 0.5, fixed_partner=True),
    Impact("oblique sticking, spin", 0.5, 0.2, SPIN),
    Impact("oblique sliding, spin", 0.2, 1.0, SPIN),
    Impact("oblique sticking on a fixed sphere, spin", 0.5, 0.2, SPIN, fixed_partner=True),
    Impact("oblique sliding on a fixed sphere, spin", 0.2, 1.0, SPIN, fixed_partner=True),
)
GAP = 0.002  # initial surface gap along x
LANE = 4.0  # pairs are LANE apart in y: they never meet


def impact_scene(law: str, impacts: tuple[Impact, ...] = IMPACTS, dt: float = DT,
                 contact_changes: dict[str, Any] | None = None,
                 run_changes: dict[str, Any] | None = None) -> Scene:
    """Pair k in lane y = 2 + 4k: body 1 at x = 2 moving +x, body 2 at x = 3 + GAP (moving -x,
    or fixed); tangential velocity along y, body 1's spin; no gravity."""
    c = contact(law, **(contact_changes or {}))
    law_contact = Scene.from_dict({"name": "c", "dimension": 3, "box": {"lx": 6, "ly": 6},
                                   "contact": c, "particles": [{"x": 0, "y": 0, "z": 0}]}).contact
    particles = []
    duration = 0.0
    for k, imp in enumerate(impacts):
        y = 2.0 + LANE * k
        m_eff = 1.0 if imp.fixed_partner else 0.5
        t_c = oracle.contact_duration(law_contact, imp.normal_speed, m_eff)
        duration = max(duration, GAP / imp.normal_speed + 1.6 * t_c)
        if imp.fixed_partner:
            v1 = (imp.normal_speed, imp.tangential_speed)
            particles += [
                {"x": 2.0, "y": y, "z": 3.0, "vx": v1[0], "vy": v1[1],
                 **dict(zip(("wx", "wy", "wz"), imp.spin))},
                {"x": 3.0 + GAP, "y": y, "z": 3.0, "fixed": True}]
        else:
            v1 = (imp.normal_speed / 2, imp.tangential_speed / 2)
            particles += [
                {"x": 2.0, "y": y, "z": 3.0, "vx": v1[0], "vy": v1[1],
                 **dict(zip(("wx", "wy", "wz"), imp.spin))},
                {"x": 3.0 + GAP, "y": y, "z": 3.0, "vx": -v1[0], "vy": -v1[1]}]
    steps = int(math.ceil(duration / dt))
    return Scene.from_dict({
        "name": f"check-impacts-{law}", "dimension": 3,
        "box": {"lx": 6.0, "ly": LANE * len(impacts)}, "gravity": {"g": 0.0},
        "contact": c, "particles": particles,
        "run": {"dt": dt, "steps": steps, "sample_every": steps, "series_every": steps,
                **(run_changes or {})}})


def impact_case_names(law: str, impacts: tuple[Impact, ...] = IMPACTS) -> list[str]:
    """The names :func:`impact_cases` gives its results, known before anything runs."""
    return [f"{law} {imp.label}" for imp in impacts]


def impact_cases(engine: Any, workdir: Path, law: str, impacts: tuple[Impact, ...] = IMPACTS,
                 setting: Setting = DEFAULT_SETTING) -> list[CaseResult]:
    scene = impact_scene(law, impacts, setting.dt, dict(setting.contact_changes),
                         dict(setting.run_changes))
    c = scene.contact
    ids = deviation_ids(engine, scene)
    switches = oracle.switches_for(ids, c)
    integrator = sorted(ids & oracle.INTEGRATOR_DEVIATIONS) or ["velocity Verlet"]
    out = run(engine, scene, workdir / f"impacts-{law}")
    state = final_state(out)
    vel = np.column_stack([state["vx"], state["vy"], state["vz"]])
    spin = np.column_stack([state["wx"], state["wy"], state["wz"]])
    results = []
    for k, imp in enumerate(impacts):
        i, j = 2 * k, 2 * k + 1
        m_eff = 1.0 if imp.fixed_partner else 0.5
        dt = scene.run.dt
        t_c = oracle.contact_duration(c, imp.normal_speed, m_eff)
        e_paper = oracle.head_on_restitution(c, oracle.PAPER, imp.normal_speed, m_eff)
        name = impact_case_names(law, (imp,))[0]
        switch_text = ", ".join(switches.active()) or "none"
        details = {"switches": switches.active(), "integrator_deviations": integrator,
                   "contact_time": t_c}
        if imp.head_on:
            e_law = oracle.head_on_restitution(c, switches, imp.normal_speed, m_eff)
            v2x = 0.0 if imp.fixed_partner else vel[j, 0]
            measured = float((v2x - vel[i, 0]) / imp.normal_speed)
            tol = oracle.step_tolerance(dt, t_c, e_paper, 1.0) + 64 * EPS
            results.append(CaseResult(
                name, "restitution e", e_law, measured, tol,
                f"2 (dt/t_c) max(1-e, pi dt/t_c): contact start/end to one step and damping "
                f"with half-step velocities ({', '.join(integrator)}); law switches: "
                f"{switch_text}", paper=e_paper, details=details))
            continue
        law_result = oracle.impact(c, switches, imp.normal_speed, imp.tangential_speed,
                                   imp.spin, imp.fixed_partner, GAP)
        paper_result = oracle.impact(c, oracle.PAPER, imp.normal_speed, imp.tangential_speed,
                                     imp.spin, imp.fixed_partner, GAP)
        measured_vec = np.concatenate([vel[[i, j]].ravel(), 0.5 * spin[[i, j]].ravel()])
        law_vec, paper_vec = law_result.surface_vector(), paper_result.surface_vector()
        surface = math.hypot(imp.normal_speed, imp.tangential_speed) + 0.5 * math.sqrt(
            sum(w * w for w in imp.spin))
        tol = (oracle.step_tolerance(dt, t_c, e_paper, surface) + law_result.error
               + 64 * EPS * surface)
        basis = (f"2 (dt/t_c) |v| max(1-e, pi dt/t_c) + oracle step-halving error "
                 f"{law_result.error:.1e}")
        if switches.incremental_shear or oracle.FIRST_ORDER_SHEAR in ids:
            v_t = imp.tangential_speed + 0.5 * math.sqrt(sum(w * w for w in imp.spin))
            extra = oracle.incremental_shear_tolerance(c, dt, imp.normal_speed, m_eff, v_t,
                                                       law_result.sticking_time)
            tol += extra
            basis += f" + first-order incremental-shear term {extra:.1e}"
        diff = float(np.abs(measured_vec - law_vec).max())
        dev = float(np.abs(measured_vec - paper_vec).max())
        details.update(expected_vector=law_vec.tolist(), measured_vector=measured_vec.tolist(),
                       paper_vector=paper_vec.tolist(), oracle_error=law_result.error,
                       sticking_time=law_result.sticking_time)
        results.append(CaseResult(
            name, "max |exit velocity or spin x d/2 - oracle|", 0.0, diff, tol,
            f"{basis}; law switches: {switch_text}", deviation=dev, details=details))
    return results


# ---- clouds: momentum, energy, missed contacts, determinism -----------------------------------
CLOUD_SIDE = 4  # particles per lattice side
CLOUD_SPACING = 1.05
CLOUD_STEPS = 2000
CLOUD_SAMPLE = 200


def cloud_scene(name: str, law: str, undamped: bool, seed: int = 11,
                setting: Setting = DEFAULT_SETTING) -> Scene:
    """A free cloud (no gravity, frictionless) of CLOUD_SIDE^3 spheres on a lattice of
    spacing 1.05 with random velocities (unit variance per component, zero total momentum
    removed on purpose: the check is that it stays what it was), periodic in x and y."""
    rng = np.random.default_rng(seed)
    side = CLOUD_SIDE
    box = side * CLOUD_SPACING
    particles = []
    for a in range(side):
        for b in range(side):
            for k in range(side):
                v = rng.normal(0.0, 1.0, 3)
                particles.append({"x": (a + 0.5) * CLOUD_SPACING, "y": (b + 0.5) * CLOUD_SPACING,
                                  "z": 3.0 + k * CLOUD_SPACING, "vx": float(v[0]),
                                  "vy": float(v[1]), "vz": float(v[2])})
    changes: dict[str, Any] = {"mu": 0.0}
    if undamped:
        changes["tau_n"] = 0.0
    steps = setting.steps(CLOUD_STEPS)
    sample = max(1, steps // (CLOUD_STEPS // CLOUD_SAMPLE))
    return Scene.from_dict({
        "name": name, "dimension": 3, "box": {"lx": box, "ly": box}, "gravity": {"g": 0.0},
        "contact": setting.contact(law, **changes), "particles": particles,
        "run": setting.run(steps, sample, max(1, steps // (CLOUD_STEPS // 10)))})


def momentum_case(engine: Any, out: Path, scene: Scene) -> CaseResult:
    p0 = np.array([[p.vx, p.vy, p.vz] for p in scene.particles]).sum(axis=0)
    state = final_state(out)
    p1 = np.column_stack([state["vx"], state["vy"], state["vz"]]).sum(axis=0)
    speeds = np.abs(np.column_stack([state["vx"], state["vy"], state["vz"]])).max()
    n = len(scene.particles)
    steps = scene.run.steps
    tol = 4.0 * EPS * n * steps * max(float(speeds), 1.0)
    return CaseResult(
        MOMENTUM_CASE, "|P(end) - P(0)| (units m sqrt(gd))",
        0.0, float(np.abs(p1 - p0).max()), tol,
        f"rounding: 4 eps per particle and step, N = {n}, {steps} steps (pair forces are "
        "equal and opposite, Eqs 5-6 and Newton's third law)",
        details={"P0": p0.tolist(), "P_end": p1.tolist()})


def cloud_energy(scene: Scene, state: dict[str, np.ndarray]) -> float:
    """Kinetic plus elastic energy (Eq 5, f = 1, tau_n = 0: kn delta^2/2 per contact)."""
    from scipy.spatial import cKDTree

    v = np.column_stack([state["vx"], state["vy"], state["vz"]])
    kinetic = 0.5 * float(np.sum(v * v))
    pos = np.column_stack([state["x"], state["y"], state["z"]])
    lx, ly = scene.box.lx, scene.box.ly
    pos[:, 0] %= lx
    pos[:, 1] %= ly
    zspan = pos[:, 2].max() - pos[:, 2].min() + 10.0
    pos[:, 2] -= pos[:, 2].min() - 1.0
    tree = cKDTree(pos, boxsize=[lx, ly, zspan + 10.0])
    pairs = tree.query_pairs(1.0, output_type="ndarray")
    elastic = 0.0
    if pairs.size:
        d = pos[pairs[:, 0]] - pos[pairs[:, 1]]
        d[:, 0] -= lx * np.round(d[:, 0] / lx)
        d[:, 1] -= ly * np.round(d[:, 1] / ly)
        overlap = 1.0 - np.linalg.norm(d, axis=1)
        elastic = 0.5 * scene.contact.kn * float(np.sum(overlap[overlap > 0] ** 2))
    return kinetic + elastic



def energy_case(engine: Any, out: Path, scene: Scene) -> CaseResult:
    """Energy of an undamped, frictionless elastic cloud: velocity Verlet conserves it up to
    the error of each binary collision, which is second order in dt
    (:func:`oracle.verlet_collision_energy_error`, the largest over the phase of the onset
    within a step); the bound is that per-collision fraction times the number of collisions
    (contact-steps counted in series.csv over the contact time) times the largest collision
    energy (two of the fastest particles of the initial and final states, head-on)."""
    c = scene.contact
    m_eff = 0.5
    t_c = math.pi / math.sqrt(c.kn / m_eff)  # undamped linear contact
    per_collision = oracle.verlet_collision_energy_error(c.kn, m_eff, scene.run.dt)
    state0 = {k: np.array([getattr(p, k) for p in scene.particles])
              for k in ("x", "y", "z", "vx", "vy", "vz")}
    state1 = final_state(out)
    e0, e1 = cloud_energy(scene, state0), cloud_energy(scene, state1)
    series = read_series(out)
    every = scene.run.series_interval
    collisions = float(np.sum(series["contacts"][1:]) * every * scene.run.dt / t_c)
    speeds = [np.sqrt(s["vx"] ** 2 + s["vy"] ** 2 + s["vz"] ** 2).max() for s in (state0, state1)]
    largest = 0.5 * m_eff * (2.0 * max(speeds)) ** 2
    tol = per_collision * max(collisions, 1.0) * largest + 64 * EPS * e0
    return CaseResult(
        ENERGY_CASE, "|E(end) - E(0)| (units mgd)", 0.0,
        abs(e1 - e0), tol,
        f"velocity Verlet, second order: {per_collision:.2e} of the collision energy per "
        f"collision at dt = {scene.run.dt:g} x {collisions:.0f} collisions x largest "
        f"collision energy {largest:.3g}",
        details={"E0": e0, "E_end": e1, "relative_change": (e1 - e0) / e0,
                 "collisions": collisions})


def missed_contact_case(name: str, snapshots: list[Any], lx: float, ly: float) -> CaseResult:
    """Every overlapping pair found by brute force over all pairs (minimum image in x and y)
    must be in the engine's contact output, and every contact it outputs must overlap; pairs
    within rounding (64 eps) of touching are not counted either way."""
    missed = spurious = total = 0
    examples: list[str] = []
    for snap in snapshots:
        pos, d, fixed = snap.positions, snap.diameters, snap.fixed
        delta = pos[:, None, :] - pos[None, :, :]
        delta[..., 0] -= lx * np.round(delta[..., 0] / lx)
        delta[..., 1] -= ly * np.round(delta[..., 1] / ly)
        overlap = 0.5 * (d[:, None] + d[None, :]) - np.linalg.norm(delta, axis=2)
        iu, ju = np.triu_indices(len(d), 1)
        ov = overlap[iu, ju]
        keep = ~(fixed[iu] & fixed[ju])
        rounding = 64 * EPS * max(1.0, float(np.abs(pos).max()))
        brute = {(int(a), int(b)) for a, b, o, k in zip(iu, ju, ov, keep) if k and o > rounding}
        near = {(int(a), int(b)) for a, b, o, k in zip(iu, ju, ov, keep)
                if k and abs(o) <= rounding}
        engine_pairs = {tuple(sorted((int(a), int(b))))
                        for a, b in zip(snap.contact_i, snap.contact_j)}
        total += len(brute)
        lost = brute - engine_pairs
        extra = engine_pairs - brute - near
        missed += len(lost)
        spurious += len(extra)
        for a, b in sorted(lost)[:2]:
            examples.append(f"step {snap.step}: ids {int(snap.ids[a])}-{int(snap.ids[b])} "
                            f"overlap {overlap[a, b]:.3g} not in the contact output")
    return CaseResult(
        name, "missed + spurious contacts", 0.0, float(missed + spurious), 0.0,
        "exact: a contact exists iff the overlap (Eq 1) is positive",
        details={"snapshots": len(snapshots), "brute_force_contacts": total,
                 "missed": missed, "spurious": spurious, "examples": examples[:5]})


def determinism_case(name: str, first: Path, second: Path) -> CaseResult:
    from bagnold.audit.rerun import first_bitwise_difference

    difference = first_bitwise_difference(first, second)
    return CaseResult(
        name, "runs differing (0 = bitwise identical)", 0.0, 0.0 if difference is None else 1.0,
        0.0, "exact: the same input on one thread/rank must give the same bits",
        details={"first_difference": difference})


MOMENTUM_CASE = "momentum of a free frictionless cloud"
ENERGY_CASE = "energy of an undamped elastic cloud"
CLOUD_MISSED_CASE = "no missed contacts (free cloud)"
DETERMINISM_CASE = "determinism of a rerun (free cloud)"
CLOUD_CASE_NAMES = (MOMENTUM_CASE, ENERGY_CASE, CLOUD_MISSED_CASE, DETERMINISM_CASE)


def cloud_cases(engine: Any, workdir: Path, law: str = laws.LINEAR.name,
                setting: Setting = DEFAULT_SETTING) -> list[CaseResult]:
    damped = cloud_scene(f"check-cloud-{law}", law, undamped=False, setting=setting)
    a = run(engine, damped, workdir / "cloud-a")
    b = run(engine, damped, workdir / "cloud-b")
    # undamped elastic energy is kn delta^2/2: the linear law (f = 1), at the setting's kn
    # and dt (an integrator check of the engine at that time step)
    elastic = cloud_scene(f"check-elastic-cloud-{law}", laws.LINEAR.name, undamped=True,
                          setting=setting)
    e = run(engine, elastic, workdir / "cloud-elastic")
    return [
        momentum_case(engine, a, damped),
        energy_case(engine, e, elastic),
        missed_contact_case(CLOUD_MISSED_CASE, read_snapshots(a), damped.box.lx, damped.box.ly),
        determinism_case(DETERMINISM_CASE, a, b),
    ]


# ---- dense piles (full suite) ------------------------------------------------------------------
PILE_BOX = {"lx": 5.3, "ly": 4.7}  # not commensurate with a lattice


STATIC_TILT = 10.0  # below the angle of repose: the pile stays put
FLOWING_TILT = 32.0  # above the angle of stability of a thin pile: it flows


def settled_pile(workdir: Path, law: str, setting: Setting = DEFAULT_SETTING) -> Path:
    """A pile of 150 spheres poured on a rough base and settled at tilt 0, then tilted to
    STATIC_TILT and settled again, by the reference engine (the same initial state for every
    engine); returns its final_state.csv."""
    from bagnold.reference_engine import run_scene

    tag = setting.tag()
    settle = workdir / f"pile-settle-{law}{tag}"
    tilted = workdir / f"pile-tilted-{law}{tag}"
    if not (tilted / "final_state.csv").exists():
        settle_steps = setting.steps(60000)
        run_scene(Scene.from_dict({
            "name": "check-pile-settle", "dimension": 3, "seed": 5, "box": PILE_BOX,
            "contact": setting.contact(law), "gravity": {"tilt_deg": 0.0},
            "bottom": {"kind": "rough-rcp", "thickness": 1.5},
            "fill": {"count": 150, "packing_fraction": 0.35},
            "run": setting.run(settle_steps, settle_steps, settle_steps)}), settle,
            overwrite=True)
        # a shorter rest after the tilt leaves a slow creep that breaks Eq 11 by ~10 %
        tilt_steps = setting.steps(150000)
        run_scene(pile_scene("check-pile-tilt", law, settle / "final_state.csv", STATIC_TILT,
                             tilt_steps, tilt_steps, setting), tilted, overwrite=True)
    return tilted / "final_state.csv"


def pile_scene(name: str, law: str, state_file: Path, tilt: float, steps: int,
               sample_every: int, setting: Setting = DEFAULT_SETTING) -> Scene:
    return Scene.from_dict({
        "name": name, "dimension": 3, "box": PILE_BOX, "contact": setting.contact(law),
        "gravity": {"tilt_deg": tilt}, "init": {"state_file": str(state_file)},
        "run": setting.run(steps, sample_every, sample_every)})


def coulomb_case(snapshots: list[Any], mu: float, dt: float, unprojected_history: bool
                 ) -> CaseResult:
    """|F_t| <= mu |F_n| on every contact of every snapshot (Eq 6's truncation); F_n and F_t
    split along the branch vector; rounding allowance 64 eps |F|.

    An engine whose stored shear force is rotated by first-order increments and never
    re-projected (YADE, deviation ``history-incremental-rotation``) leaks (Omega dt)^2 |F_t|
    of it into the normal direction per step, Omega the turning rate of the normal
    (|v_ij perpendicular to n| / |r_ij|); over the pi / (Omega dt) steps in which a normal can
    turn by pi that is at most pi Omega dt |F_t|, which the split along the branch vector
    counts as normal force: allowance mu pi Omega dt |F_t|."""
    worst, count, at_cap = 0.0, 0, 0
    for snap in snapshots:
        if snap.contact_count == 0:
            continue
        b = snap.contact_branch
        dist = np.linalg.norm(b, axis=1)
        n = b / dist[:, None]
        f = snap.contact_force
        fn = np.sum(f * n, axis=1)
        ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
        slack = 64 * EPS * np.linalg.norm(f, axis=1)
        if unprojected_history:
            dv = snap.velocities[snap.contact_i] - snap.velocities[snap.contact_j]
            perpendicular = dv - np.sum(dv * n, axis=1)[:, None] * n
            turning = np.linalg.norm(perpendicular, axis=1) / dist
            slack = slack + mu * math.pi * turning * dt * ft
        excess = ft - mu * np.abs(fn) - slack
        worst = max(worst, float(excess.max()))
        count += len(fn)
        at_cap += int(np.sum(ft >= mu * np.abs(fn) * (1 - 1e-9)))
    basis = "exact up to 64 eps |F| (Eq 6: u_t truncated so that |F_t| <= mu |F_n|)"
    if unprojected_history:
        basis += " + mu pi Omega dt |F_t| (unprojected shear history, see the case)"
    return CaseResult(
        COULOMB_CASE,
        "max(|F_t| - mu |F_n|) over contacts, beyond the allowance", 0.0, max(worst, 0.0), 0.0,
        basis, details={"contacts": count, "sliding_contacts": at_cap})


def balance_cases(snapshots: list[Any]) -> list[CaseResult]:
    """Eqs 10 and 11 slice by slice in a static pile (:func:`bagnold.analysis.check_eq10`,
    :func:`check_eq11`): the number of slices outside the 95 % interval must be consistent
    with chance (binomial), so the tolerance is the analysis's own counting statistics."""
    from scipy import stats

    from bagnold.analysis import check_eq10, check_eq11, compute_profiles

    profiles = compute_profiles(snapshots, bin_width=1.0)
    out = []
    for check in (check_eq10(profiles), check_eq11(profiles)):
        n, rate = check.n_slices, 1.0 - check.confidence
        allowed = max((k for k in range(n + 1) if stats.binom.sf(k - 1, n, rate) >= rate),
                      default=0)
        out.append(CaseResult(
            BALANCE_CASE.format(equation=check.equation),
            "slices outside the 95 % interval", check.expected_outside,
            float(check.n_outside), allowed - check.expected_outside,
            f"binomial counting: at most {allowed} of {n} slices outside keeps "
            f"P(>= that many | 5 % per slice) >= 5 %",
            details={"holds": check.holds, "n_slices": n, "reason": check.reason,
                     "max_relative_residual": check.max_relative_residual}))
    return out


COULOMB_CASE = "Coulomb bound on every contact (dense flowing pile)"
PILE_MISSED_CASE = "no missed contacts (dense flowing pile)"
BALANCE_CASE = "{equation} in a settled static pile"
PILE_CASE_NAMES = (COULOMB_CASE, PILE_MISSED_CASE, BALANCE_CASE.format(equation="Eq 10"),
                   BALANCE_CASE.format(equation="Eq 11"))


def pile_cases(engine: Any, workdir: Path, law: str = laws.HERTZ.name,
               setting: Setting = DEFAULT_SETTING) -> list[CaseResult]:
    state = settled_pile(workdir, law, setting)
    # The state file carries no tangential history (no engine can be handed one), so the
    # restarted pile first re-loads its friction springs and creeps: the first 12000 steps are
    # rest, only what follows is averaged. Sampled every 137 steps: not commensurate with
    # the contact vibrations (period ~100 steps), whose instantaneous force imbalance would
    # otherwise alias into the time average.
    static = pile_scene("check-pile-static", law, state, STATIC_TILT, setting.steps(30000),
                        setting.steps(137), setting)
    flowing = pile_scene("check-pile-flowing", law, state, FLOWING_TILT, setting.steps(6000),
                         setting.steps(200), setting)
    s = run(engine, static, workdir / f"pile-static-{law}")
    f = run(engine, flowing, workdir / f"pile-flowing-{law}")
    flow_snaps = read_snapshots(f)
    return [
        coulomb_case(flow_snaps, flowing.contact.mu, flowing.run.dt,
                     "history-incremental-rotation" in deviation_ids(engine, flowing)),
        missed_contact_case(PILE_MISSED_CASE, flow_snaps, flowing.box.lx, flowing.box.ly),
        *balance_cases(read_snapshots(s, first_step=setting.steps(12000))),
    ]
