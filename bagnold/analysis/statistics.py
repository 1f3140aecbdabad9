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

Verdicts
--------
Every verdict of bagnold that says two things *agree*, or that a run is *steady*, is an
equivalence test with a stated margin: non-significance is never read as agreement. The
confidence and the margins live in one named policy, :data:`DEFAULTS` (a
:class:`VerdictPolicy`), used by the steady-state detector, the studies and their reports:

* :func:`equivalence_test` -- two one-sided tests (TOST; Schuirmann 1987) on two ensembles of
  realisations (:class:`Ensemble`): "equivalent within delta", "differs by X +- Y", or
  "inconclusive: about N more realisations needed" (N from the observed spread and the margin,
  :func:`realisations_needed`).
* the drift bounds of :mod:`bagnold.analysis.steady_state`: the upper confidence bound of a
  series' drift over its plateau must lie below a stated fraction of its mean.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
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

    A consistency check, not a verdict of agreement: a difference that is not resolved may
    just be hidden by wide errors. Tests use it to check that two estimates of one quantity
    are consistent (a physics invariant against its own error); every verdict a study,
    report or audit gives is an equivalence test with a stated margin
    (:func:`equivalence_test`, :func:`compare_estimates`).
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


# ------------------------------------------------------------------------------- verdicts


