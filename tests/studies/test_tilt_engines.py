"""The tilt study against every engine it is given: each engine judged against the reference
engine running the same law (YADE's own, ``hertz-mindlin-yade``, in 3D; the paper's law with
the listed deviations for LAMMPS and LIGGGHTS), the reference engine's chains of YADE's law
on the same protocol, and an engine that cannot run a system carried into the report as
``unsupported``, without a verdict."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.analysis.statistics import DEFAULTS
from bagnold.report import render_report
from bagnold.scene import laws
from bagnold.studies.runner import JobResult
from bagnold.studies.tilt import (
    AGREES,
    PAPER,
    PRESETS,
    analyse_table,
    engine_law,
    ensemble_table,
    results_table,
    tilt_jobs,
)
from tests.studies.test_tilt import synthetic_sweep

HMY = laws.HERTZ_MINDLIN_YADE.name
TILTS = [20.0, 20.5, 21.0]


def sweep(engine: str, law: str, phi_max: float, seed: int, realisations: int = 3,
          deviations: str | None = None) -> pd.DataFrame:
    """``realisations`` Eq 9 down-sweeps (noise 2e-4) of one engine running ``law`` on the
    3D system, phi_max given."""
    parts = []
    for k in range(realisations):
        part = synthetic_sweep(3, phi_max, 0.004, 19.75, TILTS, [19.5], 2e-4,
                               seed=seed + k, engine=engine, realisation=k + 1)
        part["system"], part["law"] = "3d-hertz", law
        if deviations is not None:
            part["deviation_ids"] = deviations
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def agreement(verdicts: list[dict], engine: str) -> dict:
    [v] = [v for v in verdicts if v["claim"] == AGREES and v["engine"] == engine]
    return v


def test_yade_is_judged_against_the_reference_running_yades_law_never_the_papers() -> None:
    # the two laws on the reference engine give different phi (0.01 apart, twice the
    # margin): which reference sweep YADE was compared with decides its verdict
    reference = pd.concat([sweep("reference", laws.HERTZ.name, 0.600, 0),
                           sweep("reference", HMY, 0.610, 10)], ignore_index=True)
    lammps = sweep("lammps", laws.HERTZ.name, 0.600, 20,
                   deviations="half-step-velocities; history-projection")
    like_its_law = sweep("yade", HMY, 0.610, 30)
    fits, verdicts = analyse_table(pd.concat([reference, lammps, like_its_law]))
    assert {"reference/3d-hertz", f"reference/3d-hertz/{HMY}", f"yade/3d-hertz/{HMY}",
            "lammps/3d-hertz"} == set(fits)
    assert fits[f"yade/3d-hertz/{HMY}"]["law"] == HMY
    assert fits[f"yade/3d-hertz/{HMY}"]["system_law"] == laws.HERTZ.name
    yade = agreement(verdicts, "yade")
    assert yade["law"] == yade["reference_law"] == HMY
    assert yade["verdict"] == "reproduced", yade["reason"]
    # every test's difference is YADE's law against itself (~0), not 0.01 from Hertz
    assert all(abs(t["difference"]["value"]) < 0.003 for t in yade["tests"])
    assert f"both ran {HMY}" in yade["reason"]
    # LAMMPS: the paper's law, against the reference's Hertz runs, deviations beside
    lmp = agreement(verdicts, "lammps")
    assert lmp["law"] == lmp["reference_law"] == laws.HERTZ.name
    assert lmp["verdict"] == "reproduced", lmp["reason"]
    assert lmp["deviations"] == ["half-step-velocities", "history-projection"]
    # every claim names its law; YADE's claims are all on its own law
    assert all(v.get("law") for v in verdicts)
    assert {v["law"] for v in verdicts if v["engine"] == "yade"} == {HMY}
    assert {v["law"] for v in verdicts if v["engine"] == "reference"
            and v["claim"].startswith("phi falls")} == {laws.HERTZ.name, HMY}

    # YADE like the reference's *Hertz* runs but not like its own law's: not reproduced --
    # it was compared with the hertz-mindlin-yade runs
    like_hertz = sweep("yade", HMY, 0.600, 30)
    _, verdicts = analyse_table(pd.concat([reference, like_hertz]))
    yade = agreement(verdicts, "yade")
    assert yade["verdict"] == "not reproduced", yade["reason"]
    assert all(abs(t["difference"]["value"] + 0.01) < 0.003 for t in yade["tests"]
               if not t["where"].startswith("curve"))


def test_without_the_reference_running_yades_law_yade_is_never_judged_on_hertz() -> None:
    table = pd.concat([sweep("reference", laws.HERTZ.name, 0.600, 0),
                       sweep("yade", HMY, 0.600, 30)], ignore_index=True)
    _, verdicts = analyse_table(table)
    yade = agreement(verdicts, "yade")
    assert yade["verdict"] == "inconclusive" and "tests" not in yade
    assert f"ran no sweep with the law {HMY}" in yade["reason"]


def test_a_3d_study_with_yade_schedules_the_reference_running_yades_law(tmp_path: Path
                                                                        ) -> None:
    p = PRESETS["smoke"]["3d-hertz"]
    jobs = tilt_jobs("smoke", tmp_path, ["reference", "lammps", "yade"], ["3d-hertz"])
    by_name = {j.name: j for j in jobs}

    def chain(engine: str, law: str) -> list:
        return [j for j in jobs if j.engine == engine and j.labels["law"] == law]

    paper, own = chain("reference", laws.HERTZ.name), chain("reference", HMY)
    yade = [j for j in jobs if j.engine == "yade"]
    assert own and yade and not chain("yade", laws.HERTZ.name)
    assert engine_law("yade", laws.HERTZ.name) == HMY
    assert {j.labels["law"] for j in yade} == {HMY}
    assert all(j.scene.contact.force_law is laws.HERTZ_MINDLIN_YADE for j in own + yade)
    assert all(j.scene.contact.tau_n == laws.HERTZ_MINDLIN_YADE.defaults.tau_n
               for j in own + yade)

    def protocol(js: list) -> list:
        return sorted((j.labels["sweep"], j.labels["tilt_deg"], j.labels["realisation"],
                       j.scene.seed, j.policy, j.skip_after) for j in js)

    # the same protocol as YADE's and as the reference's own Hertz chain (which also has
    # the linear rerun, the paper's law only)
    assert protocol(own) == protocol(yade)
    assert protocol(own) == protocol(paper)
    assert len(own) == p.realisations * (1 + len(p.down))
    assert not [j for j in jobs if j.engine != "reference" and j.labels["law"] == "linear"]
    assert len(chain("reference", laws.LINEAR.name)) == p.realisations
    for j in own:  # the chain of YADE's law stays within itself
        if j.depends_on:
            assert by_name[j.depends_on].labels["law"] == HMY
            assert by_name[j.depends_on].engine == "reference"
        assert HMY in j.name and HMY in j.run_dir.name
    # the scene is YADE's law as YADE runs it: no deviation of the damping remains
    from bagnold.adapters import get_adapter

    ids = {d["id"] for d in get_adapter("yade").deviations(yade[1].scene)}
    assert "hertz-damping-exponent" not in ids and "clamped-normal-force" not in ids
    # without YADE, or with YADE not installed, no chain of its law is run
    for others in (tilt_jobs("smoke", tmp_path, ["reference", "lammps"], ["3d-hertz"]),
                   tilt_jobs("smoke", tmp_path, ["reference", "lammps", "yade"],
                             ["3d-hertz"], installed={"reference", "lammps"})):
        assert not [j for j in others if j.labels["law"] == HMY]
    # in 2D YADE runs the paper's linear law, against the reference's linear runs
    two = tilt_jobs("smoke", tmp_path, ["reference", "yade"], ["2d-linear"])
    assert {j.labels["law"] for j in two} == {laws.LINEAR.name}


# ---- the report: LIGGGHTS's 2D refusal as an unsupported row, without a verdict --------------
REFUSAL = ("scene key inertia = 'disk': engine 'liggghts' cannot run it (LIGGGHTS integrates "
           "spheres only (I = m d^2/10); set inertia = 'sphere' or run 2D disks on lammps or "
           "yade)")


def result(root: Path, engine: str, system: str, law: str, sweep_: str, tilt: float,
           status: str = "done", regime: str | None = "steady", phi: float = math.nan,
           realisation: int = 1, reason: str = "") -> JobResult:
    dimension = 3 if system.startswith("3d") else 2
    labels = {"system": system, "dimension": dimension, "law": law, "tilt_deg": tilt,
              "sweep": sweep_, "engine": engine, "realisation": realisation}
    name = f"{system}/{engine}/r{realisation}/{sweep_}-{tilt:g}-{law}"
    row = ({"mean_vx": 1.0, "phi": phi, "phi_err": 2e-4, "syy_deficit": 0.12,
            "syy_deficit_err": 0.01} if status == "done" else {})
    return JobResult(name, "k", engine, str(root / name.replace("/", "_")), status,
                     regime if status == "done" else None, 1000 if status == "done" else 0,
                     1.0, labels, row, reason)


def study_results(root: Path) -> list[JobResult]:
    rng = np.random.default_rng(7)
    out: list[JobResult] = []
    # 3D: the reference engine with both laws, YADE with its own (3 realisations each)
    for engine, law, phi_max in (("reference", laws.HERTZ.name, 0.600),
                                 ("reference", HMY, 0.610), ("yade", HMY, 0.610)):
        for k in (1, 2, 3):
            out.append(result(root, engine, "3d-hertz", law, "start", 24.0, phi=0.3,
                              realisation=k))
            for t in TILTS:
                out.append(result(root, engine, "3d-hertz", law, "down", t,
                                  phi=phi_max - 0.004 * (t - 19.75) + rng.normal(0, 2e-4),
                                  realisation=k))
            out.append(result(root, engine, "3d-hertz", law, "down", 19.5, regime="stopped",
                              realisation=k))
    # 2D: the reference engine runs; LIGGGHTS refuses the disks, its later jobs never run
    linear = laws.LINEAR.name
    out += [result(root, "reference", "2d-linear", linear, "start", 24.0, phi=0.8),
            result(root, "reference", "2d-linear", linear, "down", 20.0, phi=0.80),
            result(root, "reference", "2d-linear", linear, "up", 22.0, regime="stopped"),
            result(root, "liggghts", "2d-linear", linear, "start", 24.0, "unsupported",
                   reason=REFUSAL),
            result(root, "liggghts", "2d-linear", linear, "down", 20.0, "not-run",
                   reason="its initial state would come from 2d-linear/liggghts/start-24, "
                          f"which is unsupported: {REFUSAL}"),
            result(root, "liggghts", "2d-linear", linear, "up", 22.0, "not-run",
                   reason="its initial state would come from 2d-linear/liggghts/down-20, "
                          "which is not-run")]
    return out


def write_study(study: Path, results: list[JobResult]) -> tuple[dict, list[dict]]:
    """A study directory as run_tilt_study writes it, from constructed results."""
    study.mkdir(parents=True)
    table = results_table(results)
    table.to_csv(study / "results.csv", index=False)
    ensemble_table(table).to_csv(study / "ensemble.csv", index=False)
    fits, verdicts = analyse_table(table)
    (study / "fits.json").write_text(json.dumps(fits, indent=2))
    (study / "claims.json").write_text(json.dumps(verdicts, indent=2))
    (study / "study.json").write_text(json.dumps({
        "study": "tilt", "preset": "smoke", "engines": ["liggghts", "reference", "yade"],
        "systems": ["2d-linear", "3d-hertz"], "jobs": len(results),
        "realisations": {"3d-hertz": 3, "2d-linear": 1}, "policy": DEFAULTS.to_dict(),
        "pile_layers": {}, "caveats": {}, "wall_seconds": 1.0, "job_seconds": 1.0,
        "jobs_skipped": 0, "workers": 1, "dask": None, "command": "constructed",
        "date": "2027-01-01 00:00:00", "paper": PAPER}))
    return fits, verdicts


def verdict_rows(md: str) -> list[list[str]]:
    """The rows of report.md's verdict table (between '## Verdicts' and the next heading)."""
    section = md.split("## Verdicts", 1)[1].split("\n## ", 1)[0]
    lines = [line for line in section.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]]


