"""Statistical errors of time averages: autocorrelation, block averaging, jackknife.

Every averaged quantity in :mod:`bagnold.analysis` carries an error bar computed here. Samples
of a DEM run (snapshots, series rows) are correlated in time, so the naive ``std / sqrt(N)``
underestimates the error by the square root of the *statistical inefficiency*

    g = 1 + 2 sum_{t>=1} rho(t)          (rho: normalised autocorrelation function),

the number of consecutive samples that carry one independent sample's worth of information
(Sokal 1997, "Monte Carlo methods in statistical mechanics"; Flyvbjerg & Petersen, J. Chem. Phys.
91, 461 (1989)). Two estimators are offered:

* :func:`mean_with_error` -- the mean of a scalar series with ``error**2 = g var / N``, ``g``
  from the autocorrelation function summed to Sokal's self-consistent window;
* :func:`block_average` -- contiguous blocks long compared to ``g`` are nearly independent; the
  standard error of the block means is the error of the mean. For derived quantities (ratios such
  as a velocity = momentum / mass, fits of whole profiles) :func:`jackknife` over the same blocks
  propagates the error without linearising by hand.

The block length is ``block_factor * g`` (default 8): for an exponentially correlated series the
batch-means variance is biased low by about ``1 / (2 * block_factor)`` (6 % at 8, i.e. 3 % in the
error), which is small against the error-of-the-error of a handful of blocks. Intervals use
Student's t with ``n_blocks - 1`` degrees of freedom, which accounts for the latter.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

DEFAULT_BLOCK_FACTOR = 8.0
DEFAULT_MIN_BLOCKS = 8
SOKAL_WINDOW_FACTOR = 5.0


def require_in_range(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
) -> None:
    """Raise ``ValueError`` naming ``name``, ``value`` and the allowed range if out of range."""
    lo_bracket = "[" if low_inclusive else "("
    hi_bracket = "]" if high_inclusive else ")"
    allowed = (
        f"{lo_bracket}{'-inf' if low is None else low}, {'inf' if high is None else high}"
        f"{hi_bracket}"
    )
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not a number; allowed range {allowed}") from None
    ok = math.isfinite(number)
    if low is not None:
        ok = ok and (number >= low if low_inclusive else number > low)
    if high is not None:
        ok = ok and (number <= high if high_inclusive else number < high)
    if not ok:
        raise ValueError(f"{name}={value!r} is outside the allowed range {allowed}")


@dataclass(frozen=True)
class Estimate:
    """A value with its one-standard-deviation error.

    ``dof`` is the number of degrees of freedom of the error estimate (``inf`` when the error is
    known exactly, e.g. from known measurement errors); intervals use Student's t with ``dof``.
    """

    value: float
    error: float
    dof: float = math.inf

    def interval(self, confidence: float = 0.95) -> tuple[float, float]:
        """Two-sided confidence interval ``value -/+ t_{dof} * error``."""
        half = self.critical_value(confidence) * self.error
        return (self.value - half, self.value + half)

    def critical_value(self, confidence: float = 0.95) -> float:
        require_in_range("confidence", confidence, low=0.0, high=1.0,
                         low_inclusive=False, high_inclusive=False)
        return critical_value(confidence, self.dof)

    def covers(self, truth: float, confidence: float = 0.95) -> bool:
        """Whether ``truth`` lies inside :meth:`interval` at ``confidence``."""
        low, high = self.interval(confidence)
        return bool(low <= truth <= high)

    def to_dict(self) -> dict[str, float | None]:
        return {
            "value": _finite_or_none(self.value),
            "error": _finite_or_none(self.error),
            "dof": _finite_or_none(self.dof),
        }


def critical_value(confidence: float, dof: float = math.inf) -> float:
    """Two-sided critical value: normal for ``dof = inf``, Student's t otherwise."""
    tail = 0.5 * (1.0 + confidence)
    if not math.isfinite(dof):
        return float(stats.norm.ppf(tail))
    if dof < 1:
        return math.inf
    return float(stats.t.ppf(tail, dof))


