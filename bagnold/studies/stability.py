"""The stability study: dt and k_n pushed to failure, against the theory and the engine's guard.

Contract: takes a preset (``smoke``, ``quick``, ``paper``) and the engines; for each contact
law (linear, Hertz), integrator (velocity Verlet, Gear) and stiffness k_n (restitution held
fixed: τ_n ∝ k_n^-1/2, as the paper adjusts it), on two small systems --

* ``collision``: two unit spheres meeting head-on at an impact speed v (no gravity), run for
  three contact times; a point is a **blow-up** when the pair leaves with more kinetic
  energy than it brought (the contact is damped, Table I restitution: only the integrator can
  create energy);
* ``pile``: a small dense frictionless pile of a given depth, settled first at a safe dt,
  then run N steps at the probed dt; a **blow-up** is energy beyond what gravity can supply
  (the bound of :class:`bagnold.reference_engine.engine.EnergyGuard`, recomputed from the
  run's files), an overlap beyond ``[run] max_overlap``, a non-finite number in any output,
  or an engine error saying so (LAMMPS: "Lost atoms")

-- it brackets the critical time step dt_crit and bisects it geometrically, one probe per
series per round (each round is one :func:`bagnold.studies.runner.run_jobs` call: parallel,
content-keyed, resumable; a probe's classified outcome is kept in ``outcome.json`` under its
job key, so a rerun re-runs nothing, blow-ups included). Every probe runs with ``[run]
allow_large_dt = true``, so the engine's *run-time* guard is what stops it; whether the scene
would have been refused without that key is checked separately, for the guard verdicts.

The theory (:mod:`bagnold.scene.stability`): a contact linearised at overlap δ is an oscillator
x'' = -ω² x - c x' with ω² = k_n(δ)/m_eff, c = η(δ)/m_eff (linear: k_n, η = k_n τ_n; Hertz: 3/2
k_n f, η = k_n f τ_n, f = sqrt(δ/d)); each integrator's step is a linear map, unstable where
its spectral radius exceeds 1 (:func:`bagnold.scene.stability.spectral_radius`).
``dt_crit_predicted`` is that boundary for a pair of unit spheres (m_eff = 1/2) at the largest
overlap the run reached (Hertz; the linear law's ω does not depend on δ). For the pile a
second prediction, ``dt_crit_network``, takes the highest normal-mode frequency of the
settled pile's contact network (the stiffness matrix of its normal springs, fixed particles
held), which is higher than one pair's: a pile fails at a smaller dt.

Outputs in ``OUT/stability-PRESET/``: ``results.csv`` (one row per probe: ``system, engine,
law, integrator, kn, tau_n, impact_speed, layers, dt, outcome, diverged_quantity,
diverged_value, step, stopped_by, nan_written, refused_by_scene, scene_dt_bound,
dt_crit_predicted, dt_crit_network, max_overlap, ...``), ``boundaries.csv`` (per series the
measured bracket and the predictions), ``energy.csv`` (the long elastic runs' energy against
time), ``verdicts.json`` (the guard judged against the map, and the long runs), ``study.json``.
It reads engines and analysis; it never imports the report.
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold.scene import Scene, SceneError, contact_physics, laws, stability
from bagnold.studies.runner import Job, JobResult, RunPolicy, job_keys, run_jobs

STUDY = "stability"
OUTCOME_FILE = "outcome.json"
# Bumped when classify_run_dir or its limits change: a cached outcome of an older classifier
# is classified again (the run itself is not repeated).
CLASSIFIER_VERSION = 2
STABLE, BLOW_UP, REFUSED, FAILED = "stable", "blow-up", "refused", "failed"
INTEGRATORS = ("velocity-verlet", "gear3")
# Engines that can express each integrator (LAMMPS integrates with velocity Verlet only).
ENGINE_INTEGRATORS = {"reference": INTEGRATORS, "lammps": ("velocity-verlet",),
                      "liggghts": ("velocity-verlet",), "yade": ()}
# The Table I restitution is held as k_n varies: e depends on k_n and τ_n only through
# τ_n sqrt(k_n/m_eff) (linear exactly, Hertz at a given speed scale), so τ_n ∝ k_n^-1/2.
TABLE_I_KN = laws.TABLE_I_KN
PAIR_MASS = 0.5        # m_eff of two unit spheres
PILE_BOX = 5.0         # lx = ly of the pile, in d
PILE_PER_LAYER = 30    # spheres per d of depth in a 5 x 5 box at φ ≈ 0.6: 25 x 0.6/(π/6) ≈ 29
# The scan up from the scene's bound steps dt by this factor until a probe blows up; only
# then is the bracket bisected. A collision's outcome is not monotonic in dt (its energy
# error depends on how the few steps in contact fall), so the first blow-up is looked for on
# this grid rather than bisected from a wide bracket, which could land in a later window.
WIDEN = 1.5
# A point "stable by a wide margin" lies this factor below the measured dt_crit; the guard
# must not refuse it (issue 9).
WIDE_MARGIN = 3.0


@dataclass(frozen=True)
class StabilityPreset:
    kns: tuple[float, ...]
    impact_speeds: tuple[float, ...]
    pile_layers: tuple[float, ...]
    bisections: int               # rounds of bisection after the bracket
    pile_steps: int               # steps of each pile probe
    settle_time: float            # time units of the pile's settling run
    long_steps: int               # steps of the elastic-box run
    long_count: int               # spheres in the elastic box
    engines: tuple[str, ...]
    laws_: tuple[str, ...] = ("linear", "hertz")
    integrators: tuple[str, ...] = INTEGRATORS


PRESETS: dict[str, StabilityPreset] = {
    "smoke": StabilityPreset((TABLE_I_KN,), (0.5, 2.0), (2.0,), 2, 600, 10.0, 2_000, 40,
                             ("reference",)),
    "quick": StabilityPreset((2e4, 6.3e4, 2e5, 6.3e5, 2e6), (0.3, 3.0), (2.0, 8.0), 5, 4_000,
                             20.0,
                             1_000_000, 60, ("reference", "lammps")),
    "paper": StabilityPreset((2e4, 6.3e4, 2e5, 6.3e5, 2e6), (0.1, 1.0, 10.0), (2.0, 8.0, 30.0),
                             8, 20_000, 60.0, 10_000_000, 200, ("reference", "lammps")),
}


# ---- the theory ----------------------------------------------------------------------------
def scaled_tau_n(law: str, kn: float) -> float:
    """τ_n at stiffness k_n with Table I's restitution (τ_n ∝ k_n^-1/2)."""
    return laws.get(law).defaults.tau_n * math.sqrt(TABLE_I_KN / kn)


