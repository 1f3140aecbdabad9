"""The tilt study's realisations and preparations: independent chains per fill seed, the
ensemble per angle with the spread between realisations as the error, fits with those errors,
and the start run labelled a preparation that no fit or verdict uses."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.analysis.statistics import binomial_acceptance
from bagnold.studies.runner import JobResult
from bagnold.studies.tilt import (
    PRESETS,
    analyse_table,
    ensemble_table,
    fit_system,
    pile_layers,
    regime_caveat,
    results_table,
    tilt_jobs,
)
from tests.studies.test_tilt import synthetic_sweep

TEST_LEVEL = 1e-3


def test_realisations_are_independent_chains_with_their_own_fill_seed(tmp_path: Path) -> None:
    p = PRESETS["smoke"]["3d-hertz"]
    assert p.realisations >= 2
    jobs = tilt_jobs("smoke", tmp_path, ["reference"], ["3d-hertz"])
    by_name = {j.name: j for j in jobs}
    per = {k: [j for j in jobs if j.labels["realisation"] == k]
           for k in range(1, p.realisations + 1)}
    assert sum(len(v) for v in per.values()) == len(jobs)
    assert len({len(v) for v in per.values()}) == 1  # the same protocol in each
    for k, chain in per.items():
        starts = [j for j in chain if j.depends_on is None]
        assert len(starts) == 1 and starts[0].scene.seed == k
        for j in chain:  # a chain never reaches into another realisation
            root = j
            while root.depends_on is not None:
                root = by_name[root.depends_on]
            assert root is starts[0]
            assert f"/r{k}/" in j.name and j.run_dir.parent.name == f"r{k}"
    # different seeds, different piles
    assert per[1][0].scene.hash() != per[2][0].scene.hash()
    # one realisation keeps the layout (and content keys) of earlier studies
    quick = tilt_jobs("quick", tmp_path, ["reference"], ["3d-hertz"])
    assert all("/r1/" not in j.name and j.labels["realisation"] == 1 for j in quick)
    assert quick[0].run_dir == tmp_path / "3d-hertz" / "reference" / "start-23"


def result(sweep: str, tilt: float, regime: str, phi: float, realisation: int = 1
           ) -> JobResult:
    labels = {"system": "3d-hertz", "dimension": 3, "law": "hertz", "tilt_deg": tilt,
              "sweep": sweep, "engine": "reference", "realisation": realisation}
    return JobResult(f"{sweep}-{tilt}-{realisation}", "k", "reference", "", "done", regime,
                     1000, 1.0, labels, {"mean_vx": 1.0, "phi": phi, "phi_err": 1e-4})


def test_the_start_run_is_a_preparation_that_no_fit_or_verdict_uses() -> None:
    runs = [result("start", 23.0, "steady", 0.30)]  # far off the line: would ruin a fit
    runs += [result("down", t, "steady", 0.60 - 0.004 * (t - 19.75)) for t in
             (20.0, 20.5, 21.0, 21.5)]
    runs += [result("down", 19.5, "stopped", math.nan)]
    table = results_table(runs)
    start = table[table["sweep"] == "start"].iloc[0]
    assert start["role"] == "preparation" and "preparation" in start["reason"]
    assert set(table[table["sweep"] == "down"]["role"]) == {"measurement"}
    assert 23.0 not in set(ensemble_table(table)["tilt_deg"])
    fits, verdicts = analyse_table(table)
    fit = fits["reference/3d-hertz"]
    assert fit["steady_angles"] == [20.0, 20.5, 21.0, 21.5]
    assert fit["fit"]["chi2"] == pytest.approx(0.0, abs=1e-12)  # the line, exactly
    # as the fit sees only the down-sweep, so does the ensemble of the same table with a
    # steady start at a *down-sweep* angle (no "start" ever counts as a realisation)
    same_angle = results_table(runs + [result("start", 20.0, "steady", 0.30)])
    e = ensemble_table(same_angle)
    assert int(e[e["tilt_deg"] == 20.0]["realisations"].iloc[0]) == 1


def test_the_ensemble_is_the_mean_with_the_spread_between_realisations_as_error() -> None:
    values = {1: 0.590, 2: 0.594, 3: 0.586}
    runs = [result("down", 21.0, "steady", v, k) for k, v in values.items()]
    runs += [result("down", 20.5, "steady", 0.595, 1), result("down", 20.5, "stopped",
                                                              math.nan, 2),
             result("down", 20.5, "steady", 0.597, 3)]
    runs += [result("down", 22.0, "steady", 0.58, 1)]
    e = ensemble_table(results_table(runs)).set_index("tilt_deg")
    x = np.array(list(values.values()))
    row = e.loc[21.0]
    assert row["regime"] == "steady" and row["error_kind"] == "realisations"
    assert row["phi"] == pytest.approx(x.mean(), rel=1e-15)
    assert row["phi_spread"] == pytest.approx(x.std(ddof=1), rel=1e-12)
    assert row["phi_err"] == pytest.approx(x.std(ddof=1) / math.sqrt(3), rel=1e-12)
    # one stopped, two flowing: mixed -- never fitted as a flow
    assert e.loc[20.5]["regime"] == "mixed" and e.loc[20.5]["n_steady"] == 2
    # one realisation: the run's own time-average error, said so
    assert e.loc[22.0]["error_kind"] == "time-average" and e.loc[22.0]["phi_err"] == 1e-4


def test_eq9_with_realisation_errors_covers_the_truth_and_reports_chi2_per_dof() -> None:
    """Three realisations per angle with scatter sigma, weighted by the ensemble errors (the
    spread of three, 2 dof each): the slope's 1.96-sigma interval covers the truth at least
    as often as P(|t_2| < 1.96) = 0.81, the worst case of one 2-dof spread dominating (five
    angles' spreads together are closer to normal); chi2/dof is reported."""
    from scipy import stats

    tilts = [20.0, 20.5, 21.0, 21.5, 22.0]
    covered, trials = 0, 200
    for seed in range(trials):
        table = pd.concat([synthetic_sweep(3, 0.60, 0.004, 19.75, tilts, [19.5], 2e-3,
                                           seed=1000 * seed + k, realisation=k + 1)
                           for k in range(3)])
        fit = fit_system(table, 3)
        f = fit["fit"]
        assert fit["realisations"] == 3 and "spread between 3 realisations" in fit["errors"]
        assert f["reduced_chi2"] == pytest.approx(f["chi2"] / f["dof"], rel=1e-12)
        covered += abs(f["c"]["value"] - 0.004) <= 1.96 * f["c"]["error"]
    worst = 1.0 - 2.0 * float(stats.t.sf(1.96, 2))
    low, _ = binomial_acceptance(trials, worst, TEST_LEVEL)
    assert covered >= low, f"{covered} of {trials}"


def test_thin_piles_are_named_outside_the_papers_regime() -> None:
    quick, paper = PRESETS["quick"]["3d-hertz"], PRESETS["paper"]["3d-hertz"]
    assert 15 < pile_layers(quick) < 20 and regime_caveat(quick) is not None
    assert "20 layers" in regime_caveat(quick)
    assert pile_layers(paper) >= 35 and regime_caveat(paper) is None


def test_the_report_never_prints_a_failed_bagnold_fit_as_a_number(tmp_path: Path) -> None:
    import json

    from bagnold.report.tilt import _bagnold_cells

    run = tmp_path / "run"
    run.mkdir()
    (run / "bulk.json").write_text(json.dumps({"bulk": {"fig3": {
        "with_offset": None, "without_offset": None,
        "reasons": {"with_offset": "A is not determined: its error 5.5e+02 is as large as "
                                   "A = 1.8e+13"}}}}))
    row = pd.Series({"regime": "steady", "sweep": "down", "tilt_deg": 21.0, "realisation": 1,
                     "run_dir": str(run), "fig3_coefficient": math.nan,
                     "fig3_coefficient_err": math.nan, "fig3_offset": math.nan,
                     "fig3_offset_err": math.nan})
    failures: list[str] = []
    cells = _bagnold_cells(row, failures)
    assert cells == ["— (no fit)", "— (no fit)"]
    assert len(failures) == 1 and "not determined" in failures[0]
    good = row.copy()
    good[["fig3_coefficient", "fig3_coefficient_err", "fig3_offset", "fig3_offset_err"]] = (
        2.0, 0.1, 0.0, 0.2)
    assert all(c[0].isdigit() or c[0] == "-" for c in _bagnold_cells(good, []))
