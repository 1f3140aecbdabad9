""""Steady means steady": the drift of a plateau must be shown *small* (an equivalence bound),
not merely not significant -- on constructed series with a known drift.

The oracle for every count is the sampling distribution of the OLS drift over a window of
AR(1) noise: normal with sd ``s = sd sqrt(12 g / N)`` (:func:`pass_probability`). The ramps are
built like the run that exposed the old test (issue 16: ``3d-hertz/reference/start-23``,
mean v_x from 0.72 to 1.16 over t = 7 to 30, a drift of 45 % of the mean at p = 0.016, passed
by a 99 % significance test) and at the length of a quick-preset window (4-10 x 10^5 steps,
series every 0.2 time units).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.analysis.bulk import analyze_run_dir
from bagnold.analysis.statistics import DEFAULTS, binomial_acceptance, one_sided_critical_value
from bagnold.analysis.steady_state import (
    DRIFT_BOUNDS,
    DriftBound,
    FlowRegime,
    assess_drift,
    detect_steady_state,
)
from tests.analysis import test_bulk
from tests.analysis.test_steady_state import TEST_LEVEL, ar1, pass_probability

SEEDS = 200
SERIES_DT = 0.2  # series_every = 2000 steps at dt = 1e-4


def ramp(t: np.ndarray, mean: float, drift: float, noise: np.ndarray) -> pd.DataFrame:
    """mean v_x rising linearly by ``drift`` (a fraction of ``mean``) over ``t``, plus noise;
    the kinetic energy of 800 grains moving with it."""
    span = t[-1] - t[0]
    velocity = mean * (1.0 + drift * ((t - t[0]) / span - 0.5)) + noise
    return pd.DataFrame({"time": t, "step": np.round(t / 1e-4).astype(int),
                         "mean_vx": velocity, "kinetic_energy": 400.0 * velocity**2})


@pytest.mark.parametrize(("t0", "t1", "drift", "relative_sd"),
                         [(7.0, 30.0, 0.45, 0.25),   # start-23 of the issue
                          (0.0, 60.0, 0.10, 0.10)])  # a slow ramp over a quick window
def test_a_noisy_ramp_is_not_steady_though_its_drift_is_not_significant(
        t0: float, t1: float, drift: float, relative_sd: float) -> None:
    rng = np.random.default_rng(41)
    t = np.arange(t0, t1 + 1e-9, SERIES_DT)
    a = 2.0 / 3.0  # g = 5: a decorrelation time of 0.5 (the quick 3D pile, measured)
    steady = insignificant = 0
    for _ in range(SEEDS):
        series = ramp(t, 0.92, drift, ar1(t.size, a, relative_sd * 0.92, rng))
        result = detect_steady_state(series)
        # the drift bound alone refuses it: with the old sample requirement (10) too
        alone = detect_steady_state(series, columns=("mean_vx",), min_effective_samples=10)
        (vx,) = alone.assessments
        steady += result.reached or alone.reached
        if not alone.reached:
            assert not vx.flat and "upper bound" in vx.reason, vx.reason
            assert "5% of the mean allowed" in vx.reason
        insignificant += vx.drift_p_value >= 0.01
    # An equivalence test at 1 - confidence passes a drift *at* its bound at most that often;
    # these drift by 2 to 9 times the bound.
    _, high = binomial_acceptance(SEEDS, 1.0 - DEFAULTS.confidence, TEST_LEVEL)
    assert steady <= high, f"{steady} of {SEEDS} ramps called steady (at most {high})"
    # ... and the significance test it replaces would have called some of them steady
    assert insignificant > 0


def test_a_stationary_series_at_the_length_of_a_quick_window_is_steady() -> None:
    rng = np.random.default_rng(42)
    n, a, mean, sd = 300, 2.0 / 3.0, 1.8, 0.03  # 60 time units, v_x 1.8 +- 1.7 %
    accepted = 0
    for _ in range(SEEDS):
        velocity = mean + ar1(n, a, sd, rng)
        series = pd.DataFrame({"time": SERIES_DT * np.arange(n), "mean_vx": velocity,
                               "kinetic_energy": 400.0 * velocity**2})
        accepted += detect_steady_state(series).reached
    fail = sum(1.0 - pass_probability(n // 4, a, k * sd / mean, DRIFT_BOUNDS[c].limit)
               for k, c in ((1, "mean_vx"), (2, "kinetic_energy")))
    low, _ = binomial_acceptance(SEEDS, 1.0 - fail, TEST_LEVEL)
    assert accepted >= low, f"{accepted} of {SEEDS} stationary series steady, need {low}"


@pytest.mark.parametrize(("column", "limit"), [("mean_vx", 0.05), ("kinetic_energy", 0.10)])
def test_the_bound_sits_at_the_stated_fraction_of_the_mean(column: str, limit: float) -> None:
    """Without noise the bound is the drift itself: just inside passes, just outside fails --
    over a given window, and over the plateau the detector picks (at least the last quarter,
    so a ramp must drift by four times the bound over the run to fail there)."""
    assert DRIFT_BOUNDS[column].limit == limit and DRIFT_BOUNDS[column].relative
    t = np.arange(0.0, 60.0, SERIES_DT)
    for drift, steady in ((0.8 * limit, True), (1.2 * limit, False)):
        x = 2.0 * (1.0 + drift * (t / t[-1] - 0.5))
        window = assess_drift(t, x, column=column)
        assert window.relative_drift == pytest.approx(drift, rel=1e-9)
        assert window.passed is steady, window.reason
        x = 2.0 * (1.0 + 4 * drift * (t / t[-1] - 0.5))  # the last quarter drifts by `drift`
        result = detect_steady_state(pd.DataFrame({"time": t, column: x}), columns=(column,),
                                     velocity_column="none")
        assert result.reached is steady, result.reason


def test_stationary_noise_too_large_to_resolve_the_bound_is_not_steady() -> None:
    """Equivalence must be shown: a window too noisy to bound its drift is transient."""
    rng = np.random.default_rng(43)
    n, a, sd = 300, 2.0 / 3.0, 0.25
    # the probability of passing is negligible: |b| + t s < 5 % with s ~ 4.6 %
    assert pass_probability(n, a, sd, 0.05) == 0.0
    for _ in range(20):
        velocity = 1.0 + ar1(n, a, sd, rng)
        result = detect_steady_state(pd.DataFrame({"time": SERIES_DT * np.arange(n),
                                                   "mean_vx": velocity}), columns=("mean_vx",))
        assert result.regime is FlowRegime.TRANSIENT and "upper bound" in result.reason


def test_bulk_phi_drift_bound_is_absolute() -> None:
    """Bulk phi from eight independent block means: 0.002 absolute, at the policy's
    confidence; the bound is |b| T + t se T, so a noise-free 0.0015 passes, 0.0025 fails, and
    noise of the size that makes the bound reach 0.002 fails about half the time."""
    assert DRIFT_BOUNDS["phi"] == DriftBound(DEFAULTS.phi_drift, relative=False)
    times = np.arange(8.0) * 10.0 + 5.0
    for drift, passes in ((0.0015, True), (0.0025, False)):
        phi = 0.58 + drift * (times - times.mean()) / (times[-1] - times[0])
        result = assess_drift(times, phi, column="phi", bound=DRIFT_BOUNDS["phi"],
                              min_effective_samples=0, independent=True)
        assert result.passed is passes, result.reason
        assert result.drift_bound == pytest.approx(drift, rel=1e-9)
    # with block noise sigma the bound's resolution is t sigma sqrt(12 / n) (n = 8 blocks)
    rng = np.random.default_rng(44)
    t_crit = one_sided_critical_value(DEFAULTS.confidence, 6)
    sigma = DEFAULTS.phi_drift / (t_crit * math.sqrt(12.0 / 8) * 3.0)  # resolves a third
    passed = sum(assess_drift(times, 0.58 + sigma * rng.standard_normal(8), column="phi",
                              bound=DRIFT_BOUNDS["phi"], min_effective_samples=0,
                              independent=True).passed for _ in range(SEEDS))
    assert passed > SEEDS // 2


def _write_pile_run(run_dir: Path, snapshots: list, series_rows: int,
                    rng: np.random.Generator) -> None:
    for snap in snapshots:
        test_bulk.write_snapshot(run_dir, snap)
    writer = test_bulk.SeriesWriter(run_dir)
    span = snapshots[-1].time - snapshots[0].time
    for k in range(series_rows):
        v = 7.0 + 0.05 * rng.standard_normal()
        writer.write({"step": k, "time": snapshots[0].time + span * k / (series_rows - 1),
                      "kinetic_energy": 150.0 * v * v, "rotational_energy": 0.0,
                      "mean_vx": v, "mean_vz": 0.0, "max_overlap": 0.0, "contacts": 0})
    writer.close()


def test_a_steady_series_with_inadequate_profile_errors_is_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(45)
    # 40 snapshots: 8 blocks of 5, shorter than 8 statistical inefficiencies
    snaps = [test_bulk.layered_pile(rng, step=s, force_noise=0.1) for s in range(40)]
    _write_pile_run(tmp_path, snaps, 400, rng)
    result = analyze_run_dir(tmp_path, write=False)
    assert not result.profiles.errors_adequate
    assert result.steady_state.regime is FlowRegime.TRANSIENT
    assert "profile errors are not adequate" in result.steady_state.reason
    assert "the series have a plateau" in result.steady_state.reason


def test_a_pile_whose_bulk_compacts_is_refused(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The bulk gains a disk per layer half-way (phi + pi/80 = 0.039): bulk phi drifts far
    beyond 0.002 while the series are flat, and the verdict says so; the same pile without it
    is steady."""
    rng = np.random.default_rng(46)
    steady, compacting = [], []
    base = list(test_bulk.LAYERS)
    dense = base[:3] + [19] * 12 + base[15:]
    for s in range(128):
        steady.append(test_bulk.layered_pile(rng, step=s, force_noise=0.1))
        monkeypatch.setattr(test_bulk, "LAYERS", base if s < 64 else dense)
        compacting.append(test_bulk.layered_pile(rng, step=s, force_noise=0.1))
        monkeypatch.setattr(test_bulk, "LAYERS", base)
    _write_pile_run(tmp_path / "steady", steady, 400, rng)
    _write_pile_run(tmp_path / "compacting", compacting, 400, rng)
    good = analyze_run_dir(tmp_path / "steady", write=False)
    assert good.steady_state.reached, good.steady_state.reason
    bad = analyze_run_dir(tmp_path / "compacting", write=False)
    # (the jump also lengthens the mass series' correlation: its errors are not adequate)
    assert bad.steady_state.regime is FlowRegime.TRANSIENT
    assert "bulk phi: drifts by" in bad.steady_state.reason
    assert bad.steady_state.assessments[-1].column == "phi"