def estimates_agree(a: Estimate, b: Estimate, confidence: float = 0.99) -> bool | None:
    """Whether two independent estimates agree: ``|a - b|`` inside the two-sided
    ``confidence`` interval of their difference, Student's t with the Welch-Satterthwaite
    degrees of freedom (normal when both errors are exact). None when a number is missing.

    The one agreement rule of bagnold: studies, reports and tests all call it.
    """
    require_in_range("confidence", confidence, low=0.0, high=1.0, low_inclusive=False,
                     high_inclusive=False)
    numbers = (a.value, a.error, b.value, b.error)
    if any(x is None or not math.isfinite(float(x)) for x in numbers):
        return None
    va, vb = a.error**2, b.error**2
    if va + vb == 0:
        return bool(a.value == b.value)
    terms = (va**2 / a.dof if math.isfinite(a.dof) else 0.0) + (
        vb**2 / b.dof if math.isfinite(b.dof) else 0.0)
    dof = (va + vb) ** 2 / terms if terms > 0 else math.inf
    return bool(abs(a.value - b.value) <= critical_value(confidence, dof) * math.sqrt(va + vb))


def _finite_or_none(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _as_series(series: Sequence[float] | np.ndarray, name: str = "series") -> np.ndarray:
    values = np.asarray(series, dtype=float)
    if values.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {values.shape}")
    if values.size < 2:
        raise ValueError(f"{name} has {values.size} samples; at least 2 are required")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} contains non-finite values; all samples must be finite")
    return values


def autocorrelation(series: Sequence[float] | np.ndarray) -> np.ndarray:
    """Normalised autocorrelation ``rho(t)``, ``t = 0 .. N-1`` (FFT, biased estimator).

    A constant series has no fluctuations; its autocorrelation is defined as ``[1, 0, 0, ...]``.
    """
    values = _as_series(series)
    n = values.size
    centred = values - values.mean()
    size = 1 << (2 * n - 1).bit_length()
    spectrum = np.fft.rfft(centred, size)
    acov = np.fft.irfft(spectrum * np.conj(spectrum), size)[:n] / n
    if acov[0] <= 0.0:
        rho = np.zeros(n)
        rho[0] = 1.0
        return rho
    return acov / acov[0]


def statistical_inefficiency(
    series: Sequence[float] | np.ndarray, window_factor: float = SOKAL_WINDOW_FACTOR
) -> float:
    """``g = 1 + 2 sum_{t=1}^{W} rho(t)``, with Sokal's window: the smallest ``W >= c g / 2``.

    ``g`` is clamped to ``>= 1`` (anti-correlated noise is treated as uncorrelated, which errs on
    the side of larger error bars).
    """
    require_in_range("window_factor", window_factor, low=1.0)
    rho = autocorrelation(series)
    tau = 0.5 + np.cumsum(rho[1:])  # tau_int(W) = 1/2 + sum_{t=1}^{W} rho(t), W = 1..N-1
    lags = np.arange(1, rho.size)
    window = np.nonzero(lags >= window_factor * tau)[0]
    tau_int = tau[window[0]] if window.size else tau[-1]
    return max(1.0, 2.0 * float(tau_int))


def mean_with_error(series: Sequence[float] | np.ndarray) -> Estimate:
    """Mean of a correlated series, ``error = sqrt(g var / N)``, ``dof = N / g - 1``."""
    values = _as_series(series)
    g = statistical_inefficiency(values)
    n = values.size
    variance = values.var(ddof=1)
    return Estimate(float(values.mean()), math.sqrt(g * variance / n), max(n / g - 1.0, 1.0))


