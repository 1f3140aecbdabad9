"""Steady-state detection: where the plateau starts, and whether the run reached one at all.

Contract: takes the step-resolved scalar series of a run (``series.csv``: ``time``,
``kinetic_energy``, ``mean_vx``, ...; or :func:`series_from_snapshots`) and returns a frozen
:class:`SteadyState` with a :class:`FlowRegime` verdict -- never a silent guess:

``steady``
    every tested series has a plateau that is shown to be flat, and long enough:

    * **flat** is an equivalence test, not a significance test: the upper confidence bound
      (one-sided, at ``confidence``) of the drift over the plateau, ``(|b| + t se(b)) T``
      (``b`` the fitted slope, ``T`` the plateau's duration, ``se(b)`` corrected for
      autocorrelation by the statistical inefficiency of the residuals, Student's t with
      ``N/g - 2`` dof), must lie below the series' :class:`DriftBound`. A noisy ramp, whose
      trend is not *significantly* non-zero, is not flat: its bound is large.
    * **long enough**: the plateau holds at least ``min_effective_samples`` effectively
      independent samples ``N / g`` -- by default 35, enough for the statistical
      inefficiency, and so the drift's error bar, to be known to 27 % (the derivation is in
      :class:`~bagnold.analysis.statistics.VerdictPolicy`). The profiles computed over the
      window must have adequate errors too (``errors_adequate`` in bulk.json: eight blocks of
      eight statistical inefficiencies of the snapshots); :func:`analyze_run_dir
      <bagnold.analysis.bulk.analyze_run_dir>` refuses the verdict when they have not.
``stopped``
    the pile has come to rest: ``|mean_vx|`` stays below ``rest_velocity`` (in ``sqrt(g d)``)
    over the last ``tail_fraction`` of the run (theta < theta_r, or not yet failed);
``accelerating``
    no plateau, the mean velocity still growing at a rate that is not decreasing, and faster
    than ever before in the run -- the unstable acceleration of a pile above theta_max (or a
    run stopped much too early to tell);
``transient``
    none of the above: still relaxing towards a plateau (e.g. an approach from rest that has
    not finished), drifting too much or too short to tell. The reason says which.

The drift bounds (:func:`drift_bounds`, from :data:`bagnold.analysis.statistics.DEFAULTS`),
from the precision the verdicts need (the derivations are in
:class:`~bagnold.analysis.statistics.VerdictPolicy`):

=================  ======================  ==================================================
series             bound over the window   why
=================  ======================  ==================================================
``mean_vx``        5 % of its mean         strain rate to 2.5 %, Bagnold ``A`` to 5 %
``kinetic_energy`` 10 % of its mean        the same speed (``E ~ v^2``)
bulk ``phi``       0.002 (absolute)        the phi budget; a fifth of the engines' margin
=================  ======================  ==================================================

Bulk phi is not in ``series.csv``: :func:`bagnold.analysis.bulk.analyze_run_dir` tests it on
the profiles' time blocks (:func:`assess_drift`) and refuses the verdict (:func:`refuse`) when
it drifts or when the window's profile errors are not adequate.

The plateau start of each series is the one that maximises the number of effectively
independent samples after it, ``(N - t0) / g(t0)`` (Chodera, J. Chem. Theory Comput. 12, 1799
(2016)); the run's plateau starts at the latest of them. The paper needed ``5-20 10^6`` steps
to reach steady state from rest and averaged over ``2-8 10^6`` steps after (Ertas et al. 2000).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from bagnold.analysis.statistics import (
    DEFAULTS,
    Estimate,
    VerdictPolicy,
    critical_value,
    mean_with_error,
    one_sided_critical_value,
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
class DriftBound:
    """How far a series may drift over its plateau: ``limit`` times ``|mean|`` when
    ``relative``, else ``limit`` in the series' own units."""

    limit: float
    relative: bool = True

    def __post_init__(self) -> None:
        require_in_range("limit", self.limit, low=0.0, low_inclusive=False)

    def allowed(self, mean: float) -> float:
        return self.limit * abs(mean) if self.relative else self.limit

    def describe(self) -> str:
        return f"{self.limit:.0%} of the mean" if self.relative else f"{self.limit:g}"


def drift_bounds(policy: VerdictPolicy = DEFAULTS) -> dict[str, DriftBound]:
    """The drift bound of each tested series under ``policy`` (see the module docstring)."""
    return {"mean_vx": DriftBound(policy.vx_drift),
            "kinetic_energy": DriftBound(policy.kinetic_energy_drift),
            "phi": DriftBound(policy.phi_drift, relative=False)}


DRIFT_BOUNDS = drift_bounds()


