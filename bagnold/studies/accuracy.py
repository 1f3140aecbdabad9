"""The accuracy study: how dt, the integrator and k_n (at fixed restitution) change what a
production run measures, and what each setting costs -- for the paper's two systems (2D
linear, 3D Hertz), on the reference engine and on LAMMPS where it can express the setting.

Contract. Settings are (integrator, dt, k_n) per system: a dt sweep at Table I's k_n for
velocity Verlet and Gear (from well below 1e-4 to near the stability limit; ``allow_large_dt``
where dt is above the engine's margin, :mod:`bagnold.scene.stability`), and a k_n sweep with
velocity Verlet at fixed restitution (tau_n solved from the law registry's restitution so e
stays the paper's) with dt scaled with the contact time, dt = 1e-4 t_c(k_n)/t_c(2e5): the
number of steps per collision stays the paper's, so the k_n sweep shows the effect of the
stiffness itself (softer contacts, deeper overlaps) and the cost it saves, not a time-step
error on top. Every setting is measured against independent truths:

* head-on restitution at several impact speeds against the closed form (linear) and the ODE
  oracle (Hertz) (:meth:`bagnold.scene.laws.ForceLaw.collision`), averaged over ``phases``
  contact onsets spread evenly over one step (collisions in a flow start at any phase of a
  step; the mean is the systematic error a flow feels, the largest is also reported);
* a dense flowing chute run for a fixed physical time from ONE initial state (made once by a
  settling job on the reference engine, handed to every job through the runner's
  dependency): bulk phi, mean v_x, the stress ratio -sigma_xz/sigma_zz (Eq 11) and the
  dissipated power from the energy budget (work of gravity - change of kinetic energy; the
  reference engine does not report dissipation, so it is this inferred dissipation that is
  compared, the contacts' elastic energy neglected) -- against the finest run (smallest dt,
  velocity Verlet, Table I k_n) of the same engine. The chaotic spread is measured by
  replicas of the paper's setting from the same state with velocities perturbed by
  ``1e-6`` relative: an error below the spread of two realisations is reported
  ``within_spread`` ("below the chaotic spread"), not as a trend. A systematic shift is
  looked for where it can be resolved: in a first-order trend pooled over the whole dt sweep,
  its error from the replicas' scatter (:func:`dt_trends`).

Precision. The reference engine's ``[run] precision = "mixed"`` (the pair loop in a float batch
kernel; only laws with ``mixed_kernel``) is a swept factor too: the ``precision`` sweep runs
velocity Verlet at Table I's k_n in mixed precision at the dts of the velocity-Verlet dt sweep
(``SystemPreset.precision_dts`` narrows them; the paper's dt is always among them), and
:func:`mixed_against_double` compares each with the double run AT THE SAME dt: restitution
against the oracle for both (and their difference), and phi, mean v_x and the stress ratio
mixed - double against the chaotic spread (:func:`precision_verdict`). Other engines compute in
double only: their mixed settings are ``unsupported`` rows with the reason. Mixed settings are
left out of the budget recommendation (it ranks the double settings, as before); their job
names carry ``-mixed``, so the double jobs keep their names and resume keys.

Cost: wall seconds and particle-steps/s of each run (its summary.json); a setting's cost is
its chute run's steps times the median wall time per step of its engine and integrator. Each
budget quantity passes (inside the limit, the spread too), fails (beyond the limit and the
spread) or is unresolved (chaos hides it). Outputs in
``OUT/accuracy-PRESET/``: ``results.csv`` (one row per setting x quantity), ``recommendation.json``
(per system and engine: the cheapest setting inside :data:`BUDGET`, by single runs and by
the pooled trend, and how much cheaper than the paper's dt = 1e-4 it is; the trends; LAMMPS
against the reference engine at the paper's setting; mixed against double per system),
``study.json``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize
from scipy import stats as scipy_stats

from bagnold.analysis.statistics import (
    DEFAULTS,
    Ensemble,
    Equivalence,
    VerdictPolicy,
    equivalence_test,
)
from bagnold.records import StudyRecord, write_study_record
from bagnold.scene import Scene, integrators, laws, paper
from bagnold.scene.model import DEFAULT_PRECISION, PRECISIONS
from bagnold.studies.runner import UNSUPPORTED, Job, JobResult, RunPolicy, run_jobs

STUDY = "accuracy"
PAPER_DT = paper.PAPER_DT
VERLET, GEAR = integrators.VELOCITY_VERLET.name, integrators.GEAR3.name
# Nominal global order of each integrator for smooth forces (core/integrators.hpp):
# velocity Verlet 2; the four-value Gear predictor-corrector ("third order") 3.
NOMINAL_ORDER = {VERLET: 2, GEAR: 3}
REPLICA_PERTURBATION = 1e-6   # relative velocity perturbation of a replica
SPREAD_CONFIDENCE = 0.99      # the project's agreement level (analysis.statistics)
# The error budget a production run is held to. Restitution: the phase-mean relative error
# at every impact speed; chute quantities: |value - finest run|.
BUDGET: dict[str, dict[str, Any]] = {
    "restitution": {"limit": 0.01, "relative": True, "text": "restitution within 1 %"},
    "phi": {"limit": 0.002, "relative": False, "text": "bulk phi within 0.002"},
}
CHUTE_QUANTITIES = ("phi", "mean_vx", "stress_ratio", "dissipation_rate")
MIXED = "mixed"
PRECISION_SWEEP = "precision"
# What mixed is held to against double at the same dt (the dissipation is inferred from the
# energy budget and not part of the comparison the issue asks for).
PRECISION_QUANTITIES = ("phi", "mean_vx", "stress_ratio")
PRECISION_NAMES = {"phi": "phi", "mean_vx": "v_x", "stress_ratio": "the stress ratio"}
WITHIN, BEYOND, UNRESOLVED = "within the chaotic spread", "beyond the spread", "unresolved"


@dataclass(frozen=True)
class SystemPreset:
    """One system of a preset: the chute, the sweeps and the run lengths."""

    dimension: int
    law: str
    lx: float
    ly: float
    count: int
    tilt_deg: float
    settle_steps: int            # at dt = 1e-4: pour and start the flow
    duration: float              # physical time of each chute run, sqrt(d/g)
    sample_interval: float       # snapshots, physical time
    dts: tuple[float, ...]       # the dt sweep (both integrators, Table I k_n)
    kns: tuple[float, ...]       # the k_n sweep (velocity Verlet, fixed e, dt ~ t_c)
    replicas: int
    speeds: tuple[float, ...] = (0.1, 0.5, 2.0)   # head-on impact speeds, sqrt(g d)
    phases: int = 32
    engines: tuple[str, ...] = ("reference", "lammps")
    series_interval: float = 0.01
    # dts of the mixed-precision sweep (velocity Verlet, Table I k_n); None: every dt of the
    # dt sweep. Each needs its double twin in ``dts``.
    precision_dts: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.precision_dts is None:
            return
        missing = [dt for dt in self.precision_dts
                   if not any(math.isclose(dt, d, rel_tol=1e-9) for d in self.dts)]
        if missing or not any(math.isclose(dt, PAPER_DT) for dt in self.precision_dts):
            raise ValueError(f"precision_dts = {self.precision_dts!r}: must be a subset of the "
                             f"dt sweep {self.dts!r} (the double twins) that holds the "
                             f"paper's dt {PAPER_DT:g}")


_DTS = (2.5e-5, 5e-5, 1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3)
_KNS = (2e4, 2e5, 6.32e5, 2e6)
PRESETS: dict[str, dict[str, SystemPreset]] = {
    "smoke": {
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 20.0, 0.0, 150, 20.0, 20000, 0.5, 0.1,
                                  (5e-5, 1e-4, 4e-4), (2e4, 2e5), 1, speeds=(0.5,), phases=4,
                                  engines=("reference",), precision_dts=(1e-4, 4e-4)),
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 6.2, 5.3, 150, 23.0, 20000, 0.5, 0.1,
                                 (5e-5, 1e-4, 4e-4), (2e4, 2e5), 1, speeds=(0.5,), phases=4,
                                 engines=("reference",), precision_dts=(1e-4, 4e-4)),
    },
    # Measured on the 2-core machine (README): 10 time units per chute run of ~300 grains.
    "quick": {
        # mixed precision at the paper's dt, the deep tilt preset's and near the limit
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 20.0, 0.0, 300, 20.0, 200000, 10.0,
                                  0.5, _DTS, _KNS, 5, precision_dts=(1e-4, 4e-4, 1.6e-3)),
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 6.2, 5.3, 300, 23.0, 200000, 10.0, 0.5,
                                 _DTS + (3.2e-3,), _KNS, 5, precision_dts=(1e-4, 4e-4, 1.6e-3)),
    },
    "paper": {
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 100.0, 0.0, 10000, 20.0, 2_000_000,
                                  100.0, 1.0, (1.25e-5,) + _DTS, _KNS, 5),
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 18.6, 9.3, 8000, 23.0, 2_000_000, 100.0,
                                 1.0, (1.25e-5,) + _DTS + (3.2e-3,), _KNS, 5),
    },
}


@dataclass(frozen=True)
class Setting:
    """One production setting of a system."""

    integrator: str
    dt: float
    kn: float
    tau_n: float
    sweep: str   # "dt", "kn" or "precision"
    precision: str = DEFAULT_PRECISION

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision = {self.precision!r}: must be one of {PRECISIONS}")

    @property
    def label(self) -> str:
        # double settings keep the label they had before precision was swept: job names,
        # run directories and so resume keys stay what they were
        base = f"{self.integrator}-dt{self.dt:.4g}-kn{self.kn:.3g}"
        return base if self.precision == DEFAULT_PRECISION else f"{base}-{self.precision}"


# ---- the contact at fixed restitution --------------------------------------------------------
def _contact(law: str, dimension: int, kn: float | None = None, tau_n: float | None = None
             ) -> dict[str, Any]:
    """Table I: the 2D linear row in 2D, the 3D Hertz row in 3D (``kn``, ``tau_n`` changed)."""
    row = paper.system(dimension).table_i.as_dict()
    if kn is not None:
        row["kn"] = kn
    if tau_n is not None:
        row["tau_n"] = tau_n
    return {"law": laws.get(law).name, **row}


def restitution_speed(law: str) -> float:
    """The impact speed at which restitution is held fixed in the k_n sweep (only a
    speed-dependent law needs one: the registry's reference speed)."""
    return laws.REFERENCE_IMPACT_SPEED if laws.get(law).speed_dependent_restitution else 1.0


def tau_n_for_restitution(law: str, kn: float, restitution: float, m_eff: float = 0.5,
                          impact_speed: float | None = None) -> float:
    """tau_n that gives head-on ``restitution`` at ``kn`` (the registry's restitution:
    closed form or ODE), found by bracketing in log tau_n."""
    if not 0.0 < restitution < 1.0:
        raise ValueError(f"restitution = {restitution!r}: must be in (0, 1)")
    entry = laws.get(law)
    speed = restitution_speed(law) if impact_speed is None else impact_speed

    def miss(log_tau: float) -> float:
        return entry.restitution(kn, math.exp(log_tau), m_eff, speed) - restitution

    period = entry.contact_time(kn, 0.0, m_eff)  # undamped: sets the scale of tau_n
    low, high = math.log(period * 1e-6), math.log(period * 0.5)
    return math.exp(optimize.brentq(miss, low, high, xtol=1e-12, rtol=1e-12))


def precision_dts(p: SystemPreset) -> tuple[float, ...]:
    """The dts of the mixed-precision sweep: ``p.precision_dts``, or the whole dt sweep."""
    return p.dts if p.precision_dts is None else p.precision_dts


def settings(p: SystemPreset) -> list[Setting]:
    """The dt sweep (both integrators, Table I), the k_n sweep (velocity Verlet, e fixed,
    dt scaled with the contact time) and, for a law with a float kernel, the precision sweep
    (velocity Verlet, Table I, mixed, at :func:`precision_dts`)."""
    table = _contact(p.law, p.dimension)
    kn0, tau0 = table["kn"], table["tau_n"]
    out = [Setting(integrator, dt, kn0, tau0, "dt") for integrator in (VERLET, GEAR)
           for dt in p.dts]
    entry = laws.get(p.law)
    e0 = entry.restitution(kn0, tau0, 0.5, restitution_speed(p.law))
    t0 = entry.contact_time(kn0, tau0, 0.5)
    for kn in p.kns:
        if math.isclose(kn, kn0):
            continue
        tau = tau_n_for_restitution(p.law, kn, e0)
        dt = PAPER_DT * entry.contact_time(kn, tau, 0.5) / t0
        out.append(Setting(VERLET, float(f"{dt:.4g}"), kn, tau, "kn"))
    if entry.mixed_kernel:  # a law without one is refused by the Scene
        out += [Setting(VERLET, dt, kn0, tau0, PRECISION_SWEEP, MIXED) for dt in precision_dts(p)]
    return out


def _run_table(p: SystemPreset, s: Setting, steps: int, interval: float) -> dict[str, Any]:
    run: dict[str, Any] = {"dt": s.dt, "steps": steps, "integrator": s.integrator,
                           "sample_every": max(1, round(interval / s.dt)),
                           "series_every": max(1, round(p.series_interval / s.dt))}
    if s.precision != DEFAULT_PRECISION:  # the default is left out, as Scene.to_dict does
        run["precision"] = s.precision
    return run


def _with_dt_check(data: dict[str, Any]) -> Scene:
    """The scene; above the engine's margin (:mod:`bagnold.scene.stability`) it is built with
    ``allow_large_dt``, which the sweep needs to reach the stability limit."""
    scene = Scene.from_dict({**data, "run": {**data["run"], "allow_large_dt": True}})
    if scene.run.dt <= scene.time_step_bound().dt_max:
        scene = Scene.from_dict(data)
    return scene


def _box(p: SystemPreset) -> dict[str, float]:
    return {"lx": p.lx} if p.dimension == 2 else {"lx": p.lx, "ly": p.ly}


# ---- head-on restitution ---------------------------------------------------------------------
LANE = 2.0  # pairs are LANE apart in z: they never meet


def restitution_scene(p: SystemPreset, s: Setting, name: str) -> Scene:
    """Head-on pairs without gravity: for each impact speed, ``phases`` pairs whose contacts
    start at (k + 1/2)/phases of the first step, body 1 moving +x at v/2, body 2 -x."""
    particles: list[dict[str, Any]] = []
    law = laws.get(p.law)
    duration = 0.0
    for speed in p.speeds:
        t_c = law.collision(s.kn, s.tau_n, 0.5, speed).contact_time
        duration = max(duration, s.dt + 1.5 * t_c)
        for k in range(p.phases):
            z = 2.0 + LANE * len(particles) / 2
            gap = speed * s.dt * (k + 0.5) / p.phases
            particles += [{"x": 2.0, "y": 0.0, "z": z, "vx": speed / 2},
                          {"x": 3.0 + gap, "y": 0.0, "z": z, "vx": -speed / 2}]
    steps = int(math.ceil(duration / s.dt)) + 2
    run: dict[str, Any] = {"dt": s.dt, "steps": steps, "integrator": s.integrator,
                           "sample_every": steps, "series_every": steps}
    if s.precision != DEFAULT_PRECISION:
        run["precision"] = s.precision
    return _with_dt_check({
        "name": name, "dimension": p.dimension, "seed": 1,
        "box": {"lx": 6.0} if p.dimension == 2 else {"lx": 6.0, "ly": 3.0},
        "gravity": {"g": 0.0}, "contact": _contact(p.law, p.dimension, s.kn, s.tau_n),
        "particles": particles, "run": run})


def measured_restitution(run_dir: Path, speeds: Sequence[float], phases: int
                         ) -> dict[float, np.ndarray]:
    """e of every pair of :func:`restitution_scene`, by impact speed (one per phase)."""
    from bagnold.rundir import read_state_csv

    state = read_state_csv(Path(run_dir) / "final_state.csv")
    order = np.argsort(state["id"])
    vx = state["vx"][order]
    out = {}
    for i, speed in enumerate(speeds):
        first = 2 * i * phases
        pairs = vx[first:first + 2 * phases].reshape(phases, 2)
        out[speed] = (pairs[:, 1] - pairs[:, 0]) / speed
    return out


# ---- the chute ---------------------------------------------------------------------------------
def chute_scene(p: SystemPreset, s: Setting, name: str, state_file: Path | None,
                steps: int | None = None) -> Scene:
    data: dict[str, Any] = {
        "name": name, "dimension": p.dimension, "seed": 1, "box": _box(p),
        "gravity": {"tilt_deg": p.tilt_deg},
        "contact": _contact(p.law, p.dimension, s.kn, s.tau_n),
        "run": _run_table(p, s, steps if steps is not None else round(p.duration / s.dt),
                          p.sample_interval),
    }
    if state_file is None:
        data["bottom"] = paper.system(p.dimension).bottom.as_dict()
        data["fill"] = {"count": p.count}
    else:
        data["init"] = {"state_file": str(state_file)}
    return _with_dt_check(data)


def _paper_setting(p: SystemPreset) -> Setting:
    c = _contact(p.law, p.dimension)
    return Setting(VERLET, PAPER_DT, c["kn"], c["tau_n"], "dt")


def settle_job(system: str, p: SystemPreset, study_dir: Path) -> Job:
    """Pour the fill at the study's tilt and let it flow: the one initial state."""
    scene = chute_scene(p, _paper_setting(p), f"{system}-settle", None, p.settle_steps)
    return Job(f"{system}/settle", "reference", scene, study_dir / system / "settle",
               RunPolicy(p.settle_steps, p.settle_steps, 0, False),
               labels={"system": system, "kind": "settle"})


def _unsupported(engine: str, scene: Scene) -> str | None:
    """Why ``engine`` cannot run this setting as asked (None: it can)."""
    from bagnold.adapters import get_adapter

    for deviation in get_adapter(engine).deviations(scene):
        if deviation["id"] == "integrator":  # it would run another integrator instead
            return (f"{engine} cannot integrate with {scene.run.integrator}: "
                    f"{deviation['description']}")
        if deviation["id"] == "precision":  # it would compute in double instead
            return (f"{engine} cannot run precision = {scene.run.precision!r}: "
                    f"{deviation['description']}")
    if scene.run.precision != DEFAULT_PRECISION and engine != "reference":
        # an adapter that does not list the deviation still computes in double only
        return (f"{engine} cannot run precision = {scene.run.precision!r}: only the reference "
                "engine has the float batch kernel")
    return None


def accuracy_jobs(preset: str, study_dir: Path, engines: Sequence[str]
                  ) -> tuple[list[Job], list[dict[str, Any]]]:
    """The settle jobs, restitution jobs and chute jobs of the sweeps (not the replicas,
    which need the settled state: :func:`replica_jobs`), and a row per setting an engine
    cannot express."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    jobs: list[Job] = []
    refused: list[dict[str, Any]] = []
    for system, p in PRESETS[preset].items():
        settle = settle_job(system, p, study_dir)
        jobs.append(settle)
        state_file = Path(settle.run_dir) / "final_state.csv"
        for engine in [e for e in p.engines if e in engines]:
            for s in settings(p):
                labels = {"system": system, "dimension": p.dimension, "law": p.law,
                          "engine": engine, "integrator": s.integrator, "dt": s.dt,
                          "kn": s.kn, "tau_n": s.tau_n, "sweep": s.sweep,
                          "precision": s.precision}
                root = study_dir / system / engine
                name = f"{system}/{engine}/{s.label}"
                rest = restitution_scene(p, s, f"{system}-{engine}-restitution-{s.label}")
                chute = chute_scene(p, s, f"{system}-{engine}-chute-{s.label}", state_file)
                why = _unsupported(engine, chute)
                if why is not None:
                    refused.append({**labels, "status": UNSUPPORTED, "reason": why})
                    continue
                jobs.append(Job(f"{name}/restitution", engine, rest,
                                root / "restitution" / s.label,
                                RunPolicy(rest.run.steps, rest.run.steps, 0, False), None,
                                frozenset(), {**labels, "kind": "restitution"}))
                jobs.append(Job(f"{name}/chute", engine, chute, root / "chute" / s.label,
                                RunPolicy(chute.run.steps, chute.run.steps, 0, False),
                                settle.name, frozenset(), {**labels, "kind": "chute"}))
    return jobs, refused


def perturbed_state(source: Path, target: Path, replica: int,
                    relative: float = REPLICA_PERTURBATION) -> Path:
    """``source`` with every mobile velocity component multiplied by (1 + relative xi),
    xi standard normal, seeded by the replica number."""
    from bagnold.scene.state_file import read_state_csv, write_state_csv

    cols = read_state_csv(source)
    rng = np.random.default_rng(1000 + replica)
    v = np.column_stack([cols["vx"], cols["vy"], cols["vz"]])
    mobile = cols["fixed"] == 0
    v[mobile] *= 1.0 + relative * rng.standard_normal((int(mobile.sum()), 3))
    target.parent.mkdir(parents=True, exist_ok=True)
    return write_state_csv(target, cols["id"], np.column_stack([cols["x"], cols["y"],
                                                                  cols["z"]]), v,
                           np.column_stack([cols["wx"], cols["wy"], cols["wz"]]),
                           cols["diameter"], cols["fixed"])


def replica_jobs(preset: str, study_dir: Path, engines: Sequence[str],
                 settled: dict[str, JobResult]) -> list[Job]:
    """Replicas of the paper's setting from the settled state with perturbed velocities;
    their names carry the settle job's key, so a new settled state gives new jobs."""
    jobs = []
    for system, p in PRESETS[preset].items():
        result = settled.get(system)
        if result is None or result.state_dir is None:
            continue
        s = _paper_setting(p)
        for k in range(1, p.replicas + 1):
            state = perturbed_state(Path(result.state_dir) / "final_state.csv",
                                    study_dir / system / f"replica-{k}-initial_state.csv", k)
            for engine in [e for e in p.engines if e in engines]:
                scene = chute_scene(p, s, f"{system}-{engine}-replica-{k}-{result.key[:10]}",
                                    state)
                labels = {"system": system, "dimension": p.dimension, "law": p.law,
                          "engine": engine, "integrator": s.integrator, "dt": s.dt,
                          "kn": s.kn, "tau_n": s.tau_n, "sweep": "replica", "replica": k,
                          "precision": s.precision, "kind": "chute"}
                jobs.append(Job(f"{system}/{engine}/replica-{k}", engine, scene,
                                study_dir / system / engine / f"replica-{k}",
                                RunPolicy(scene.run.steps, scene.run.steps, 0, False),
                                labels=labels))
    return jobs


# ---- measurements ------------------------------------------------------------------------------
def measurement_band(snapshot: Any) -> tuple[float, float]:
    """The heights over which phi and the stress ratio are averaged: the middle half of the
    mobile grains by height in ``snapshot`` (the shared initial state), so that every run of a
    system is measured over the same slabs, clear of the rough bottom and the free surface."""
    z = snapshot.positions[~snapshot.fixed, 2]
    low, high = np.quantile(z, [0.25, 0.75])
    return float(low), float(high)


def chute_quantities(run_dir: Path, tilt_deg: float, dimension: int) -> dict[str, float]:
    """Over every snapshot after the start (one window for every run: all start from the same
    state and run the same time) and the slabs of :func:`measurement_band`: bulk phi and the
    stress ratio -sum sigma_xz / sum sigma_zz (Eq 11), with block-jackknife errors; the
    time-mean v_x; the dissipated power per mobile grain from the energy budget."""
    from bagnold.analysis.profiles import SlabKernel, compute_profiles, height_range
    from bagnold.rundir import read_series, read_snapshots
    from bagnold.scene import load_scene
    from bagnold.scene.generate import read_state_file

    run_dir = Path(run_dir)
    snapshots = read_snapshots(run_dir)
    if len(snapshots) < 3:
        raise ValueError(f"{run_dir}: {len(snapshots)} snapshot(s), need the start and two more")
    window = [s for s in snapshots if s.time > snapshots[0].time]
    z_min, z_max = height_range(window)
    profiles = compute_profiles(window, kernel=SlabKernel.uniform(z_min, z_max, 1.0))
    low, high = measurement_band(snapshots[0])
    band = (profiles.z >= low) & (profiles.z <= high)
    if not band.any():
        raise ValueError(f"{run_dir}: no slab between z = {low:.3g} and {high:.3g}")
    phi, phi_err = profiles.jackknife(lambda f: float(np.mean(f["phi"][band])))
    ratio, ratio_err = profiles.jackknife(
        lambda f: float(-np.sum(f["sxz"][band]) / np.sum(f["szz"][band])))
    series = read_series(run_dir)
    t = np.asarray(series["time"], dtype=float)
    vx = np.asarray(series["mean_vx"], dtype=float)
    vz = np.asarray(series["mean_vz"], dtype=float)
    energy = np.asarray(series["kinetic_energy"], dtype=float) + np.asarray(
        series["rotational_energy"], dtype=float)
    inertia = load_scene(run_dir / "scene.toml").inertia
    state = read_state_file(run_dir / "final_state.csv")
    mobile = ~np.asarray(state.fixed, dtype=bool)
    mass = float(state.masses(dimension, inertia)[mobile].sum())
    g_x, _, g_z = snapshots[0].gravity_vector
    # work of gravity (Eq 7, with its magnitude) on the centre of mass, trapezoid over the
    # series
    power = mass * (g_x * vx + g_z * vz)
    work = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))
    span = float(t[-1] - t[0])
    dissipated = work - float(energy[-1] - energy[0])
    return {
        "phi": float(phi), "phi_err": float(phi_err),
        "stress_ratio": float(ratio), "stress_ratio_err": float(ratio_err),
        "mean_vx": float(np.sum(0.5 * (vx[1:] + vx[:-1]) * np.diff(t)) / span),
        "mean_vx_err": math.nan,
        "dissipation_rate": dissipated / (span * int(mobile.sum())),
        "dissipation_rate_err": math.nan,
        "band_low": low, "band_high": high,
    }