def critical_dt(integrator: str, omega: float, damping: float) -> float:
    """The smallest dt at which ``integrator``'s map for x'' = -ω² x - c x' has spectral
    radius > 1 (bisection on ρ(dt) - 1 from below the first unstable point found by a
    geometric scan; the maps of :func:`bagnold.scene.stability.spectral_radius`)."""
    scale = min([2.0 / omega] + ([1.0 / damping] if damping > 0 else []))
    grid = scale * np.geomspace(0.05, 20.0, 400)
    radius = [stability.spectral_radius(integrator, omega, damping, dt) for dt in grid]
    unstable = [k for k, r in enumerate(radius) if r > 1.0 + 1e-9]
    if not unstable:
        return math.inf
    k = unstable[0]
    lo, hi = (grid[k - 1] if k else 0.0), grid[k]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if stability.spectral_radius(integrator, omega, damping, mid) > 1.0 + 1e-9:
            hi = mid
        else:
            lo = mid
    return float(hi)


def pair_oscillator(law: str, kn: float, tau_n: float, overlap: float,
                    m_eff: float = PAIR_MASS, d_eff: float = 1.0) -> tuple[float, float]:
    """(ω, c) of one contact linearised at overlap δ (module docstring)."""
    spring, eta, _f = stability._linearised_contact(law, kn, tau_n, m_eff, d_eff,
                                                      max(overlap, 1e-12))
    return math.sqrt(spring / m_eff), eta / m_eff


def predicted_dt_crit(law: str, integrator: str, kn: float, tau_n: float,
                      overlap: float) -> float:
    """dt_crit of a unit-sphere pair at overlap δ (the linear law: any δ)."""
    omega, damping = pair_oscillator(law, kn, tau_n, overlap)
    return critical_dt(integrator, omega, damping)


def network_frequency(positions: np.ndarray, diameters: np.ndarray, masses: np.ndarray,
                      fixed: np.ndarray, box: tuple[float, float], dimension: int, law: str,
                      kn: float, tau_n: float) -> tuple[float, float, int]:
    """(ω_max, c/ω² ratio, contacts) of a packing's normal-spring network.

    The stiffness matrix K = Σ_contacts k_n(δ_ij) n nᵀ (the spring of each contact's normal
    force at its overlap; fixed particles held in place, so they add to the diagonal only;
    periodic in x, and in y in 3D), and ω_max² the largest eigenvalue of M^-1/2 K M^-1/2.
    The damping of the paper's laws is proportional to the spring contact by contact (linear:
    η = τ_n k, Hertz: η = 2/3 τ_n k), so the modes decouple with c = (η/k) ω²; the ratio is
    returned with ω_max. The preload's geometric stiffness (F/d per contact, ~δ k) is left out.
    """
    mobile = np.flatnonzero(~fixed)
    index = -np.ones(len(positions), dtype=int)
    index[mobile] = np.arange(len(mobile))
    dims = 3 if dimension == 3 else 2
    axes = [0, 1, 2] if dimension == 3 else [0, 2]
    size = dims * len(mobile)
    stiffness = np.zeros((size, size))
    ratio = 0.0
    contacts = 0
    for a in range(len(positions)):
        delta = positions[a + 1:] - positions[a]
        delta[:, 0] -= box[0] * np.round(delta[:, 0] / box[0])
        if dimension == 3:
            delta[:, 1] -= box[1] * np.round(delta[:, 1] / box[1])
        dist = np.linalg.norm(delta, axis=1)
        reach = 0.5 * (diameters[a] + diameters[a + 1:])
        for off in np.flatnonzero(dist < reach):
            b = a + 1 + off
            if fixed[a] and fixed[b]:
                continue
            d_eff = contact_physics.effective_diameter(diameters[a], diameters[b])
            overlap = float(reach[off] - dist[off])
            m_eff = contact_physics.effective_mass(masses[a], None if fixed[b] else masses[b]) \
                if not fixed[a] else masses[b]
            spring, eta, _f = stability._linearised_contact(law, kn, tau_n, m_eff, d_eff,
                                                              overlap)
            ratio = max(ratio, eta / spring if spring > 0 else 0.0)
            n = (delta[off] / dist[off])[axes]
            block = spring * np.outer(n, n)
            for p, q, sign in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
                if fixed[p] or fixed[q]:
                    continue
                i, j = index[p] * dims, index[q] * dims
                stiffness[i:i + dims, j:j + dims] += sign * block
            contacts += 1
    if not contacts:
        return 0.0, 0.0, 0
    scale = 1.0 / np.sqrt(np.repeat(masses[mobile], dims))
    dynamical = stiffness * scale[:, None] * scale[None, :]
    top = float(np.linalg.eigvalsh(dynamical)[-1])
    return math.sqrt(max(top, 0.0)), ratio, contacts


# ---- the classifier -------------------------------------------------------------------------
@dataclass
class Outcome:
    """How one probe ended, read from its run directory."""

    outcome: str                      # stable / blow-up / refused / failed
    diverged_quantity: str = ""       # e.g. "kinetic_energy", "max_overlap", "positions"
    diverged_value: float | None = None
    step: int | None = None           # the step at which it was detected
    stopped_by: str = ""              # the engine's guard that stopped it, "" when none did
    nan_written: bool = False         # a non-finite number in a written output file
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_ENERGY_RUNAWAY = re.compile(r"energy runaway at step (\d+): kinetic \+ rotational energy "
                             r"(\S+) exceeds")
_OVERLAP = re.compile(r"maximum overlap (\S+) exceeds the bound (\S+) at step (\d+)")
_NON_FINITE = re.compile(r"non-finite state of particle id \d+ at step (\d+)")
_LOST = re.compile(r"Lost atoms: original (\d+) current (\d+)", re.IGNORECASE)
_STEP = re.compile(r"step (\d+)")


def _non_finite_in_outputs(run_dir: Path) -> tuple[str, int | None] | None:
    """The first output (series.csv column, snapshot or final state array) holding a NaN or
    an infinity, with its step; None when every written number is finite."""
    from bagnold.rundir import Snapshot, list_snapshots

    series_file = run_dir / "series.csv"
    if series_file.exists():
        series = pd.read_csv(series_file)
        numeric = series.select_dtypes("number")
        bad = ~np.isfinite(numeric.to_numpy(dtype=float))
        if bad.any():
            row, col = np.argwhere(bad)[0]
            return f"series.csv:{numeric.columns[col]}", int(series["step"].iloc[row])
    for path in list_snapshots(run_dir):
        snap = Snapshot.load(path)
        for name in ("positions", "velocities", "angular_velocities", "contact_force"):
            if not np.all(np.isfinite(getattr(snap, name))):
                return f"{path.name}:{name}", int(snap.step)
    final = run_dir / "final_state.csv"
    if final.exists():
        table = pd.read_csv(final).select_dtypes("number")
        if not np.all(np.isfinite(table.to_numpy(dtype=float))):
            return "final_state.csv", None
    return None