@dataclass(frozen=True)
class PlateauAssessment:
    """The plateau of one series: where it starts, whether it is long enough and flat.

    ``drift`` is the fitted slope per unit time after the start, its error corrected by the
    statistical inefficiency of the residuals; ``relative_drift`` is ``|slope| * duration /
    |mean|``; ``drift_bound`` the one-sided ``confidence`` upper bound of ``|slope| *
    duration`` and ``allowed_drift`` what the series' :class:`DriftBound` allows (both in the
    series' units); ``flat`` when the bound is below the allowance, ``long_enough`` when
    ``effective_samples`` reaches the required number.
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
    drift_bound: float = math.nan
    allowed_drift: float = math.nan
    flat: bool = False
    long_enough: bool = False
    duration: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "column": self.column,
            "start_index": self.start_index,
            "start_time": self.start_time,
            "duration": _finite(self.duration),
            "n_samples": self.n_samples,
            "statistical_inefficiency": self.statistical_inefficiency,
            "effective_samples": self.effective_samples,
            "mean": self.mean.to_dict(),
            "drift": self.drift.to_dict(),
            "drift_p_value": _finite(self.drift_p_value),
            "relative_drift": _finite(self.relative_drift),
            "drift_bound": _finite(self.drift_bound),
            "allowed_drift": _finite(self.allowed_drift),
            "flat": self.flat,
            "long_enough": self.long_enough,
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


def _trend(time: np.ndarray, x: np.ndarray, independent: bool = False
           ) -> tuple[Estimate, float, float]:
    """OLS slope with its error inflated by ``sqrt(g)`` of the residuals (``g = 1`` when the
    samples are ``independent``, e.g. block means); (slope, two-sided p, g)."""
    t = time - time.mean()
    s_tt = float(np.sum(t * t))
    if s_tt <= 0 or x.size < 3:
        return Estimate(0.0, math.inf, 1.0), 1.0, 1.0
    slope = float(np.sum(t * (x - x.mean())) / s_tt)
    residual = x - x.mean() - slope * t
    g = 1.0 if independent else statistical_inefficiency(residual)
    variance = float(np.sum(residual**2)) / (x.size - 2)
    error = math.sqrt(variance / s_tt * g)
    dof = max(x.size / g - 2.0, 1.0)
    if error == 0.0:
        p_value = 1.0 if slope == 0.0 else 0.0
    else:
        p_value = float(2.0 * stats.t.sf(abs(slope) / error, dof))
    return Estimate(slope, error, dof), p_value, g


def _bound_text(bound: DriftBound, value: float, mean: float) -> str:
    if bound.relative:
        return f"{_relative_change(value, mean):.1%} of the mean"
    return f"{value:.2g}"


def assess_drift(
    time: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    *,
    column: str = "series",
    bound: DriftBound | None = None,
    confidence: float = DEFAULTS.confidence,
    min_effective_samples: float = DEFAULTS.min_effective_samples,
    independent: bool = False,
    start_index: int = 0,
) -> PlateauAssessment:
    """Whether a window (the whole of ``values``) is long enough and shown flat: the
    one-sided ``confidence`` upper bound of its drift ``(|b| + t se) T`` below ``bound``
    (default :data:`DRIFT_BOUNDS` of ``column``, else 5 % of the mean). ``independent``: the
    samples are block means (no autocorrelation correction; their number is the effective
    samples). ``start_index`` only labels where the window starts in a longer series."""
    t = np.asarray(time, dtype=float)
    x = np.asarray(values, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ValueError(f"time and values must be 1D of one shape; got {t.shape}, {x.shape}")
    if x.size < 3:
        raise ValueError(f"series {column!r} has {x.size} samples; a drift needs at least 3")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise ValueError(f"series {column!r} contains non-finite values")
    require_in_range("confidence", confidence, low=0.5, high=1.0, high_inclusive=False)
    require_in_range("min_effective_samples", min_effective_samples, low=0.0)
    bound = bound or DRIFT_BOUNDS.get(column, DriftBound(DEFAULTS.vx_drift))
    mean = mean_with_error(x) if not independent else Estimate(
        float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size)), float(x.size - 1))
    # effective samples from the residuals' inefficiency: a trend is the drift test's
    # business, not a shortage of samples
    drift, p_value, g = _trend(t, x, independent)
    effective = x.size / g
    duration = float(t[-1] - t[0])
    change = abs(drift.value) * duration
    upper = (abs(drift.value) + one_sided_critical_value(confidence, drift.dof) * drift.error
             ) * duration
    allowed = bound.allowed(mean.value)
    flat = bool(upper < allowed)
    long_enough = bool(effective >= min_effective_samples)
    passed = flat and long_enough
    level = f"{confidence:.0%}"
    span = f"t = {t[0]:.6g} to {t[-1]:.6g}"
    short = (f"only {effective:.1f} effectively independent samples over the plateau "
             f"({span}; statistical inefficiency of the residuals {g:.3g}); need "
             f"{min_effective_samples:g} for its drift bound and error bars to hold")
    drifting = (f"drifts by {_bound_text(bound, change, mean.value)} over the plateau "
                f"({span}); its {level} upper bound {_bound_text(bound, upper, mean.value)} "
                f"is not below the {bound.describe()} allowed")
    if not passed:
        reason = f"{column}: " + "; and ".join(
            text for text, failed in ((short, not long_enough), (drifting, not flat)) if failed)
    else:
        reason = (f"{column}: plateau over {span}, drift {_bound_text(bound, change, mean.value)}"
                  f" ({level} upper bound {_bound_text(bound, upper, mean.value)} < "
                  f"{bound.describe()}), {effective:.0f} independent samples")
    return PlateauAssessment(column, int(start_index), float(t[0]), int(x.size), float(g),
                             float(effective), mean, drift, p_value,
                             _relative_change(change, mean.value), passed, reason,
                             float(upper), float(allowed), flat, long_enough, duration)


def assess_plateau(
    time: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    *,
    column: str = "series",
    confidence: float = DEFAULTS.confidence,
    bound: DriftBound | None = None,
    min_effective_samples: float = DEFAULTS.min_effective_samples,
    min_plateau_fraction: float = 0.25,
) -> PlateauAssessment:
    """Find the plateau start of one series (:func:`find_plateau_start`) and test the plateau
    after it (:func:`assess_drift`)."""
    t = np.asarray(time, dtype=float)
    x = np.asarray(values, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ValueError(f"time and values must be 1D of one shape; got {t.shape}, {x.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise ValueError(f"series {column!r} contains non-finite values")
    start, _, _ = find_plateau_start(x, min_fraction=min_plateau_fraction)
    return assess_drift(t[start:], x[start:], column=column, bound=bound,
                        confidence=confidence, min_effective_samples=min_effective_samples,
                        start_index=start)


def refuse(state: SteadyState, assessments: Sequence[PlateauAssessment], reason: str
           ) -> SteadyState:
    """``state`` refused as steady: ``transient`` with ``reason`` (a further test of the
    window failed, e.g. bulk phi drifts or the profile errors are not adequate), the extra
    ``assessments`` appended; a verdict that was not steady is returned with them only."""
    combined = state.assessments + tuple(assessments)
    if state.regime is not FlowRegime.STEADY:
        return replace(state, assessments=combined)
    return SteadyState(FlowRegime.TRANSIENT, False, None, None, None, combined,
                       f"the series have a plateau from t = {state.start_time:.6g}, but "
                       f"{reason}", state.confidence)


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
    policy: VerdictPolicy = DEFAULTS,
    confidence: float | None = None,
    bounds: Mapping[str, DriftBound] | None = None,
    min_effective_samples: float | None = None,
    rest_velocity: float = 0.01,
    tail_fraction: float = 0.25,
    min_plateau_fraction: float = 0.25,
) -> SteadyState:
    """Classify a run from its scalar series (see the module docstring for the verdicts).

    ``confidence`` (default ``policy.confidence``) is that of each one-sided drift bound: a
    series drifting by exactly its allowance passes with probability at most ``1 -
    confidence``. ``bounds`` (default :func:`drift_bounds` of ``policy``) maps a column to
    its :class:`DriftBound`; ``min_effective_samples`` defaults to the policy's (35).
    ``rest_velocity`` in ``sqrt(g d)``; the plateau must cover at least
    ``min_plateau_fraction`` of the series. Every tested series is judged over the run's
    plateau, from the latest of their starts.
    """
    confidence = policy.confidence if confidence is None else confidence
    needed = policy.min_effective_samples if min_effective_samples is None \
        else min_effective_samples
    require_in_range("confidence", confidence, low=0.5, high=1.0, high_inclusive=False)
    require_in_range("min_effective_samples", needed, low=2.0)
    require_in_range("rest_velocity", rest_velocity, low=0.0)
    require_in_range("tail_fraction", tail_fraction, low=0.0, high=0.5, low_inclusive=False)
    if not columns:
        raise ValueError("columns is empty; name at least one series column to test")
    chosen = dict(drift_bounds(policy))
    chosen.update(bounds or {})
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
    values = {c: _column(series, c) for c in columns}
    assessments = tuple(
        assess_plateau(time, values[c], column=c, confidence=confidence, bound=chosen.get(c),
                       min_effective_samples=needed, min_plateau_fraction=min_plateau_fraction)
        for c in columns
    )
    start = max(a.start_index for a in assessments)
    if all(a.passed for a in assessments) and any(a.start_index != start for a in assessments):
        # judge every series over the one window the analysis will average
        assessments = tuple(
            assess_drift(time[start:], values[c][start:], column=c, bound=chosen.get(c),
                         confidence=confidence, min_effective_samples=needed,
                         start_index=start)
            for c in columns
        )
    if all(a.passed for a in assessments):
        return SteadyState(
            FlowRegime.STEADY, True, start, float(time[start]),
            None if steps is None else int(steps[start]), assessments,
            "; ".join(a.reason for a in assessments), confidence,
        )
    failed = "; ".join(a.reason for a in assessments if not a.passed)
    trend_values = velocity if has_velocity else values[columns[0]]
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