def chaotic_spread(values: Sequence[float], confidence: float = SPREAD_CONFIDENCE) -> float:
    """Half-width of the interval a difference of two realisations falls in: t s sqrt(2),
    s the sample standard deviation of ``values`` (realisations of one setting), t the
    Student quantile for len(values) - 1 degrees of freedom. NaN with fewer than two."""
    finite = np.asarray([v for v in values if v is not None and math.isfinite(v)])
    if finite.size < 2:
        return math.nan
    t = float(scipy_stats.t.ppf(0.5 + confidence / 2, finite.size - 1))
    return t * float(finite.std(ddof=1)) * math.sqrt(2.0)


def observed_orders(dts: Sequence[float], errors: Sequence[float]) -> list[float]:
    """Richardson's observed order between consecutive dts: log(|e_i|/|e_{i-1}|) /
    log(dt_i/dt_{i-1}) (NaN for the first, and where an error is 0 or not finite)."""
    out = [math.nan]
    for i in range(1, len(dts)):
        a, b = abs(errors[i - 1]), abs(errors[i])
        ok = a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b) and dts[i] != dts[i - 1]
        out.append(math.log(b / a) / math.log(dts[i] / dts[i - 1]) if ok else math.nan)
    return out


RESULT_COLUMNS = (
    "system", "law", "engine", "integrator", "dt", "kn", "tau_n", "sweep", "precision",
    "quantity", "value",
    "value_err", "reference_value", "error", "relative_error", "max_phase_error", "spread",
    "within_spread", "observed_order", "nominal_order", "status", "reason", "steps",
    "wall_seconds", "particle_steps_per_second", "chute_wall_seconds", "cost_seconds",
    "replica", "run_dir",
)


