"""`bagnold study tilt --plan`: the smoke preset's jobs, core-hours and wall times against a
count by hand from its definition (docs/studies.md): per realisation of the 3D Hertz system
a start, two down angles and (reference engine only) the linear rerun; the 2D system a start,
one down and one up angle."""

from __future__ import annotations

from pathlib import Path

import pytest

from bagnold.studies.tilt import BENCHMARK_THROUGHPUT, plan_study


def test_plan_of_the_smoke_preset_matches_a_hand_count() -> None:
    # by hand: 3D 300 spheres, 2 realisations; steps: start 20 000; each down/linear angle
    # 10 000 (its minimum) to 20 000 (its cap). 2D 200 disks, 1 realisation, same steps.
    ref3, lmp3, ref2 = (BENCHMARK_THROUGHPUT[k] for k in
                        (("reference", 3), ("lammps", 3), ("reference", 2)))
    jobs = 2 * (1 + 2 + 1) + 2 * (1 + 2) + (1 + 1 + 1)
    hi = (2 * 4 * 20000 * 300 / ref3 + 2 * 3 * 20000 * 300 / lmp3 + 3 * 20000 * 200 / ref2)
    lo = (2 * (20000 + 3 * 10000) * 300 / ref3 + 2 * (20000 + 2 * 10000) * 300 / lmp3
          + (20000 + 2 * 10000) * 200 / ref2)
    # the longest chain: LAMMPS's start and two down angles (the reference chain forks after
    # 22 degrees into 20 and the linear rerun, so it is three jobs long too, but faster)
    chain_hi, chain_lo = 3 * 20000 * 300 / lmp3, (20000 + 2 * 10000) * 300 / lmp3
    one = plan_study("smoke", 1)
    assert len(one.jobs) == jobs == 17
    assert one.core_hours == pytest.approx((lo / 3600, hi / 3600), rel=1e-12)
    assert one.wall_hours == pytest.approx(one.core_hours, rel=1e-12)  # one worker: the sum
    assert one.critical_path_hours == pytest.approx((chain_lo / 3600, chain_hi / 3600),
                                                    rel=1e-12)
    many = plan_study("smoke", jobs)
    assert many.wall_hours == pytest.approx(many.critical_path_hours, rel=1e-12)
    # in between, never below either bound, and never slower with more workers
    walls = [plan_study("smoke", w).wall_hours[1] for w in range(1, 9)]
    assert all(b <= a + 1e-15 for a, b in zip(walls, walls[1:]))
    assert walls[1] >= max(hi / 2, chain_hi) / 3600 - 1e-15
    with pytest.raises(ValueError, match="workers"):
        plan_study("smoke", 0)


def test_the_paper_preset_gets_faster_with_workers_up_to_its_longest_chain() -> None:
    walls = [plan_study("paper", w).wall_hours[1] for w in (1, 2, 4, 8, 16)]
    assert all(b < a for a, b in zip(walls, walls[1:-1]))
    assert walls[-1] >= plan_study("paper", 1).critical_path_hours[1] - 1e-12


def test_the_command_line_prints_the_plan(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from bagnold.cli import main

    assert main(["study", "tilt", "--preset", "smoke", "--plan", "--workers", "2", "--out",
                 str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "17 jobs" in out and "core-hours" in out and "critical path" in out
    assert "benchmarks/RESULTS.md" in out  # nothing measured in an empty --out
    assert not (tmp_path / "tilt-smoke").exists()  # nothing run


def test_3d_fan_out_branches_start_from_the_start_state_and_shorten_the_critical_path(
) -> None:
    from dataclasses import replace

    from bagnold.studies.tilt import PRESETS, SystemPreset, down_branches

    p = PRESETS["paper"]["3d-hertz"]
    assert p.fan_out == 4
    branches = down_branches(p)
    # every angle once, each branch in falling tilt, neighbours in different branches
    assert sorted(t for b in branches for t in b) == sorted(p.down)
    assert all(list(b) == sorted(b, reverse=True) for b in branches)
    assert len(branches) == 4 and branches[0][:2] == (p.down[0], p.down[4])
    from bagnold.studies.tilt import tilt_jobs

    jobs = {j.name: j for j in tilt_jobs("paper", Path("s"), engines=["reference"],
                                         systems=["3d-hertz"])}
    first_angles = {b[0] for b in branches}
    for job in jobs.values():
        if job.labels["sweep"] == "down" and job.labels["law"] == p.law:
            parent = jobs[job.depends_on]
            assert (parent.labels["sweep"] == "start") == (job.labels["tilt_deg"] in
                                                           first_angles)
    chained = replace(p, fan_out=0)
    assert down_branches(chained) == [tuple(p.down)]
    with pytest.raises(ValueError, match="only 3D may fan out"):
        SystemPreset(2, p.law, 40.0, 0.0, 100, 20.0, 1, (19.0,), (), 1, 1, 1, ("reference",),
                     fan_out=2)


def test_fan_out_cuts_the_paper_presets_critical_path() -> None:
    from dataclasses import replace

    import bagnold.studies.tilt as tilt

    # the 3D sweep's own critical path (the 2D chain, hysteretic, is not fanned out)
    fanned = plan_study("paper", 64, systems=["3d-hertz"]).critical_path_hours[1]
    original = tilt.PRESETS["paper"]
    try:
        tilt.PRESETS["paper"] = {k: replace(v, fan_out=0) for k, v in original.items()}
        chained = plan_study("paper", 64, systems=["3d-hertz"]).critical_path_hours[1]
    finally:
        tilt.PRESETS["paper"] = original
    # 13 angles in one chain against branches of at most 4: the chain is about 3x longer
    assert fanned < 0.5 * chained


def test_a_running_study_plans_from_its_finished_jobs_records(tmp_path: Path) -> None:
    # before results.csv exists (a study still running, or interrupted), --plan reads the
    # finished jobs' own records; a link or a record that is not done counts for nothing
    import json

    from bagnold.studies.tilt import PRESETS, measured_throughput, tilt_jobs

    study = tmp_path / "tilt-smoke"
    jobs = [j for j in tilt_jobs("smoke", study) if j.labels["system"] == "3d-hertz"]
    done, other, unfinished = jobs[0], jobs[1], jobs[2]

    def record(job, status: str, steps: int, wall: float) -> Path:
        Path(job.run_dir).mkdir(parents=True, exist_ok=True)
        path = Path(job.run_dir) / "job.json"
        path.write_text(json.dumps({"key": "k", "status": status, "result": {
            "status": status, "steps": steps, "wall_seconds": wall}}))
        return path

    record(done, "done", 20000, 4.0)
    record(unfinished, "failed", 5, 100.0)
    Path(other.run_dir).mkdir(parents=True)
    outside = tmp_path / "elsewhere.json"  # a link to a record outside: never read
    outside.write_text(json.dumps({"key": "k", "status": "done", "result": {
        "status": "done", "steps": 20000, "wall_seconds": 1.0}}))
    (Path(other.run_dir) / "job.json").symlink_to(outside)
    count = PRESETS["smoke"]["3d-hertz"].count
    rates = measured_throughput(study, "smoke")
    assert rates == {(done.engine, 3): pytest.approx(count * 20000 / 4.0)}
    # once results.csv is written it is the source
    import pandas as pd

    pd.DataFrame([{"engine": done.engine, "dimension": 3, "system": "3d-hertz",
                   "status": "done", "steps": 1000, "wall_seconds": 1.0}]).to_csv(
        study / "results.csv", index=False)
    assert measured_throughput(study, "smoke") == {(done.engine, 3): pytest.approx(count * 1000)}