def choose_block_length(
    n_samples: int,
    inefficiency: float,
    *,
    block_factor: float = DEFAULT_BLOCK_FACTOR,
    min_blocks: int = DEFAULT_MIN_BLOCKS,
) -> tuple[int, bool]:
    """Block length ``ceil(block_factor * g)``, shortened to keep ``min_blocks`` blocks.

    Returns ``(block_length, adequate)``; ``adequate`` is false when the length had to be cut
    below ``block_factor * g`` (errors may then be underestimated) or fewer than two blocks fit.
    """
    require_in_range("n_samples", n_samples, low=1)
    require_in_range("inefficiency", inefficiency, low=1.0)
    require_in_range("block_factor", block_factor, low=1.0)
    require_in_range("min_blocks", min_blocks, low=2)
    wanted = max(1, math.ceil(block_factor * inefficiency))
    longest = max(1, n_samples // min_blocks)
    length = min(wanted, longest)
    adequate = length >= wanted and n_samples // length >= 2
    return length, adequate


@dataclass(frozen=True)
class BlockAverage:
    """Result of :func:`block_average`: the estimate and how it was obtained."""

    estimate: Estimate
    block_length: int
    n_blocks: int
    statistical_inefficiency: float
    adequate: bool

    @property
    def value(self) -> float:
        return self.estimate.value

    @property
    def error(self) -> float:
        return self.estimate.error


def block_average(
    series: Sequence[float] | np.ndarray,
    block_length: int | None = None,
    *,
    block_factor: float = DEFAULT_BLOCK_FACTOR,
    min_blocks: int = DEFAULT_MIN_BLOCKS,
) -> BlockAverage:
    """Mean and standard error from contiguous block means (Flyvbjerg & Petersen 1989).

    ``block_length=None`` chooses it with :func:`choose_block_length`. Leading samples that do
    not fill a block are dropped (the earliest data, closest to any transient).
    """
    values = _as_series(series)
    g = statistical_inefficiency(values)
    adequate = True
    if block_length is None:
        block_length, adequate = choose_block_length(
            values.size, g, block_factor=block_factor, min_blocks=min_blocks
        )
    else:
        require_in_range("block_length", block_length, low=1, high=values.size)
        block_length = int(block_length)
    n_blocks = values.size // block_length
    means = values[values.size - n_blocks * block_length:].reshape(n_blocks, block_length)
    means = means.mean(axis=1)
    if n_blocks < 2:
        estimate = Estimate(float(means.mean()), math.nan, 0.0)
        adequate = False
    else:
        estimate = Estimate(
            float(means.mean()), float(means.std(ddof=1) / math.sqrt(n_blocks)), n_blocks - 1.0
        )
    return BlockAverage(estimate, block_length, n_blocks, g, adequate)


def block_means(samples: np.ndarray, block_length: int) -> np.ndarray:
    """Means of contiguous blocks along axis 0; leading samples not filling a block dropped."""
    samples = np.asarray(samples, dtype=float)
    require_in_range("block_length", block_length, low=1, high=max(1, samples.shape[0]))
    n_blocks = samples.shape[0] // block_length
    kept = samples[samples.shape[0] - n_blocks * block_length:]
    return kept.reshape((n_blocks, block_length, *samples.shape[1:])).mean(axis=1)


def leave_one_out_means(block_mean_values: np.ndarray) -> np.ndarray:
    """Jackknife replicates: the mean of all blocks but ``b``, for each block ``b`` (axis 0)."""
    values = np.asarray(block_mean_values, dtype=float)
    n_blocks = values.shape[0]
    if n_blocks < 2:
        return values[:0]
    return (values.sum(axis=0, keepdims=True) - values) / (n_blocks - 1)


def jackknife_error(replicates: np.ndarray) -> np.ndarray:
    """Jackknife standard error from leave-one-out replicates along axis 0.

    ``error**2 = (n - 1) / n * sum_b (theta_b - mean theta)**2``; NaN for fewer than 2 replicates.
    """
    replicates = np.asarray(replicates, dtype=float)
    n = replicates.shape[0]
    if n < 2:
        return np.full(replicates.shape[1:], math.nan)
    spread = replicates - replicates.mean(axis=0, keepdims=True)
    return np.sqrt((n - 1) / n * np.sum(spread**2, axis=0))


def jackknife(
    block_mean_values: np.ndarray, estimator: Callable[[np.ndarray], Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Value and jackknife error of ``estimator(mean over blocks)``.

    ``estimator`` maps an array shaped like one block mean to a number or array. The value is the
    estimator applied to the mean of all blocks (not bias corrected, so that exact inputs give
    exact outputs); the error comes from the leave-one-block-out replicates.
    """
    values = np.asarray(block_mean_values, dtype=float)
    full = np.asarray(estimator(values.mean(axis=0)), dtype=float)
    replicates = leave_one_out_means(values)
    if replicates.shape[0] < 2:
        return full, np.full(full.shape, math.nan)
    estimates = np.stack([np.asarray(estimator(r), dtype=float) for r in replicates])
    return full, jackknife_error(estimates)


def binomial_acceptance(trials: int, probability: float, test_level: float = 1e-3
                        ) -> tuple[int, int]:
    """Central range of successes ``[low, high]`` of ``Binomial(trials, probability)`` holding
    at least ``1 - test_level`` of its mass -- e.g. how many of ``trials`` independent intervals
    at confidence ``probability`` may cover the truth if their stated confidence is right."""
    require_in_range("trials", trials, low=1)
    require_in_range("probability", probability, low=0.0, high=1.0)
    require_in_range("test_level", test_level, low=0.0, high=1.0, low_inclusive=False,
                     high_inclusive=False)
    low = int(stats.binom.ppf(0.5 * test_level, trials, probability))
    high = int(stats.binom.isf(0.5 * test_level, trials, probability))
    return low, high