def results_table(preset: str, results: Sequence[JobResult], refused: Sequence[dict[str, Any]]
                  ) -> pd.DataFrame:
    """One row per setting x quantity (restitution per impact speed; the chute quantities),
    the unsupported settings, and one row per replica quantity."""
    rows: list[dict[str, Any]] = []
    for r in results:
        kind = r.labels.get("kind")
        if kind == "settle" or kind is None:
            continue
        system = r.labels["system"]
        p = PRESETS[preset][system]
        base = {k: r.labels.get(k) for k in ("system", "law", "engine", "integrator", "dt",
                                             "kn", "tau_n", "sweep", "replica")}
        base["precision"] = r.labels.get("precision", DEFAULT_PRECISION)
        cost = {"status": r.status, "reason": r.reason if r.status != "done" else "",
                "steps": r.steps, "wall_seconds": r.row.get("run_wall_seconds", r.wall_seconds),
                "particle_steps_per_second": r.row.get("particle_steps_per_second"),
                "run_dir": r.run_dir, "nominal_order": NOMINAL_ORDER[r.labels["integrator"]]}
        if kind == "restitution":
            entry = laws.get(p.law)
            measured = (measured_restitution(Path(r.run_dir), p.speeds, p.phases)
                        if r.status == "done" else {})
            for speed in p.speeds:
                truth = entry.collision(r.labels["kn"], r.labels["tau_n"], 0.5,
                                        speed).restitution
                e = measured.get(speed)
                value = float(np.mean(e)) if e is not None else math.nan
                worst = float(np.max(np.abs(e - truth))) / truth if e is not None else math.nan
                rows.append({**base, **cost, "quantity": f"restitution_v{speed:g}",
                             "value": value, "reference_value": truth,
                             "error": value - truth, "relative_error": (value - truth) / truth,
                             "max_phase_error": worst, "spread": 0.0})
            continue
        measured_chute = {}
        if r.status == "done":
            try:
                measured_chute = chute_quantities(Path(r.run_dir), p.tilt_deg, p.dimension)
            except (ValueError, FileNotFoundError) as exc:
                cost = {**cost, "status": "failed", "reason": f"analysis: {exc}"}
        for q in CHUTE_QUANTITIES:
            rows.append({**base, **cost, "quantity": q,
                         "value": measured_chute.get(q, math.nan),
                         "value_err": measured_chute.get(f"{q}_err", math.nan)})
    for row in refused:
        p = PRESETS[preset][row["system"]]
        names = [f"restitution_v{v:g}" for v in p.speeds] + list(CHUTE_QUANTITIES)
        for q in names:
            rows.append({**{k: v for k, v in row.items() if k != "dimension"}, "quantity": q,
                         "nominal_order": NOMINAL_ORDER[row["integrator"]]})
    table = pd.DataFrame(rows)
    for column in RESULT_COLUMNS:
        if column not in table:
            table[column] = np.nan
    table = _against_finest(table)
    table = _orders(table)
    extra = [c for c in table.columns if c not in RESULT_COLUMNS]
    return table[list(RESULT_COLUMNS) + extra]