def classify_run_dir(run_dir: str | Path, *, max_overlap: float,
                     energy_limit: Callable[[np.ndarray], np.ndarray] | None = None,
                     final_energy_limit: float | None = None,
                     mechanical_energy: Callable[[Any], float] | None = None,
                     mechanical_energy_limit: float | None = None) -> Outcome:
    """Classify a run directory as stable or blow-up (or failed: an engine error that is not
    a blow-up), from its files alone -- any engine's.

    In order: a non-finite number in any written output (``nan_written``); the engine's own
    stop (``failure.json`` or the summary's ``failure``: energy runaway, overlap beyond its
    bound, a non-finite state, LAMMPS's lost atoms); then the series: an overlap beyond
    ``max_overlap``, kinetic + rotational energy beyond ``energy_limit(time)`` anywhere, or
    beyond ``final_energy_limit`` at the end; last, ``mechanical_energy(snapshot)`` (kinetic +
    potential + elastic) of the last snapshot beyond ``mechanical_energy_limit``. A run with
    none of these is stable.
    """
    from bagnold.rundir import read_summary

    run_dir = Path(run_dir)
    try:
        summary = read_summary(run_dir)
    except (FileNotFoundError, ValueError):
        summary = {}
    message = ""
    failure_file = run_dir / "failure.json"
    if failure_file.exists():
        message = json.loads(failure_file.read_text()).get("message", "")
    message = message or (summary.get("failure") or "")
    error_file = run_dir / "job_error.txt"
    if not message and error_file.exists():
        message = error_file.read_text().strip().splitlines()[-1]
    corrupt = _non_finite_in_outputs(run_dir)
    result: Outcome | None = None
    if (m := _ENERGY_RUNAWAY.search(message)):
        result = Outcome(BLOW_UP, "kinetic_energy", float(m.group(2)), int(m.group(1)),
                         "energy guard", detail=message)
    elif (m := _OVERLAP.search(message)):
        value = float(m.group(1))
        quantity = "max_overlap" if math.isfinite(value) else "overlap (non-finite)"
        result = Outcome(BLOW_UP, quantity, value, int(m.group(3)), "overlap bound",
                         detail=message)
    elif (m := _NON_FINITE.search(message)):
        result = Outcome(BLOW_UP, "state (non-finite)", math.nan, int(m.group(1)),
                         "non-finite check", detail=message)
    elif (m := _LOST.search(message)):
        step = _STEP.search(message)
        result = Outcome(BLOW_UP, "lost atoms", float(int(m.group(1)) - int(m.group(2))),
                         int(step.group(1)) if step else None, "engine (lost atoms)",
                         detail=message)
    if corrupt is not None:
        where, step = corrupt
        if result is None:
            result = Outcome(BLOW_UP, where, math.nan, step, "", detail=message)
        result.nan_written = True
        result.detail = f"{result.detail}; non-finite number written in {where}".lstrip("; ")
        return result
    if result is not None:
        return result
    series_file = run_dir / "series.csv"
    if series_file.exists():
        series = pd.read_csv(series_file)
        overlap = series["max_overlap"].to_numpy(dtype=float)
        if len(overlap) and np.max(overlap) > max_overlap:
            k = int(np.argmax(overlap > max_overlap))
            return Outcome(BLOW_UP, "max_overlap", float(overlap[k]),
                           int(series["step"].iloc[k]), detail=message)
        energy = (series["kinetic_energy"] + series["rotational_energy"]).to_numpy(float)
        if energy_limit is not None and len(energy):
            limit = energy_limit(series["time"].to_numpy(dtype=float))
            over = energy > limit
            if over.any():
                k = int(np.argmax(over))
                return Outcome(BLOW_UP, "kinetic_energy", float(energy[k]),
                               int(series["step"].iloc[k]), detail=message)
        if final_energy_limit is not None and len(energy) and energy[-1] > final_energy_limit:
            return Outcome(BLOW_UP, "kinetic_energy", float(energy[-1]),
                           int(series["step"].iloc[-1]), detail=message)
    if mechanical_energy is not None and mechanical_energy_limit is not None and not message:
        from bagnold.rundir import Snapshot, list_snapshots

        snapshots = list_snapshots(run_dir)
        if snapshots:
            last = Snapshot.load(snapshots[-1])
            value = mechanical_energy(last)
            if value > mechanical_energy_limit:
                return Outcome(BLOW_UP, "mechanical_energy", float(value), int(last.step),
                               detail=f"mechanical energy {value:.6g} above "
                                      f"{mechanical_energy_limit:.6g}")
    if message:
        return Outcome(FAILED, detail=message)
    if not summary:
        return Outcome(FAILED, detail="no summary.json: the run did not start")
    return Outcome(STABLE, step=int(summary.get("steps", 0)))


def gravity_energy_limit(k0: float, mobile_mass: float, g: float, factor: float = 2.0
                         ) -> Callable[[np.ndarray], np.ndarray]:
    """``factor`` times the most kinetic + rotational energy gravity can supply from K0 in a
    dissipative packing: (sqrt(K0) + g t sqrt(M/2))² (the derivation is
    :class:`bagnold.reference_engine.engine.EnergyGuard`'s; factor 2 is its threshold)."""

    def limit(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return factor * (math.sqrt(k0) + g * (t - t[0]) * math.sqrt(0.5 * mobile_mass)) ** 2

    return limit


# ---- the scenes ---------------------------------------------------------------------------
def _contact(law: str, kn: float, friction: bool = False) -> dict[str, Any]:
    return {"law": law, "kn": kn, "tau_n": scaled_tau_n(law, kn),
            "mu": laws.TABLE_I_MU if friction else 0.0}


def collision_scene(law: str, integrator: str, kn: float, speed: float, dt: float,
                    allow_large_dt: bool = True) -> Scene:
    """Two unit spheres touching at t = 0, approaching at ``speed`` (no gravity)."""
    tau_n = scaled_tau_n(law, kn)
    contact_time = laws.get(law).collision(kn, tau_n, PAIR_MASS, speed).contact_time
    steps = max(int(math.ceil(3.0 * contact_time / dt)), 12)
    return Scene.from_dict({
        "name": "collision", "dimension": 3, "seed": 1, "box": {"lx": 20.0, "ly": 20.0},
        "gravity": {"g": 0.0, "tilt_deg": 0.0}, "contact": _contact(law, kn),
        "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": speed / 2},
                      {"x": 6.0, "y": 5.0, "z": 5.0, "vx": -speed / 2}],
        "run": {"dt": dt, "steps": steps, "integrator": integrator, "sample_every": steps,
                "series_every": 1, "allow_large_dt": allow_large_dt},
    })


