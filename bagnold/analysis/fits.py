"""The paper's relations as functions, fits with uncertainties, and checks within error.

Contract: array-level models and fits (any source of numbers: one run's profiles, a tilt sweep,
synthetic data) returning frozen result objects whose parameters are
:class:`~bagnold.analysis.statistics.Estimate` (value, one-sigma error, degrees of freedom);
and the force-balance checks :func:`check_eq10` / :func:`check_eq11` on
:class:`~bagnold.analysis.profiles.DepthProfiles`, returning a per-slice table and a verdict.

Relations (Ertas et al. 2000; reduced units d = m = g = 1; angles in degrees):

* Eq 8  (2D)  ``phi(theta) = phi_max - c (theta - theta_r)^2``      :func:`fit_phi_tilt_2d`
* Eq 9  (3D)  ``phi(theta) = phi_max - c (theta - theta_r)``        :func:`fit_phi_tilt_3d`
  (linear: only ``phi_max + c theta_r`` and ``c`` are identifiable from phi(theta), so
  ``theta_r`` must be supplied, e.g. from :func:`estimate_angle_of_repose`)
* Eq 10 ``sigma_zz(z) = m g cos(theta) int_z^inf rho = m g rho cos(theta) (z_top - z)``
  :func:`normal_stress_eq10`, :func:`fit_effective_surface`, :func:`check_eq10`
* Eq 11 ``|sigma_xz| = sigma_zz tan(theta)``; in the compressive-positive tensor of
  :mod:`bagnold.analysis.profiles` the shear component of a flow down ``+x`` is negative,
  ``sigma_xz = -tan(theta) sigma_zz``: :func:`shear_stress_eq11`, :func:`check_eq11`
* Bagnold scaling ``-sigma_xz = A (dv_x/dz)^2 + tau_0`` in the bulk, fitted as the paper plots
  it, strain rate squared against shear stress (the better-measured variable):
  :func:`fit_bagnold_stress` (``offset=True``: the paper needs ``tau_0 ~ 1.5 sigma_0`` in 2D;
  ``offset=False``: none in 3D)
* Bagnold velocity profile: ``tau = rho g sin(theta) (z_top - z) = A (dv/dz)^2`` integrates to
  ``v(z) = v_s - a (z_top - z)^{3/2}``, i.e. ``v = v_0 + a [H^{3/2} - (H - z')^{3/2}]`` with
  ``H = z_top - z_bottom``, ``z' = z - z_bottom``: :func:`fit_bagnold_velocity_profile`
* normal stress anomaly ``(sigma_xx - sigma_zz) / sigma_zz`` and, in 3D, the deficit of
  ``sigma_yy``: ``1 - 2 sigma_yy / (sigma_xx + sigma_zz)`` (the paper: 10-15 %).

Fits use :func:`scipy.optimize.curve_fit`. With errors given, ``absolute_sigma=True`` and
parameter intervals are normal (``dof = inf``); without, the covariance is scaled by the
residuals and intervals use Student's t with ``n - p`` degrees of freedom.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize, stats

from bagnold.analysis.profiles import DepthProfiles
from bagnold.analysis.statistics import Estimate, critical_value, require_in_range

ArrayLike = Sequence[float] | np.ndarray
_ROUNDING_FLOOR = 1000.0 * np.finfo(float).eps


# --------------------------------------------------------------------------- generic fitting


@dataclass(frozen=True, eq=False)
class FitResult:
    """Least-squares fit: parameters, covariance and goodness of fit.

    ``p_value`` is the chi-square survival probability (NaN when the errors were not given, or
    no degree of freedom is left); ``error_dof`` is the degrees of freedom of the parameter
    errors (``inf`` with known errors).
    """

    model: str
    parameter_names: tuple[str, ...]
    values: np.ndarray
    covariance: np.ndarray
    chi2: float
    dof: int
    p_value: float
    error_dof: float
    n_points: int

    def __getitem__(self, name: str) -> Estimate:
        index = self.parameter_names.index(name)
        return Estimate(
            float(self.values[index]),
            float(math.sqrt(max(self.covariance[index, index], 0.0))),
            self.error_dof,
        )

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "parameters": {n: self[n].to_dict() for n in self.parameter_names},
            "chi2": _finite(self.chi2),
            "dof": self.dof,
            "p_value": _finite(self.p_value),
            "n_points": self.n_points,
        }


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _as_array(name: str, values: ArrayLike, size: int | None = None) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    if size is not None and array.size != size:
        raise ValueError(f"{name} has {array.size} values, expected {size} (one per point)")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values; all values must be finite")
    return array


def _as_errors(name: str, errors: ArrayLike | None, size: int) -> np.ndarray | None:
    if errors is None:
        return None
    array = _as_array(name, np.broadcast_to(np.asarray(errors, dtype=float), (size,)), size)
    if not np.all(array > 0):
        raise ValueError(f"{name} must be > 0 everywhere (one-sigma errors), got min "
                         f"{array.min()!r}")
    return array


def least_squares_fit(
    model: Callable[..., np.ndarray],
    x: np.ndarray,
    y: np.ndarray,
    sigma: np.ndarray | None,
    p0: Sequence[float],
    names: Sequence[str],
    label: str,
) -> FitResult:
    """``curve_fit`` with the bookkeeping every fit here needs."""
    n, p = y.size, len(names)
    if n < p:
        raise ValueError(f"{label}: {n} points for {p} parameters; need at least {p}")
    absolute = sigma is not None
    values, covariance = optimize.curve_fit(
        model, x, y, p0=list(p0), sigma=sigma, absolute_sigma=absolute, maxfev=20000
    )
    covariance = np.atleast_2d(covariance)
    residual = y - model(x, *values)
    weights = np.ones_like(y) if sigma is None else 1.0 / sigma
    chi2 = float(np.sum((residual * weights) ** 2))
    dof = n - p
    if not np.all(np.isfinite(covariance)):
        covariance = np.full((p, p), math.nan)
    p_value = float(stats.chi2.sf(chi2, dof)) if absolute and dof > 0 else math.nan
    error_dof = math.inf if absolute else float(max(dof, 0))
    values.flags.writeable = False
    covariance.flags.writeable = False
    return FitResult(label, tuple(names), values, covariance, chi2, dof, p_value, error_dof, n)


# ------------------------------------------------------------------------ Eq 8, Eq 9: phi(theta)


def phi_tilt_2d(theta_deg: ArrayLike, phi_max: float, coefficient: float,
                theta_r_deg: float) -> np.ndarray:
    """Eq 8: ``phi_2D(theta) = phi_max - c (theta - theta_r)^2`` (theta in degrees)."""
    return phi_max - coefficient * (np.asarray(theta_deg, dtype=float) - theta_r_deg) ** 2


def phi_tilt_3d(theta_deg: ArrayLike, phi_max: float, coefficient: float,
                theta_r_deg: float) -> np.ndarray:
    """Eq 9: ``phi_3D(theta) = phi_max - c (theta - theta_r)`` (theta in degrees)."""
    return phi_max - coefficient * (np.asarray(theta_deg, dtype=float) - theta_r_deg)


@dataclass(frozen=True, eq=False)
class PackingFractionFit:
    """phi(theta) fit (Eq 8 in 2D, Eq 9 in 3D); ``coefficient`` in 1/deg^2 (2D) or 1/deg (3D).

    ``theta_r_fitted`` is false when ``theta_r`` was supplied (then its error is the supplied
    one and has been propagated into ``phi_max`` and ``coefficient``).
    """

    dimension: int
    phi_max: Estimate
    coefficient: Estimate
    theta_r_deg: Estimate
    theta_r_fitted: bool
    fit: FitResult

    def predict(self, theta_deg: ArrayLike) -> np.ndarray:
        model = phi_tilt_2d if self.dimension == 2 else phi_tilt_3d
        return model(theta_deg, self.phi_max.value, self.coefficient.value,
                     self.theta_r_deg.value)

    def to_dict(self) -> dict[str, Any]:
        return {
            "equation": "Eq 8" if self.dimension == 2 else "Eq 9",
            "phi_max": self.phi_max.to_dict(),
            "coefficient": self.coefficient.to_dict(),
            "theta_r_deg": self.theta_r_deg.to_dict(),
            "theta_r_fitted": self.theta_r_fitted,
            "fit": self.fit.to_dict(),
        }


def _fit_phi_fixed_theta_r(
    dimension: int, theta: np.ndarray, phi: np.ndarray, sigma: np.ndarray | None,
    theta_r: float,
) -> FitResult:
    model_full = phi_tilt_2d if dimension == 2 else phi_tilt_3d

    def model(t: np.ndarray, phi_max: float, coefficient: float) -> np.ndarray:
        return model_full(t, phi_max, coefficient, theta_r)

    basis = (theta - theta_r) ** 2 if dimension == 2 else theta - theta_r
    slope, intercept = np.polyfit(basis, phi, 1)
    label = f"Eq {8 if dimension == 2 else 9} (theta_r fixed)"
    return least_squares_fit(model, theta, phi, sigma, (intercept, -slope),
                             ("phi_max", "coefficient"), label)


def _fit_phi_with_given_theta_r(
    dimension: int, theta: np.ndarray, phi: np.ndarray, sigma: np.ndarray | None,
    theta_r: float, theta_r_err: float,
) -> PackingFractionFit:
    fit = _fit_phi_fixed_theta_r(dimension, theta, phi, sigma, theta_r)
    phi_max, coefficient = fit["phi_max"], fit["coefficient"]
    if theta_r_err > 0:
        # Linear propagation of theta_r's error: d(parameters)/d(theta_r) by central differences.
        step = max(theta_r_err, 1e-6) * 1e-3
        plus = _fit_phi_fixed_theta_r(dimension, theta, phi, sigma, theta_r + step).values
        minus = _fit_phi_fixed_theta_r(dimension, theta, phi, sigma, theta_r - step).values
        gradient = (plus - minus) / (2 * step)
        extra = (gradient * theta_r_err) ** 2
        phi_max = Estimate(phi_max.value, math.hypot(phi_max.error, math.sqrt(extra[0])),
                           phi_max.dof)
        coefficient = Estimate(coefficient.value,
                               math.hypot(coefficient.error, math.sqrt(extra[1])),
                               coefficient.dof)
    return PackingFractionFit(dimension, phi_max, coefficient,
                              Estimate(theta_r, theta_r_err), False, fit)


def fit_phi_tilt_2d(
    theta_deg: ArrayLike,
    phi: ArrayLike,
    phi_err: ArrayLike | None = None,
    *,
    theta_r_deg: float | None = None,
    theta_r_err: float = 0.0,
) -> PackingFractionFit:
    """Fit Eq 8 to bulk packing fractions of flowing 2D piles at tilts ``theta_deg``.

    With ``theta_r_deg=None`` all three of ``phi_max, c, theta_r`` are fitted (``theta_r`` is
    the vertex of the parabola; at least 3 tilts); otherwise ``theta_r`` is held at the given
    value and its error ``theta_r_err`` propagated.
    """
    theta = _as_array("theta_deg", theta_deg)
    values = _as_array("phi", phi, theta.size)
    sigma = _as_errors("phi_err", phi_err, theta.size)
    require_in_range("theta_r_err", theta_r_err, low=0.0)
    if theta_r_deg is not None:
        require_in_range("theta_r_deg", theta_r_deg, low=0.0, high=90.0)
        return _fit_phi_with_given_theta_r(2, theta, values, sigma, float(theta_r_deg),
                                           float(theta_r_err))
    if theta.size < 3:
        raise ValueError(f"Eq 8 with theta_r free: {theta.size} tilts for 3 parameters; "
                         "need at least 3 (or give theta_r_deg)")
    a, b, c0 = np.polyfit(theta, values, 2)
    if a < 0:
        start = (c0 - b * b / (4 * a), -a, -b / (2 * a))
    else:
        start = (float(values.max()), 1e-4, float(theta.min()))
    fit = least_squares_fit(phi_tilt_2d, theta, values, sigma, start,
                            ("phi_max", "coefficient", "theta_r_deg"), "Eq 8")
    return PackingFractionFit(2, fit["phi_max"], fit["coefficient"], fit["theta_r_deg"], True,
                              fit)


def fit_phi_tilt_3d(
    theta_deg: ArrayLike,
    phi: ArrayLike,
    phi_err: ArrayLike | None = None,
    *,
    theta_r_deg: float,
    theta_r_err: float = 0.0,
) -> PackingFractionFit:
    """Fit Eq 9 to bulk packing fractions of flowing 3D piles; ``theta_r`` must be supplied.

    Eq 9 is linear in ``theta``: the data fix ``c`` and ``phi_max + c theta_r`` only, so
    ``phi_max`` is the packing fraction extrapolated to the supplied angle of repose, with that
    angle's error ``theta_r_err`` propagated.
    """
    theta = _as_array("theta_deg", theta_deg)
    values = _as_array("phi", phi, theta.size)
    sigma = _as_errors("phi_err", phi_err, theta.size)
    require_in_range("theta_r_deg", theta_r_deg, low=0.0, high=90.0)
    require_in_range("theta_r_err", theta_r_err, low=0.0)
    return _fit_phi_with_given_theta_r(3, theta, values, sigma, float(theta_r_deg),
                                       float(theta_r_err))


@dataclass(frozen=True)
class AngleOfRepose:
    """``theta_r`` bracketed by the highest tilt that stopped and the lowest that flowed.

    ``theta_r_deg`` is the bracket's midpoint with the standard deviation of a uniform
    distribution over it (``width / sqrt(12)``). ``consistent`` is false when some stopped tilt
    lies above some flowing tilt (hysteresis, as the paper finds in 2D) -- then the bracket is
    taken between the highest stopped and the lowest flowing tilt regardless of order.
    """

    theta_r_deg: Estimate
    highest_stopped_deg: float
    lowest_flowing_deg: float
    consistent: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "theta_r_deg": self.theta_r_deg.to_dict(),
            "highest_stopped_deg": self.highest_stopped_deg,
            "lowest_flowing_deg": self.lowest_flowing_deg,
            "consistent": self.consistent,
        }


def estimate_angle_of_repose(theta_deg: ArrayLike, flowing: Sequence[bool] | np.ndarray
                             ) -> AngleOfRepose:
    """``theta_r`` directly from where flow stops: runs at ``theta_deg``, ``flowing[i]`` true
    when run ``i`` sustained flow (e.g. its steady-state regime is steady or accelerating)."""
    theta = _as_array("theta_deg", theta_deg)
    flows = np.asarray(flowing, dtype=bool)
    if flows.shape != theta.shape:
        raise ValueError(f"flowing has shape {flows.shape}; expected {theta.shape}")
    if not flows.any() or flows.all():
        raise ValueError(
            "flowing must contain both stopped (False) and flowing (True) runs to bracket "
            f"theta_r; got {int(flows.sum())} flowing of {flows.size}"
        )
    highest_stopped = float(theta[~flows].max())
    lowest_flowing = float(theta[flows].min())
    low, high = sorted((highest_stopped, lowest_flowing))
    estimate = Estimate(0.5 * (low + high), (high - low) / math.sqrt(12.0))
    return AngleOfRepose(estimate, highest_stopped, lowest_flowing,
                         highest_stopped < lowest_flowing)


# ------------------------------------------------------------------------------ Eq 10, Eq 11


def normal_stress_eq10(z: ArrayLike, z_top: float, mass_density: float, tilt_deg: float,
                       gravity: float = 1.0) -> np.ndarray:
    """Eq 10 (second equality): ``sigma_zz = m rho g cos(theta) (z_top - z)``.

    ``mass_density`` is ``m rho`` (mass per volume; per area in 2D).
    """
    return (gravity * math.cos(math.radians(tilt_deg)) * mass_density
            * (z_top - np.asarray(z, dtype=float)))


def shear_stress_eq11(szz: ArrayLike, tilt_deg: float) -> np.ndarray:
    """Eq 11 in the compressive-positive convention: ``sigma_xz = -tan(theta) sigma_zz``."""
    return -math.tan(math.radians(tilt_deg)) * np.asarray(szz, dtype=float)


@dataclass(frozen=True, eq=False)
class EffectiveSurfaceFit:
    """Eq 10 fitted in the bulk: ``z_top`` and the mass density the stress gradient implies."""

    z_top: Estimate
    mass_density: Estimate
    fit: FitResult

    def to_dict(self) -> dict[str, Any]:
        return {
            "equation": "Eq 10",
            "z_top": self.z_top.to_dict(),
            "mass_density": self.mass_density.to_dict(),
            "fit": self.fit.to_dict(),
        }


def fit_effective_surface(
    z: ArrayLike,
    szz: ArrayLike,
    szz_err: ArrayLike | None = None,
    *,
    tilt_deg: float,
    gravity: float = 1.0,
) -> EffectiveSurfaceFit:
    """Fit Eq 10's linear form ``sigma_zz = g cos(theta) m rho (z_top - z)`` (bulk slices)."""
    heights = _as_array("z", z)
    stress = _as_array("szz", szz, heights.size)
    sigma = _as_errors("szz_err", szz_err, heights.size)
    require_in_range("tilt_deg", tilt_deg, low=-90.0, high=90.0, low_inclusive=False,
                     high_inclusive=False)
    require_in_range("gravity", gravity, low=0.0, low_inclusive=False)
    slope, intercept = np.polyfit(heights, stress, 1)
    if not slope < 0:
        raise ValueError(f"szz does not grow with depth (slope {slope:.3g} over z in "
                         f"[{heights.min():.3g}, {heights.max():.3g}]): Eq 10 cannot hold there")
    weight = gravity * math.cos(math.radians(tilt_deg))
    start = (-slope / weight, -intercept / slope if slope != 0 else float(heights.max()))

    def model(h: np.ndarray, mass_density: float, z_top: float) -> np.ndarray:
        return normal_stress_eq10(h, z_top, mass_density, tilt_deg, gravity)

    fit = least_squares_fit(model, heights, stress, sigma, start, ("mass_density", "z_top"),
                            "Eq 10")
    return EffectiveSurfaceFit(fit["z_top"], fit["mass_density"], fit)