def test_liggghts_2d_refusal_is_an_unsupported_row_of_the_report_without_a_verdict(
        tmp_path: Path) -> None:
    study = tmp_path / "tilt-smoke"
    fits, verdicts = write_study(study, study_results(tmp_path / "runs"))
    # claims.json: one row for LIGGGHTS on 2D, no verdict, the refusal as its reason
    [refused] = [v for v in verdicts if v["engine"] == "liggghts"]
    assert refused["status"] == "unsupported" and refused["verdict"] is None
    assert refused["system"] == "2d-linear" and refused["law"] == laws.LINEAR.name
    assert "integrates spheres only" in refused["reason"]
    assert fits["liggghts/2d-linear"]["unsupported"].startswith("scene key inertia")
    md_path, page = render_report(study)
    md = md_path.read_text()
    rows = verdict_rows(md)
    header = md.split("## Verdicts", 1)[1].split("\n", 3)[2]
    assert "| law |" in header and "| verdict |" in header and "| deviations |" in header
    [row] = [r for r in rows if r[1] == "liggghts"]
    assert row[2] == "2d-linear" and "unsupported" in row[4]
    verdict_words = ("reproduced", "not reproduced", "inconclusive")
    assert not any(word in cell for cell in row for word in verdict_words)
    # the law of each comparison is in the table; YADE's against the reference's own-law runs
    [yade] = [r for r in rows if r[1] == "yade" and r[0] == AGREES]
    assert yade[3] == f"{HMY} (both engines)" and yade[4] == "reproduced"
    assert "liggghts cannot run 2d-linear (unsupported)" in md
    assert f"yade on 3d-hertz: its own law {HMY}" in md
    assert page.read_text().count("data:image/png;base64,") >= 2


