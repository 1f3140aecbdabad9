"""The paper's relations: fits recover known parameters, and their stated uncertainty covers
the truth at the stated confidence over many seeded noise realisations.

A correct 95 % interval covers the truth in a Binomial(trials, 0.95) number of realisations;
the accepted range holds all but 1e-3 of that distribution (test level), and the helper that
checks it is shown to reject a miscalibrated error. Models linear in their parameters give
exact coverage; for the nonlinear ones the noise is small enough that the linearised
covariance is accurate (its corrections are second order in the relative error).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bagnold.analysis.fits import (
    bagnold_velocity_profile,
    balance_check,
    estimate_angle_of_repose,
    fit_bagnold_stress,
    fit_bagnold_velocity_profile,
    fit_effective_surface,
    fit_phi_tilt_2d,
    fit_phi_tilt_3d,
    normal_stress_anomaly,
    normal_stress_eq10,
    phi_tilt_2d,
    phi_tilt_3d,
    shear_stress_eq11,
    transverse_stress_deficit,
)
from bagnold.analysis.statistics import Estimate, binomial_acceptance

CONFIDENCE = 0.95
TEST_LEVEL = 1e-3
TRIALS = 300
# curve_fit stops at a relative parameter change of 1.49e-8 (its default xtol).
SOLVER_TOLERANCE = 1e-7


def assert_coverage(estimates: list[Estimate], truth: float, name: str) -> None:
    hits = sum(e.covers(truth, CONFIDENCE) for e in estimates)
    low, high = binomial_acceptance(len(estimates), CONFIDENCE, TEST_LEVEL)
    assert low <= hits <= high, (
        f"{name}: {hits} of {len(estimates)} {CONFIDENCE:.0%} intervals covered the truth "
        f"{truth}; expected {low}..{high}"
    )


def test_assert_coverage_can_fail() -> None:
    rng = np.random.default_rng(0)
    draws = rng.standard_normal(TRIALS)
    honest = [Estimate(x, 1.0) for x in draws]
    assert_coverage(honest, 0.0, "honest")
    with pytest.raises(AssertionError, match="intervals covered"):
        assert_coverage([Estimate(x, 0.5) for x in draws], 0.0, "too small")
    with pytest.raises(AssertionError, match="intervals covered"):
        assert_coverage([Estimate(x, 3.0) for x in draws], 0.0, "too large")


# --------------------------------------------------------------------------- Eq 8, Eq 9


PHI_MAX, C_2D, C_3D, THETA_R = 0.81, 2.0e-4, 3.0e-3, 17.5
TILTS = np.linspace(18.5, 30.0, 12)


def test_eq8_recovers_exact_parameters() -> None:
    phi = phi_tilt_2d(TILTS, PHI_MAX, C_2D, THETA_R)
    fit = fit_phi_tilt_2d(TILTS, phi)
    for estimate, truth in ((fit.phi_max, PHI_MAX), (fit.coefficient, C_2D),
                            (fit.theta_r_deg, THETA_R)):
        assert estimate.value == pytest.approx(truth, rel=SOLVER_TOLERANCE)
    assert fit.theta_r_fitted and fit.fit.model == "Eq 8"
    np.testing.assert_allclose(fit.predict(TILTS), phi, rtol=SOLVER_TOLERANCE)


def test_eq8_uncertainties_cover_the_truth() -> None:
    rng = np.random.default_rng(1)
    sigma = 2e-4
    fits = [fit_phi_tilt_2d(TILTS, phi_tilt_2d(TILTS, PHI_MAX, C_2D, THETA_R)
                            + rng.normal(0.0, sigma, TILTS.size), sigma)
            for _ in range(TRIALS)]
    assert_coverage([f.phi_max for f in fits], PHI_MAX, "phi_max")
    assert_coverage([f.coefficient for f in fits], C_2D, "c_2D")
    assert_coverage([f.theta_r_deg for f in fits], THETA_R, "theta_r")
    # chi2 p-values of a correct model are uniform: as many below 5 % as binomial allows.
    below = sum(f.fit.p_value < 0.05 for f in fits)
    low, high = binomial_acceptance(TRIALS, 0.05, TEST_LEVEL)
    assert low <= below <= high


def test_eq8_with_given_theta_r_and_unknown_errors() -> None:
    rng = np.random.default_rng(2)
    fits = [fit_phi_tilt_2d(TILTS, phi_tilt_2d(TILTS, PHI_MAX, C_2D, THETA_R)
                            + rng.normal(0.0, 3e-4, TILTS.size), theta_r_deg=THETA_R)
            for _ in range(TRIALS)]
    assert all(f.phi_max.dof == TILTS.size - 2 for f in fits)  # scaled errors: Student t
    assert_coverage([f.phi_max for f in fits], PHI_MAX, "phi_max")
    assert_coverage([f.coefficient for f in fits], C_2D, "c_2D")


def test_eq9_needs_theta_r_and_propagates_its_error() -> None:
    rng = np.random.default_rng(3)
    sigma, theta_r_sigma = 1e-3, 0.5
    fits = []
    for _ in range(TRIALS):
        phi = phi_tilt_3d(TILTS, 0.60, C_3D, THETA_R) + rng.normal(0.0, sigma, TILTS.size)
        measured_theta_r = THETA_R + rng.normal(0.0, theta_r_sigma)
        fits.append(fit_phi_tilt_3d(TILTS, phi, sigma, theta_r_deg=measured_theta_r,
                                    theta_r_err=theta_r_sigma))
    assert_coverage([f.phi_max for f in fits], 0.60, "phi_max (3D)")
    assert_coverage([f.coefficient for f in fits], C_3D, "c_3D")
    # Without propagating theta_r's error, phi_max would be overconfident: shown can fail.
    bare = [Estimate(f.phi_max.value, math.sqrt(f.fit.covariance[0, 0])) for f in fits]
    with pytest.raises(AssertionError):
        assert_coverage(bare, 0.60, "phi_max without theta_r error")
    with pytest.raises(TypeError):
        fit_phi_tilt_3d(TILTS, phi)  # type: ignore[call-arg]


def test_angle_of_repose_from_where_flow_stops() -> None:
    tilts = [16.0, 18.0, 19.0, 20.0, 22.0]
    result = estimate_angle_of_repose(tilts, [False, False, False, True, True])
    assert result.consistent
    assert result.theta_r_deg.value == 19.5
    assert result.theta_r_deg.error == pytest.approx(1.0 / math.sqrt(12.0), rel=1e-15)
    hysteresis = estimate_angle_of_repose(tilts, [False, True, False, True, True])
    assert not hysteresis.consistent
    with pytest.raises(ValueError, match="flowing"):
        estimate_angle_of_repose(tilts, [True] * 5)


# -------------------------------------------------------------------------- Eq 10, Eq 11


def test_eq10_and_eq11_relations() -> None:
    z = np.array([0.0, 5.0, 10.0])
    szz = normal_stress_eq10(z, 10.0, 0.8, 20.0)
    np.testing.assert_allclose(szz, 0.8 * math.cos(math.radians(20.0)) * (10.0 - z),
                               rtol=1e-15)
    np.testing.assert_allclose(shear_stress_eq11(szz, 20.0),
                               -math.tan(math.radians(20.0)) * szz, rtol=1e-15)


def test_effective_surface_fit_covers_the_truth() -> None:
    rng = np.random.default_rng(4)
    z = np.linspace(4.0, 20.0, 17)
    tilt, density, z_top, sigma = 24.0, 0.78, 27.3, 0.05
    fits = [fit_effective_surface(z, normal_stress_eq10(z, z_top, density, tilt)
                                  + rng.normal(0.0, sigma, z.size), sigma, tilt_deg=tilt)
            for _ in range(TRIALS)]
    assert_coverage([f.z_top for f in fits], z_top, "z_top")
    assert_coverage([f.mass_density for f in fits], density, "mass density")


# ------------------------------------------------------------------------------- Bagnold


def test_bagnold_fit_with_offset_covers_the_truth() -> None:
    rng = np.random.default_rng(5)
    tau = np.linspace(3.0, 30.0, 20)
    coefficient, offset = 40.0, 1.5  # the paper's 2D offset ~ 1.5 sigma_0
    rate = np.sqrt((tau - offset) / coefficient)
    rate_sigma = 0.005 * rate
    fits = [fit_bagnold_stress(tau, rate + rng.normal(0.0, 1.0, tau.size) * rate_sigma,
                               rate_sigma, offset=True) for _ in range(TRIALS)]
    assert_coverage([f.coefficient for f in fits], coefficient, "Bagnold A")
    assert_coverage([f.offset for f in fits], offset, "offset")  # type: ignore[misc]


def test_bagnold_fit_with_errors_in_both_variables() -> None:
    rng = np.random.default_rng(6)
    tau = np.linspace(3.0, 30.0, 20)
    coefficient = 25.0
    rate = np.sqrt(tau / coefficient)
    rate_sigma, tau_sigma = 0.004 * rate, 0.1 * np.ones_like(tau)
    fits = [fit_bagnold_stress(tau + rng.normal(0.0, 1.0, tau.size) * tau_sigma,
                               rate + rng.normal(0.0, 1.0, tau.size) * rate_sigma,
                               rate_sigma, tau_sigma, offset=False) for _ in range(TRIALS)]
    assert all(f.offset is None for f in fits)
    assert_coverage([f.coefficient for f in fits], coefficient, "Bagnold A (no offset)")
    # Ignoring the stress errors makes A overconfident: the effective variance matters.
    rng = np.random.default_rng(6)
    naive = [fit_bagnold_stress(tau + rng.normal(0.0, 1.0, tau.size) * tau_sigma,
                                rate + rng.normal(0.0, 1.0, tau.size) * rate_sigma,
                                rate_sigma, offset=False) for _ in range(TRIALS)]
    with pytest.raises(AssertionError):
        assert_coverage([f.coefficient for f in naive], coefficient, "naive")


def test_bagnold_velocity_profile_fit() -> None:
    rng = np.random.default_rng(7)
    z = np.linspace(3.0, 18.0, 16)
    surface_velocity, amplitude, z_top, sigma = 12.0, 0.1, 24.0, 0.05
    exact = bagnold_velocity_profile(z, surface_velocity, amplitude, z_top)
    # v = v_0 + a [H^{3/2} - (H - z')^{3/2}] with z' = z - z_b, H = z_top - z_b:
    z_b = 1.0
    v_0 = surface_velocity - amplitude * (z_top - z_b) ** 1.5
    np.testing.assert_allclose(
        exact, v_0 + amplitude * ((z_top - z_b) ** 1.5 - (z_top - z) ** 1.5), rtol=1e-13)
    given = [fit_bagnold_velocity_profile(z, exact + rng.normal(0.0, sigma, z.size), sigma,
                                          z_top=z_top) for _ in range(TRIALS)]
    assert_coverage([f.amplitude for f in given], amplitude, "a (z_top given)")
    assert_coverage([f.surface_velocity for f in given], surface_velocity, "v_s")
    free = [fit_bagnold_velocity_profile(z, exact + rng.normal(0.0, 0.01, z.size), 0.01)
            for _ in range(TRIALS)]
    assert all(f.z_top_fitted for f in free)
    assert_coverage([f.z_top for f in free], z_top, "z_top (free)")
    assert_coverage([f.amplitude for f in free], amplitude, "a (free)")
    implied = given[0].implied_coefficient(Estimate(0.8, 0.0), 24.0)
    expected = 0.8 * math.sin(math.radians(24.0)) / (2.25 * given[0].amplitude.value**2)
    assert implied.value == pytest.approx(expected, rel=1e-14)


# ------------------------------------------------------------------ normal stress anomaly


def test_normal_stress_anomaly_and_transverse_deficit() -> None:
    assert normal_stress_anomaly(9.5, 10.0) == pytest.approx(-0.05, rel=1e-14)
    # sigma_yy 12 % below the mean of the other two, as the paper reports in 3D.
    assert transverse_stress_deficit(10.2, 0.88 * 10.0, 9.8) == pytest.approx(0.12, rel=1e-14)


# ------------------------------------------------------------------------- balance check


def test_balance_check_holds_for_consistent_data_and_fails_for_a_bias() -> None:
    rng = np.random.default_rng(8)
    z = np.linspace(0.0, 20.0, 60)
    predicted = 10.0 - 0.5 * z
    err = np.full(z.size, 0.1)
    passes = 0
    for _ in range(TRIALS):
        check = balance_check("Eq 10", z, predicted + rng.normal(0.0, 0.1, z.size),
                              predicted, err, confidence=CONFIDENCE)
        passes += check.holds
    # 'holds' rejects a correct relation with probability <= 1 - confidence.
    low, _ = binomial_acceptance(TRIALS, CONFIDENCE, TEST_LEVEL)
    assert passes >= low
    biased = balance_check("Eq 10", z, predicted + 0.3 + rng.normal(0.0, 0.1, z.size),
                           predicted, err)
    assert not biased.holds and biased.n_outside > 30
    assert "slices outside" in biased.reason
    values = predicted + 1.0  # non-zero everywhere
    exact = balance_check("Eq 11", z, values, values * (1.0 + 1e-15), np.zeros(z.size))
    assert exact.holds and exact.n_slices == z.size  # agreement to rounding
    empty = balance_check("Eq 11", z, 0.0 * z, 0.0 * z, np.zeros(z.size))
    assert not empty.holds and empty.n_slices == 0


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: fit_phi_tilt_2d([20.0, 21.0], [0.8, 0.79]), "Eq 8"),
        (lambda: fit_phi_tilt_2d(TILTS, TILTS * 0.0 + 0.8, -1.0), "phi_err"),
        (lambda: fit_phi_tilt_3d(TILTS, TILTS[:-1], theta_r_deg=17.0), "phi"),
        (lambda: fit_phi_tilt_3d(TILTS, TILTS, theta_r_deg=95.0), "theta_r_deg"),
        (lambda: fit_effective_surface([1.0, 2.0, 3.0], [3.0, 2.0, 1.0], tilt_deg=90.0),
         "tilt_deg"),
        (lambda: fit_bagnold_stress([1.0, 2.0], [np.nan, 1.0]), "shear_rate"),
        (lambda: fit_bagnold_velocity_profile([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], z_top=2.0),
         "z_top"),
        (lambda: balance_check("x", [0.0], [1.0], [1.0], [1.0], confidence=1.0),
         "confidence"),
    ],
)
def test_bad_input_names_the_parameter(call, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        call()


def test_bagnold_fit_without_correlation_is_refused_not_crashed() -> None:
    # the shear rate is non-zero only where the stress is zero: slope 0 (was ZeroDivisionError)
    with pytest.raises(ValueError, match="slope 0"):
        fit_bagnold_stress([0.0, 0.0, 1.0], [1.0, 1.0, 0.0], offset=False)