def pile_scene(law: str, integrator: str, kn: float, layers: float, dt: float, steps: int,
               state_file: Path | None, allow_large_dt: bool = True) -> Scene:
    """A frictionless pile ``layers`` d deep on a rough fixed bottom, 5 x 5 d, at rest."""
    data: dict[str, Any] = {
        "name": "pile", "dimension": 3, "seed": 1, "box": {"lx": PILE_BOX, "ly": PILE_BOX},
        "gravity": {"tilt_deg": 0.0}, "contact": _contact(law, kn),
        "run": {"dt": dt, "steps": steps, "integrator": integrator,
                "sample_every": steps, "series_every": max(steps // 100, 1),
                "allow_large_dt": allow_large_dt},
    }
    if state_file is None:
        data["bottom"] = {"kind": "rough-rcp", "diameter": 1.0}
        data["fill"] = {"count": int(round(PILE_PER_LAYER * layers)), "packing_fraction": 0.35}
    else:
        data["init"] = {"state_file": str(state_file)}
    return Scene.from_dict(data)


def refused_by_scene(scene: Scene) -> tuple[bool, float]:
    """Whether the same scene without ``allow_large_dt`` is refused, and its dt bound."""
    data = scene.to_dict()
    data["run"]["allow_large_dt"] = False
    bound = scene.time_step_bound().dt_max
    try:
        Scene.from_dict(data)
    except SceneError:
        return True, bound
    return False, bound


# ---- series and bisection -------------------------------------------------------------------
@dataclass
class Series:
    """One boundary to find: a system x engine x law x integrator x k_n x (speed | depth)."""

    system: str
    engine: str
    law: str
    integrator: str
    kn: float
    parameter: float               # impact speed (collision) or depth in d (pile)
    predicted: float               # first guess of dt_crit, for the bracket
    scene_bound: float             # the largest dt the scene accepts without allow_large_dt
    lo: float | None = None        # largest dt found stable
    hi: float | None = None        # smallest dt found blowing up
    probes: list[float] = field(default_factory=list)
    bisected: int = 0              # probes made inside a bracket
    settle: str | None = None      # name of the pile's settling job

    @property
    def tag(self) -> str:
        what = "v" if self.system == "collision" else "depth"
        return (f"{self.system}/{self.engine}/{self.law}/{self.integrator}/kn{self.kn:g}/"
                f"{what}{self.parameter:g}")

    def next_dt(self) -> float | None:
        """The next probe: first the scene's own bound (the largest dt it accepts, which must
        be stable), then up by WIDEN until a probe blows up, then the bracket's geometric
        midpoint."""
        if self.lo is None and self.hi is None:
            return self.scene_bound
        if self.hi is None:
            return self.lo * WIDEN if self.lo * WIDEN <= self.predicted * 64 else None
        if self.lo is None:
            return self.hi / WIDEN if self.hi / WIDEN >= self.predicted / 256 else None
        return math.sqrt(self.lo * self.hi)


def _probe_dir(study_dir: Path, series: Series, dt: float) -> Path:
    return study_dir / series.tag.replace("/", "-") / f"dt{dt:.6g}"


# The settling run damps SETTLE_DAMPING x harder than the probes (restitution ~0.1 instead of
# Table I's ~0.9): a frictionless pile of Table I restitution is a granular gas that cools
# over hundreds of time units. The stiffness, and so the static overlaps, are the probes'.
SETTLE_DAMPING = 20.0


def _settle_job(study_dir: Path, law: str, kn: float, layers: float, time_units: float
                ) -> Job:
    def scene_at(dt: float, steps: int, allow: bool) -> Scene:
        data = pile_scene(law, "velocity-verlet", kn, layers, dt, steps, None, allow).to_dict()
        data["contact"]["tau_n"] *= SETTLE_DAMPING
        return Scene.from_dict(data)

    # a safe dt: half the settling scene's own bound
    dt = 0.5 * scene_at(1e-9, 1, True).time_step_bound().dt_max
    steps = int(math.ceil(time_units / dt))
    scene = scene_at(dt, steps, False)
    name = f"settle/{law}/kn{kn:g}/depth{layers:g}"
    return Job(name, "reference", scene, study_dir / "settle" / name.replace("/", "-"),
               RunPolicy(steps, steps, 0, False), labels={"system": "pile", "role": "settle"},
               analyze=False)


def _probe_job(study_dir: Path, series: Series, dt: float, preset: StabilityPreset,
               settle: Job | None) -> Job:
    run_dir = _probe_dir(study_dir, series, dt)
    if series.system == "collision":
        scene = collision_scene(series.law, series.integrator, series.kn, series.parameter, dt)
        depends = None
    else:
        assert settle is not None
        scene = pile_scene(series.law, series.integrator, series.kn, series.parameter, dt,
                           preset.pile_steps, Path(settle.run_dir) / "final_state.csv")
        depends = settle.name
    steps = scene.run.steps
    labels = {"system": series.system, "engine": series.engine, "law": series.law,
              "integrator": series.integrator, "kn": series.kn, "dt": dt,
              "series": series.tag}
    return Job(f"{series.tag}/dt{dt:.6g}", series.engine, scene, run_dir,
               RunPolicy(steps, steps, 0, False), depends_on=depends, labels=labels,
               analyze=False)


def _probe_outcome(job: Job, result: JobResult | None, key: str, series: Series,
                   settle_final: dict[str, Any] | None) -> dict[str, Any]:
    """The probe's row: its classified outcome (cached in ``outcome.json`` under its key)."""
    cache = Path(job.run_dir) / OUTCOME_FILE
    if _cached(cache, key):
        return json.loads(cache.read_text())["row"]
    scene = job.scene
    if result is not None and result.status == "unsupported":
        outcome = Outcome(REFUSED, detail=result.reason)
    elif series.system == "collision":
        speed = series.parameter
        k0 = 0.5 * 2 * (speed / 2) ** 2   # two unit masses at ±v/2
        outcome = classify_run_dir(job.run_dir, max_overlap=scene.run.max_overlap,
                                   final_energy_limit=k0)
    else:
        assert settle_final is not None
        # K0 counts the stored elastic energy, which the pile may turn into motion (the
        # engine's EnergyGuard counts it too)
        start = settle_final["mechanical_energy"]
        k0 = start["kinetic"] + start["rotational"] + start["elastic"]
        limit = gravity_energy_limit(k0, settle_final["mobile_mass"], 1.0)
        # A damped pile's mechanical energy can only fall; a stable step misreports it by at
        # most the energy stored in its contacts ((ω dt)²/4 of it, <= 1 at the limit) plus
        # the kinetic energy it has: a rise beyond that was made by the integrator.
        allowed = start["total"] + start["elastic"] + start["kinetic"] + start["rotational"]
        outcome = classify_run_dir(
            job.run_dir, max_overlap=scene.run.max_overlap, energy_limit=limit,
            mechanical_energy=lambda snap: snapshot_energy(snap, series.kn, series.law)["total"],
            mechanical_energy_limit=allowed)
    refused, bound = refused_by_scene(scene)
    reached = _largest_overlap(Path(job.run_dir))
    row = {
        "system": series.system, "engine": series.engine, "law": series.law,
        "integrator": series.integrator, "kn": series.kn, "tau_n": scene.contact.tau_n,
        "impact_speed": series.parameter if series.system == "collision" else math.nan,
        "layers": series.parameter if series.system == "pile" else math.nan,
        "dt": scene.run.dt, "steps": scene.run.steps, **outcome.to_dict(),
        "refused_by_scene": refused, "scene_dt_bound": bound, "max_overlap": reached,
        "job_status": result.status if result is not None else "",
        "wall_seconds": result.wall_seconds if result is not None else math.nan,
        "run_dir": str(job.run_dir),
    }
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps({"key": key, "classifier": CLASSIFIER_VERSION, "row": row},
                                indent=2, default=_json) + "\n")
    return row