def _is_paper(frame: pd.DataFrame) -> pd.Series:
    """The paper's setting: velocity Verlet, dt = 1e-4, Table I, double (the dt sweep's run
    and the replicas; a mixed run is not a realisation of it)."""
    return ((frame["integrator"] == VERLET) & np.isclose(frame["dt"], PAPER_DT)
            & ~frame["sweep"].isin(("kn", PRECISION_SWEEP)))


def _against_finest(table: pd.DataFrame) -> pd.DataFrame:
    """Chute rows: reference value = the finest run (smallest dt, velocity Verlet, Table I
    k_n) of the same engine; spread from that engine's realisations of the paper's setting
    (the replicas and the unperturbed run)."""
    table = table.copy()
    table["within_spread"] = table["within_spread"].astype(object)
    chute = table["quantity"].isin(CHUTE_QUANTITIES)
    for _, group in table[chute].groupby(["system", "engine", "quantity"]):
        done = group[(group["status"] == "done") & (group["sweep"] == "dt")
                     & (group["integrator"] == VERLET)]
        realisations = group[(group["status"] == "done")
                             & ((group["sweep"] == "replica") | _is_paper(group))]
        spread = chaotic_spread(list(realisations["value"]))
        index = group.index
        table.loc[index, "spread"] = spread
        finest = done.sort_values("dt").head(1)
        if finest.empty:
            continue
        reference = float(finest["value"].iloc[0])
        table.loc[index, "reference_value"] = reference
        table.loc[index, "error"] = table.loc[index, "value"] - reference
        table.loc[index, "relative_error"] = table.loc[index, "error"] / reference \
            if reference else math.nan
        for i in index:
            error = table.at[i, "error"]
            table.at[i, "within_spread"] = (None if i in finest.index  # the reference itself
                                            or not math.isfinite(spread)
                                            or not math.isfinite(error)
                                            else bool(abs(error) <= spread))
    # every row of a setting learns what its chute run cost (precision is part of the
    # setting: a mixed run shares its integrator, dt and k_n with a double one)
    table["precision"] = table["precision"].fillna(DEFAULT_PRECISION)
    setting = ["system", "engine", "integrator", "dt", "kn", "precision"]
    costs = table[(table["quantity"] == "phi") & (table["sweep"] != "replica")].set_index(
        setting)["wall_seconds"]
    keys = list(zip(*(table[c] for c in setting)))
    table["chute_wall_seconds"] = [costs.get(k, math.nan) if k in costs.index else math.nan
                                   for k in keys]
    # Cost of a setting: its chute steps x the median wall time per step of its engine and
    # integrator. Wall times of single runs on a shared machine scatter by 2x; the median
    # per step keeps the ranking of settings to what they cost, not to when they ran.
    chute_runs = table[(table["quantity"] == "phi") & (table["status"] == "done")
                       & (table["steps"] > 0)]
    per_step = (chute_runs["wall_seconds"] / chute_runs["steps"]).groupby(
        [chute_runs["system"], chute_runs["engine"], chute_runs["integrator"],
         chute_runs["precision"]]).median()
    steps = table[(table["quantity"] == "phi") & (table["sweep"] != "replica")].set_index(
        setting)["steps"]
    kinds = [(k[0], k[1], k[2], k[5]) for k in keys]  # engine, integrator and precision
    table["cost_seconds"] = [
        float(steps[k]) * float(per_step[kind]) if k in steps.index and kind in per_step.index
        else math.nan for k, kind in zip(keys, kinds)]
    return table


