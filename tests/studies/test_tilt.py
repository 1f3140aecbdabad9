"""The tilt study: its fits and verdicts on synthetic sweeps with known parameters, its job
graph, and the smoke preset end to end with its report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.report import render_report
from bagnold.studies.tilt import PRESETS, analyse_table, fit_system, tilt_jobs


def write_bagnold(run_dir: Path, offset: float, rng: np.random.Generator) -> None:
    """A bulk.json whose Fig 3 Bagnold fits come from synthetic slices obeying
    tau = A gamma_dot^2 + offset (A = 2) with 2 % noise on gamma_dot, fitted by the
    analysis's own fit_bagnold_stress, both forms."""
    from bagnold.analysis import fit_bagnold_stress

    tau = np.linspace(3.0, 20.0, 12)
    rate = np.sqrt((tau - offset) / 2.0)
    rate_err = 0.02 * rate
    rate = rate + rate_err * rng.standard_normal(tau.size)
    fits = {"with_offset": fit_bagnold_stress(tau, rate, rate_err, offset=True).to_dict(),
            "without_offset": fit_bagnold_stress(tau, rate, rate_err, offset=False).to_dict()}
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "bulk.json").write_text(json.dumps({"bulk": {"fig3": {**fits, "reasons": {}}}}))


def synthetic_sweep(dimension: int, phi_max: float, c: float, theta_r: float,
                    tilts: list[float], stopped: list[float], sigma: float,
                    seed: int = 0, engine: str = "reference", root: Path | None = None,
                    offset: float = 0.0, realisation: int = 1) -> pd.DataFrame:
    """A down-sweep whose steady angles follow Eq 8 (2D) or Eq 9 (3D) plus noise sigma;
    with ``root``, each steady angle gets a run directory with Bagnold fits of ``offset``."""
    rng = np.random.default_rng(seed)
    rows = []
    for t in tilts:
        x = (t - theta_r) ** 2 if dimension == 2 else t - theta_r
        run_dir = "" if root is None else str(root / f"{engine}-{dimension}d-{t}")
        if root is not None:
            write_bagnold(Path(run_dir), offset, rng)
        rows.append({"engine": engine, "system": f"{dimension}d", "dimension": dimension,
                     "law": "linear" if dimension == 2 else "hertz", "sweep": "down",
                     "tilt_deg": t, "status": "done", "regime": "steady",
                     "phi": phi_max - c * x + rng.normal(0, sigma), "phi_err": sigma,
                     "syy_deficit": 0.12, "syy_deficit_err": 0.01,
                     "bagnold_coefficient_no_offset": 1.0, "run_dir": run_dir,
                     "realisation": realisation})
    for t in stopped:
        rows.append({"engine": engine, "system": f"{dimension}d", "dimension": dimension,
                     "law": "linear" if dimension == 2 else "hertz", "sweep": "down",
                     "tilt_deg": t, "status": "done", "regime": "stopped", "phi": math.nan,
                     "phi_err": math.nan, "run_dir": "", "realisation": realisation})
    return pd.DataFrame(rows)


def test_eq9_fit_recovers_known_parameters_and_brackets_theta_r() -> None:
    table = synthetic_sweep(3, 0.60, 0.004, 19.75, [20.0, 20.5, 21.0, 21.5, 22.0],
                            [19.5], 2e-4)
    fit = fit_system(table, 3)
    assert fit["theta_r_bracket"]["highest_stopped_deg"] == 19.5
    assert fit["theta_r_bracket"]["lowest_flowing_deg"] == 20.0
    f = fit["fit"]
    # Eq 9 at the bracket midpoint 19.75 (the true theta_r): within 3 sigma of the truth
    assert abs(f["phi_max"]["value"] - 0.60) < 3 * f["phi_max"]["error"]
    assert abs(f["c"]["value"] - 0.004) < 3 * f["c"]["error"]
    assert f["dof"] == 3


def test_eq8_fit_recovers_known_parameters() -> None:
    tilts = [16.0, 17.0, 18.0, 19.0, 20.0, 21.0]
    table = synthetic_sweep(2, 0.81, 0.002, 15.0, tilts, [14.0], 2e-4, seed=1)
    fit = fit_system(table, 2)
    # theta_r from the bracket (14, 16): 15 +- 2/sqrt(12), its error propagated
    f = fit["fit"]
    assert not f["theta_r_fitted"] and f["theta_r"]["value"] == 15.0
    for name, truth in (("phi_max", 0.81), ("c", 0.002)):
        assert abs(f[name]["value"] - truth) < 3.5 * f[name]["error"], name
    free = fit["fit_theta_r_free"]  # and the vertex of the parabola, fitted freely
    for name, truth in (("phi_max", 0.81), ("c", 0.002), ("theta_r", 15.0)):
        assert abs(free[name]["value"] - truth) < 3.5 * free[name]["error"], name