@pytest.mark.parametrize("engine", ["lammps", "liggghts"])
def test_lammps_and_liggghts_run_the_papers_law(engine: str) -> None:
    for system, p in PRESETS["paper"].items():
        assert engine_law(engine, p.law) == p.law, system


def test_the_spot_presets_yade_angles_start_from_the_reference_engines_states(
        tmp_path: Path) -> None:
    # YADE's spot check: per realisation and down angle one YADE run, started from the
    # final state of the reference engine's run at the same angle, law and realisation;
    # YADE runs no chain (and no preparation) of its own
    jobs = tilt_jobs("spot", tmp_path)
    by_name = {j.name: j for j in jobs}
    p = PRESETS["spot"]["3d-hertz"]
    yade = [j for j in jobs if j.engine == "yade"]
    assert len(yade) == p.realisations * len(p.down)
    assert not [j for j in yade if j.labels["sweep"] != "down"]
    for job in yade:
        source = by_name[job.depends_on]
        assert source.engine == "reference"
        for label in ("law", "tilt_deg", "realisation", "sweep"):
            assert source.labels[label] == job.labels[label]
        assert job.labels["law"] == HMY and job.labels["prepared_by"] == "reference"
        assert job.scene.state_file == str(Path(source.run_dir) / "final_state.csv")
        assert job.skip_after == frozenset({"stopped"})  # no flowing state to hand over
        assert job.policy == source.policy  # the same window rule as the reference's runs
        # every preparing job is listed before the job that starts from it
        assert jobs.index(source) < jobs.index(job)
    # the reference engine's own chains of both laws stay chains
    reference = [j for j in jobs if j.engine == "reference"]
    assert {j.labels["law"] for j in reference} == {laws.HERTZ.name, HMY}
    assert all(by_name[j.depends_on].engine == "reference" for j in reference if j.depends_on)