def _orders(table: pd.DataFrame) -> pd.DataFrame:
    """Richardson's observed order along each dt sweep (restitution rows)."""
    table = table.copy()
    rest = table["quantity"].str.startswith("restitution") & (table["sweep"] == "dt") \
        & (table["status"] == "done")
    for _, group in table[rest].groupby(["system", "engine", "integrator", "quantity"]):
        group = group.sort_values("dt", ascending=False)
        table.loc[group.index, "observed_order"] = observed_orders(list(group["dt"]),
                                                                   list(group["error"]))
    return table


# ---- the recommendation ------------------------------------------------------------------------
def dt_trends(table: pd.DataFrame, confidence: float = SPREAD_CONFIDENCE
              ) -> list[dict[str, Any]]:
    """A first-order trend of each chute quantity along each dt sweep, value = c0 + c1 dt,
    pooling every dt of the sweep, with the scatter of one realisation taken from the
    replicas (s, that engine's realisations of the paper's setting): se(c1) = s /
    sqrt(sum (dt - mean dt)^2). The pooled fit resolves a systematic shift that no single
    run can (each run's error is one realisation's). ``bound_per_dt`` = |c1| + t se(c1), t the
    Student quantile of the replicas' dof: ``bound_per_dt * dt`` bounds the shift from
    dt -> 0 at ``confidence`` while the shift is at most linear in dt. ``residual_ratio``
    (the fit's residual standard deviation over s) near 1 says the linear form fits."""
    out = []
    rows = table[table["quantity"].isin(CHUTE_QUANTITIES) & (table["status"] == "done")]
    for (system, engine, quantity), group in rows.groupby(["system", "engine", "quantity"]):
        realisations = group[(group["sweep"] == "replica") | _is_paper(group)]["value"].dropna()
        if len(realisations) < 2:
            continue
        scatter = float(realisations.std(ddof=1))
        t = float(scipy_stats.t.ppf(0.5 + confidence / 2, len(realisations) - 1))
        for integrator, sweep in group[group["sweep"] == "dt"].groupby("integrator"):
            sweep = sweep.dropna(subset=["value"])
            if len(sweep) < 3:
                continue
            dt = sweep["dt"].to_numpy(dtype=float)
            value = sweep["value"].to_numpy(dtype=float)
            slope, intercept = np.polyfit(dt, value, 1)
            spread_dt = float(np.sum((dt - dt.mean()) ** 2))
            slope_err = scatter / math.sqrt(spread_dt) if spread_dt > 0 else math.nan
            residual = value - (intercept + slope * dt)
            out.append({
                "system": system, "engine": engine, "integrator": integrator,
                "quantity": quantity, "slope": float(slope), "slope_err": slope_err,
                "intercept": float(intercept), "points": len(sweep),
                "replica_scatter": scatter, "t": t,
                "bound_per_dt": abs(float(slope)) + t * slope_err,
                "residual_ratio": float(np.std(residual, ddof=2) / scatter) if scatter > 0
                else math.nan,
            })
    return out