# --------------------------------------------------------------------------------- Bagnold


def bagnold_shear_rate_squared(shear_stress: ArrayLike, coefficient: float,
                               offset: float = 0.0) -> np.ndarray:
    """Bagnold scaling solved for the strain rate: ``(dv/dz)^2 = (tau - tau_0) / A``."""
    return (np.asarray(shear_stress, dtype=float) - offset) / coefficient


@dataclass(frozen=True, eq=False)
class BagnoldStressFit:
    """``tau = -sigma_xz = A (dv_x/dz)^2 + tau_0``; ``offset`` is None when not fitted."""

    coefficient: Estimate
    offset: Estimate | None
    fit: FitResult

    def to_dict(self) -> dict[str, Any]:
        return {
            "coefficient": self.coefficient.to_dict(),
            "offset": None if self.offset is None else self.offset.to_dict(),
            "fit": self.fit.to_dict(),
        }


def fit_bagnold_stress(
    shear_stress: ArrayLike,
    shear_rate: ArrayLike,
    shear_rate_err: ArrayLike | None = None,
    shear_stress_err: ArrayLike | None = None,
    *,
    offset: bool = True,
) -> BagnoldStressFit:
    """Fit ``(dv/dz)^2 = (tau - tau_0) / A`` with ``tau = -sigma_xz > 0`` in the bulk.

    ``shear_rate_err`` gives the error of ``(dv/dz)^2`` as ``2 |dv/dz| err``; an error on the
    stress is folded in by the effective-variance method (``err_y^2 + (err_tau / A)^2``,
    iterated). ``offset=False`` fixes ``tau_0 = 0``.
    """
    tau = _as_array("shear_stress", shear_stress)
    rate = _as_array("shear_rate", shear_rate, tau.size)
    rate_sigma = _as_errors("shear_rate_err", shear_rate_err, tau.size)
    tau_sigma = _as_errors("shear_stress_err", shear_stress_err, tau.size)
    y = rate**2
    y_sigma = None if rate_sigma is None else 2.0 * np.abs(rate) * rate_sigma
    if y_sigma is not None and not np.all(y_sigma > 0):
        raise ValueError("shear_rate must be non-zero where shear_rate_err is given")
    if not np.ptp(tau) > 0 or not np.any(y > 0):
        raise ValueError("shear_stress must vary and shear_rate must be non-zero somewhere: "
                         "nothing to fit Bagnold scaling to (a pile at rest?)")
    names: tuple[str, ...] = ("coefficient", "offset") if offset else ("coefficient",)
    if offset:
        slope, intercept = np.polyfit(tau, y, 1)
    else:
        slope, intercept = float(np.sum(tau * y) / np.sum(tau * tau)), 0.0
    if slope == 0:
        raise ValueError("shear_rate^2 does not grow with shear_stress (least-squares slope 0): "
                         "nothing to fit Bagnold scaling to")
    start: tuple[float, ...] = (1.0 / slope, -intercept / slope) if offset else (1.0 / slope,)

    def model(t: np.ndarray, coefficient: float, tau_0: float = 0.0) -> np.ndarray:
        return bagnold_shear_rate_squared(t, coefficient, tau_0)

    sigma = y_sigma
    label = "Bagnold (offset)" if offset else "Bagnold (no offset)"
    fit = least_squares_fit(model, tau, y, sigma, start, names, label)
    if tau_sigma is not None:
        for _ in range(4):
            coefficient = fit.values[0]
            stress_part = (tau_sigma / coefficient) ** 2
            sigma = np.sqrt(stress_part if y_sigma is None else y_sigma**2 + stress_part)
            fit = least_squares_fit(model, tau, y, sigma, fit.values, names, label)
    return BagnoldStressFit(fit["coefficient"], fit["offset"] if offset else None, fit)


