"""The stability study's series and bisection: one boundary per system x engine x law x
integrator x k_n x (speed | depth); its probes as runner jobs, each probe's classified row
(cached under its job key), the settled piles."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold.rundir import Snapshot, list_snapshots, read_summary
from bagnold.scene import Scene, integrators, laws
from bagnold.studies.runner import Job, JobResult, RunPolicy
from bagnold.studies.stability.classifier import (
    CLASSIFIER_VERSION,
    REFUSED,
    Outcome,
    classify_run_dir,
    gravity_energy_limit,
)
from bagnold.studies.stability.energy import snapshot_energy
from bagnold.studies.stability.presets import ENGINE_INTEGRATORS, StabilityPreset
from bagnold.studies.stability.scenes import (
    PILE_BOX,
    collision_scene,
    pile_scene,
    refused_by_scene,
)
from bagnold.studies.stability.theory import (
    PAIR_MASS,
    network_frequency,
    predicted_dt_crit,
    scaled_tau_n,
)

OUTCOME_FILE = "outcome.json"
# The scan up from the scene's bound steps dt by this factor until a probe blows up; only
# then is the bracket bisected. A collision's outcome is not monotonic in dt (its energy
# error depends on how the few steps in contact fall), so the first blow-up is looked for on
# this grid rather than bisected from a wide bracket, which could land in a later window.
WIDEN = 1.5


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


def settle_job(study_dir: Path, law: str, kn: float, layers: float, time_units: float
                ) -> Job:
    def scene_at(dt: float, steps: int, allow: bool) -> Scene:
        data = pile_scene(law, integrators.VELOCITY_VERLET.name, kn, layers, dt, steps, None,
                          allow).to_dict()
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


def probe_job(study_dir: Path, series: Series, dt: float, preset: StabilityPreset,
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


def probe_outcome(job: Job, result: JobResult | None, key: str, series: Series,
                   settle_final: dict[str, Any] | None) -> dict[str, Any]:
    """The probe's row: its classified outcome (cached in ``outcome.json`` under its key)."""
    cache = Path(job.run_dir) / OUTCOME_FILE
    if is_cached(cache, key):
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
            mechanical_energy=lambda snap: snapshot_energy(snap, scene)["total"],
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
                                indent=2, default=json_default) + "\n")
    return row


def _largest_overlap(run_dir: Path) -> float:
    try:
        series = pd.read_csv(run_dir / "series.csv")
    except (FileNotFoundError, pd.errors.EmptyDataError):
        return math.nan
    values = series["max_overlap"].to_numpy(dtype=float)
    values = values[np.isfinite(values)]
    return float(values.max()) if len(values) else math.nan


# Bumped when what settled_pile computes changes (2: the elastic energy from the law registry,
# with d_eff = 2 d1 d2/(d1 + d2); 1 took half that d_eff for Hertz): an older settled.json is
# computed again from the settled run's files.
SETTLED_VERSION = 2


def settled_pile(job: Job, law: str, kn: float) -> dict[str, Any]:
    """The settled pile: its kinetic energy, mobile mass, deepest overlap, network ω_max."""
    from bagnold.scene.generate import read_state_file

    run_dir = Path(job.run_dir)
    cache = run_dir / "settled.json"
    if cache.exists():
        stored = json.loads(cache.read_text())
        if stored.get("version") == SETTLED_VERSION:
            return stored
    summary = read_summary(run_dir)
    state = read_state_file(run_dir / "final_state.csv")
    masses = state.masses(3, job.scene.inertia)
    # the probes' damping (the settling run's is SETTLE_DAMPING x harder)
    omega, ratio, contacts = network_frequency(
        state.positions, state.diameters, masses, state.fixed, (PILE_BOX, PILE_BOX), 3, law,
        kn, scaled_tau_n(law, kn))
    last = Snapshot.load(list_snapshots(run_dir)[-1])
    settled = {"version": SETTLED_VERSION,
               "k0": float(summary["kinetic_energy"] + summary["rotational_energy"]),
               "mobile_mass": float(masses[~state.fixed].sum()),
               "max_overlap": float(summary["max_overlap"]), "omega_network": omega,
               "damping_ratio_network": ratio, "network_contacts": contacts,
               "mechanical_energy": snapshot_energy(last, job.scene)}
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
                        # contact, m g layers; refined after the settling run
                        weight = layers * 1.0
                        overlap = laws.get(law).overlap_under_load(weight, kn, PAIR_MASS)
                        bound = pile_scene(law, integrator, kn, layers, 1e-9, 1, None
                                           ).time_step_bound().dt_max
                        out.append(Series("pile", engine, law, integrator, kn, layers,
                                          predicted_dt_crit(law, integrator, kn, tau_n,
                                                            overlap), bound))
    return out


def is_cached(path: Path, key: str) -> bool:
    """Whether ``path`` holds the outcome of this job, classified by this classifier."""
    try:
        stored = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return False
    return stored.get("key") == key and stored.get("classifier") == CLASSIFIER_VERSION


def json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
