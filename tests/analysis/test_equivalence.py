"""The equivalence verdict between ensembles (two one-sided tests), against synthetic
ensembles with a known difference.

Oracles: for normal realisations with known mean and spread, a correct TOST at
``alpha = 1 - confidence`` calls a pair whose true difference lies *on* the margin
"equivalent" at most ``alpha`` of the time, and the number of realisations
:func:`realisations_needed` asks for settles the verdict with about the stated power (counted
over seeds against the binomial distribution, test level 1e-3).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bagnold.analysis.statistics import (
    DEFAULTS,
    Ensemble,
    Equivalence,
    Estimate,
    VerdictPolicy,
    binomial_acceptance,
    equivalence_test,
    realisations_needed,
)

TEST_LEVEL = 1e-3
SEEDS = 400
MARGIN = DEFAULTS.phi_margin


def draw(rng: np.random.Generator, mean: float, spread: float, count: int) -> Ensemble:
    return Ensemble.of(mean + spread * rng.standard_normal(count))


def test_the_policy_is_one_named_object_with_the_issues_numbers() -> None:
    assert DEFAULTS == VerdictPolicy()
    assert (DEFAULTS.confidence, DEFAULTS.phi_margin, DEFAULTS.phi_drift) == (0.95, 0.005,
                                                                             0.002)
    assert DEFAULTS.but(phi_margin=0.01).phi_margin == 0.01
    with pytest.raises(ValueError, match="phi_margin"):
        DEFAULTS.but(phi_margin=0.0)


@pytest.mark.parametrize(("gap", "spread", "outcome"), [
    (0.01, 0.001, Equivalence.DIFFERS),        # a 0.01 gap, small spread
    (0.01, 0.02, Equivalence.INCONCLUSIVE),    # the same gap, a large spread
    (0.0, 0.001, Equivalence.EQUIVALENT),      # no gap, small spread
    (0.0, 0.02, Equivalence.INCONCLUSIVE),     # no gap, but a spread that hides +-0.005
])
def test_known_differences_give_the_right_verdict(gap: float, spread: float,
                                                  outcome: Equivalence) -> None:
    """Five realisations each, exact means and spreads: the verdict is determined."""
    a, b = Ensemble(0.59, spread, 5), Ensemble(0.59 + gap, spread, 5)
    verdict = equivalence_test(a, b, MARGIN, quantity="Δφ")
    assert verdict.outcome is outcome, verdict.text
    assert verdict.text.startswith(str(outcome))
    assert verdict.difference.value == pytest.approx(gap, abs=1e-15)
    assert verdict.difference.error == pytest.approx(spread * math.sqrt(2 / 5), rel=1e-12)
    if outcome is Equivalence.INCONCLUSIVE:
        assert verdict.more_realisations and verdict.more_realisations > 0
        assert f"about {verdict.more_realisations} more realisation" in verdict.text
    else:
        assert verdict.more_realisations is None
    if outcome is Equivalence.DIFFERS:
        assert verdict.beyond_margin and "beyond the margin" in verdict.text


def test_verdicts_over_random_ensembles_can_fail_either_way() -> None:
    """Must-fail checks: drawn ensembles of a 0.01 gap are never called equivalent, of no gap
    never called different beyond the margin; a large spread is never conclusive."""
    rng = np.random.default_rng(51)
    for _ in range(100):
        differ = equivalence_test(draw(rng, 0.59, 0.001, 5), draw(rng, 0.60, 0.001, 5), MARGIN)
        same = equivalence_test(draw(rng, 0.59, 0.001, 5), draw(rng, 0.59, 0.001, 5), MARGIN)
        noisy = equivalence_test(Ensemble(0.59, 0.02, 3), Ensemble(0.60, 0.02, 3), MARGIN)
        assert differ.outcome is not Equivalence.EQUIVALENT
        assert same.outcome is not Equivalence.DIFFERS or not same.beyond_margin
        assert noisy.outcome is Equivalence.INCONCLUSIVE


def test_a_difference_on_the_margin_is_called_equivalent_at_most_alpha_of_the_time() -> None:
    rng = np.random.default_rng(52)
    equivalent = sum(
        equivalence_test(draw(rng, 0.59, 0.002, 6), draw(rng, 0.59 + MARGIN, 0.002, 6),
                         MARGIN).outcome is Equivalence.EQUIVALENT for _ in range(SEEDS))
    _, high = binomial_acceptance(SEEDS, 1.0 - DEFAULTS.confidence, TEST_LEVEL)
    assert equivalent <= high, f"{equivalent} of {SEEDS} on the margin called equivalent"


@pytest.mark.parametrize(("gap", "spread"), [(0.0, 0.006), (0.002, 0.004), (0.012, 0.01)])
def test_the_realisations_asked_for_settle_the_verdict_with_the_stated_power(
        gap: float, spread: float) -> None:
    n = realisations_needed(spread, spread, gap, MARGIN)
    assert n is not None and n > 2
    rng = np.random.default_rng(53)
    conclusive = 0
    for _ in range(SEEDS):
        verdict = equivalence_test(draw(rng, 0.59, spread, n), draw(rng, 0.59 + gap, spread, n),
                                   MARGIN)
        conclusive += verdict.outcome is (Equivalence.EQUIVALENT if gap < MARGIN
                                          else Equivalence.DIFFERS)
    low, _ = binomial_acceptance(SEEDS, DEFAULTS.power, TEST_LEVEL)
    assert conclusive >= low, f"{conclusive} of {SEEDS} conclusive with n = {n}"
    # and one fewer in each is not always enough: the estimate is not wildly high
    fewer = max(2, n // 2)
    conclusive = sum(equivalence_test(draw(rng, 0.59, spread, fewer),
                                      draw(rng, 0.59 + gap, spread, fewer),
                                      MARGIN).outcome is not Equivalence.INCONCLUSIVE
                     for _ in range(SEEDS))
    _, high = binomial_acceptance(SEEDS, DEFAULTS.power, TEST_LEVEL)
    assert conclusive < high


def test_a_single_run_never_shows_equivalence_and_shows_only_a_large_difference() -> None:
    one = Ensemble.single_run(Estimate(0.590, 0.0005, 7))
    same = Ensemble.single_run(Estimate(0.5905, 0.0005, 7))
    verdict = equivalence_test(one, same, MARGIN)
    assert verdict.outcome is Equivalence.INCONCLUSIVE and not verdict.from_realisations
    assert "time-average error" in verdict.text
    near = equivalence_test(one, Ensemble.single_run(Estimate(0.594, 0.0005, 7)), MARGIN)
    assert near.outcome is Equivalence.INCONCLUSIVE  # significant, but within the margin
    far = equivalence_test(one, Ensemble.single_run(Estimate(0.604, 0.0005, 7)), MARGIN)
    assert far.outcome is Equivalence.DIFFERS and far.beyond_margin


def test_bad_input_names_the_parameter() -> None:
    with pytest.raises(ValueError, match="count"):
        Ensemble(0.5, 0.01, 1)
    with pytest.raises(ValueError, match="realisations"):
        Ensemble.of([0.5])
    with pytest.raises(ValueError, match="margin"):
        equivalence_test(Ensemble(0.5, 0.01, 3), Ensemble(0.5, 0.01, 3), 0.0)