def _check(worst: float, limit: float, spread: float) -> str:
    """A quantity's verdict against its budget: ``passes`` (inside the limit, and the chaotic
    spread is too), ``fails`` (beyond both the limit and the spread: a real error),
    ``unresolved`` (otherwise: chaos hides whether the limit holds)."""
    if worst <= limit and spread <= limit:
        return "passes"
    if worst > max(limit, spread):
        return "fails"
    return "unresolved"


def recommend(table: pd.DataFrame, budget: dict[str, dict[str, Any]] | None = None
              ) -> list[dict[str, Any]]:
    """Per system and engine: every setting with all its budget quantities measured, each
    quantity's verdict (:func:`_check`), and the cheapest setting (by ``cost_seconds``) that
    passes every quantity, with the saving against the paper's setting (velocity Verlet,
    dt = 1e-4, Table I k_n) in cost and in steps. Where none passes, the cheapest with no
    failure is given as ``recommended_unresolved``: no error is detectable there, but the
    chaotic spread of this preset is wider than the budget. ``recommended_by_trend`` is the
    cheapest dt-sweep setting whose unresolved quantities are bounded inside the budget by
    the pooled first-order trend of :func:`dt_trends` (``trend_bound`` in its checks)."""
    budget = BUDGET if budget is None else budget
    trend_by = {(t["system"], t["engine"], t["integrator"], t["quantity"]): t
                for t in dt_trends(table)}
    out = []
    # the budget ranks the double settings; mixed is priced against double at its own dt
    # (mixed_against_double)
    main = table[(table["sweep"] != "replica") & (table["sweep"] != PRECISION_SWEEP)]
    for (system, engine), group in main.groupby(["system", "engine"]):
        candidates = []
        for key, setting in group.groupby(["integrator", "dt", "kn"]):
            integrator, dt, kn = key
            checks: dict[str, Any] = {}
            complete = True
            for quantity, rule in budget.items():
                rows = setting[setting["quantity"].str.startswith(quantity)]
                rows = rows[rows["status"] == "done"]
                column = "relative_error" if rule["relative"] else "error"
                errors = rows[column].abs()
                if rows.empty or errors.isna().all():
                    complete = False
                    break
                worst = float(errors.max())
                spread = float(rows["spread"].max()) if rows["spread"].notna().any() else 0.0
                if rule["relative"] and rows["reference_value"].notna().all():
                    spread = spread / float(rows["reference_value"].abs().min() or 1.0)
                checks[quantity] = {"error": worst, "limit": rule["limit"], "spread": spread,
                                    "verdict": _check(worst, rule["limit"], spread),
                                    "below_spread": bool(worst <= spread)}
            if not complete:
                continue
            verdicts = {c["verdict"] for c in checks.values()}
            steps = setting.loc[setting["quantity"] == "phi", "steps"]
            candidates.append({
                "integrator": integrator, "dt": float(dt), "kn": float(kn),
                "sweep": str(setting["sweep"].iloc[0]),
                "verdict": ("fails" if "fails" in verdicts else
                            "unresolved" if "unresolved" in verdicts else "passes"),
                "checks": checks, "cost_seconds": _first(setting["cost_seconds"]),
                "wall_seconds": _first(setting["chute_wall_seconds"]),
                "steps": float(steps.iloc[0]) if len(steps) else math.nan})

        def cheapest(verdicts: set[str], candidates: list[dict[str, Any]] = candidates
                     ) -> dict[str, Any] | None:
            chosen = sorted((c for c in candidates if c["verdict"] in verdicts),
                            key=lambda c: (c["cost_seconds"], c["steps"]))
            return chosen[0] if chosen else None

        paper = next((c for c in candidates if c["integrator"] == VERLET
                      and math.isclose(c["dt"], PAPER_DT) and c["sweep"] == "dt"), None)
        for c in candidates:  # the pooled trend bounds what a single run cannot resolve
            c["trend_verdict"] = c["verdict"]
            if c["verdict"] != "unresolved" or c["sweep"] != "dt":
                continue
            bounded = True
            for quantity, check in c["checks"].items():
                if check["verdict"] != "unresolved":
                    continue
                trend = trend_by.get((system, engine, c["integrator"], quantity))
                check["trend_bound"] = None if trend is None else trend["bound_per_dt"] * c["dt"]
                bounded &= check["trend_bound"] is not None and \
                    check["trend_bound"] <= check["limit"]
            c["trend_verdict"] = "passes" if bounded else "unresolved"
        by_trend = sorted((c for c in candidates if c["trend_verdict"] == "passes"),
                          key=lambda c: (c["cost_seconds"], c["steps"]))
        best = cheapest({"passes"})
        entry: dict[str, Any] = {"system": system, "engine": engine,
                                 "budget": {q: r["text"] for q, r in budget.items()},
                                 "recommended": best, "paper_setting": paper,
                                 "candidates": candidates}
        if best is None:
            entry["reason"] = "no measured setting passes every budget quantity"
            entry["recommended_unresolved"] = cheapest({"passes", "unresolved"})
        entry["recommended_by_trend"] = by_trend[0] if by_trend else None
        shown = best or entry.get("recommended_unresolved")
        if shown is not None and paper is not None and shown["cost_seconds"] > 0:
            entry["cheaper_than_paper"] = paper["cost_seconds"] / shown["cost_seconds"]
            entry["cheaper_than_paper_steps"] = paper["steps"] / shown["steps"]
        unresolved = sorted({q for c in candidates for q, v in c["checks"].items()
                             if v["spread"] > v["limit"]})
        if unresolved:
            entry["unresolved"] = (f"the chaotic spread exceeds the budget for "
                                   f"{', '.join(unresolved)}: an error below the spread "
                                   "cannot be told from chaos with this preset's replicas")
        out.append(entry)
    return out