def bagnold_velocity_profile(z: ArrayLike, surface_velocity: float, amplitude: float,
                             z_top: float) -> np.ndarray:
    """``v(z) = v_s - a (z_top - z)^{3/2}`` (zero depth above ``z_top``): Bagnold's profile
    ``v_0 + a [H^{3/2} - (H - z')^{3/2}]`` written from the effective surface."""
    depth = np.clip(z_top - np.asarray(z, dtype=float), 0.0, None)
    return surface_velocity - amplitude * depth**1.5


@dataclass(frozen=True, eq=False)
class BagnoldVelocityFit:
    """Fit of :func:`bagnold_velocity_profile`; ``z_top_fitted`` false when it was given."""

    surface_velocity: Estimate
    amplitude: Estimate
    z_top: Estimate
    z_top_fitted: bool
    fit: FitResult

    def implied_coefficient(self, mass_density: Estimate, tilt_deg: float,
                            gravity: float = 1.0) -> Estimate:
        """Bagnold ``A`` from the profile: ``dv/dz = 1.5 a (z_top - z)^{1/2}`` and
        ``tau = rho g sin(theta) (z_top - z)`` give ``A = rho g sin(theta) / (2.25 a^2)``."""
        a = self.amplitude
        drive = mass_density.value * gravity * math.sin(math.radians(tilt_deg))
        value = drive / (2.25 * a.value**2)
        relative = math.hypot(mass_density.error / mass_density.value, 2.0 * a.error / a.value)
        return Estimate(value, abs(value) * relative, min(a.dof, mass_density.dof))

    def to_dict(self) -> dict[str, Any]:
        return {
            "surface_velocity": self.surface_velocity.to_dict(),
            "amplitude": self.amplitude.to_dict(),
            "z_top": self.z_top.to_dict(),
            "z_top_fitted": self.z_top_fitted,
            "fit": self.fit.to_dict(),
        }


