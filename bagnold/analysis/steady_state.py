"""Steady-state detection: where the plateau starts, and whether the run reached one at all.

Contract: takes the step-resolved scalar series of a run (``series.csv``: ``time``,
``kinetic_energy``, ``mean_vx``, ...; or :func:`series_from_snapshots`) and returns a frozen
:class:`SteadyState` with a :class:`FlowRegime` verdict -- never a silent guess:

``steady``
    every tested series has a plateau: after its start the series has no trend, statistically
    (linear drift consistent with zero at ``confidence``, its error corrected for
    autocorrelation) or physically (the drift over the plateau is below
    ``relative_drift_tolerance`` of the mean), and the plateau holds at least
    ``min_effective_samples`` independent samples;
``stopped``
    the pile has come to rest: ``|mean_vx|`` stays below ``rest_velocity`` (in ``sqrt(g d)``)
    over the last ``tail_fraction`` of the run (theta < theta_r, or not yet failed);
``accelerating``
    no plateau, the mean velocity still growing at a rate that is not decreasing, and faster
    than ever before in the run -- the unstable acceleration of a pile above theta_max (or a
    run stopped much too early to tell);
``transient``
    none of the above: still relaxing towards a plateau (e.g. an approach from rest that has
    not finished), or too short to tell.

The plateau start of each series is the one that maximises the number of effectively
independent samples after it, ``(N - t0) / g(t0)`` (Chodera, J. Chem. Theory Comput. 12, 1799
(2016)); the run's plateau starts at the latest of them. The paper needed ``5-20 10^6`` steps
to reach steady state from rest and averaged over ``2-8 10^6`` steps after (Ertas et al. 2000).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from bagnold.analysis.statistics import (
    Estimate,
    critical_value,
    mean_with_error,
    require_in_range,
    statistical_inefficiency,
)
from bagnold.rundir import Snapshot

DEFAULT_COLUMNS = ("kinetic_energy", "mean_vx")


class FlowRegime(enum.StrEnum):
    STEADY = "steady"
    TRANSIENT = "transient"
    ACCELERATING = "accelerating"
    STOPPED = "stopped"


@dataclass(frozen=True)
class PlateauAssessment:
    """The plateau of one series: where it starts and whether it is free of drift.

    ``drift`` is the fitted slope per unit time after the start, its error corrected by the
    statistical inefficiency of the residuals; ``relative_drift`` is ``|slope| * duration /
    |mean|``.
    """

    column: str
    start_index: int
    start_time: float
    n_samples: int
    statistical_inefficiency: float
    effective_samples: float
    mean: Estimate
    drift: Estimate
    drift_p_value: float
    relative_drift: float
    passed: bool
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "column": self.column,
            "start_index": self.start_index,
            "start_time": self.start_time,
            "n_samples": self.n_samples,
            "statistical_inefficiency": self.statistical_inefficiency,
            "effective_samples": self.effective_samples,
            "mean": self.mean.to_dict(),
            "drift": self.drift.to_dict(),
            "drift_p_value": _finite(self.drift_p_value),
            "relative_drift": _finite(self.relative_drift),
            "passed": self.passed,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class SteadyState:
    """Verdict on a run: ``regime``, and where the plateau starts when ``reached``.

    ``start_time`` / ``start_step`` / ``start_index`` are None unless ``reached``.
    """

    regime: FlowRegime
    reached: bool
    start_index: int | None
    start_time: float | None
    start_step: int | None
    assessments: tuple[PlateauAssessment, ...]
    reason: str
    confidence: float

    @property
    def flowing(self) -> bool:
        """Whether the pile sustained flow (steady or accelerating), for theta_r brackets."""
        return self.regime in (FlowRegime.STEADY, FlowRegime.ACCELERATING)

    def to_dict(self) -> dict[str, Any]:
        return {
            "regime": str(self.regime),
            "reached": self.reached,
            "start_index": self.start_index,
            "start_time": self.start_time,
            "start_step": self.start_step,
            "reason": self.reason,
            "confidence": self.confidence,
            "series": [a.to_dict() for a in self.assessments],
        }


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def find_plateau_start(values: Sequence[float] | np.ndarray, *, min_fraction: float = 0.25,
                       min_samples: int = 8, max_candidates: int = 100
                       ) -> tuple[int, float, float]:
    """Index ``t0`` maximising ``(N - t0) / g(x[t0:])``; returns ``(t0, g, N_eff)``.

    Candidates are spaced evenly (at most ``max_candidates``) and leave at least
    ``min_fraction`` of the series and ``min_samples`` samples after ``t0``: ``g`` estimated
    from a short tail is biased low, which would otherwise favour spurious late starts.
    """
    x = np.asarray(values, dtype=float)
    require_in_range("min_samples", min_samples, low=2)
    require_in_range("min_fraction", min_fraction, low=0.0, high=1.0, low_inclusive=False)
    if x.size < min_samples:
        raise ValueError(f"values has {x.size} samples; at least min_samples={min_samples}")
    last = x.size - max(min_samples, math.ceil(min_fraction * x.size))
    last = max(last, 0)
    stride = max(1, math.ceil((last + 1) / max_candidates))
    best = (0, 1.0, -math.inf)
    for t0 in range(0, last + 1, stride):
        g = statistical_inefficiency(x[t0:])
        effective = (x.size - t0) / g
        if effective > best[2]:
            best = (t0, g, effective)
    return best


def _trend(time: np.ndarray, x: np.ndarray) -> tuple[Estimate, float, float]:
    """OLS slope with its error inflated by ``sqrt(g)`` of the residuals; (slope, p, g)."""
    t = time - time.mean()
    s_tt = float(np.sum(t * t))
    if s_tt <= 0 or x.size < 3:
        return Estimate(0.0, math.inf, 1.0), 1.0, 1.0
    slope = float(np.sum(t * (x - x.mean())) / s_tt)
    residual = x - x.mean() - slope * t
    g = statistical_inefficiency(residual)
    variance = float(np.sum(residual**2)) / (x.size - 2)
    error = math.sqrt(variance / s_tt * g)
    dof = max(x.size / g - 2.0, 1.0)
    if error == 0.0:
        p_value = 1.0 if slope == 0.0 else 0.0
    else:
        p_value = float(2.0 * stats.t.sf(abs(slope) / error, dof))
    return Estimate(slope, error, dof), p_value, g


def assess_plateau(
    time: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    *,
    column: str = "series",
    confidence: float = 0.99,
    relative_drift_tolerance: float = 0.02,
    min_effective_samples: float = 10.0,
    min_plateau_fraction: float = 0.25,
) -> PlateauAssessment:
    """Find the plateau start of one series (:func:`find_plateau_start`) and test the plateau
    for drift."""
    t = np.asarray(time, dtype=float)
    x = np.asarray(values, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ValueError(f"time and values must be 1D of one shape; got {t.shape}, {x.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise ValueError(f"series {column!r} contains non-finite values")
    start, g, effective = find_plateau_start(x, min_fraction=min_plateau_fraction)
    tail_t, tail_x = t[start:], x[start:]
    mean = mean_with_error(tail_x)
    drift, p_value, _ = _trend(tail_t, tail_x)
    duration = float(tail_t[-1] - tail_t[0])
    change = abs(drift.value) * duration
    relative = _relative_change(change, mean.value)
    significance = 1.0 - confidence
    enough = effective >= min_effective_samples
    flat = p_value >= significance or relative <= relative_drift_tolerance
    passed = bool(enough and flat)
    if not enough:
        reason = (f"{column}: only {effective:.1f} independent samples after the plateau start "
                  f"(need {min_effective_samples:g})")
    elif not flat:
        reason = (f"{column}: drifts by {relative:.1%} of its mean over the plateau "
                  f"(p = {p_value:.2g} < {significance:.2g})")
    else:
        reason = f"{column}: plateau from t = {tail_t[0]:.6g}, drift {relative:.1%} of the mean"
    return PlateauAssessment(column, int(start), float(t[start]), int(tail_x.size), float(g),
                             float(effective), mean, drift, p_value, relative, passed, reason)


def _relative_change(change: float, mean: float) -> float:
    if mean != 0.0:
        return change / abs(mean)
    return 0.0 if change == 0.0 else math.inf


def _column(series: Mapping[str, Any] | pd.DataFrame, name: str) -> np.ndarray:
    if name not in series:
        raise ValueError(f"series has no column {name!r}; available: {sorted(series.keys())}")
    return np.asarray(series[name], dtype=float)


def detect_steady_state(
    series: Mapping[str, Any] | pd.DataFrame,
    *,
    columns: Sequence[str] = DEFAULT_COLUMNS,
    time_column: str = "time",
    step_column: str = "step",
    velocity_column: str = "mean_vx",
    confidence: float = 0.99,
    relative_drift_tolerance: float = 0.02,
    min_effective_samples: float = 10.0,
    rest_velocity: float = 0.01,
    tail_fraction: float = 0.25,
    min_plateau_fraction: float = 0.25,
) -> SteadyState:
    """Classify a run from its scalar series (see the module docstring for the verdicts).

    ``confidence`` is that of the drift test (a stationary run is refused with probability
    ``1 - confidence`` per series); ``rest_velocity`` in ``sqrt(g d)``; the plateau must cover
    at least ``min_plateau_fraction`` of the series.
    """
    require_in_range("confidence", confidence, low=0.0, high=1.0, low_inclusive=False,
                     high_inclusive=False)
    require_in_range("relative_drift_tolerance", relative_drift_tolerance, low=0.0)
    require_in_range("min_effective_samples", min_effective_samples, low=2.0)
    require_in_range("rest_velocity", rest_velocity, low=0.0)
    require_in_range("tail_fraction", tail_fraction, low=0.0, high=0.5, low_inclusive=False)
    if not columns:
        raise ValueError("columns is empty; name at least one series column to test")
    time = _column(series, time_column)
    steps = np.asarray(series[step_column]) if step_column in series else None
    n = time.size
    if n < 8:
        raise ValueError(f"series has {n} samples; at least 8 are needed to find a plateau")
    has_velocity = velocity_column in series
    if has_velocity:
        velocity = _column(series, velocity_column)
        tail = velocity[n - max(2, round(tail_fraction * n)):]
        if np.max(np.abs(tail)) < rest_velocity:
            return SteadyState(
                FlowRegime.STOPPED, False, None, None, None, (),
                f"|{velocity_column}| < rest_velocity = {rest_velocity:g} over the last "
                f"{tail_fraction:.0%} of the run: the pile is at rest", confidence,
            )
    assessments = tuple(
        assess_plateau(time, _column(series, c), column=c, confidence=confidence,
                       relative_drift_tolerance=relative_drift_tolerance,
                       min_effective_samples=min_effective_samples,
                       min_plateau_fraction=min_plateau_fraction)
        for c in columns
    )
    if all(a.passed for a in assessments):
        start = max(a.start_index for a in assessments)
        return SteadyState(
            FlowRegime.STEADY, True, start, float(time[start]),
            None if steps is None else int(steps[start]), assessments,
            "; ".join(a.reason for a in assessments), confidence,
        )
    failed = "; ".join(a.reason for a in assessments if not a.passed)
    trend_values = velocity if has_velocity else _column(series, columns[0])
    if _still_accelerating(time, trend_values, confidence):
        regime = FlowRegime.ACCELERATING
        reason = f"no plateau and the flow keeps accelerating ({failed})"
    else:
        regime = FlowRegime.TRANSIENT
        reason = f"no plateau yet ({failed})"
    return SteadyState(regime, False, None, None, None, assessments, reason, confidence)


def _still_accelerating(time: np.ndarray, values: np.ndarray, confidence: float) -> bool:
    """Growth over the last quarter significantly positive and not slower than over the one
    before (a relaxing approach to a plateau decelerates), and the flow faster than ever
    before (the last quarter's mean above every earlier quarter's): a pile near theta_r that
    almost stops and then starts again grows for a while, but is not running away."""
    n = values.size
    quarter = max(3, n // 4)
    if 2 * quarter > n:
        return False
    sign = 1.0 if np.mean(values[n - quarter:]) >= 0 else -1.0
    last_mean = float(np.mean(sign * values[n - quarter:]))
    earlier = [float(np.mean(sign * values[k:k + quarter]))
               for k in range(0, n - quarter - quarter + 1, quarter)]
    if earlier and last_mean <= max(earlier):
        return False
    previous, _, _ = _trend(time[n - 2 * quarter:n - quarter], sign * values[n - 2 * quarter:
                                                                               n - quarter])
    last, _, _ = _trend(time[n - quarter:], sign * values[n - quarter:])
    critical = critical_value(confidence, last.dof)
    growing = last.value > critical * last.error
    not_slowing = last.value >= previous.value - critical * math.hypot(previous.error,
                                                                        last.error)
    return bool(growing and not_slowing)


def series_from_snapshots(snapshots: Sequence[Snapshot]) -> pd.DataFrame:
    """``step, time, kinetic_energy, mean_vx, mean_vz`` of the mobile particles, per snapshot
    (for runs without ``series.csv``). ``mean_v`` is mass weighted."""
    rows = []
    for snap in snapshots:
        mobile = ~np.asarray(snap.fixed, dtype=bool)
        m = np.asarray(snap.masses, dtype=float)[mobile]
        v = np.asarray(snap.velocities, dtype=float)[mobile]
        total = float(m.sum())
        momentum = (m[:, None] * v).sum(axis=0) if m.size else np.zeros(3)
        rows.append({
            "step": int(snap.step),
            "time": float(snap.time),
            "kinetic_energy": float(0.5 * np.sum(m[:, None] * v * v)),
            "mean_vx": float(momentum[0] / total) if total > 0 else 0.0,
            "mean_vz": float(momentum[2] / total) if total > 0 else 0.0,
        })
    return pd.DataFrame(rows, columns=["step", "time", "kinetic_energy", "mean_vx", "mean_vz"])