def _first(values: pd.Series) -> float:
    finite = values.dropna()
    return float(finite.iloc[0]) if len(finite) else math.nan


def engines_agree(table: pd.DataFrame, policy: VerdictPolicy = DEFAULTS
                  ) -> list[dict[str, Any]]:
    """Each engine's realisations of the paper's setting against the reference engine's, as
    an equivalence test (TOST, :func:`bagnold.analysis.statistics.equivalence_test`) with the
    margins of ``policy``: bulk phi within ``phi_margin``, every other quantity within
    ``flow_margin`` of the reference engine's mean. "equivalent", "differs" or
    "inconclusive" (with the realisations that would settle it); no difference that merely
    fails to be significant is called agreement."""
    out = []
    rows = table[(table["status"] == "done") & table["quantity"].isin(CHUTE_QUANTITIES)
                 & ((table["sweep"] == "replica") | _is_paper(table))]
    for (system, quantity), group in rows.groupby(["system", "quantity"]):
        ref = group[group["engine"] == "reference"]["value"].dropna()
        for engine, other in group[group["engine"] != "reference"].groupby("engine"):
            values = other["value"].dropna()
            if len(ref) < 2 or len(values) < 2:
                continue
            relative = quantity != "phi"
            margin = (policy.flow_margin * abs(float(ref.mean())) if relative
                      else policy.phi_margin)
            if not margin > 0:
                continue
            verdict = equivalence_test(Ensemble.of(ref.to_numpy()),
                                       Ensemble.of(values.to_numpy()), margin, policy=policy,
                                       quantity=f"{engine} - reference")
            out.append({"system": system, "quantity": quantity, "engine": engine,
                        "reference_mean": float(ref.mean()), "engine_mean": float(values.mean()),
                        "difference": float(values.mean() - ref.mean()),
                        "margin": float(margin),
                        "margin_text": (f"{policy.flow_margin:.0%} of the reference mean"
                                        if relative else f"{policy.phi_margin:g}"),
                        "outcome": verdict.outcome.value, "text": verdict.text,
                        "realisations": [int(len(ref)), int(len(values))],
                        "agree": verdict.outcome is Equivalence.EQUIVALENT})
    return out


# ---- mixed against double ----------------------------------------------------------------------
def precision_verdict(difference: float, spread: float | None) -> str:
    """Mixed - double at one dt against the chaotic spread of two realisations (a mixed and a
    double run from one state are two realisations once chaos has decorrelated them):
    :data:`WITHIN` when |difference| <= spread, :data:`BEYOND` otherwise, :data:`UNRESOLVED`
    when there is no spread (fewer than two realisations) or no difference (a run missing)."""
    if spread is None or difference is None or not (math.isfinite(spread)
                                                   and math.isfinite(difference)):
        return UNRESOLVED
    return WITHIN if abs(difference) <= spread else BEYOND


def _twin(double: pd.DataFrame, row: Any) -> pd.Series | None:
    """The double run's row of the same quantity, integrator, dt and k_n as ``row``."""
    match = double[(double["quantity"] == row.quantity) & (double["integrator"] == row.integrator)
                   & np.isclose(double["dt"], row.dt, rtol=1e-9, atol=0.0)
                   & np.isclose(double["kn"], row.kn, rtol=1e-9, atol=0.0)]
    return match.iloc[0] if len(match) else None


def _at_dts(dts: Sequence[float]) -> str:
    return "dt = " + ", ".join(f"{dt:g}" for dt in sorted(dts))


def _precision_summary(chute: list[dict[str, Any]], restitution: list[dict[str, Any]],
                       wall_ratio: float) -> str:
    """One sentence: at which dts mixed is within the spread for which quantities, where it is
    beyond it or unresolved, and how far its restitution is from double's."""
    clauses = []
    for verdict, text in ((WITHIN, "mixed is within the chaotic spread"),
                          (BEYOND, "beyond the spread"), (UNRESOLVED, "unresolved")):
        by_quantities: dict[tuple[str, ...], list[float]] = {}
        for dt in sorted({r["dt"] for r in chute}):
            names = tuple(PRECISION_NAMES[r["quantity"]] for r in chute
                          if r["dt"] == dt and r["verdict"] == verdict)
            if names:
                by_quantities.setdefault(names, []).append(dt)
        if by_quantities:
            parts = [f"for {', '.join(q[:-1]) + ' and ' + q[-1] if len(q) > 1 else q[0]} "
                     f"at {_at_dts(dts)}" for q, dts in by_quantities.items()]
            clauses.append(f"{text} {'; '.join(parts)}")
    if not chute:
        clauses.append("no chute run of mixed has a double twin")
    differences = [abs(r["relative_difference"]) for r in restitution
                   if r["relative_difference"] is not None
                   and math.isfinite(r["relative_difference"])]
    if differences:
        worst = max(differences)
        clauses.append(f"restitution differs from double by at most {worst:.2g} relative "
                       f"(the budget is {BUDGET['restitution']['limit']:g})")
    if math.isfinite(wall_ratio):
        clauses.append(f"a mixed chute run took {1 / wall_ratio:.2g} x the wall time of its "
                       "double twin (median over the dts, single runs)")
    return "; ".join(clauses) + "."


