"""The analysis on a real reference-engine run: a 2D linear-spring chute started from rest.

300 unit disks on a regular array of diameter-2 disks (the paper's 2D bottom), ``Lx = 20``,
tilt 22 degrees, ``k_n = 2e4`` (the low end of the paper's tested range, with ``tau_n`` scaled
as ``k_n^{-1/2}`` to keep Table I's restitution 0.92), ``dt = 1e-3`` (16 steps per contact),
2 x 10^6 steps = 2000 ``t_0`` (enough plateau for block errors that span its correlation time
several times over). The pile accelerates from rest for a few hundred ``t_0`` and then flows
steadily (at 24 degrees the same pile is still accelerating after 1000 ``t_0``: its
plateau starts near 1500). About 40 s on one core.

Checks: the steady-state detector finds that plateau and refuses the same run cut during its
acceleration. "Steady" is an equivalence test (the drift bound of issue 16): this small, soft
pile's mean velocity wanders slowly (decorrelation time ~ 24 t_0), so 1600 t_0 of plateau fix
its mean to about 1.2 % and its drift only to about 7 % (one-sided 95 %: t sqrt(12) times the
error of the mean) -- more than the 5 % the verdicts need. The detector must therefore say
*transient* for want of resolution, not for a drift: the fitted drift itself is far inside
the bound. (Under the old significance test this run was "steady".) In the flow the momentum
balance -- Eq 10 (``sigma_zz`` equals the weight
above) and Eq 11 (``sigma_xz = -tan(theta) sigma_zz``) -- holds slice by slice within the
statistical error the analysis computes itself, with slabs and with a Gaussian kernel; and the
same checks have the power to reject a wrong relation at this precision.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.analysis.bulk import analyze_run_dir
from bagnold.analysis.fits import balance_check, check_eq11
from bagnold.analysis.statistics import critical_value, one_sided_critical_value
from bagnold.analysis.steady_state import DRIFT_BOUNDS, FlowRegime, detect_steady_state
from bagnold.reference_engine import run_scene
from bagnold.rundir import (
    SeriesWriter,
    read_series,
    read_snapshots,
    write_snapshot,
)
from bagnold.scene import Scene, laws

pytestmark = pytest.mark.slow

KN = 2e4
SCENE = {
    "name": "analysis-chute-2d",
    "dimension": 2,
    "seed": 1,
    "box": {"lx": 20.0},
    "gravity": {"g": 1.0, "tilt_deg": 22.0},
    "contact": {**laws.TABLE_I_LINEAR.as_dict(), "law": laws.LINEAR.name, "kn": KN,
                "tau_n": laws.TABLE_I_LINEAR.tau_n * math.sqrt(laws.TABLE_I_KN / KN)},
    "bottom": {"kind": "regular-array", "diameter": 2.0},
    "fill": {"count": 300, "diameter": 1.0},
    "run": {"dt": 1e-3, "steps": 2_000_000, "integrator": "velocity-verlet",
            "sample_every": 2000},
}
ACCELERATING_PHASE = 60.0  # t_0: the run is cut here, mid-acceleration, for the refusal test


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("chute2d")
    summary = run_scene(Scene.from_dict(SCENE), out, threads=1)
    assert summary["completed"], summary.get("failure")
    return out


@pytest.fixture(scope="module")
def analysis(run_dir: Path):
    return analyze_run_dir(run_dir)


def test_detector_finds_the_plateau_of_a_run_from_rest(run_dir: Path, analysis) -> None:
    steady = analysis.steady_state
    series = read_series(run_dir)
    time, velocity = series["time"], series["mean_vx"]
    vx = next(a for a in steady.assessments if a.column == "mean_vx")
    assert 0.0 < vx.start_time < time[-1]
    # The plateau excludes the start from rest: its mean lies well above the early velocity.
    early = velocity[time < 0.1 * time[-1]].mean()
    assert vx.mean.value - early > critical_value(0.999, vx.mean.dof) * vx.mean.error
    # Not shown steady: the drift is resolved only to its bound, which exceeds the allowance,
    # while the fitted drift is well inside it -- a call for longer averaging, not a ramp.
    assert steady.regime is FlowRegime.TRANSIENT, steady.reason
    assert vx.relative_drift < 0.5 * DRIFT_BOUNDS["mean_vx"].limit
    assert not vx.flat and vx.drift_bound > vx.allowed_drift and "upper bound" in vx.reason
    # the resolution is what the statistics of the window say: t sqrt(12) sigma_mean
    resolution = one_sided_critical_value(0.95, vx.drift.dof) * math.sqrt(12.0) * (
        vx.mean.error / vx.mean.value)
    assert resolution > DRIFT_BOUNDS["mean_vx"].limit
    assert analysis.window[0] >= vx.start_time


def test_detector_refuses_the_run_cut_during_its_acceleration(run_dir: Path,
                                                              tmp_path: Path) -> None:
    series = pd.DataFrame(read_series(run_dir))
    cut = series[series["time"] <= ACCELERATING_PHASE]
    verdict = detect_steady_state(cut)
    assert not verdict.reached and verdict.regime in (FlowRegime.TRANSIENT,
                                                      FlowRegime.ACCELERATING)
    # The same through a run directory: bulk.json records the refusal.
    for snap in read_snapshots(run_dir):
        if snap.time <= ACCELERATING_PHASE:
            write_snapshot(tmp_path, snap)
    writer = SeriesWriter(tmp_path)
    for row in cut.to_dict("records"):
        writer.write(row)
    writer.close()
    result = analyze_run_dir(tmp_path)
    payload = json.loads((tmp_path / "bulk.json").read_text())
    assert not result.steady_state.reached and payload["steady_state"]["reached"] is False
    assert any("not in steady state" in w for w in payload["warnings"])


def test_force_balance_holds_slice_by_slice_in_steady_state(analysis) -> None:
    for check in (analysis.bulk.eq10, analysis.bulk.eq11):
        assert check.holds, f"{check.equation}: {check.reason}"
        assert check.n_slices >= 15  # the whole pile above the bottom array is tested
    assert analysis.profiles.errors_adequate


def test_force_balance_holds_with_a_gaussian_kernel(run_dir: Path) -> None:
    result = analyze_run_dir(run_dir, kernel="gaussian", gaussian_width=1.0, write=False)
    assert result.bulk.eq10.holds, result.bulk.eq10.reason
    assert result.bulk.eq11.holds, result.bulk.eq11.reason


def test_the_checks_reject_a_wrong_relation_at_this_precision(analysis) -> None:
    profiles = analysis.profiles
    region = profiles.balance_region()
    # A wrong relation, off by four times the typical relative error of a slice, must fail.
    eq11 = analysis.bulk.eq11.table
    typical = float(np.median(eq11["residual_err"] / np.abs(eq11["measured"])))
    factor = 1.0 + 4.0 * typical
    wrong_tilt = math.degrees(math.atan(factor * math.tan(math.radians(profiles.tilt_deg))))
    assert not check_eq11(dataclasses.replace(profiles, tilt_deg=wrong_tilt)).holds
    _, error = profiles.jackknife(lambda f: f["szz"] - factor * f["szz_weight"])
    wrong = balance_check("Eq 10 (weight off)", profiles.z[region],
                          profiles.value("szz")[region],
                          factor * profiles.value("szz_weight")[region], error[region],
                          error_dof=profiles.n_blocks - 1)
    assert not wrong.holds, wrong.reason


def test_outputs_beside_the_run(run_dir: Path, analysis) -> None:
    table = pd.read_csv(run_dir / "profiles.csv")
    for name in ("phi", "rho", "vx", "vy", "vz", "sxx", "syy", "szz", "sxy", "sxz", "syz"):
        assert f"{name}_err" in table.columns
        assert np.all(np.isfinite(table[f"{name}_err"][table["phi"] > 0.1]))
    payload = json.loads((run_dir / "bulk.json").read_text())
    assert payload["steady_state"]["regime"] == str(analysis.steady_state.regime)
    assert {"drift_bound", "allowed_drift", "flat"} <= set(payload["steady_state"]["series"][0])
    assert payload["bulk"]["eq10"]["holds"] and payload["bulk"]["eq11"]["holds"]
    # The flowing 2D pile is looser than the paper's phi_max = 0.81 and far from the crystal.
    dense = table["phi"][(table["z"] > 2.0) & (table["z"] < 10.0)]
    assert np.all(dense < math.pi / (2.0 * math.sqrt(3.0)))