def _largest_overlap(run_dir: Path) -> float:
    try:
        series = pd.read_csv(run_dir / "series.csv")
    except (FileNotFoundError, pd.errors.EmptyDataError):
        return math.nan
    values = series["max_overlap"].to_numpy(dtype=float)
    values = values[np.isfinite(values)]
    return float(values.max()) if len(values) else math.nan


def _settled(job: Job, law: str, kn: float) -> dict[str, Any]:
    """The settled pile: its kinetic energy, mobile mass, deepest overlap, network ω_max."""
    from bagnold.rundir import read_summary
    from bagnold.scene.generate import read_state_file

    run_dir = Path(job.run_dir)
    cache = run_dir / "settled.json"
    if cache.exists():
        return json.loads(cache.read_text())
    from bagnold.rundir import Snapshot, list_snapshots

    summary = read_summary(run_dir)
    state = read_state_file(run_dir / "final_state.csv")
    masses = state.masses(3, job.scene.inertia)
    # the probes' damping (the settling run's is SETTLE_DAMPING x harder)
    omega, ratio, contacts = network_frequency(
        state.positions, state.diameters, masses, state.fixed, (PILE_BOX, PILE_BOX), 3, law,
        kn, scaled_tau_n(law, kn))
    last = Snapshot.load(list_snapshots(run_dir)[-1])
    settled = {"k0": float(summary["kinetic_energy"] + summary["rotational_energy"]),
               "mobile_mass": float(masses[~state.fixed].sum()),
               "max_overlap": float(summary["max_overlap"]), "omega_network": omega,
               "damping_ratio_network": ratio, "network_contacts": contacts,
               "mechanical_energy": snapshot_energy(last, kn, law)}
    cache.write_text(json.dumps(settled, indent=2) + "\n")
    return settled


def build_series(preset: StabilityPreset, engines: set[str]) -> list[Series]:
    out: list[Series] = []
    for engine in sorted(engines, key=lambda e: (e != "reference", e)):
        for law in preset.laws_:
            for integrator in preset.integrators:
                if integrator not in ENGINE_INTEGRATORS.get(engine, ()):
                    continue
                for kn in preset.kns:
                    tau_n = scaled_tau_n(law, kn)
                    for speed in preset.impact_speeds:
                        overlap = laws.get(law).collision(kn, tau_n, PAIR_MASS,
                                                          speed).max_overlap
                        bound = collision_scene(law, integrator, kn, speed, 1e-9
                                                ).time_step_bound().dt_max
                        out.append(Series("collision", engine, law, integrator, kn, speed,
                                          predicted_dt_crit(law, integrator, kn, tau_n,
                                                            overlap), bound))
                    for layers in preset.pile_layers:
                        # first guess: a pair at the overlap of the pile's weight on one
                        # contact, m g layers (Hertz); refined after the settling run
                        weight = layers * 1.0
                        overlap = (weight / kn) ** (2 / 3) if law == "hertz" else weight / kn
                        bound = pile_scene(law, integrator, kn, layers, 1e-9, 1, None
                                           ).time_step_bound().dt_max
                        out.append(Series("pile", engine, law, integrator, kn, layers,
                                          predicted_dt_crit(law, integrator, kn, tau_n,
                                                            overlap), bound))
    return out