def fit_bagnold_velocity_profile(
    z: ArrayLike,
    vx: ArrayLike,
    vx_err: ArrayLike | None = None,
    *,
    z_top: float | None = None,
) -> BagnoldVelocityFit:
    """Fit ``v(z) = v_s - a (z_top - z)^{3/2}`` to bulk slices; ``z_top`` fixed if given."""
    heights = _as_array("z", z)
    velocity = _as_array("vx", vx, heights.size)
    sigma = _as_errors("vx_err", vx_err, heights.size)
    if not np.ptp(velocity) > 0:
        raise ValueError("vx is the same at every height: no shear to fit a Bagnold profile to")
    if z_top is not None:
        require_in_range("z_top", z_top, low=float(heights.max()))
        fixed_top = float(z_top)
        basis = (fixed_top - heights) ** 1.5
        slope, intercept = np.polyfit(basis, velocity, 1)

        def model(h: np.ndarray, surface_velocity: float, amplitude: float) -> np.ndarray:
            return bagnold_velocity_profile(h, surface_velocity, amplitude, fixed_top)

        fit = least_squares_fit(model, heights, velocity, sigma, (intercept, -slope),
                                ("surface_velocity", "amplitude"), "Bagnold velocity profile")
        return BagnoldVelocityFit(fit["surface_velocity"], fit["amplitude"],
                                  Estimate(fixed_top, 0.0), False, fit)
    guess_top = float(heights.max() + 0.1 * np.ptp(heights))
    basis = (guess_top - heights) ** 1.5
    slope, intercept = np.polyfit(basis, velocity, 1)
    fit = least_squares_fit(bagnold_velocity_profile, heights, velocity, sigma,
                            (intercept, -slope, guess_top),
                            ("surface_velocity", "amplitude", "z_top"),
                            "Bagnold velocity profile")
    return BagnoldVelocityFit(fit["surface_velocity"], fit["amplitude"], fit["z_top"], True, fit)


