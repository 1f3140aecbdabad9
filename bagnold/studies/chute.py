"""The chute study: Fig 1's profiles (2D linear, 3D Hertz) and the force balance Eqs 10-11,
on the reference engine and on every installed engine, each from the scene's own initial state
(the same for every engine: the generator is seeded, and each run records the state's hash),
run through the job runner (parallel, skips finished runs, resumes interrupted ones)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from bagnold.records import StudyRecord, write_study_record
from bagnold.scene import Scene, paper
from bagnold.studies.runner import (
    FAILED,
    NOT_RUN,
    UNSUPPORTED,
    Job,
    JobResult,
    RunPolicy,
    run_jobs,
)

# Sizes per preset: (2D: lx, count; 3D: lx, ly, count; steps; sample_every). The fill starts
# loose and lands within ~5-10 time units; steady flow needs far longer (10^6-10^7 steps), so
# smoke and quick runs are flagged transient or accelerating where they are.
PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {"2d": (20.0, 200), "3d": (6.2, 5.3, 300), "steps": 100000, "sample_every": 5000},
    "quick": {"2d": (40.0, 1500), "3d": (10.3, 5.7, 1200), "steps": 500000,
              "sample_every": 10000},
    "paper": {"2d": (paper.TWO_D.lx, paper.TWO_D.count),
              "3d": (paper.THREE_D.lx, paper.THREE_D.ly, paper.THREE_D.count),
              "steps": 10_000_000,
              "sample_every": 10000},
}


def chute_scenes(preset: str) -> list[Scene]:
    """The paper's two systems (Table I) at the preset's size."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    p = PRESETS[preset]
    run = {"dt": paper.PAPER_DT, "steps": p["steps"], "sample_every": p["sample_every"]}
    lx2, n2 = p["2d"]
    lx3, ly3, n3 = p["3d"]
    two = Scene.from_dict({
        "name": f"chute2d-linear-{preset}", "dimension": 2, "seed": 1,
        "box": {"lx": lx2}, "gravity": {"tilt_deg": 21.0},
        "contact": paper.TWO_D.contact(), "bottom": paper.TWO_D.bottom.as_dict(),
        "fill": {"count": n2},
        "run": run,
    })
    three = Scene.from_dict({
        "name": f"chute3d-hertz-{preset}", "dimension": 3, "seed": 1,
        "box": {"lx": lx3, "ly": ly3}, "gravity": {"tilt_deg": 24.0},
        "contact": paper.THREE_D.contact(), "bottom": paper.THREE_D.bottom.as_dict(),
        "fill": {"count": n3},
        "run": run,
    })
    return [two, three]


def chute_jobs(preset: str, study_dir: Path, engines: list[str]) -> list[Job]:
    """One job per scene and engine, each from the scene's own initial state, for the preset's
    fixed step count (short presets end transient or accelerating, and say so)."""
    jobs = []
    for scene in chute_scenes(preset):
        for engine in engines:
            policy = RunPolicy(scene.run.steps, scene.run.steps, 0, until_steady=False)
            labels = {"scene": scene.name, "dimension": scene.dimension,
                      "law": scene.contact.law, "tilt_deg": scene.gravity.tilt_deg,
                      "engine": engine}
            jobs.append(Job(f"{scene.name}/{engine}", engine, scene,
                            study_dir / scene.name / engine, policy, labels=labels))
    return jobs


def run_study(name: str = "chute", preset: str = "smoke", out_dir: str | Path = "out",
              engines: list[str] | None = None, workers: int | None = None,
              dask_address: str | None = None) -> Path:
    """Run (or resume) the chute study; returns its directory (table.csv, study.json)."""
    if name != "chute":
        raise ValueError(f"study {name!r}: this module runs 'chute'")
    study_dir = Path(out_dir) / f"{name}-{preset}"
    study_dir.mkdir(parents=True, exist_ok=True)
    chosen = installed_engines(engines)
    jobs = chute_jobs(preset, study_dir, chosen)
    rows = []
    for result in run_jobs(jobs, workers=workers, dask_address=dask_address):
        row: dict[str, Any] = {**result.labels, "run_dir": result.run_dir}
        if result.status in (UNSUPPORTED, FAILED, NOT_RUN):
            row.update(status="unsupported" if result.status == UNSUPPORTED else "failed",
                       error=result.reason)
        else:
            row.update(_row_from(result))
        rows.append(row)
    table = pd.DataFrame(rows)
    if "initial_state_hash" in table:
        # every engine of a scene must have started from the same configuration: checked
        table["same_initial_state"] = table.groupby("scene")["initial_state_hash"].transform(
            lambda h: h.dropna().nunique() <= 1)
    table.to_csv(study_dir / "table.csv", index=False)
    write_study_record(study_dir, StudyRecord(
        study=name, preset=preset, engines=tuple(chosen), jobs=len(rows),
        details={"scenes": [s.name for s in chute_scenes(preset)]}))
    return study_dir


def installed_engines(requested: list[str] | None) -> list[str]:
    """The reference engine and the requested (default: every installed) engines that are
    installed; the others are named on stderr with the reason."""
    from bagnold.adapters import list_engines

    engines = ["reference"]
    infos = {info["name"]: info for info in list_engines()}
    for name in requested if requested is not None else [n for n in infos if n != "reference"]:
        if name == "reference":
            continue
        info = infos.get(name)
        if info is None:
            raise ValueError(f"engine {name!r} is not one of {sorted(infos)}")
        if info["available"]:
            engines.append(name)
        else:
            print(f"study: skipping {name}: {info['reason']}", file=sys.stderr)
    return engines


def _row_from(result: JobResult) -> dict[str, Any]:
    r = result.row
    return {
        "status": "ok",
        "engine_version": r.get("engine_version"),
        "particles": r.get("particles"),
        "steps": result.steps,
        "wall_seconds": result.wall_seconds,
        "particle_steps_per_second": r.get("particle_steps_per_second"),
        "deviations": r.get("deviations"),
        "steady_regime": result.regime,
        "bulk_found": r.get("bulk_found"),
        "phi_bulk": r.get("phi"), "phi_bulk_err": r.get("phi_err"),
        "mean_vx": r.get("mean_vx"),
        "surface_velocity": r.get("surface_vx"),
        "stress_ratio": r.get("stress_ratio"),
        "stress_ratio_err": r.get("stress_ratio_err"),
        "tan_theta": math.tan(math.radians(result.labels["tilt_deg"])),
        "normal_stress_anomaly": r.get("normal_stress_anomaly"),
        "normal_stress_anomaly_err": r.get("normal_stress_anomaly_err"),
        "syy_deficit": r.get("syy_deficit"),
        "eq10_holds": r.get("eq10_holds"),
        "eq11_holds": r.get("eq11_holds"),
        "z_top": r.get("z_top"),
        "initial_state_hash": r.get("initial_state_hash"),
    }