def test_too_few_steady_angles_is_inconclusive_with_the_reason() -> None:
    table = synthetic_sweep(3, 0.60, 0.004, 19.75, [20.0, 20.5], [19.5], 2e-4)
    fits, verdicts = analyse_table(table)
    assert fits["reference/3d"]["fit"] is None
    assert "2 steady angle(s), need >= 3" in fits["reference/3d"]["fit_reason"]
    fig2 = [v for v in verdicts if v["claim"].startswith("phi falls")]
    assert fig2[0]["verdict"] == "inconclusive"


BAGNOLD = "Bagnold scaling in the bulk; 2D needs a ~1.5 sigma0 offset, 3D none (Fig 3)"


def test_verdicts_can_say_reproduced_and_not_reproduced(tmp_path: Path) -> None:
    good = synthetic_sweep(3, 0.60, 0.004, 19.75, [20.0, 20.5, 21.0, 21.5], [19.5], 2e-4,
                           root=tmp_path / "good", offset=0.0)
    _, verdicts = analyse_table(good)
    by_claim = {v["claim"]: v["verdict"] for v in verdicts}
    assert by_claim["phi falls as theta rises (Fig 2)"] == "reproduced"
    assert by_claim["phi_max = 0.60(1) (Eq 9)"] == "reproduced"
    assert by_claim[BAGNOLD] == "reproduced"
    # phi rising with theta, far from 0.60, and a 3D stress offset of 1.5: each claim fails
    bad = synthetic_sweep(3, 0.70, -0.004, 19.75, [20.0, 20.5, 21.0, 21.5], [19.5], 2e-4,
                          root=tmp_path / "bad", offset=1.5)
    _, verdicts = analyse_table(bad)
    by_claim = {v["claim"]: v["verdict"] for v in verdicts}
    assert by_claim["phi falls as theta rises (Fig 2)"] == "not reproduced"
    assert by_claim["phi_max = 0.60(1) (Eq 9)"] == "not reproduced"
    assert by_claim[BAGNOLD] == "not reproduced"


def test_bagnold_offset_test_finds_the_2d_offset_and_its_size(tmp_path: Path) -> None:
    tilts = [16.0, 17.0, 18.0, 19.0]
    table = synthetic_sweep(2, 0.81, 0.002, 15.0, tilts, [15.0], 2e-4, root=tmp_path / "a",
                            offset=1.5)
    fits, verdicts = analyse_table(table)
    test = fits["reference/2d"]["bagnold_offset_test"]
    assert test["needed"] and test["n_needing_offset"] == 4
    assert abs(test["offset"]["value"] - 1.5) < 3 * test["offset"]["error"]
    assert {v["claim"]: v["verdict"] for v in verdicts}[BAGNOLD] == "reproduced"
    # no offset in 2D: the claim fails
    table = synthetic_sweep(2, 0.81, 0.002, 15.0, tilts, [15.0], 2e-4, root=tmp_path / "b")
    _, verdicts = analyse_table(table)
    assert {v["claim"]: v["verdict"] for v in verdicts}[BAGNOLD] == "not reproduced"


def ensemble_sweep(engine: str, shift: float, realisations: int, seed: int) -> pd.DataFrame:
    """``realisations`` independent sweeps (Eq 9, noise 2e-4 each) of one engine, phi
    shifted by ``shift``."""
    sweeps = [synthetic_sweep(3, 0.60 + shift, 0.004, 19.75, [20.0, 20.5, 21.0], [19.5], 2e-4,
                              seed=seed + k, engine=engine, realisation=k + 1)
              for k in range(realisations)]
    return pd.concat(sweeps, ignore_index=True)


def agreement_verdict(table: pd.DataFrame, policy=None) -> dict:
    from bagnold.analysis.statistics import DEFAULTS

    _, verdicts = analyse_table(table, policy or DEFAULTS)
    [v] = [v for v in verdicts if v["claim"].startswith("agrees with the reference")]
    return v