# --------------------------------------------------------------------- normal stress anomaly


def normal_stress_anomaly(sxx: ArrayLike, szz: ArrayLike) -> np.ndarray:
    """``(sigma_xx - sigma_zz) / sigma_zz`` (the paper's measure of normal-stress anisotropy)."""
    sxx_a, szz_a = np.asarray(sxx, dtype=float), np.asarray(szz, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (sxx_a - szz_a) / szz_a


def transverse_stress_deficit(sxx: ArrayLike, syy: ArrayLike, szz: ArrayLike) -> np.ndarray:
    """``1 - 2 sigma_yy / (sigma_xx + sigma_zz)``: how much smaller ``sigma_yy`` is than the
    other normal stresses (3D; the paper finds 10-15 %)."""
    sxx_a, syy_a, szz_a = (np.asarray(a, dtype=float) for a in (sxx, syy, szz))
    with np.errstate(invalid="ignore", divide="ignore"):
        return 1.0 - 2.0 * syy_a / (sxx_a + szz_a)


# ------------------------------------------------------------------------- balance checks


@dataclass(frozen=True, eq=False)
class BalanceCheck:
    """How well a relation holds slice by slice, within the statistical error.

    ``table``: ``z, measured(_err), predicted(_err), residual(_err), normalized_residual,
    within`` for the slices tested. A slice is ``within`` when ``|residual| <= t * error`` at
    ``confidence`` (Student's t with ``error_dof``). The relation ``holds`` when the number of
    slices outside is consistent with chance: the binomial probability of at least that many,
    with per-slice rate ``1 - confidence``, is at least ``1 - confidence``. (Neighbouring
    slices share particles, so this is approximate; the chi-square ignores those correlations.)
    """

    equation: str
    table: pd.DataFrame
    confidence: float
    error_dof: float
    n_slices: int
    n_outside: int
    expected_outside: float
    binomial_p_value: float
    chi2: float
    chi2_p_value: float
    max_relative_residual: float
    holds: bool
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "equation": self.equation,
            "holds": self.holds,
            "reason": self.reason,
            "confidence": self.confidence,
            "n_slices": self.n_slices,
            "n_outside": self.n_outside,
            "expected_outside": self.expected_outside,
            "binomial_p_value": _finite(self.binomial_p_value),
            "chi2": _finite(self.chi2),
            "chi2_p_value": _finite(self.chi2_p_value),
            "max_relative_residual": _finite(self.max_relative_residual),
        }