def test_a_handover_needs_its_preparing_engine_and_a_3d_down_sweep(tmp_path: Path) -> None:
    from dataclasses import replace

    from bagnold.studies.tilt import SystemPreset

    with pytest.raises(ValueError, match="include it"):
        tilt_jobs("spot", tmp_path, engines=["yade"])
    p = PRESETS["spot"]["3d-hertz"]
    with pytest.raises(ValueError, match="only 'reference' prepares"):
        replace(p, prepared_by="lammps")
    with pytest.raises(ValueError, match="hysteretic"):
        SystemPreset(2, laws.LINEAR.name, 40.0, 0.0, 1000, 20.0, 1000, (19.0,), (21.0,),
                     1000, 1000, 1000, ("reference", "yade"), prepared_by="reference")


def test_the_spot_presets_plan_runs_yade_after_the_reference_engines_states(
        tmp_path: Path) -> None:
    from bagnold.studies.tilt import plan_study

    plan = plan_study("spot", 64)
    jobs = {j.name: j for j in plan.jobs}
    # a YADE window waits for the reference chain up to its angle: with unlimited workers
    # the critical path is the longest reference chain plus one YADE window
    yade = [j for j in plan.jobs if j.engine == "yade"]
    assert yade and all(jobs[j.depends_on].engine == "reference" for j in yade)

    def chain_seconds(name: str | None) -> float:
        total = 0.0
        while name is not None:
            total += jobs[name].seconds_min
            name = jobs[name].depends_on
        return total

    longest = max(chain_seconds(j.name) for j in plan.jobs)
    assert longest > max(chain_seconds(j.name) for j in plan.jobs if j.engine != "yade")
    assert plan.critical_path_hours[0] * 3600 == pytest.approx(longest, rel=1e-9)


def test_a_handed_over_engine_is_judged_and_the_report_says_whose_states_it_started_from(
        tmp_path: Path) -> None:
    # the spot check's shape: YADE has no start run, its angles carry prepared_by
    results = [r for r in study_results(tmp_path / "runs") if r.labels["system"] == "3d-hertz"
               and not (r.engine == "yade" and r.labels["sweep"] == "start")]
    for r in results:
        if r.engine == "yade":
            r.labels["prepared_by"] = "reference"
    study = tmp_path / "tilt-spot"
    _, verdicts = write_study(study, results)
    assert agreement(verdicts, "yade")["verdict"] == "reproduced"
    md = render_report(study)[0].read_text()
    assert ("yade on 3d-hertz ran no chain of its own: each of its angles starts from the "
            "reference engine's final state at that angle") in md
    assert "lammps on" not in md.split("## Verdicts")[0]


def test_the_spot_preset_is_the_tilt_studys_only(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from bagnold.cli import main

    out = tmp_path / "out"
    assert main(["study", "chute", "--preset", "spot", "--out", str(out)]) == 2
    assert "--preset spot: only the tilt study has it" in capsys.readouterr().err
    assert not out.exists()  # refused before anything ran
