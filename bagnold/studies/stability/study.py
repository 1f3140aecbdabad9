"""The stability study's driver: the rounds of probes, run by the job runner, and its tables
(``results.csv``, ``boundaries.csv``, ``energy.csv``, ``verdicts.json``, ``study.json``)."""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pandas as pd

from bagnold.records import StudyRecord, write_study_record
from bagnold.scene import stability
from bagnold.studies.runner import Job, JobResult, RunPolicy, job_keys, run_jobs
from bagnold.studies.stability.bisection import (
    OUTCOME_FILE,
    Series,
    build_series,
    is_cached,
    json_default,
    probe_job,
    probe_outcome,
    settle_job,
    settled_pile,
)
from bagnold.studies.stability.classifier import BLOW_UP, STABLE
from bagnold.studies.stability.energy import long_run_table
from bagnold.studies.stability.presets import (
    ENGINE_INTEGRATORS,
    PRESETS,
    STUDY,
    StabilityPreset,
)
from bagnold.studies.stability.scenes import elastic_box_scene
from bagnold.studies.stability.theory import predicted_dt_crit, scaled_tau_n
from bagnold.studies.stability.verdicts import (
    WIDE_MARGIN,
    boundary_table,
    guard_verdicts,
    long_run_verdicts,
)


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
                settle_jobs[k] = settle_job(study_dir, s.law, s.kn, s.parameter,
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
            settled[r.name] = settled_pile(job, job.scene.contact.law, job.scene.contact.kn)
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
            todo.append((s, probe_job(study_dir, s, dt, p,
                                       settle_by_name.get(s.settle or ""))))
        if not todo:
            break
        rounds += 1
        jobs = [job for _, job in todo]
        keys = job_keys(jobs + list(settle_jobs.values()))
        cached = {job.name for job in jobs
                  if is_cached(Path(job.run_dir) / OUTCOME_FILE, keys[job.name])}
        needed = [job for job in jobs if job.name not in cached]
        deps = [settle_by_name[n] for n in {j.depends_on for j in needed if j.depends_on}]
        ran = {r.name: r for r in run_jobs(deps + needed, workers=workers,
                                           dask_address=dask_address)} if needed else {}
        results += [r for r in ran.values() if r.name not in settle_by_name]
        for s, job in todo:
            row = probe_outcome(job, ran.get(job.name), keys[job.name], s,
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
    (study_dir / "verdicts.json").write_text(json.dumps(verdicts, indent=2, default=json_default)
                                             + "\n")
    write_study_record(study_dir, StudyRecord(
        study=STUDY, preset=preset, engines=tuple(sorted(chosen)),
        jobs=len(settle_jobs) + len(long_jobs) + len(rows),
        wall_seconds=time.perf_counter() - t0,
        job_seconds=float(sum(r.wall_seconds for r in results)),
        jobs_skipped=sum(r.skipped for r in results), workers=workers, dask=dask_address,
        details={"rounds": rounds, "probes": len(rows), "wide_margin": WIDE_MARGIN,
                 "scene_margin": stability.MARGIN, "long_runs": long_summary,
                 "preset_settings": asdict(p)}), default=json_default)
    return study_dir
