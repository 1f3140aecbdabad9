"""Steady-state detection on synthetic series with a known answer.

Series: a relaxation ``A (1 - exp(-t / tau_r))`` (a pile started from rest) plus stationary
AR(1) noise of known statistical inefficiency ``g = (1 + a) / (1 - a)``. "Steady" is an
equivalence test: the one-sided upper bound of the drift over the plateau must lie below the
series' drift bound (mean v_x 5 %, kinetic energy 10 % of the mean). A correct detector
therefore accepts a stationary plateau whenever its noise resolves the bound -- with the
probability that the bound ``|b| + t se(b)`` stays below the allowance, computed here from the
AR(1) parameters -- its plateau mean covers ``A`` at the stated confidence, and it refuses
series that are still relaxing, accelerating or drifting (a noisy ramp, whose drift is not
significantly non-zero, included). Counts over seeds are checked against the binomial
distribution at test level 1e-3.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import signal, stats

from bagnold.analysis.statistics import DEFAULTS, binomial_acceptance, one_sided_critical_value
from bagnold.analysis.steady_state import (
    DRIFT_BOUNDS,
    FlowRegime,
    assess_plateau,
    detect_steady_state,
    find_plateau_start,
    series_from_snapshots,
)
from bagnold.rundir import Snapshot

TEST_LEVEL = 1e-3
SEEDS = 200


def ar1(n: int, a: float, sd: float, rng: np.random.Generator) -> np.ndarray:
    """Stationary AR(1) with stationary standard deviation ``sd``."""
    noise = rng.standard_normal(n) * sd * math.sqrt(1.0 - a * a)
    noise[0] = rng.standard_normal() * sd
    return signal.lfilter([1.0], [1.0, -a], noise)


def pass_probability(n_plateau: int, a: float, relative_sd: float, limit: float,
                     confidence: float = DEFAULTS.confidence) -> float:
    """Probability that a stationary AR(1) plateau of ``n_plateau`` samples (relative noise
    ``relative_sd``) passes a relative drift bound ``limit``: the OLS drift over the window
    is normal with sd ``s = relative_sd sqrt(12 g / N)`` (``S_tt = N T^2 / 12``), and the
    test needs ``|b| + t s < limit``."""
    g = (1.0 + a) / (1.0 - a)
    s = relative_sd * math.sqrt(12.0 * g / n_plateau)
    t = one_sided_critical_value(confidence, n_plateau / g - 2.0)
    return float(max(0.0, 1.0 - 2.0 * stats.norm.sf(limit / s - t)))


def relaxation(n: int, plateau: float, tau_r: float, noise: np.ndarray) -> pd.DataFrame:
    t = np.arange(n, dtype=float)
    velocity = plateau * (1.0 - np.exp(-t / tau_r)) + noise
    return pd.DataFrame({"step": (1000 * t).astype(int), "time": t, "mean_vx": velocity,
                         "kinetic_energy": 0.5 * 300 * velocity**2})


def test_run_from_rest_reaches_a_plateau_whose_mean_covers_the_truth() -> None:
    rng = np.random.default_rng(21)
    plateau, tau_r, sd, a = 10.0, 50.0, 0.2, 0.9
    n = 2000
    accepted, covered, small_bias = 0, 0, 0
    for _ in range(SEEDS):
        series = relaxation(n, plateau, tau_r, ar1(n, a, sd, rng))
        result = detect_steady_state(series, columns=("mean_vx",))
        if not result.reached:
            continue
        accepted += 1
        (assessment,) = result.assessments
        covered += assessment.mean.covers(plateau, 0.95)
        # What is left of the approach shifts the plateau mean by less than its error bar.
        left = plateau * np.exp(-np.arange(result.start_index, n) / tau_r)
        small_bias += float(np.mean(left)) < assessment.mean.error
    # the plateau holds at least the last quarter: the least likely pass
    p_pass = pass_probability(n // 4, a, sd / plateau, DRIFT_BOUNDS["mean_vx"].limit)
    low, _ = binomial_acceptance(SEEDS, p_pass, TEST_LEVEL)
    assert accepted >= low, f"accepted {accepted} of {SEEDS} plateaus, expected >= {low}"
    low, high = binomial_acceptance(accepted, 0.95, TEST_LEVEL)
    assert low <= covered <= high, f"plateau mean covered the truth {covered}/{accepted}"
    assert small_bias == accepted


def test_stationary_series_is_steady_from_the_start() -> None:
    rng = np.random.default_rng(22)
    accepted, starts, n, a, sd, mean = 0, [], 1000, 0.5, 0.1, 5.0
    for _ in range(SEEDS):
        velocity = mean + ar1(n, a, sd, rng)
        series = pd.DataFrame({"time": np.arange(n, dtype=float), "mean_vx": velocity,
                               "kinetic_energy": 0.5 * 300 * velocity**2})
        result = detect_steady_state(series)
        accepted += result.reached
        starts.append(result.start_index if result.reached else 0)
    # Both series (KE ~ v^2: twice the relative noise, twice the bound) must pass; a union
    # bound on the two failures, for the shortest plateau allowed (a quarter).
    fail = sum(1.0 - pass_probability(n // 4, a, k * sd / mean, DRIFT_BOUNDS[c].limit)
               for k, c in ((1, "mean_vx"), (2, "kinetic_energy")))
    low, _ = binomial_acceptance(SEEDS, 1.0 - fail, TEST_LEVEL)
    assert accepted >= low
    assert np.median(starts) < n / 4


def test_relaxing_run_that_has_not_reached_its_plateau_is_refused() -> None:
    rng = np.random.default_rng(23)
    # Cut at 2.5 tau_r: the remaining rise over the tested tail exceeds its error ~50-fold.
    for _ in range(50):
        series = relaxation(250, 10.0, 100.0, 0.05 * rng.standard_normal(250))
        result = detect_steady_state(series)
        assert not result.reached
        assert result.regime is FlowRegime.TRANSIENT, result.reason
        assert result.start_time is None and "no plateau" in result.reason


@pytest.mark.parametrize("shape", ["linear", "quadratic"])
def test_accelerating_pile_is_classified_as_such(shape: str) -> None:
    rng = np.random.default_rng(24)
    t = np.arange(1000, dtype=float)
    growth = 0.01 * t if shape == "linear" else 1e-5 * t**2
    series = pd.DataFrame({"time": t, "mean_vx": 1.0 + growth + 0.05 * rng.standard_normal(1000),
                           "kinetic_energy": (1.0 + growth) ** 2})
    result = detect_steady_state(series)
    assert result.regime is FlowRegime.ACCELERATING, result.reason
    assert not result.reached and result.flowing


def test_stopped_pile_is_classified_as_such() -> None:
    rng = np.random.default_rng(25)
    t = np.arange(500, dtype=float)
    velocity = 0.5 * np.exp(-t / 20.0) + 1e-4 * rng.standard_normal(500)
    series = pd.DataFrame({"time": t, "mean_vx": velocity, "kinetic_energy": velocity**2})
    result = detect_steady_state(series)
    assert result.regime is FlowRegime.STOPPED and not result.reached and not result.flowing
    assert "at rest" in result.reason
    # Without a rest criterion the same tail is a (trivial) plateau: the verdict is explicit.
    assert detect_steady_state(series, rest_velocity=0.0).regime is not FlowRegime.STOPPED


def test_find_plateau_start_and_assessment() -> None:
    assert find_plateau_start(np.ones(50))[0] == 0
    step = np.concatenate([np.zeros(100), np.ones(300)])
    start, _, _ = find_plateau_start(step)
    assert 90 <= start <= 110  # candidates every 2 samples; the step is at 100
    assessment = assess_plateau(np.arange(400.0), step, column="x")
    assert assessment.passed and assessment.relative_drift == 0.0
    assert assessment.drift_bound == 0.0 and assessment.flat and assessment.long_enough
    flat = pd.DataFrame({"time": np.arange(100.0), "mean_vx": np.ones(100),
                         "kinetic_energy": np.full(100, 150.0)})
    as_dict = detect_steady_state(flat).to_dict()
    assert as_dict["regime"] == "steady" and len(as_dict["series"]) == 2
    assert {"drift_bound", "allowed_drift", "flat", "long_enough"} <= set(as_dict["series"][0])


def test_series_from_snapshots_uses_mobile_particles() -> None:
    velocities = np.array([[1.0, 0.0, 0.5], [3.0, 0.0, -0.5], [9.0, 9.0, 9.0]])
    snap = Snapshot(step=5, time=0.5, dimension=3, box=(1.0, 1.0), tilt_deg=20.0, gravity=1.0,
                    ids=np.arange(3), positions=np.zeros((3, 3)), velocities=velocities,
                    angular_velocities=np.zeros((3, 3)), diameters=np.ones(3),
                    masses=np.array([1.0, 3.0, 1.0]), fixed=np.array([False, False, True]))
    table = series_from_snapshots([snap])
    row = table.iloc[0]
    assert row["mean_vx"] == pytest.approx((1.0 + 9.0) / 4.0, rel=1e-15)
    assert row["mean_vz"] == pytest.approx((0.5 - 1.5) / 4.0, rel=1e-15)
    assert row["kinetic_energy"] == pytest.approx(0.5 * (1.25 + 3 * 9.25), rel=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"columns": ("missing",)}, "missing"),
        ({"confidence": 1.0}, "confidence"),
        ({"tail_fraction": 0.9}, "tail_fraction"),
        ({"columns": ()}, "columns"),
    ],
)
def test_bad_input_names_the_parameter(kwargs: dict, name: str) -> None:
    series = relaxation(50, 1.0, 1e-9, np.zeros(50))
    with pytest.raises(ValueError, match=name):
        detect_steady_state(series, **kwargs)
    with pytest.raises(ValueError, match="at least 8"):
        detect_steady_state(relaxation(5, 1.0, 1.0, np.zeros(5)))


def test_pile_that_almost_stops_and_restarts_is_not_accelerating() -> None:
    """Near theta_r a pile can slow to nearly nothing and start again (seen in the quick tilt
    sweep at 20.5 degrees): growing at the end, but slower than it ever was, so transient."""
    rng = np.random.default_rng(26)
    t = np.arange(700, dtype=float)
    velocity = np.where(t < 500, 0.9 * (1 - t / 520), 0.9 * (1 - 500 / 520) + 0.0015 * (t - 500))
    velocity = velocity + 0.01 * rng.standard_normal(t.size)
    series = pd.DataFrame({"time": t, "mean_vx": velocity, "kinetic_energy": 400 * velocity**2})
    result = detect_steady_state(series)
    assert result.regime is FlowRegime.TRANSIENT, result.reason
    # growth that sets new highs is a runaway
    runaway = 0.2 + 0.004 * t + 0.01 * rng.standard_normal(t.size)
    series = pd.DataFrame({"time": t, "mean_vx": runaway, "kinetic_energy": 400 * runaway**2})
    assert detect_steady_state(series).regime is FlowRegime.ACCELERATING