# ---- the long elastic run ---------------------------------------------------------------------
def elastic_box_scene(integrator: str, steps: int, count: int) -> Scene:
    """An undamped elastic box (τ_n = 0, μ = 0, linear k_n = 2e5) of spheres falling onto a
    fixed rough bottom and bouncing for ever: total energy is conserved exactly."""
    samples = 200 if steps >= 200 else steps
    return Scene.from_dict({
        "name": "elastic-box", "dimension": 3, "seed": 2,
        "box": {"lx": PILE_BOX, "ly": PILE_BOX}, "gravity": {"tilt_deg": 0.0},
        "contact": {"law": "linear", "kn": TABLE_I_KN, "tau_n": 0.0, "mu": 0.0},
        "bottom": {"kind": "rough-rcp", "diameter": 1.0},
        "fill": {"count": count, "packing_fraction": 0.1},
        "run": {"dt": 1e-4, "steps": steps, "integrator": integrator,
                "sample_every": max(steps // samples, 1),
                "series_every": max(steps // samples, 1),
                "checkpoint_every": max(steps // 10, 1)},
    })


def snapshot_energy(snap: Any, kn: float, law: str) -> dict[str, float]:
    """Total energy of a snapshot from its particles alone (any engine): kinetic +
    rotational + gravitational (g along the snapshot's gravity) + elastic of every
    overlapping pair (linear ½ k_n δ², Hertz 2/5 k_n δ^{5/2}/sqrt(d_eff), Eq 5 with τ_n = 0),
    brute force over all pairs, periodic in x and y."""
    mobile = ~np.asarray(snap.fixed, dtype=bool)
    m = np.asarray(snap.masses)
    v = np.asarray(snap.velocities)
    kinetic = float(0.5 * np.sum(m[mobile] * np.sum(v[mobile] ** 2, axis=1)))
    d = np.asarray(snap.diameters)
    inertia = 0.1 * m * d ** 2
    w = np.asarray(snap.angular_velocities)
    rotational = float(0.5 * np.sum(inertia[mobile] * np.sum(w[mobile] ** 2, axis=1)))
    tilt = math.radians(snap.tilt_deg)
    g_vec = snap.gravity * np.array([math.sin(tilt), 0.0, -math.cos(tilt)])
    x = np.asarray(snap.positions)
    gravitational = float(-np.sum(m[mobile] * (x[mobile] @ g_vec)))
    elastic = 0.0
    lx, ly = snap.box
    for a in range(len(x)):
        delta = x[a + 1:] - x[a]
        delta[:, 0] -= lx * np.round(delta[:, 0] / lx)
        delta[:, 1] -= ly * np.round(delta[:, 1] / ly)
        dist = np.linalg.norm(delta, axis=1)
        reach = 0.5 * (d[a] + d[a + 1:])
        overlap = np.where((dist < reach) & ~(snap.fixed[a] & snap.fixed[a + 1:]),
                           reach - dist, 0.0)
        if law == "linear":
            elastic += float(np.sum(0.5 * kn * overlap ** 2))
        else:
            d_eff = d[a] * d[a + 1:] / (d[a] + d[a + 1:])
            elastic += float(np.sum(0.4 * kn * overlap ** 2.5 / np.sqrt(d_eff)))
    return {"step": int(snap.step), "time": float(snap.time), "kinetic": kinetic,
            "rotational": rotational, "gravitational": gravitational, "elastic": elastic,
            "total": kinetic + rotational + gravitational + elastic}


def energy_bound(kn: float, dt: float) -> float:
    """Velocity Verlet's energy error bound, relative to the mean kinetic energy: (ω dt)²,
    ω = sqrt(k_n/m_eff) of a mobile pair. The scheme conserves a shadow energy H̃ that differs
    from E by (ω dt)²/4 of the energy stored in each contact at that moment (harmonic
    oscillator: H̃ = ½v² + ½ω²x²(1 - (ω dt)²/4)); stored contact energy never exceeds the
    kinetic energy brought in, so |E - H̃| <= (ω dt)²/4 E_kin and, with no drift of H̃,
    |E(t) - E(0)| <= (ω dt)²/2 E_kin. The bound takes twice that: the kink of the force at
    contact onset adds a per-collision error of the same order whose sign is random."""
    return (math.sqrt(kn / PAIR_MASS) * dt) ** 2


def energy_drift(energies: pd.DataFrame) -> dict[str, float]:
    """Largest excursion of E(t) - E(0) and the drift (least-squares slope x duration), both
    relative to the mean kinetic energy."""
    scale = float(energies["kinetic"].mean())
    rel = (energies["total"] - energies["total"].iloc[0]) / scale
    t = energies["time"].to_numpy(dtype=float)
    slope = float(np.polyfit(t, rel.to_numpy(), 1)[0]) if len(t) > 2 else math.nan
    return {"max_excursion": float(np.max(np.abs(rel))),
            "drift": slope * float(t[-1] - t[0]) if len(t) > 2 else math.nan,
            "mean_kinetic": scale}


# ---- the study ----------------------------------------------------------------------------
def _json(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _installed(engines: Sequence[str] | None, preset: StabilityPreset) -> set[str]:
    from bagnold.adapters import list_engines

    infos = {info["name"]: info for info in list_engines()}
    wanted = set(preset.engines if engines is None else engines) | {"reference"}
    chosen = set()
    for name in sorted(wanted):
        if name not in infos:
            raise ValueError(f"engine {name!r} is not one of {sorted(infos)}")
        if not ENGINE_INTEGRATORS.get(name):
            print(f"study: skipping {name}: no integrator of this study", file=sys.stderr)
        elif infos[name]["available"]:
            chosen.add(name)
        else:
            print(f"study: skipping {name}: {infos[name]['reason']}", file=sys.stderr)
    return chosen


def run_stability_study(preset: str = "smoke", out_dir: str | Path = "out",
                        engines: Sequence[str] | None = None, workers: int | None = None,
                        dask_address: str | None = None) -> Path:
    """Run (or resume) the stability study; returns its directory."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    p = PRESETS[preset]
    study_dir = (Path(out_dir) / f"{STUDY}-{preset}").resolve()
    study_dir.mkdir(parents=True, exist_ok=True)
    chosen = _installed(engines, p)
    t0 = time.perf_counter()
    all_series = build_series(p, chosen)
    # Round 0: the piles settle and the elastic boxes run (long), with the first probes of
    # the collisions beside them.
    settle_jobs: dict[tuple[str, float, float], Job] = {}
    for s in all_series:
        if s.system == "pile":
            k = (s.law, s.kn, s.parameter)
            if k not in settle_jobs:
                settle_jobs[k] = _settle_job(study_dir, s.law, s.kn, s.parameter,
                                             p.settle_time)
            s.settle = settle_jobs[k].name
    long_jobs = []
    for engine in sorted(chosen):
        for integrator in ENGINE_INTEGRATORS[engine]:
            if integrator not in p.integrators:
                continue
            scene = elastic_box_scene(integrator, p.long_steps, p.long_count)
            name = f"elastic-box/{engine}/{integrator}"
            long_jobs.append(Job(name, engine, scene,
                                 study_dir / "elastic-box" / f"{engine}-{integrator}",
                                 RunPolicy(p.long_steps, p.long_steps, 0, False),
                                 labels={"system": "elastic-box"}, analyze=False))
    results: list[JobResult] = list(run_jobs(list(settle_jobs.values()) + long_jobs,
                                             workers=workers, dask_address=dask_address))
    settle_by_name = {j.name: j for j in settle_jobs.values()}
    settled: dict[str, dict[str, Any]] = {}
    for r in results:
        if r.name in settle_by_name:
            if r.status != "done":
                raise RuntimeError(f"the pile could not settle ({r.name}): {r.reason}")
            job = settle_by_name[r.name]
            settled[r.name] = _settled(job, job.scene.contact.law, job.scene.contact.kn)
    for s in all_series:  # refine the first guess with the settled pile's deepest overlap
        if s.system == "pile" and s.settle is not None:
            s.predicted = predicted_dt_crit(s.law, s.integrator, s.kn, scaled_tau_n(s.law, s.kn),
                                            settled[s.settle]["max_overlap"])
    rows: list[dict[str, Any]] = []
    rounds = 0
    while True:
        todo: list[tuple[Series, Job]] = []
        for s in all_series:
            if s.lo is not None and s.hi is not None and s.bisected >= p.bisections:
                continue
            dt = s.next_dt()
            if dt is None or dt in s.probes:
                continue
            todo.append((s, _probe_job(study_dir, s, dt, p,
                                       settle_by_name.get(s.settle or ""))))
        if not todo:
            break
        rounds += 1
        jobs = [job for _, job in todo]
        keys = job_keys(jobs + list(settle_jobs.values()))
        cached = {job.name for job in jobs
                  if _cached(Path(job.run_dir) / OUTCOME_FILE, keys[job.name])}
        needed = [job for job in jobs if job.name not in cached]
        deps = [settle_by_name[n] for n in {j.depends_on for j in needed if j.depends_on}]
        ran = {r.name: r for r in run_jobs(deps + needed, workers=workers,
                                           dask_address=dask_address)} if needed else {}
        results += [r for r in ran.values() if r.name not in settle_by_name]
        for s, job in todo:
            row = _probe_outcome(job, ran.get(job.name), keys[job.name], s,
                                 settled.get(s.settle or ""))
            if s.lo is not None and s.hi is not None:
                s.bisected += 1
            s.probes.append(job.scene.run.dt)
            if row["outcome"] == STABLE:
                s.lo = max(s.lo or 0.0, row["dt"])
            elif row["outcome"] == BLOW_UP:
                s.hi = min(s.hi or math.inf, row["dt"])
            else:  # refused or failed: nothing to bisect
                s.lo = s.hi = math.nan
                s.bisected = p.bisections
            row["series"] = s.tag
            rows.append(row)
    table = pd.DataFrame(rows)
    boundaries = boundary_table(all_series, table, settled)
    table = table.merge(boundaries[["series", "dt_crit_predicted", "dt_crit_network",
                                    "dt_crit_measured"]], on="series", how="left")
    table.to_csv(study_dir / "results.csv", index=False)
    boundaries.to_csv(study_dir / "boundaries.csv", index=False)
    energies, long_summary = long_run_table(long_jobs)
    energies.to_csv(study_dir / "energy.csv", index=False)
    verdicts = guard_verdicts(table, boundaries) + long_run_verdicts(long_summary)
    (study_dir / "verdicts.json").write_text(json.dumps(verdicts, indent=2, default=_json)
                                             + "\n")
    (study_dir / "study.json").write_text(json.dumps({
        "study": STUDY, "preset": preset, "engines": sorted(chosen), "rounds": rounds,
        "jobs": len(settle_jobs) + len(long_jobs) + len(rows), "probes": len(rows),
        "wall_seconds": time.perf_counter() - t0,
        "job_seconds": float(sum(r.wall_seconds for r in results)),
        "jobs_skipped": sum(r.skipped for r in results), "workers": workers,
        "dask": dask_address, "command": " ".join(sys.argv),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"), "wide_margin": WIDE_MARGIN,
        "scene_margin": stability.MARGIN, "long_runs": long_summary,
        "preset_settings": asdict(p),
    }, indent=2, default=_json) + "\n")
    return study_dir


def _cached(path: Path, key: str) -> bool:
    """Whether ``path`` holds the outcome of this job, classified by this classifier."""
    try:
        stored = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return False
    return stored.get("key") == key and stored.get("classifier") == CLASSIFIER_VERSION


def boundary_table(all_series: Sequence[Series], table: pd.DataFrame,
                   settled: dict[str, dict[str, Any]]) -> pd.DataFrame:
    """Per series: the measured bracket [lo, hi], its geometric midpoint, and the predictions
    (pair at the largest overlap reached by a stable probe; the pile's network)."""
    rows = []
    for s in all_series:
        own = table[table["series"] == s.tag] if len(table) else table
        tau_n = scaled_tau_n(s.law, s.kn)
        stable = own[own["outcome"] == STABLE] if len(own) else own
        overlaps = stable["max_overlap"].dropna() if len(stable) else pd.Series(dtype=float)
        if s.system == "pile" and s.settle in settled:
            overlap = max(settled[s.settle]["max_overlap"],
                          float(overlaps.max()) if len(overlaps) else 0.0)
        else:
            overlap = float(overlaps.max()) if len(overlaps) else math.nan
        if not math.isfinite(overlap):
            overlap = laws.get(s.law).collision(s.kn, tau_n, PAIR_MASS, s.parameter
                                                ).max_overlap if s.system == "collision" \
                else 1e-3
        predicted = predicted_dt_crit(s.law, s.integrator, s.kn, tau_n, overlap)
        network = math.nan
        if s.system == "pile" and s.settle in settled:
            info = settled[s.settle]
            omega = info["omega_network"]
            if omega > 0:
                network = critical_dt(s.integrator, omega,
                                      info["damping_ratio_network"] * omega ** 2)
        measured = math.sqrt(s.lo * s.hi) if s.lo is not None and s.hi is not None \
            else math.nan
        rows.append({"series": s.tag, "system": s.system, "engine": s.engine, "law": s.law,
                     "integrator": s.integrator, "kn": s.kn, "tau_n": tau_n,
                     "impact_speed": s.parameter if s.system == "collision" else math.nan,
                     "layers": s.parameter if s.system == "pile" else math.nan,
                     "dt_stable": s.lo, "dt_blow_up": s.hi, "dt_crit_measured": measured,
                     "overlap_reached": overlap, "dt_crit_predicted": predicted,
                     "dt_crit_network": network,
                     "measured_over_predicted": measured / predicted,
                     "measured_over_network": measured / network if network else math.nan,
                     "probes": len(own)})
    return pd.DataFrame(rows)


def guard_verdicts(table: pd.DataFrame, boundaries: pd.DataFrame) -> list[dict[str, Any]]:
    """The engine's guard judged against the map (issue 9), one verdict per rule and engine:

    0. ``every dt the scene accepts is stable``: each series' first probe is the scene's own
       bound (the largest dt it accepts); it, and any other accepted point, must be stable;
    1. ``every blow-up refused or stopped``: each blow-up point is refused by the scene (dt
       above its bound) or, with ``allow_large_dt``, stopped by the run guard;
    2. ``no non-finite output``: no blow-up wrote a NaN or infinity into any file;
    3. ``run guard stops every divergence``: with ``allow_large_dt``, every pile blow-up the
       independent classifier found diverging (energy beyond gravity's supply, overlap beyond
       its bound, a non-finite number) was stopped by the engine itself; and ``run guard sees
       bounded energy creation``: the same for a rise of mechanical energy that stays bounded
       (a collision's energy gain is not judged here: the scene's refusal is its only guard);
    4. ``no refusal far inside the boundary``: no point WIDE_MARGIN x below the measured
       dt_crit is refused (reported with the ratio of measured dt_crit to the scene's bound).
    """
    out: list[dict[str, Any]] = []
    if not len(table):
        return out

    def add(rule: str, engine: str, ok: bool, violations: list[str], checked: int,
            note: str = "") -> None:
        out.append({"claim": rule, "engine": engine,
                    "verdict": "holds" if ok else "violated", "checked": checked,
                    "violations": violations[:20], "violation_count": len(violations),
                    "reason": note or (f"{checked} point(s) checked, none violate" if ok else
                                       f"{len(violations)} of {checked} violate: "
                                       + "; ".join(violations[:3]))})

    for engine, group in table.groupby("engine"):
        accepted = group[~group["refused_by_scene"].astype(bool)]
        unsafe = [f"{r.series} dt={r.dt:.4g}: {r.outcome} ({r.diverged_quantity})"
                  for r in accepted.itertuples() if r.outcome != STABLE]
        add("every dt the scene accepts is stable", engine, not unsafe, unsafe, len(accepted))
        blow = group[group["outcome"] == BLOW_UP]
        missed = [f"{r.series} dt={r.dt:.4g}" for r in blow.itertuples()
                  if not r.refused_by_scene and not r.stopped_by]
        add("every blow-up refused or stopped", engine, not missed, missed, len(blow))
        nan = [f"{r.series} dt={r.dt:.4g}: {r.diverged_quantity}" for r in
               group.itertuples() if r.nan_written]
        add("no non-finite output", engine, not nan, nan, len(group))
        if engine == "reference":
            pile = blow[blow["system"] == "pile"]
            bounded = pile["diverged_quantity"] == "mechanical_energy"
            silent = [f"{r.series} dt={r.dt:.4g}: {r.diverged_quantity} "
                      f"{r.diverged_value:.3g}" for r in pile[~bounded].itertuples()
                      if not r.stopped_by]
            add("run guard stops every divergence", engine, not silent, silent,
                int((~bounded).sum()))
            unseen = [f"{r.series} dt={r.dt:.4g} ({r.dt / r.scene_dt_bound:.2g} x the "
                      "scene's bound)" for r in pile[bounded].itertuples() if not r.stopped_by]
            add("run guard sees bounded energy creation", engine, not unseen, unseen,
                len(pile), "" if not unseen else (
                    f"{len(unseen)} pile probe(s) ran to the end having made energy that "
                    "stayed bounded (a mode saturating as its contacts open), below the "
                    "energy guard's threshold; all at dt the scene refuses; e.g. "
                    + "; ".join(unseen[:3])))
        merged = group.merge(boundaries[["series", "dt_crit_measured"]]
                             .rename(columns={"dt_crit_measured": "boundary"}), on="series")
        wide = merged[merged["dt"] * WIDE_MARGIN <= merged["boundary"]]
        over = [f"{r.series} dt={r.dt:.4g} (boundary {r.boundary:.4g}, scene bound "
                f"{r.scene_dt_bound:.4g})" for r in wide.itertuples() if r.refused_by_scene]
        ratio = (boundaries[boundaries["engine"] == engine]["dt_crit_measured"]
                 / _scene_bounds(group, boundaries, engine))
        note = ""
        if over:
            note = (f"{len(over)} of {len(wide)} points stable by {WIDE_MARGIN:g}x or more are "
                    f"refused: the scene's bound sits MARGIN = {stability.MARGIN:.3g} inside "
                    "the integrator limit (ω dt <= 0.5 for velocity Verlet) and, "
                    "for Hertz, at δ = max_overlap; measured dt_crit / scene bound ranges "
                    f"{ratio.min():.3g}-{ratio.max():.3g}; e.g. " + "; ".join(over[:2]))
        add(f"no refusal {WIDE_MARGIN:g}x inside the boundary", engine, not over, over,
            len(wide), note)
    return out


def _scene_bounds(group: pd.DataFrame, boundaries: pd.DataFrame, engine: str) -> pd.Series:
    bounds = group.groupby("series")["scene_dt_bound"].first()
    series = boundaries[boundaries["engine"] == engine]["series"]
    return pd.Series(bounds.reindex(series).to_numpy(), index=series.index)


def long_run_table(jobs: Sequence[Job]) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Energy against time of each elastic-box run, from its snapshots, and its summary."""
    from bagnold.rundir import Snapshot, list_snapshots

    frames, summary = [], []
    for job in jobs:
        run_dir = Path(job.run_dir)
        rows = [snapshot_energy(Snapshot.load(path), job.scene.contact.kn,
                                job.scene.contact.law) for path in list_snapshots(run_dir)]
        integrator = job.scene.run.integrator
        entry: dict[str, Any] = {"engine": job.engine, "integrator": integrator,
                                 "steps": job.scene.run.steps, "dt": job.scene.run.dt,
                                 "bound": energy_bound(job.scene.contact.kn,
                                                       job.scene.run.dt),
                                 "snapshots": len(rows)}
        if len(rows) >= 3:
            frame = pd.DataFrame(rows).sort_values("step")
            frame.insert(0, "integrator", integrator)
            frame.insert(0, "engine", job.engine)
            frames.append(frame)
            entry.update(energy_drift(frame))
        else:
            entry["failure"] = f"{len(rows)} snapshot(s) in {run_dir}"
        summary.append(entry)
    energies = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    return energies, summary


def long_run_verdicts(summary: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Velocity Verlet: excursion and drift within :func:`energy_bound`. Gear (not symplectic,
    no such bound): its drift is reported, not judged."""
    out = []
    for entry in summary:
        claim = "elastic box keeps its energy"
        if "max_excursion" not in entry:
            out.append({"claim": claim, "engine": entry["engine"], "integrator":
                        entry["integrator"], "verdict": "inconclusive",
                        "reason": entry.get("failure", "no energy series")})
            continue
        worst = max(entry["max_excursion"], abs(entry["drift"]))
        text = (f"{entry['steps']} steps at dt = {entry['dt']:g}: largest |E - E0| = "
                f"{entry['max_excursion']:.3g}, drift {entry['drift']:.3g} (of mean E_kin); "
                f"bound (ω dt)² = {entry['bound']:.3g}")
        if entry["integrator"] == "velocity-verlet":
            verdict = "holds" if worst <= entry["bound"] else "violated"
        else:
            verdict = "measured"
            text += " (Gear is not symplectic: reported, not judged)"
        out.append({"claim": claim, "engine": entry["engine"],
                    "integrator": entry["integrator"], "verdict": verdict, "reason": text})
    return out
