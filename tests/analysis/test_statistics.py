"""Statistical errors: autocorrelation, block averages and jackknife against known truths.

Oracles: an AR(1) process x_t = a x_{t-1} + e_t has the exact statistical inefficiency
g = (1 + a) / (1 - a) and mean 0; coverage of the truth by stated intervals is checked against
the binomial distribution (test level 1e-3, the probability that a correct estimator fails).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bagnold.analysis.statistics import (
    Estimate,
    autocorrelation,
    binomial_acceptance,
    block_average,
    block_means,
    choose_block_length,
    critical_value,
    jackknife,
    jackknife_error,
    leave_one_out_means,
    mean_with_error,
    require_in_range,
    statistical_inefficiency,
)

TEST_LEVEL = 1e-3
CONFIDENCE = 0.95


def ar1(n: int, a: float, rng: np.random.Generator) -> np.ndarray:
    """Stationary AR(1) with unit innovations, started from its stationary distribution."""
    noise = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = noise[0] / math.sqrt(1.0 - a * a)
    for t in range(1, n):
        x[t] = a * x[t - 1] + noise[t]
    return x


def assert_coverage(hits: int, trials: int, confidence: float) -> None:
    """The number of intervals covering the truth is consistent with their stated confidence."""
    low, high = binomial_acceptance(trials, confidence, TEST_LEVEL)
    assert low <= hits <= high, (
        f"{hits} of {trials} intervals covered the truth; a correct {confidence:.0%} interval "
        f"covers between {low} and {high} (binomial, test level {TEST_LEVEL})"
    )


def test_assert_coverage_can_fail() -> None:
    # The naive error std/sqrt(N) ignores correlation: on AR(1) with g = 9 it covers ~50 %.
    rng = np.random.default_rng(1)
    trials, hits = 200, 0
    for _ in range(trials):
        x = ar1(400, 0.8, rng)
        naive = Estimate(x.mean(), x.std(ddof=1) / math.sqrt(x.size))
        hits += naive.covers(0.0, CONFIDENCE)
    with pytest.raises(AssertionError, match="intervals covered the truth"):
        assert_coverage(hits, trials, CONFIDENCE)
    with pytest.raises(AssertionError):
        assert_coverage(trials, trials, 0.5)  # too many hits fails as well


def test_autocorrelation_of_constant_and_white_noise() -> None:
    rho = autocorrelation(np.full(10, 3.0))
    assert rho[0] == 1.0 and np.all(rho[1:] == 0.0)
    assert statistical_inefficiency(np.full(10, 3.0)) == 1.0
    rng = np.random.default_rng(2)
    n = 100_000
    rho = autocorrelation(rng.standard_normal(n))
    # White noise: rho(t > 0) ~ N(0, 1/N); 5 sigma bound over the first lags.
    assert np.all(np.abs(rho[1:50]) < 5.0 / math.sqrt(n))


@pytest.mark.parametrize("a", [0.0, 0.5, 0.9])
def test_statistical_inefficiency_of_ar1(a: float) -> None:
    rng = np.random.default_rng(3)
    n = 200_000
    x = ar1(n, a, rng)
    exact = (1.0 + a) / (1.0 - a)
    estimate = statistical_inefficiency(x)
    # Sokal: var(tau_hat) ~ 2 (2W + 1) / N tau^2 with window W ~ 5 tau; 5 sigma.
    tau = exact / 2.0
    window = max(5.0 * tau, 1.0)
    sigma = exact * math.sqrt(2.0 * (2.0 * window + 1.0) / n)
    assert abs(estimate - exact) < 5.0 * sigma + 1e-12


def test_block_average_covers_the_mean_at_stated_confidence() -> None:
    rng = np.random.default_rng(4)
    trials, hits = 300, 0
    for _ in range(trials):
        result = block_average(ar1(3000, 0.8, rng))
        assert result.adequate
        hits += result.estimate.covers(0.0, CONFIDENCE)
    assert_coverage(hits, trials, CONFIDENCE)


def test_mean_with_error_covers_the_mean_at_stated_confidence() -> None:
    rng = np.random.default_rng(5)
    trials, hits = 300, 0
    for _ in range(trials):
        hits += mean_with_error(ar1(3000, 0.8, rng)).covers(0.0, CONFIDENCE)
    assert_coverage(hits, trials, CONFIDENCE)


def test_block_average_of_uncorrelated_data_matches_the_standard_error() -> None:
    rng = np.random.default_rng(6)
    x = rng.standard_normal(64)
    result = block_average(x, block_length=1)
    assert result.n_blocks == 64
    assert result.estimate.value == pytest.approx(x.mean(), rel=1e-14)
    assert result.estimate.error == pytest.approx(x.std(ddof=1) / 8.0, rel=1e-14)


def test_jackknife_of_a_linear_estimator_equals_the_block_standard_error() -> None:
    rng = np.random.default_rng(7)
    blocks = rng.standard_normal((12, 3))
    value, error = jackknife(blocks, lambda m: 2.0 * m + 1.0)
    np.testing.assert_allclose(value, 2.0 * blocks.mean(axis=0) + 1.0, rtol=1e-14)
    np.testing.assert_allclose(error, 2.0 * blocks.std(axis=0, ddof=1) / math.sqrt(12),
                               rtol=1e-12)


def test_jackknife_of_a_ratio_covers_the_truth() -> None:
    # Ratio of means of independent normals (true ratio 2): jackknife vs coverage.
    rng = np.random.default_rng(8)
    trials, hits = 300, 0
    for _ in range(trials):
        num = 2.0 * 5.0 + rng.standard_normal(20)
        den = 5.0 + 0.5 * rng.standard_normal(20)
        value, error = jackknife(np.column_stack([num, den]), lambda m: m[0] / m[1])
        hits += Estimate(float(value), float(error), 19.0).covers(2.0, CONFIDENCE)
    assert_coverage(hits, trials, CONFIDENCE)


def test_leave_one_out_and_block_means() -> None:
    values = np.arange(10.0)
    np.testing.assert_array_equal(block_means(values, 3), [2.0, 5.0, 8.0])  # drops value 0
    loo = leave_one_out_means(np.array([1.0, 2.0, 6.0]))
    np.testing.assert_allclose(loo, [4.0, 3.5, 1.5], rtol=1e-15)
    assert np.isnan(jackknife_error(np.array([[1.0]]))).all()


def test_choose_block_length() -> None:
    assert choose_block_length(1000, 2.0) == (16, True)
    length, adequate = choose_block_length(40, 3.0)
    assert length == 5 and not adequate  # 8 blocks kept, shorter than 8 g = 24


def test_estimate_interval_uses_student_t() -> None:
    e = Estimate(1.0, 0.5, 4.0)
    low, high = e.interval(0.95)
    assert high - 1.0 == pytest.approx(0.5 * 2.7764451051977987, rel=1e-12)
    assert low == pytest.approx(2.0 - high, rel=1e-12)
    assert critical_value(0.95) == pytest.approx(1.959963984540054, rel=1e-12)
    assert Estimate(1.0, math.nan).to_dict()["error"] is None


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: block_average([1.0]), "series"),
        (lambda: block_average([1.0, 2.0, 3.0], block_length=5), "block_length"),
        (lambda: statistical_inefficiency([1.0, np.nan]), "series"),
        (lambda: Estimate(0.0, 1.0).interval(1.5), "confidence"),
        (lambda: require_in_range("bin_width", -1.0, low=0.0), "bin_width"),
        (lambda: binomial_acceptance(10, 0.95, 0.0), "test_level"),
    ],
)
def test_bad_input_names_the_parameter(call, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        call()


def test_estimates_agree_is_welch_and_can_fail() -> None:
    from bagnold.analysis.statistics import Estimate, estimates_agree

    assert estimates_agree(Estimate(1.0, 0.01), Estimate(1.02, 0.01)) is True
    assert estimates_agree(Estimate(1.0, 0.01), Estimate(1.05, 0.01)) is False  # 3.5 sigma
    # few degrees of freedom widen the interval (Student's t): 3.0 sigma agrees with dof 3
    assert estimates_agree(Estimate(1.0, 0.01, 3), Estimate(1.0424, 0.01, 3)) is True
    assert estimates_agree(Estimate(1.0, 0.01), Estimate(1.0424, 0.01)) is False
    assert estimates_agree(Estimate(1.0, float("nan")), Estimate(1.0, 0.1)) is None