@dataclass(frozen=True)
class VerdictPolicy:
    """The confidence and margins of every verdict, in one place (:data:`DEFAULTS`).

    ``confidence`` is that of each one-sided test: TOST at ``alpha = 1 - confidence`` (the
    ``1 - 2 alpha`` interval of the difference inside the margin) and the upper bound of a
    drift. Margins and drift bounds come from the precision the verdicts need (reduced units):

    ``phi_margin`` (0.005)
        equivalence margin of bulk phi between engines, per angle and for the fitted phi(theta)
        curve: half the paper's own precision on phi_max, ``0.60(1)`` / ``0.81(1)``, so two
        engines equivalent within it cannot disagree on the paper's claim.
    ``phi_drift`` (0.002, absolute)
        largest drift of bulk phi over the averaging window: the phi budget of the accuracy
        study; a window mean then stands for every instant of the window within +-0.001, a
        fifth of ``phi_margin``.
    ``vx_drift`` (0.05 of the mean)
        largest drift of the mean velocity: the window mean then stands for the flow within
        +-2.5 %, so the strain rate within 2.5 % and a Bagnold coefficient
        ``A ~ gamma_dot^-2`` within 5 % -- a fifth of the gap between the paper's 3D
        linear/Hertz strain-rate ratio 1.35 and the edge 1.1 of the band it is judged in.
    ``kinetic_energy_drift`` (0.10 of the mean)
        the same bound on the flow's speed, as the kinetic energy ``~ v^2`` sees it
        (``d ln E = 2 d ln v``).
    ``min_effective_samples`` (35)
        effectively independent samples ``N / g`` a series' plateau must hold for its drift
        bound to be trusted: the bound's error scales as ``sqrt(g)``, and Sokal's ``g``
        (window ``c tau_int``, ``c = SOKAL_WINDOW_FACTOR``) has a relative error
        ``sqrt(2 (2 c tau_int + 1) / N) ~ sqrt(2 c / N_eff)`` (Madras & Sokal 1988); at
        ``N_eff = c (DEFAULT_MIN_BLOCKS - 1)`` the error bar of the drift is known to
        ``1 / sqrt(2 (DEFAULT_MIN_BLOCKS - 1))`` = 27 %, as well as a block error from the
        eight blocks that make profile errors adequate. The profiles' own adequacy
        (``errors_adequate``: eight blocks of eight statistical inefficiencies of the
        snapshots) is required beside it, by :func:`bagnold.analysis.bulk.analyze_run_dir`.
    ``flow_margin`` (0.05, relative)
        equivalence margin between engines of a flow quantity other than phi (mean v_x, the
        stress ratio, the dissipated power), as a fraction of the reference engine's mean:
        the same 5 % as ``vx_drift``, the precision within which a window mean stands for
        the flow.
    ``power`` (0.8)
        the probability with which the realisations an inconclusive verdict asks for would
        settle it, were the observed difference and spread the true ones.
    """

    confidence: float = 0.95
    phi_margin: float = 0.005
    phi_drift: float = 0.002
    vx_drift: float = 0.05
    kinetic_energy_drift: float = 0.10
    flow_margin: float = 0.05
    min_effective_samples: float = SOKAL_WINDOW_FACTOR * (DEFAULT_MIN_BLOCKS - 1)
    power: float = 0.8

    def __post_init__(self) -> None:
        for name in ("confidence", "power"):
            require_in_range(name, getattr(self, name), low=0.5, high=1.0,
                             high_inclusive=False)
        for name in ("phi_margin", "phi_drift", "vx_drift", "kinetic_energy_drift",
                     "flow_margin"):
            require_in_range(name, getattr(self, name), low=0.0, low_inclusive=False)
        require_in_range("min_effective_samples", self.min_effective_samples, low=2.0)

    def but(self, **changes: Any) -> VerdictPolicy:
        """A copy with ``changes`` (e.g. ``DEFAULTS.but(phi_margin=0.01)``)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in self.__dataclass_fields__}


DEFAULTS = VerdictPolicy()


def one_sided_critical_value(confidence: float, dof: float = math.inf) -> float:
    """``t`` with ``P(T <= t) = confidence`` (normal for ``dof = inf``)."""
    require_in_range("confidence", confidence, low=0.5, high=1.0, high_inclusive=False)
    return critical_value(2.0 * confidence - 1.0, dof)


@dataclass(frozen=True)
class Ensemble:
    """Realisations of one quantity: their mean, the standard deviation between them
    (``spread``, ddof = 1) and how many (``count``).

    A single run (``from_realisations=False``, :meth:`single_run`) carries its time-average
    error as ``spread`` with ``count = 1``: that error omits whatever differs between
    realisations (the chaotic spread, a pile that creeps in one realisation and flows in
    another), so no equivalence can rest on it.
    """

    mean: float
    spread: float
    count: int
    from_realisations: bool = True
    dof: float | None = None

    def __post_init__(self) -> None:
        require_in_range("count", self.count, low=1)
        require_in_range("spread", self.spread, low=0.0)
        require_in_range("mean", self.mean)
        if self.from_realisations and self.count < 2:
            raise ValueError(f"count={self.count}: an ensemble's spread needs at least 2 "
                             "realisations (use Ensemble.single_run for one run)")

    @classmethod
    def of(cls, values: Sequence[float] | np.ndarray) -> Ensemble:
        """The ensemble of per-realisation values (at least two)."""
        x = np.asarray(values, dtype=float)
        if x.ndim != 1 or x.size < 2:
            raise ValueError(f"values has shape {x.shape}: an ensemble needs at least 2 "
                             "realisations in a 1D array")
        if not np.all(np.isfinite(x)):
            raise ValueError("values contains non-finite numbers")
        return cls(float(x.mean()), float(x.std(ddof=1)), int(x.size))

    @classmethod
    def single_run(cls, estimate: Estimate) -> Ensemble:
        """One realisation with its time-average error."""
        return cls(float(estimate.value), float(estimate.error), 1, False,
                   None if not math.isfinite(estimate.dof) else float(estimate.dof))

    @property
    def error(self) -> float:
        """Standard error of the ensemble mean."""
        return self.spread / math.sqrt(self.count)

    @property
    def error_dof(self) -> float:
        if self.from_realisations:
            return float(self.count - 1)
        return math.inf if self.dof is None else self.dof

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "spread": self.spread, "count": self.count,
                "error": self.error, "from_realisations": self.from_realisations}


class Equivalence(enum.StrEnum):
    EQUIVALENT = "equivalent"
    DIFFERS = "differs"
    INCONCLUSIVE = "inconclusive"


@dataclass(frozen=True)
class EquivalenceVerdict:
    """Outcome of :func:`equivalence_test`: ``text`` says it in words.

    ``difference`` is ``b - a``; ``interval`` its ``1 - 2 alpha`` interval (the TOST
    interval); ``p_equivalence`` the larger of the two one-sided p-values;
    ``beyond_margin`` whether ``|b - a| > margin`` is shown at ``confidence``;
    ``realisations_needed`` the count per ensemble that would settle an inconclusive verdict
    (power :attr:`VerdictPolicy.power`), ``more_realisations`` how many that adds to the
    smaller ensemble.
    """

    outcome: Equivalence
    difference: Estimate
    margin: float
    confidence: float
    interval: tuple[float, float]
    p_equivalence: float
    significant: bool
    beyond_margin: bool
    from_realisations: bool
    realisations_needed: int | None
    more_realisations: int | None
    text: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "outcome": str(self.outcome), "text": self.text,
            "difference": self.difference.to_dict(), "margin": self.margin,
            "confidence": self.confidence,
            "interval": [_finite_or_none(x) for x in self.interval],
            "p_equivalence": _finite_or_none(self.p_equivalence),
            "significant": self.significant, "beyond_margin": self.beyond_margin,
            "from_realisations": self.from_realisations,
            "realisations_needed": self.realisations_needed,
            "more_realisations": self.more_realisations,
        }


def format_pm(value: float, error: float, *, sign: bool = False) -> str:
    """``+0.0101 ± 0.0005``: the error to two significant digits, the value to the same
    decimals (``sign``: the value alone, signed, at the error's decimals)."""
    if not (math.isfinite(error) and error > 0):
        return f"{value:+.4g}" if sign or not math.isfinite(error) else f"{value:+.4g} ± 0"
    decimals = max(0, 1 - math.floor(math.log10(error)))
    if sign:
        return f"{value:+.{decimals}f}"
    return f"{value:+.{decimals}f} ± {error:.{decimals}f}"


def _welch(a: Ensemble, b: Ensemble) -> tuple[float, float]:
    """Standard error of ``b.mean - a.mean`` and its Welch-Satterthwaite dof."""
    va, vb = a.error**2, b.error**2
    terms = (va**2 / a.error_dof if math.isfinite(a.error_dof) else 0.0) + (
        vb**2 / b.error_dof if math.isfinite(b.error_dof) else 0.0)
    dof = (va + vb) ** 2 / terms if terms > 0 else math.inf
    return math.sqrt(va + vb), dof


def verdict_power(spread_a: float, spread_b: float, difference: float, margin: float, n: int,
                  *, confidence: float = DEFAULTS.confidence) -> float:
    """Probability that :func:`equivalence_test` on ``n`` realisations of each ensemble is
    conclusive -- ``equivalent`` when ``|difference| < margin``, else ``differs`` -- were
    ``difference`` and the spreads the truth (normal sampling of the difference, Student's
    critical values with Welch's dof for equal counts)."""
    require_in_range("n", n, low=2)
    variance = spread_a**2 + spread_b**2
    if variance == 0:
        return 1.0 if abs(difference) != margin else 0.0
    se = math.sqrt(variance / n)
    fourth = spread_a**4 + spread_b**4
    dof = variance**2 * (n - 1) / fourth
    d = abs(difference)
    if d < margin:
        t = one_sided_critical_value(confidence, dof)
        return float(max(0.0, stats.norm.cdf((margin - d) / se - t)
                         + stats.norm.cdf((margin + d) / se - t) - 1.0))
    t = critical_value(confidence, dof)
    return float(stats.norm.cdf(d / se - t) + stats.norm.cdf(-d / se - t))


def realisations_needed(spread_a: float, spread_b: float, difference: float, margin: float,
                        *, confidence: float = DEFAULTS.confidence,
                        power: float = DEFAULTS.power, limit: int = 1_000_000) -> int | None:
    """Realisations per ensemble (the same ``n`` for both) for which the verdict would be
    conclusive with probability ``power`` (:func:`verdict_power`), were ``difference`` and
    the spreads the truth: TOST showing equivalence when ``|difference| < margin``, the
    difference shown otherwise. None when no ``n <= limit`` suffices (a difference on the
    margin itself)."""
    require_in_range("margin", margin, low=0.0, low_inclusive=False)
    if abs(difference) == margin:
        return None
    for n in _candidates(limit):
        if verdict_power(spread_a, spread_b, difference, margin, n,
                         confidence=confidence) >= power:
            return n
    return None


def _candidates(limit: int) -> Iterator[int]:
    """2, 3, ..., 200, then steps of 5 % up to ``limit`` ("about N" needs no more)."""
    yield from range(2, min(limit, 200) + 1)
    n = 200
    while n < limit:
        n = min(limit, int(n * 1.05) + 1)
        yield n


def equivalence_test(a: Ensemble, b: Ensemble, margin: float, *,
                     policy: VerdictPolicy = DEFAULTS, quantity: str = "the difference"
                     ) -> EquivalenceVerdict:
    """Two one-sided tests (TOST) on ``b - a`` against ``+-margin``, at ``policy.confidence``.

    * ``equivalent``: the ``1 - 2 alpha`` interval of ``b - a`` lies inside ``(-margin,
      margin)`` -- both one-sided nulls ``b - a <= -margin`` and ``b - a >= margin`` rejected;
    * ``differs``: ``b - a`` is non-zero at two-sided ``confidence`` (the text says whether
      it is also shown to exceed the margin);
    * ``inconclusive``: neither; with about how many realisations would settle it
      (:func:`realisations_needed`).

    With a single run on either side (``from_realisations`` false) the error omits the spread
    between realisations: equivalence is never concluded, and a difference only when it is
    shown beyond the margin ("large"); otherwise inconclusive, saying why.
    """
    require_in_range("margin", margin, low=0.0, low_inclusive=False)
    d = b.mean - a.mean
    se, dof = _welch(a, b)
    needed = realisations_needed(a.spread, b.spread, d, margin, confidence=policy.confidence,
                                 power=policy.power)
    more = None if needed is None else max(0, needed - min(a.count, b.count))
    return _verdict(d, se, dof, margin, policy, a.from_realisations and b.from_realisations,
                    quantity, needed, more)


def compare_estimates(a: Estimate, b: Estimate, margin: float, *,
                      policy: VerdictPolicy = DEFAULTS, quantity: str = "the difference",
                      from_realisations: bool = True) -> EquivalenceVerdict:
    """:func:`equivalence_test` on two estimates (e.g. fitted parameters, or a measurement
    against a stated value with ``error = 0``): Welch's dof from theirs; no realisation count
    is estimated. ``from_realisations`` false: their errors omit the spread between
    realisations (see :func:`equivalence_test`)."""
    require_in_range("margin", margin, low=0.0, low_inclusive=False)
    for x in (a.value, a.error, b.value, b.error):
        require_in_range("estimate", x)
    va, vb = a.error**2, b.error**2
    terms = (va**2 / a.dof if math.isfinite(a.dof) else 0.0) + (
        vb**2 / b.dof if math.isfinite(b.dof) else 0.0)
    dof = (va + vb) ** 2 / terms if terms > 0 else math.inf
    return _verdict(b.value - a.value, math.sqrt(va + vb), dof, margin, policy,
                    from_realisations, quantity, None, None)


def beyond_margin(verdict: EquivalenceVerdict, family: int = 1) -> bool:
    """Whether ``|difference| > margin`` is shown at ``confidence`` shared by a family of
    ``family`` such claims (Bonferroni: each one-sided at ``1 - alpha / family``)."""
    require_in_range("family", family, low=1)
    alpha = (1.0 - verdict.confidence) / family
    d = verdict.difference
    t = one_sided_critical_value(1.0 - alpha, d.dof)
    return bool(abs(d.value) - t * d.error > verdict.margin)


def _verdict(d: float, se: float, dof: float, margin: float, policy: VerdictPolicy,
             realisations: bool, quantity: str, needed: int | None, more: int | None
             ) -> EquivalenceVerdict:
    alpha = 1.0 - policy.confidence
    t1 = one_sided_critical_value(policy.confidence, dof)
    t2 = critical_value(policy.confidence, dof)
    if se > 0:
        p_equivalence = max(float(stats.t.sf((d + margin) / se, dof)),
                            float(stats.t.cdf((d - margin) / se, dof)))
    else:
        p_equivalence = 0.0 if abs(d) < margin else 1.0
    interval = (d - t1 * se, d + t1 * se)
    equivalent = interval[0] > -margin and interval[1] < margin
    significant = abs(d) > t2 * se
    beyond = abs(d) - t1 * se > margin
    difference = Estimate(d, se, dof)
    shown = f"{quantity} {format_pm(d, se)}"
    if equivalent and realisations:
        outcome = Equivalence.EQUIVALENT
        text = (f"equivalent within ±{margin:g} ({shown}; {1 - 2 * alpha:.0%} interval "
                f"{format_pm(interval[0], se, sign=True)} to "
                f"{format_pm(interval[1], se, sign=True)}, TOST p = {p_equivalence:.2g})")
        needed = more = None
    elif significant and (realisations or beyond):
        outcome = Equivalence.DIFFERS
        text = (f"differs by {format_pm(d, se)}"
                + (f" (beyond the margin ±{margin:g} at {policy.confidence:.0%})" if beyond
                   else f" (non-zero at {policy.confidence:.0%}; whether by more than "
                        f"±{margin:g} is not resolved)"))
        needed = more = None
    else:
        outcome = Equivalence.INCONCLUSIVE
        if not realisations:
            why = ("one realisation: its error is a single run's time-average error, which "
                   "omits the spread between realisations, so equivalence cannot be shown "
                   "and a difference only when it lies beyond the margin")
        else:
            why = (f"the {1 - 2 * alpha:.0%} interval {format_pm(interval[0], se, sign=True)} "
                   f"to {format_pm(interval[1], se, sign=True)} reaches beyond ±{margin:g}, "
                   "and the difference is not resolved from zero")
        lower_bound = "" if realisations else ", at least: the spread used is one run's error"
        count = ("" if more is None else
                 f"; about {more} more realisation(s) per ensemble needed (n ≈ {needed} "
                 f"each{lower_bound}, for {policy.power:.0%} power at the observed spread)")
        text = f"inconclusive: {shown}; {why}{count}"
    return EquivalenceVerdict(outcome, difference, float(margin), policy.confidence, interval,
                              p_equivalence, bool(significant), bool(beyond), realisations,
                              needed, more, text)