def test_engine_against_reference_is_an_equivalence_test_that_can_fail() -> None:
    ref = ensemble_sweep("reference", 0.0, 3, 0)
    # three realisations each: the same phi is equivalent within 0.005, a 0.01 shift is not
    for shift, verdict in ((0.0, "reproduced"), (0.01, "not reproduced")):
        v = agreement_verdict(pd.concat([ref, ensemble_sweep("lammps", shift, 3, 10)]))
        assert v["verdict"] == verdict, v["reason"]
        assert v["margin"] == 0.005 and len(v["tests"]) == 3 + 2  # 3 angles, 2 curve ends
    # the margin is the policy's: at 0.02 a 0.01 shift is equivalent
    from bagnold.analysis.statistics import DEFAULTS

    v = agreement_verdict(pd.concat([ref, ensemble_sweep("lammps", 0.01, 3, 10)]),
                          DEFAULTS.but(phi_margin=0.02))
    assert v["verdict"] == "reproduced" and v["margin"] == 0.02, v["reason"]
    # one realisation: its time-average error omits the spread between realisations, so
    # non-significance is not agreement -- inconclusive -- but a large difference still shows
    one = synthetic_sweep(3, 0.60, 0.004, 19.75, [20.0, 20.5, 21.0], [19.5], 2e-4)
    same = synthetic_sweep(3, 0.60, 0.004, 19.75, [20.0, 20.5, 21.0], [19.5], 2e-4, seed=5,
                           engine="lammps")
    off = same.copy()
    off["phi"] += 0.01  # 35 combined sigma, twice the margin
    for other, verdict in ((same, "inconclusive"), (off, "not reproduced")):
        v = agreement_verdict(pd.concat([one, other]))
        assert v["verdict"] == verdict, v["reason"]
        assert "R = 1" in v["reason"]


def test_job_graph_is_a_down_chain_with_the_2d_up_sweep_after_it(tmp_path: Path) -> None:
    jobs = tilt_jobs("quick", tmp_path, ["reference"])
    by_name = {j.name: j for j in jobs}
    p3, p2 = PRESETS["quick"]["3d-hertz"], PRESETS["quick"]["2d-linear"]
    down3 = [j for j in jobs if j.labels["system"] == "3d-hertz" and j.labels["sweep"] == "down"
             and j.labels["law"] == "hertz"]
    assert [j.labels["tilt_deg"] for j in down3] == list(p3.down)
    assert all(by_name[j.depends_on].labels["tilt_deg"] > j.labels["tilt_deg"]
               for j in down3)
    assert all(j.skip_after == {"stopped"} for j in down3)
    up2 = [j for j in jobs if j.labels["sweep"] == "up"]
    assert [j.labels["tilt_deg"] for j in up2] == list(p2.up)
    assert by_name[up2[0].depends_on].labels["tilt_deg"] == p2.down[-1]
    linear = [j for j in jobs if j.labels["law"] == "linear" and j.labels["dimension"] == 3]
    assert len(linear) == 1 and linear[0].labels["tilt_deg"] == p3.compare_linear_at
    for j in jobs:  # continuation scenes start from their dependency's final state
        if j.depends_on:
            assert j.scene.state_file.endswith(f"{by_name[j.depends_on].run_dir.name}"
                                               "/final_state.csv")


@pytest.mark.slow
def test_smoke_tilt_study_and_its_report(tmp_path: Path) -> None:
    from bagnold.studies import run_study

    study = run_study("tilt", preset="smoke", out_dir=tmp_path, engines=[], workers=2)
    table = pd.read_csv(study / "results.csv")
    for column in ("engine", "system", "dimension", "law", "tilt_deg", "regime", "phi",
                   "phi_err", "mean_vx", "surface_vx", "stress_ratio", "stress_ratio_err",
                   "normal_stress_anomaly", "normal_stress_anomaly_err", "syy_deficit",
                   "syy_deficit_err", "bagnold_coefficient", "bagnold_coefficient_err",
                   "steps", "wall_seconds", "run_dir"):
        assert column in table, column
    assert set(table["engine"]) == {"reference"}
    assert set(table["regime"].dropna()) <= {"steady", "transient", "accelerating", "stopped"}
    fits = json.loads((study / "fits.json").read_text())
    assert set(fits) == {"reference/3d-hertz", "reference/2d-linear"}
    md, page = render_report(study)
    text = page.read_text()
    assert text.count("data:image/png;base64,") >= 2 and "Verdicts" in text
    assert "http://" not in text and "https://" not in text  # works offline


def test_a_steady_creep_counts_as_stopped_and_a_slow_flow_does_not() -> None:
    from bagnold.studies.runner import JobResult
    from bagnold.studies.tilt import CREEP_VELOCITY, results_table

    def result(name: str, mean_vx: float) -> JobResult:
        labels = {"system": "3d-hertz", "dimension": 3, "law": "hertz", "tilt_deg": 20.0,
                  "sweep": "down", "engine": "reference"}
        return JobResult(name, "k", "reference", "", "done", "steady", 1000, 1.0, labels,
                         {"mean_vx": mean_vx, "phi": 0.59})

    table = results_table([result("creep", 0.2 * CREEP_VELOCITY),
                           result("flow", 3 * CREEP_VELOCITY)])
    assert list(table["regime"]) == ["stopped", "steady"]
    assert "creeping" in table["reason"].iloc[0]