def mixed_against_double(table: pd.DataFrame) -> list[dict[str, Any]]:
    """Per system and engine that ran mixed: each mixed setting against the double run at the
    SAME integrator, dt and k_n. ``restitution`` rows: both phase-mean e and their relative
    errors against the closed form / ODE oracle, and mixed - double (deterministic: no
    spread). ``rows``: phi, mean v_x and the stress ratio, mixed - double against that
    quantity's chaotic spread (the ``spread`` column: :func:`chaotic_spread` of the paper
    setting's realisations) with :func:`precision_verdict`. ``verdicts``: per quantity the
    worst over the dts (beyond, then unresolved, then within). ``cost``: the two chute runs'
    wall seconds per dt. ``summary``: one sentence."""
    if "precision" not in table:
        return []
    table = table.assign(precision=table["precision"].fillna(DEFAULT_PRECISION))
    done = table[table["status"] == "done"]
    out = []
    for (system, engine), mixed in done[done["precision"] == MIXED].groupby(["system",
                                                                              "engine"]):
        double = done[(done["system"] == system) & (done["engine"] == engine)
                      & (done["precision"] == DEFAULT_PRECISION) & (done["sweep"] == "dt")]
        restitution: list[dict[str, Any]] = []
        chute: list[dict[str, Any]] = []
        cost: list[dict[str, Any]] = []
        # by dt, restitution first, then the quantities in PRECISION_QUANTITIES' order
        order = {q: i for i, q in enumerate(PRECISION_QUANTITIES)}
        mixed = mixed.assign(_order=[order.get(q, -1) for q in mixed["quantity"]])
        for row in mixed.sort_values(["dt", "_order", "quantity"]).itertuples():
            twin = _twin(double, row)
            base = {"integrator": row.integrator, "dt": float(row.dt), "kn": float(row.kn),
                    "quantity": row.quantity, "mixed": float(row.value),
                    "double": math.nan if twin is None else float(twin["value"])}
            difference = base["mixed"] - base["double"]
            if row.quantity.startswith("restitution"):
                oracle = float(row.reference_value)
                restitution.append({
                    **base, "oracle": oracle, "mixed_error": float(row.relative_error),
                    "double_error": math.nan if twin is None else float(twin["relative_error"]),
                    "difference": difference,
                    "relative_difference": difference / oracle if oracle else math.nan})
            elif row.quantity in PRECISION_QUANTITIES:
                spread = float(row.spread) if twin is None else float(twin["spread"])
                chute.append({**base, "difference": difference, "spread": spread,
                              "verdict": precision_verdict(difference, spread)})
                if row.quantity == "phi":
                    double_wall = math.nan if twin is None else float(twin["wall_seconds"])
                    cost.append({"dt": float(row.dt), "mixed_wall_seconds":
                                 float(row.wall_seconds), "double_wall_seconds": double_wall,
                                 "double_over_mixed": double_wall / float(row.wall_seconds)
                                 if row.wall_seconds and row.wall_seconds > 0 else math.nan})
        rank = {BEYOND: 2, UNRESOLVED: 1, WITHIN: 0}
        verdicts = {q: max((r["verdict"] for r in chute if r["quantity"] == q),
                           key=rank.__getitem__)
                    for q in PRECISION_QUANTITIES if any(r["quantity"] == q for r in chute)}
        ratios = [c["double_over_mixed"] for c in cost if math.isfinite(c["double_over_mixed"])]
        wall_ratio = float(np.median(ratios)) if ratios else math.nan
        out.append({"system": system, "engine": engine, "rows": chute,
                    "restitution": restitution, "verdicts": verdicts, "cost": cost,
                    "double_over_mixed_wall": wall_ratio,
                    "summary": _precision_summary(chute, restitution, wall_ratio)})
    return out


# ---- the study ---------------------------------------------------------------------------------
def run_accuracy_study(preset: str = "smoke", out_dir: str | Path = "out",
                       engines: Sequence[str] | None = None, workers: int | None = None,
                       dask_address: str | None = None) -> Path:
    """Run (or resume) the accuracy study; returns its directory."""
    from bagnold.studies.chute import installed_engines

    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    study_dir = (Path(out_dir) / f"{STUDY}-{preset}").resolve()
    study_dir.mkdir(parents=True, exist_ok=True)
    wanted = list(engines) if engines is not None else sorted(
        {e for p in PRESETS[preset].values() for e in p.engines})
    chosen = sorted(installed_engines([e for e in wanted if e != "reference"]))
    t0 = time.perf_counter()
    jobs, refused = accuracy_jobs(preset, study_dir, chosen)
    # phase 1: the settled states (the replicas perturb them)
    settles = [j for j in jobs if j.labels.get("kind") == "settle"]
    settled = {r.labels["system"]: r for r in run_jobs(settles, workers=workers,
                                                       dask_address=dask_address)}
    replicas = replica_jobs(preset, study_dir, chosen, settled)
    results = run_jobs(jobs + replicas, workers=workers, dask_address=dask_address)
    table = results_table(preset, results, refused)
    table.to_csv(study_dir / "results.csv", index=False)
    recommendation = recommend(table)
    agreement = engines_agree(table)
    (study_dir / "recommendation.json").write_text(
        json.dumps(_finite({"budget": BUDGET, "systems": recommendation,
                            "engines_agree": agreement, "dt_trends": dt_trends(table),
                            "precision": mixed_against_double(table)}),
                   indent=2, default=_json) + "\n")
    write_study_record(study_dir, StudyRecord(
        study=STUDY, preset=preset, engines=tuple(chosen), jobs=len(jobs) + len(replicas),
        wall_seconds=time.perf_counter() - t0,
        job_seconds=float(sum(r.wall_seconds for r in results)),
        jobs_skipped=sum(r.skipped for r in results), workers=workers, dask=dask_address,
        details={
            "systems": sorted(PRESETS[preset]),
            "presets": {name: {k: v for k, v in vars(p).items()}
                        for name, p in PRESETS[preset].items()},
            "replica_perturbation": REPLICA_PERTURBATION,
            "spread_confidence": SPREAD_CONFIDENCE,
            "nominal_order": NOMINAL_ORDER, "paper_dt": PAPER_DT}), default=_json)
    return study_dir


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float as None (strict JSON)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float | np.floating) and not math.isfinite(value):
        return None
    return value


def _json(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