def balance_check(
    equation: str,
    z: ArrayLike,
    measured: ArrayLike,
    predicted: ArrayLike,
    residual_err: ArrayLike,
    *,
    measured_err: ArrayLike | None = None,
    predicted_err: ArrayLike | None = None,
    confidence: float = 0.95,
    error_dof: float = math.inf,
) -> BalanceCheck:
    """Compare ``measured`` with ``predicted`` per slice given the error of their difference.

    The error is floored at the rounding level of the profile (``1000 eps`` times the largest
    ``|measured| + |predicted|`` over the slices: the sums that make each slice's value are of
    that size), so that agreement to rounding counts as agreement, also in an empty slice
    whose values are rounding residues; slices whose error is then still zero (nothing
    anywhere) or not finite are left out.
    """
    require_in_range("confidence", confidence, low=0.0, high=1.0, low_inclusive=False,
                     high_inclusive=False)
    heights = np.asarray(z, dtype=float)
    meas = np.asarray(measured, dtype=float)
    pred = np.asarray(predicted, dtype=float)
    err = np.asarray(residual_err, dtype=float)
    if not (heights.shape == meas.shape == pred.shape == err.shape):
        raise ValueError(
            f"z, measured, predicted, residual_err must have one shape; got {heights.shape}, "
            f"{meas.shape}, {pred.shape}, {err.shape}"
        )
    nan = np.full(heights.shape, math.nan)
    m_err = nan if measured_err is None else np.asarray(measured_err, dtype=float)
    p_err = nan if predicted_err is None else np.asarray(predicted_err, dtype=float)
    # Agreement to rounding is agreement: the error is floored at the rounding of the sums.
    magnitude = np.abs(meas) + np.abs(pred)
    finite = np.isfinite(magnitude)
    rounding = _ROUNDING_FLOOR * (float(np.max(magnitude[finite])) if finite.any() else 0.0)
    err = np.where(np.isfinite(err), np.maximum(err, rounding), err)
    valid = np.isfinite(err) & (err > 0) & np.isfinite(meas) & np.isfinite(pred)
    residual = meas - pred
    critical = critical_value(confidence, error_dof)
    normalized = np.where(valid, residual / np.where(valid, err, 1.0), math.nan)
    within = np.abs(normalized) <= critical
    table = pd.DataFrame({
        "z": heights[valid],
        "measured": meas[valid],
        "measured_err": m_err[valid],
        "predicted": pred[valid],
        "predicted_err": p_err[valid],
        "residual": residual[valid],
        "residual_err": err[valid],
        "normalized_residual": normalized[valid],
        "within": within[valid],
    })
    n = int(valid.sum())
    if n == 0:
        return BalanceCheck(equation, table, confidence, error_dof, 0, 0, 0.0, math.nan,
                            math.nan, math.nan, math.nan, False,
                            "no slice with a finite, non-zero error to test")
    n_outside = int(n - table["within"].sum())
    rate = 1.0 - confidence
    binomial_p = float(stats.binom.sf(n_outside - 1, n, rate))
    chi2 = float(np.sum(table["normalized_residual"] ** 2))
    chi2_p = float(stats.chi2.sf(chi2, n))
    scale = np.max(np.abs(table["measured"]))
    max_rel = float(np.max(np.abs(table["residual"])) / scale) if scale > 0 else math.nan
    holds = binomial_p >= rate
    reason = (
        f"{n_outside} of {n} slices outside the {confidence:.0%} interval "
        f"(expected {rate * n:.1f}; P(>= {n_outside}) = {binomial_p:.3g})"
    )
    return BalanceCheck(equation, table, confidence, error_dof, n, n_outside, rate * n,
                        binomial_p, chi2, chi2_p, max_rel, holds, reason)


def _default_mask(profiles: DepthProfiles, mask: np.ndarray | None) -> np.ndarray:
    region = profiles.balance_region()
    if mask is None:
        return region
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != region.shape:
        raise ValueError(f"mask has shape {mask.shape}; expected {region.shape} (one per station)")
    return mask & region


def _profile_check(
    equation: str,
    profiles: DepthProfiles,
    mask: np.ndarray | None,
    confidence: float,
    measured_name: str,
    predicted: Callable[[Any], np.ndarray],
) -> BalanceCheck:
    keep = _default_mask(profiles, mask)
    measured = profiles.value(measured_name)
    measured_err = profiles.error(measured_name)
    predicted_value, predicted_err = profiles.jackknife(predicted)
    _, residual_err = profiles.jackknife(lambda f: f[measured_name] - predicted(f))
    drop = ~keep
    residual_err = np.where(drop, math.nan, residual_err)
    return balance_check(
        equation, profiles.z, measured, predicted_value, residual_err,
        measured_err=measured_err, predicted_err=predicted_err, confidence=confidence,
        error_dof=float(max(profiles.n_blocks - 1, 1)),
    )


def check_eq10(profiles: DepthProfiles, mask: np.ndarray | None = None, *,
               confidence: float = 0.95) -> BalanceCheck:
    """Eq 10, first equality, slice by slice: ``sigma_zz`` against the weight of the mobile
    mass above (``szz_weight``), within the jackknife error of their difference.

    Tested where the momentum balance is exact (:meth:`DepthProfiles.balance_region`) and,
    if given, inside ``mask``. In steady state it holds everywhere, surface layer included.
    """
    return _profile_check("Eq 10", profiles, mask, confidence, "szz",
                          lambda f: f["szz_weight"])


def check_eq11(profiles: DepthProfiles, mask: np.ndarray | None = None, *,
               confidence: float = 0.95) -> BalanceCheck:
    """Eq 11 slice by slice: ``sigma_xz`` against ``-tan(theta) sigma_zz`` (see
    :func:`shear_stress_eq11` for the sign) within the jackknife error of their difference."""
    tilt = profiles.tilt_deg
    return _profile_check("Eq 11", profiles, mask, confidence, "sxz",
                          lambda f: shear_stress_eq11(f["szz"], tilt))
