"""The bulk region of constant packing fraction, the paper's numbers in it, and run analysis.

Contract: :func:`find_bulk_region` takes :class:`~bagnold.analysis.profiles.DepthProfiles` and
finds, from the data, the slices of constant ``phi`` between the bottom boundary layer and the
dilatant surface layer (Ertas et al. 2000, Fig 1; the paper's Bagnold fits exclude the first
6-8 layers below the surface, see ``min_surface_depth``). :func:`analyze_profiles` evaluates the
paper's relations there (:mod:`bagnold.analysis.fits`), with errors from the jackknife over time
blocks -- which carries the correlation between slices into every fitted number.
:func:`analyze_run_dir` does all of it for a run directory (:mod:`bagnold.rundir`) and writes,
beside the run::

    profiles.csv   z, z_low, z_high, phi, rho, vx, vy, vz, sxx, syy, szz, sxy, sxz, syz, ...
                   and <field>_err for every field (see bagnold.analysis.profiles)
    bulk.json      steady-state verdict, bulk region, bulk phi / rho, stress ratios, the
                   Eq 10 / Eq 11 checks, z_top, Bagnold fits with and without offset

It reads snapshots only; it does not import any engine.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold import rundir
from bagnold.analysis.fits import (
    BagnoldStressFit,
    BagnoldVelocityFit,
    BalanceCheck,
    EffectiveSurfaceFit,
    check_eq10,
    check_eq11,
    fit_bagnold_stress,
    fit_bagnold_velocity_profile,
    fit_effective_surface,
    normal_stress_anomaly,
    transverse_stress_deficit,
)
from bagnold.analysis.ordering import Layering, assess_layering
from bagnold.analysis.profiles import (
    DepthProfiles,
    GaussianKernel,
    Kernel,
    SlabKernel,
    compute_profiles,
    height_range,
    make_kernel,
)
from bagnold.analysis.profiles import json_safe as _json_safe
from bagnold.analysis.statistics import (
    DEFAULT_BLOCK_FACTOR,
    DEFAULT_MIN_BLOCKS,
    DEFAULTS,
    Estimate,
    VerdictPolicy,
    critical_value,
    require_in_range,
)
from bagnold.analysis.steady_state import (
    DriftBound,
    FlowRegime,
    PlateauAssessment,
    SteadyState,
    assess_drift,
    detect_steady_state,
    refuse,
    series_from_snapshots,
)

PROFILES_FILE = "profiles.csv"
BULK_FILE = "bulk.json"


# ----------------------------------------------------------------------------- bulk region


@dataclass(frozen=True, eq=False)
class BulkRegion:
    """Stations of constant packing fraction; ``mask`` selects them in the profiles.

    ``bottom_z`` is the top of the fixed bed (or the lowest mobile particle), ``surface_z`` the
    height where ``phi`` has fallen to half its bulk value. Heights are NaN when not ``found``.
    """

    found: bool
    mask: np.ndarray
    z_low: float
    z_high: float
    phi_reference: float
    bottom_z: float
    surface_z: float
    reason: str

    @property
    def n_slices(self) -> int:
        return int(np.count_nonzero(self.mask))

    @property
    def bottom_layer_thickness(self) -> float:
        return self.z_low - self.bottom_z

    @property
    def surface_layer_thickness(self) -> float:
        return self.surface_z - self.z_high

    def to_dict(self) -> dict[str, Any]:
        return {
            "found": self.found,
            "reason": self.reason,
            "z_low": _finite(self.z_low),
            "z_high": _finite(self.z_high),
            "n_slices": self.n_slices,
            "phi_reference": _finite(self.phi_reference),
            "bottom_z": _finite(self.bottom_z),
            "surface_z": _finite(self.surface_z),
            "bottom_layer_thickness": _finite(self.bottom_layer_thickness),
            "surface_layer_thickness": _finite(self.surface_layer_thickness),
        }


def _finite(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _not_found(size: int, reason: str, bottom: float = math.nan, surface: float = math.nan,
               phi_reference: float = math.nan) -> BulkRegion:
    return BulkRegion(False, np.zeros(size, dtype=bool), math.nan, math.nan, phi_reference,
                      bottom, surface, reason)


def _station_bounds(profiles: DepthProfiles) -> tuple[np.ndarray, np.ndarray]:
    kernel = profiles.kernel
    if isinstance(kernel, SlabKernel):
        return kernel.edges[:-1], kernel.edges[1:]
    return kernel.stations, kernel.stations


def find_bulk_region(
    profiles: DepthProfiles,
    *,
    phi_tolerance: float = 0.01,
    confidence: float = 0.95,
    min_thickness: float = 3.0,
    min_surface_depth: float = 0.0,
    min_bottom_height: float = 0.0,
) -> BulkRegion:
    """The contiguous stations, grown from the middle of the pile, where ``phi`` stays within
    ``phi_tolerance`` plus its ``confidence`` interval of the bulk mean.

    ``phi_tolerance`` (absolute) defaults to the precision the paper quotes, ``0.81(1)``; a
    region thinner than ``min_thickness`` (in d, default three layers) is not a bulk.
    ``min_surface_depth`` / ``min_bottom_height`` (in d) add fixed exclusions below the
    half-density surface and above the bed, e.g. ``min_surface_depth=6`` for the paper's
    Bagnold fits.
    """
    require_in_range("phi_tolerance", phi_tolerance, low=0.0)
    require_in_range("confidence", confidence, low=0.0, high=1.0, low_inclusive=False,
                     high_inclusive=False)
    require_in_range("min_thickness", min_thickness, low=0.0)
    require_in_range("min_surface_depth", min_surface_depth, low=0.0)
    require_in_range("min_bottom_height", min_bottom_height, low=0.0)
    z = profiles.z
    size = z.size
    phi = profiles.value("phi")
    err = np.nan_to_num(profiles.error("phi"), nan=0.0)
    bottom = profiles.bed_top if math.isfinite(profiles.bed_top) else profiles.mobile_bottom
    top = profiles.mobile_top
    if not (math.isfinite(bottom) and math.isfinite(top)) or top <= bottom:
        return _not_found(size, "no mobile particles above the bottom")
    height = top - bottom
    middle = (z >= bottom + height / 3.0) & (z <= top - height / 3.0) & (phi > 0)
    if not np.any(middle):
        return _not_found(size, "no occupied station in the middle third of the pile", bottom)
    phi_reference = float(np.median(phi[middle]))
    half = 0.5 * phi_reference
    dense = np.nonzero(phi >= half)[0]
    k = int(dense[-1])
    if k + 1 < size and phi[k] != phi[k + 1]:
        surface = float(z[k] + (phi[k] - half) / (phi[k] - phi[k + 1]) * (z[k + 1] - z[k]))
    else:
        surface = float(z[k])
    z_low_bounds, z_high_bounds = _station_bounds(profiles)
    allowed = (z_low_bounds >= bottom + min_bottom_height) & (
        z_high_bounds <= surface - min_surface_depth
    )
    critical = critical_value(confidence, max(profiles.n_blocks - 1, 1))
    candidates = np.nonzero(middle & allowed)[0]
    if candidates.size == 0:
        return _not_found(size, "the exclusions leave no station in the middle of the pile",
                          bottom, surface, phi_reference)
    mask = np.zeros(size, dtype=bool)
    for _ in range(50):
        seed = int(candidates[np.argmin(np.abs(phi[candidates] - phi_reference))])
        ok = allowed & (np.abs(phi - phi_reference) <= phi_tolerance + critical * err)
        if not ok[seed]:
            break
        low = high = seed
        while low - 1 >= 0 and ok[low - 1]:
            low -= 1
        while high + 1 < size and ok[high + 1]:
            high += 1
        new_mask = np.zeros(size, dtype=bool)
        new_mask[low:high + 1] = True
        new_reference = float(np.mean(phi[new_mask]))
        if np.array_equal(new_mask, mask) and new_reference == phi_reference:
            break
        mask, phi_reference = new_mask, new_reference
    index = np.nonzero(mask)[0]
    thickness = float(z_high_bounds[index[-1]] - z_low_bounds[index[0]]) if index.size else 0.0
    if index.size == 0 or thickness < min_thickness:
        return _not_found(
            size, f"constant phi over only {thickness:.3g} d (need min_thickness = "
            f"{min_thickness:g} d)", bottom, surface, phi_reference,
        )
    return BulkRegion(True, mask, float(z_low_bounds[index[0]]), float(z_high_bounds[index[-1]]),
                      phi_reference, bottom, surface,
                      f"{index.size} stations with |phi - {phi_reference:.4f}| within "
                      f"{phi_tolerance:g} + {confidence:.0%} interval")


# ------------------------------------------------------------------------- bulk analysis


# The paper's Fig 3 region: "Below the first 6-8 layers, and away from the bottom wall, both
# systems exhibit Bagnold scaling" -- the constant-phi bulk, less its top six layers.
FIG3_SURFACE_LAYERS = 6.0


@dataclass(frozen=True, eq=False)
class BagnoldBulk:
    """Fig 3 as the paper draws it, for one run: ``-sigma_xz`` against ``(dv_x/dz)^2`` in
    the bulk below the first ``FIG3_SURFACE_LAYERS`` layers (``region``: the constant-phi
    slices at least that deep below the half-density surface, the bottom boundary layer left
    out by phi's constancy), the strain rate from a polynomial fit of ``v_x(z)`` over that
    region (degree ``degree``; not neighbouring-slab differences), its error and the Bagnold
    fits' from the jackknife over time blocks (the whole chain refitted per block). A fit
    that failed is None, with ``reasons[key]`` saying why; it is never reported as a number.
    """

    region: BulkRegion
    z: np.ndarray
    shear_stress: np.ndarray
    shear_stress_err: np.ndarray
    strain_rate: np.ndarray
    strain_rate_err: np.ndarray
    degree: int
    with_offset: BagnoldStressFit | None
    without_offset: BagnoldStressFit | None
    reasons: Mapping[str, str]

    def describe_region(self) -> str:
        if not self.region.found:
            return f"no Fig 3 bulk: {self.region.reason}"
        return (f"z = {self.region.z_low:.3g} to {self.region.z_high:.3g} d: constant phi, at "
                f"least {FIG3_SURFACE_LAYERS:g} layers below the surface "
                f"(z = {self.region.surface_z:.3g}) and above the bottom boundary layer "
                f"(bed at {self.region.bottom_z:.3g}); {self.region.n_slices} slices")

    def to_dict(self) -> dict[str, Any]:
        def fit(f: BagnoldStressFit | None) -> dict[str, Any] | None:
            return None if f is None else f.to_dict()

        return {
            "region": {**self.region.to_dict(), "description": self.describe_region(),
                       "surface_layers_excluded": FIG3_SURFACE_LAYERS},
            "strain_rate_fit_degree": self.degree,
            "points": [{"z": float(z), "shear_stress": _finite(t),
                        "shear_stress_err": _finite(te), "strain_rate": _finite(r),
                        "strain_rate_err": _finite(re)}
                       for z, t, te, r, re in zip(self.z, self.shear_stress,
                                                  self.shear_stress_err, self.strain_rate,
                                                  self.strain_rate_err, strict=True)],
            "with_offset": fit(self.with_offset),
            "without_offset": fit(self.without_offset),
            "reasons": dict(self.reasons),
        }


def fig3_region(profiles: DepthProfiles, *, surface_layers: float = FIG3_SURFACE_LAYERS,
                confidence: float = 0.95, phi_tolerance: float = 0.01) -> BulkRegion:
    """The slices of Fig 3: :func:`find_bulk_region` with ``min_surface_depth =
    surface_layers``."""
    return find_bulk_region(profiles, confidence=confidence, phi_tolerance=phi_tolerance,
                            min_surface_depth=surface_layers)


def _sane(fit: BagnoldStressFit) -> str:
    """Why a Bagnold fit is not a number to report; "" when it is. ``A`` must be positive,
    finite, with a finite error smaller than itself (a relative error of 100 % or more
    leaves A undetermined), and so must an offset's error be finite."""
    a = fit.coefficient
    if not (math.isfinite(a.value) and math.isfinite(a.error)):
        return "the fit did not converge (A or its error is not finite)"
    if a.value <= 0:
        return f"A = {a.value:.3g} <= 0: the strain rate does not grow with the stress"
    if a.error >= a.value:
        return (f"A is not determined: its error {a.error:.2g} is as large as A = "
                f"{a.value:.2g}")
    if fit.offset is not None and not math.isfinite(fit.offset.error):
        return "the offset's error is not finite"
    return ""


def fig3_bagnold(profiles: DepthProfiles, region: BulkRegion | None = None, *,
                 confidence: float = 0.95, phi_tolerance: float = 0.01) -> BagnoldBulk:
    """:class:`BagnoldBulk` of ``profiles`` (region from :func:`fig3_region` if not given)."""
    region = region or fig3_region(profiles, confidence=confidence,
                                   phi_tolerance=phi_tolerance)
    empty = np.zeros(0)
    reasons: dict[str, str] = {}

    def failed(why: str, degree: int = 0) -> BagnoldBulk:
        return BagnoldBulk(region, empty, empty, empty, empty, empty, degree, None, None,
                           {"with_offset": why, "without_offset": why})

    if not region.found:
        return failed(f"no bulk below the first {FIG3_SURFACE_LAYERS:g} layers: "
                      f"{region.reason}")
    mask = region.mask & np.isfinite(profiles.value("vx"))
    z = profiles.z[mask]
    n = int(z.size)
    degree = 3 if n >= 6 else 2 if n >= 4 else 0
    if degree == 0:
        return failed(f"the bulk below the first {FIG3_SURFACE_LAYERS:g} layers holds {n} "
                      "slices: too few to fit a strain rate (need 4)")
    centre = float(z.mean())

    def rate_of(f: Mapping[str, np.ndarray]) -> np.ndarray:
        coefficients = np.polyfit(z - centre, f["vx"][mask], degree)
        return np.polyval(np.polyder(coefficients), z - centre)

    rate, rate_err = profiles.jackknife(rate_of)
    tau = -np.asarray(profiles.value("sxz"))[mask]
    tau_err = np.asarray(profiles.error("sxz"))[mask]
    results: dict[str, BagnoldStressFit | None] = {}
    for offset, key in ((True, "with_offset"), (False, "without_offset")):
        names = ("coefficient", "offset") if offset else ("coefficient",)

        def fit(f: Mapping[str, np.ndarray], rates: np.ndarray, errors: bool = False,
                offset: bool = offset) -> BagnoldStressFit:
            return fit_bagnold_stress(
                -f["sxz"][mask], rates, _errors_or_none(rate_err) if errors else None,
                _errors_or_none(tau_err) if errors else None, offset=offset)

        try:
            fitted = fit(profiles.values, rate, errors=True)

            def refit(f: Mapping[str, np.ndarray], offset: bool = offset) -> list[float]:
                replicate = fit(f, rate_of(f), offset=offset)
                values = [replicate.coefficient.value]
                if replicate.offset is not None:
                    values.append(replicate.offset.value)
                return values

            fitted = _with_jackknife_errors(profiles, fitted, names, refit)
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as error:
            results[key], reasons[key] = None, f"the fit failed: {error}"
            continue
        why = _sane(fitted)
        results[key] = None if why else fitted
        if why:
            reasons[key] = why
    return BagnoldBulk(region, z, tau, tau_err, np.asarray(rate, float),
                       np.asarray(rate_err, float), degree, results["with_offset"],
                       results["without_offset"], reasons)


@dataclass(frozen=True, eq=False)
class BulkAnalysis:
    """The paper's numbers in the bulk of one set of profiles (None where not computable).

    ``stress_ratio`` is ``-sum sigma_xz / sum sigma_zz`` over the bulk, to compare with
    ``tan(theta)`` (Eq 11); ``normal_stress_anomaly`` is ``sum (sigma_xx - sigma_zz) / sum
    sigma_zz``; ``transverse_stress_deficit`` is ``1 - 2 sum sigma_yy / sum (sigma_xx +
    sigma_zz)`` (3D only). Errors of bulk numbers and fitted parameters come from the jackknife
    over time blocks (``dof = n_blocks - 1``); each fit's chi-square uses per-slice errors.
    """

    region: BulkRegion
    tilt_deg: float
    dimension: int
    eq10: BalanceCheck
    eq11: BalanceCheck
    phi: Estimate | None = None
    rho: Estimate | None = None
    mass_density: Estimate | None = None
    temperature: Estimate | None = None
    stress_ratio: Estimate | None = None
    normal_stress_anomaly: Estimate | None = None
    transverse_stress_deficit: Estimate | None = None
    effective_surface: EffectiveSurfaceFit | None = None
    bagnold_with_offset: BagnoldStressFit | None = None
    bagnold_without_offset: BagnoldStressFit | None = None
    bagnold_velocity: BagnoldVelocityFit | None = None
    bagnold_velocity_coefficient: Estimate | None = None
    fig3: BagnoldBulk | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        def est(value: Estimate | None) -> dict[str, Any] | None:
            return None if value is None else value.to_dict()

        def obj(value: Any) -> dict[str, Any] | None:
            return None if value is None else value.to_dict()

        return {
            "region": self.region.to_dict(),
            "phi": est(self.phi),
            "rho": est(self.rho),
            "mass_density": est(self.mass_density),
            "temperature": est(self.temperature),
            "stress_ratios": {
                "minus_sxz_over_szz": est(self.stress_ratio),
                "tan_theta": math.tan(math.radians(self.tilt_deg)),
                "normal_stress_anomaly": est(self.normal_stress_anomaly),
                "syy_deficit": est(self.transverse_stress_deficit),
            },
            "effective_surface": obj(self.effective_surface),
            "bagnold": {
                "with_offset": obj(self.bagnold_with_offset),
                "without_offset": obj(self.bagnold_without_offset),
                "velocity_profile": obj(self.bagnold_velocity),
                "velocity_profile_coefficient": est(self.bagnold_velocity_coefficient),
            },
            "fig3": obj(self.fig3),
            "eq10": self.eq10.to_dict(),
            "eq11": self.eq11.to_dict(),
            "warnings": list(self.warnings),
        }


    def to_row(self) -> dict[str, Any]:
        """One flat row (values and ``_err`` columns) for tables across runs, e.g. a tilt
        sweep feeding :func:`~bagnold.analysis.fits.fit_phi_tilt_2d`."""
        row: dict[str, Any] = {
            "tilt_deg": self.tilt_deg,
            "dimension": self.dimension,
            "bulk_found": self.region.found,
            "bulk_z_low": self.region.z_low,
            "bulk_z_high": self.region.z_high,
            "eq10_holds": self.eq10.holds,
            "eq11_holds": self.eq11.holds,
        }
        named: dict[str, Estimate | None] = {
            "phi": self.phi,
            "rho": self.rho,
            "mass_density": self.mass_density,
            "temperature": self.temperature,
            "stress_ratio": self.stress_ratio,
            "normal_stress_anomaly": self.normal_stress_anomaly,
            "syy_deficit": self.transverse_stress_deficit,
            "z_top": None if self.effective_surface is None else self.effective_surface.z_top,
            "bagnold_coefficient": None if self.bagnold_with_offset is None
            else self.bagnold_with_offset.coefficient,
            "bagnold_offset": None if self.bagnold_with_offset is None
            else self.bagnold_with_offset.offset,
            "bagnold_coefficient_no_offset": None if self.bagnold_without_offset is None
            else self.bagnold_without_offset.coefficient,
        }
        fig3 = self.fig3
        for name, fit, part in (("fig3_coefficient", "with_offset", "coefficient"),
                                ("fig3_offset", "with_offset", "offset"),
                                ("fig3_coefficient_no_offset", "without_offset",
                                 "coefficient")):
            fitted = None if fig3 is None else getattr(fig3, fit)
            named[name] = None if fitted is None else getattr(fitted, part)
        for name, estimate in named.items():
            row[name] = math.nan if estimate is None else estimate.value
            row[f"{name}_err"] = math.nan if estimate is None else estimate.error
        return row


def _jackknifed_estimate(profiles: DepthProfiles,
                         estimator: Callable[[Mapping[str, np.ndarray]], float]) -> Estimate:
    value, error = profiles.jackknife(estimator)
    return Estimate(float(value), float(error), float(max(profiles.n_blocks - 1, 1)))


def _with_jackknife_errors(profiles: DepthProfiles, fitted: Any, names: Sequence[str],
                           refit: Callable[[Mapping[str, np.ndarray]], Sequence[float]]) -> Any:
    """Replace the Estimates ``names`` of ``fitted`` by their jackknife over time blocks."""
    if profiles.n_blocks < 2:
        return fitted
    _, errors = profiles.jackknife(lambda f: np.asarray(refit(f), dtype=float))
    dof = float(profiles.n_blocks - 1)
    updates = {}
    for name, error in zip(names, np.atleast_1d(errors), strict=True):
        current = getattr(fitted, name)
        updates[name] = Estimate(current.value, float(error), dof)
    return dataclasses.replace(fitted, **updates)


def _errors_or_none(errors: np.ndarray) -> np.ndarray | None:
    return errors if np.all(np.isfinite(errors)) and np.all(errors > 0) else None


def analyze_profiles(
    profiles: DepthProfiles,
    region: BulkRegion | None = None,
    *,
    confidence: float = 0.95,
    **region_options: Any,
) -> BulkAnalysis:
    """Evaluate the paper's relations on ``profiles``; the bulk region is found if not given
    (``region_options`` go to :func:`find_bulk_region`)."""
    if region is None:
        region = find_bulk_region(profiles, confidence=confidence, **region_options)
    warnings: list[str] = []
    eq10 = check_eq10(profiles, confidence=confidence)
    eq11 = check_eq11(profiles, confidence=confidence)
    base = {"region": region, "tilt_deg": profiles.tilt_deg, "dimension": profiles.dimension,
            "eq10": eq10, "eq11": eq11}
    if not region.found:
        warnings.append(f"no bulk region: {region.reason}")
        return BulkAnalysis(**base, warnings=tuple(warnings))
    mask = region.mask
    results: dict[str, Any] = {}
    for name in ("phi", "rho", "mass_density", "temperature"):
        results[name] = _jackknifed_estimate(
            profiles, lambda f, n=name: float(np.mean(f[n][mask]))
        )
    results["stress_ratio"] = _jackknifed_estimate(
        profiles, lambda f: float(-np.sum(f["sxz"][mask]) / np.sum(f["szz"][mask]))
    )
    results["normal_stress_anomaly"] = _jackknifed_estimate(
        profiles,
        lambda f: float(normal_stress_anomaly(np.sum(f["sxx"][mask]), np.sum(f["szz"][mask]))),
    )
    if profiles.dimension == 3:
        results["transverse_stress_deficit"] = _jackknifed_estimate(
            profiles,
            lambda f: float(transverse_stress_deficit(
                np.sum(f["sxx"][mask]), np.sum(f["syy"][mask]), np.sum(f["szz"][mask])
            )),
        )
    z = profiles.z[mask]
    tilt, gravity = profiles.tilt_deg, profiles.gravity

    def surface_fit(f: Mapping[str, np.ndarray], errors: np.ndarray | None = None
                    ) -> EffectiveSurfaceFit:
        return fit_effective_surface(z, f["szz"][mask], errors, tilt_deg=tilt, gravity=gravity)

    try:
        fitted = surface_fit(profiles.values, _errors_or_none(profiles.error("szz")[mask]))

        def surface_values(f: Mapping[str, np.ndarray]) -> tuple[float, float]:
            replicate = surface_fit(f)
            return replicate.z_top.value, replicate.mass_density.value

        fitted = _with_jackknife_errors(profiles, fitted, ("z_top", "mass_density"),
                                        surface_values)
        results["effective_surface"] = fitted
    except (ValueError, RuntimeError, np.linalg.LinAlgError) as error:
        warnings.append(f"Eq 10 fit of z_top failed: {error}")

    # The shear rate is a finite difference: NaN where a neighbouring slice is empty.
    rated = mask & np.isfinite(profiles.value("shear_rate"))

    def bagnold(f: Mapping[str, np.ndarray], offset: bool, rate_err: np.ndarray | None = None,
                tau_err: np.ndarray | None = None) -> BagnoldStressFit:
        return fit_bagnold_stress(-f["sxz"][rated], f["shear_rate"][rated], rate_err, tau_err,
                                  offset=offset)

    rate_err = _errors_or_none(profiles.error("shear_rate")[rated])
    tau_err = _errors_or_none(profiles.error("sxz")[rated])
    for offset, key in ((True, "bagnold_with_offset"), (False, "bagnold_without_offset")):
        names = ("coefficient", "offset") if offset else ("coefficient",)
        try:
            fitted = bagnold(profiles.values, offset, rate_err, tau_err)

            def refit(f: Mapping[str, np.ndarray], offset: bool = offset) -> list[float]:
                result = bagnold(f, offset)
                values = [result.coefficient.value]
                if result.offset is not None:
                    values.append(result.offset.value)
                return values

            results[key] = _with_jackknife_errors(profiles, fitted, names, refit)
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as error:
            warnings.append(f"Bagnold fit ({'with' if offset else 'without'} offset) failed: "
                            f"{error}")

    surface = results.get("effective_surface")
    if surface is not None and surface.z_top.value > z.max():
        z_top = surface.z_top.value

        def velocity_fit(f: Mapping[str, np.ndarray], top: float,
                         errors: np.ndarray | None = None) -> BagnoldVelocityFit:
            return fit_bagnold_velocity_profile(z, f["vx"][mask], errors, z_top=top)

        def replicate_top(f: Mapping[str, np.ndarray]) -> float:
            top = surface_fit(f).z_top.value
            return top if top > z.max() else z_top

        try:
            fitted = velocity_fit(profiles.values, z_top,
                                  _errors_or_none(profiles.error("vx")[mask]))

            def velocity_values(f: Mapping[str, np.ndarray]) -> tuple[float, float]:
                replicate = velocity_fit(f, replicate_top(f))
                return replicate.surface_velocity.value, replicate.amplitude.value

            fitted = _with_jackknife_errors(profiles, fitted, ("surface_velocity", "amplitude"),
                                            velocity_values)
            fitted = dataclasses.replace(fitted, z_top=surface.z_top)
            results["bagnold_velocity"] = fitted
            mass_density = results["mass_density"]
            results["bagnold_velocity_coefficient"] = fitted.implied_coefficient(
                mass_density, tilt, gravity
            )
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as error:
            warnings.append(f"Bagnold velocity-profile fit failed: {error}")
    try:
        results["fig3"] = fig3_bagnold(profiles, confidence=confidence)
    except (ValueError, RuntimeError, np.linalg.LinAlgError) as error:
        warnings.append(f"Fig 3 Bagnold fit failed: {error}")
    if not profiles.errors_adequate:
        warnings.append(
            f"errors may be underestimated: {profiles.n_blocks} blocks of "
            f"{profiles.block_length} snapshots for a statistical inefficiency of "
            f"{profiles.statistical_inefficiency:.2f}"
        )
    return BulkAnalysis(**base, **results, warnings=tuple(warnings))


# ---------------------------------------------------------------------------- run directory


@dataclass(frozen=True, eq=False)
class RunAnalysis:
    """Everything :func:`analyze_run_dir` computed; ``to_dict()`` is the content of bulk.json."""

    run_dir: Path
    steady_state: SteadyState
    profiles: DepthProfiles
    bulk: BulkAnalysis
    window: tuple[float, float]
    warnings: tuple[str, ...]
    profiles_path: Path | None = None
    bulk_path: Path | None = None
    # Which parts the stress fields hold: {"kinetic": bool, "contact": bool, "reason": str}.
    # Snapshots without any contact (e.g. dumps imported without a local dump) give a
    # kinetic-only stress; bulk.json says so rather than reporting it as the full stress.
    stress_contributions: Mapping[str, Any] = field(
        default_factory=lambda: {"kinetic": True, "contact": True, "reason": ""})
    # Whether the window's pile has ordered into layers (:mod:`bagnold.analysis.ordering`):
    # a sliding crystal is not the paper's disordered flow.
    layering: Layering | None = None

    def to_dict(self) -> dict[str, Any]:
        p = self.profiles
        return {
            "run_dir": str(self.run_dir),
            "dimension": p.dimension,
            "tilt_deg": p.tilt_deg,
            "gravity": p.gravity,
            "box": list(p.box),
            "steady_state": self.steady_state.to_dict(),
            "window": {
                "time_first": self.window[0],
                "time_last": self.window[1],
                "n_snapshots": p.n_snapshots,
                "block_length": p.block_length,
                "n_blocks": p.n_blocks,
                "statistical_inefficiency": p.statistical_inefficiency,
                "errors_adequate": p.errors_adequate,
            },
            "coarse_graining": dict(p.options),
            "bulk": self.bulk.to_dict(),
            "stress_contributions": dict(self.stress_contributions),
            "layering": None if self.layering is None else self.layering.to_dict(),
            "warnings": list(self.warnings),
        }


    def to_row(self) -> dict[str, Any]:
        """:meth:`BulkAnalysis.to_row` with the run directory and steady-state verdict."""
        return {
            "run_dir": str(self.run_dir),
            "regime": str(self.steady_state.regime),
            "steady": self.steady_state.reached,
            "flowing": self.steady_state.flowing,
            "layered": None if self.layering is None else self.layering.layered,
            "layering_power": None if self.layering is None else self.layering.max_power,
            "layering_reason": None if self.layering is None else self.layering.reason,
            **self.bulk.to_row(),
        }


def summary_table(analyses: Sequence[RunAnalysis | BulkAnalysis]) -> pd.DataFrame:
    """One row per analysis (:meth:`RunAnalysis.to_row` / :meth:`BulkAnalysis.to_row`)."""
    return pd.DataFrame([a.to_row() for a in analyses])


def _steady_state_of(run_dir: Path, snapshots: Sequence[rundir.Snapshot],
                     confidence: float, warnings: list[str] | None = None,
                     policy: VerdictPolicy = DEFAULTS) -> SteadyState:
    """The plateau test on series.csv, else on series computed from the snapshots; a
    series.csv that cannot be read is named in ``warnings``."""
    series_path = run_dir / "series.csv"
    series = None
    if series_path.exists():
        try:
            series = rundir.read_series(run_dir)
        except ValueError as error:
            if warnings is not None:
                warnings.append(f"{error}; the steady state was tested on the snapshots")
    sources = []
    if series is not None:
        sources.append(lambda: series)
    sources.append(lambda: series_from_snapshots(snapshots))
    reasons = []
    for source in sources:
        try:
            return detect_steady_state(source(), confidence=confidence, policy=policy)
        except ValueError as error:
            reasons.append(str(error))
    return SteadyState(FlowRegime.TRANSIENT, False, None, None, None, (),
                       "cannot test for a plateau: " + "; ".join(reasons), confidence)


def _stress_contributions(run_dir: Path, window: Sequence[rundir.Snapshot]
                          ) -> dict[str, Any]:
    """Whether the window's snapshots carry contacts; if none does, why (summary.json's
    ``contact_data`` when the run directory states it)."""
    if any(s.contact_count > 0 for s in window):
        return {"kinetic": True, "contact": True, "reason": ""}
    reason = "no snapshot in the analysed window holds a contact"
    summary_path = run_dir / "summary.json"
    if summary_path.exists():
        try:
            stated = json.loads(summary_path.read_text()).get("contact_data")
        except (json.JSONDecodeError, AttributeError):
            stated = None
        if stated:
            reason += f" (summary.json contact_data: {stated})"
    reason += ("; the contact part of the stress, dominant in a dense flow, is missing, so the "
               "stresses, stress ratios and the Eq 10 / Eq 11 checks are not the full stress's")
    return {"kinetic": True, "contact": False, "reason": reason}


def block_times(window: Sequence[rundir.Snapshot], profiles: DepthProfiles) -> np.ndarray:
    """Mean time of each of the profiles' blocks (the earliest snapshots that fill no block
    are left out, as :func:`~bagnold.analysis.profiles.compute_profiles` does)."""
    length, n_blocks = profiles.block_length, profiles.n_blocks
    times = np.array([s.time for s in window], dtype=float)
    used = times[times.size - n_blocks * length:]
    return used.reshape(n_blocks, length).mean(axis=1)


def bulk_phi_drift(profiles: DepthProfiles, region: BulkRegion, times: np.ndarray, *,
                   policy: VerdictPolicy = DEFAULTS) -> PlateauAssessment | None:
    """The drift test of bulk phi over the window: block by block, the mean phi of the bulk
    slices (recovered from the jackknife replicates, ``n full - (n - 1) loo``: phi is linear
    in the moments), its one-sided ``policy.confidence`` drift bound against
    ``policy.phi_drift`` (absolute). Blocks of at least ``block_factor`` statistical
    inefficiencies are nearly independent, so no autocorrelation correction is applied. None
    without a bulk or with fewer than 3 blocks."""
    n = profiles.n_blocks
    if not region.found or n < 3 or times.size != n:
        return None
    mask = region.mask
    full = float(np.mean(profiles.value("phi")[mask]))
    loo = np.asarray(profiles.replicates["phi"])[:, mask].mean(axis=1)
    blocks = n * full - (n - 1) * loo
    return assess_drift(times, blocks, column="phi", bound=DriftBound(policy.phi_drift, False),
                        confidence=policy.confidence, min_effective_samples=0.0,
                        independent=True)


def errors_inadequate_reason(profiles: DepthProfiles) -> str | None:
    """Why the window's profile errors are not adequate, in words; None when they are."""
    if profiles.errors_adequate:
        return None
    g = profiles.statistical_inefficiency
    wanted = math.ceil(DEFAULT_BLOCK_FACTOR * g)
    return (f"the profile errors are not adequate: {profiles.n_snapshots} snapshots in the "
            f"window make {profiles.n_blocks} blocks of {profiles.block_length} for a "
            f"statistical inefficiency of {g:.2f} snapshots; adequate errors need "
            f"{DEFAULT_MIN_BLOCKS} blocks of >= {wanted} ({DEFAULT_MIN_BLOCKS * wanted} "
            "snapshots), i.e. a longer plateau or denser snapshots")


def _window_tests(steady: SteadyState, profiles: DepthProfiles, region: BulkRegion,
                  window: Sequence[rundir.Snapshot], policy: VerdictPolicy,
                  warnings: list[str]) -> SteadyState:
    """The series' plateau refused unless the profile errors are adequate and bulk phi is
    shown flat (see :func:`analyze_run_dir`)."""
    refusals = []
    inadequate = errors_inadequate_reason(profiles)
    if inadequate:
        refusals.append(inadequate)
    drift = bulk_phi_drift(profiles, region, block_times(window, profiles), policy=policy)
    extra = () if drift is None else (drift,)
    if drift is not None and not drift.passed:
        refusals.append(f"bulk {drift.reason}")
    if not refusals:
        return dataclasses.replace(
            steady, assessments=steady.assessments + extra,
            reason=steady.reason + ("" if drift is None else f"; bulk {drift.reason}"))
    refused = refuse(steady, extra, "; ".join(refusals))
    warnings.append(f"not steady: {refused.reason}")
    return refused


def analyze_run_dir(
    run_dir: str | Path,
    *,
    bin_width: float = 1.0,
    kernel: str = "slab",
    gaussian_width: float | None = None,
    width: float | None = None,
    block_length: int | None = None,
    confidence: float = 0.95,
    steady_state_confidence: float | None = None,
    include_fixed_in_phi: bool = False,
    phi_tolerance: float = 0.01,
    min_surface_depth: float = 0.0,
    require_steady: bool = False,
    write: bool = True,
    policy: VerdictPolicy = DEFAULTS,
) -> RunAnalysis:
    """Analyse a run directory; write ``profiles.csv`` and ``bulk.json`` beside it.

    The time window is the detected plateau (:func:`detect_steady_state` on ``series.csv``,
    or on series computed from the snapshots). Without a plateau the verdict says so in
    bulk.json, and the last half of the snapshots is analysed (or ``ValueError`` with
    ``require_steady=True``). ``kernel`` is ``"slab"`` (slices of ``bin_width`` d) or
    ``"gaussian"`` (width ``gaussian_width``, default ``bin_width / 2``, stations every half
    width) or ``"lucy"`` (MercuryCG's Lucy polynomial of cutoff ``width``, default
    ``2 bin_width``, stations every quarter cutoff; :class:`~bagnold.analysis.profiles.
    LucyKernel`). ``width``, when given, is the kernel's width for any kind (slab width,
    Gaussian standard deviation, Lucy cutoff).

    A plateau of the series is steady only if the window passes two more tests, or the verdict
    is refused (``transient``, with the reason; :func:`~bagnold.analysis.steady_state.refuse`):
    the profile errors are adequate (``errors_adequate``: at least ``min_blocks`` blocks of
    ``block_factor`` statistical inefficiencies), and bulk phi is shown not to drift by more
    than ``policy.phi_drift`` over the window (:func:`bulk_phi_drift`).
    ``steady_state_confidence`` defaults to ``policy.confidence``.
    """
    run_dir = Path(run_dir)
    require_in_range("bin_width", bin_width, low=0.0, low_inclusive=False)
    if kernel not in ("slab", "gaussian", "lucy"):
        raise ValueError(f"kernel={kernel!r}; allowed values are 'slab', 'gaussian' and "
                         "'lucy'")
    snapshots = rundir.read_snapshots(run_dir)
    if not snapshots:
        raise ValueError(f"run_dir={str(run_dir)!r} holds no snapshots in "
                         f"{rundir.SNAPSHOT_DIR}/; nothing to analyse")
    warnings: list[str] = []
    confidence_steady = (policy.confidence if steady_state_confidence is None
                         else steady_state_confidence)
    steady = _steady_state_of(run_dir, snapshots, confidence_steady, warnings, policy)
    if steady.reached and steady.start_time is not None:
        window = [s for s in snapshots if s.time >= steady.start_time]
    else:
        if require_steady:
            raise ValueError(f"run_dir={str(run_dir)!r} has not reached steady state "
                             f"({steady.regime}): {steady.reason}")
        window = snapshots[len(snapshots) // 2:]
        warnings.append(f"not in steady state ({steady.regime}): {steady.reason}; "
                        "analysed the last half of the snapshots")
    if len(window) < 2:
        warnings.append(f"only {len(window)} snapshot(s) in the window: no error bars")
    stress_contributions = _stress_contributions(run_dir, window)
    if not stress_contributions["contact"]:
        warnings.append(f"stress is kinetic only: {stress_contributions['reason']}")
    z_min, z_max = height_range(window)
    if width is not None or kernel == "lucy":
        chosen: Kernel = make_kernel(kernel, z_min, z_max, width, bin_width=bin_width)
    elif kernel == "slab":
        chosen = SlabKernel.uniform(z_min, z_max, bin_width)
    else:
        width = 0.5 * bin_width if gaussian_width is None else gaussian_width
        require_in_range("gaussian_width", width, low=0.0, low_inclusive=False)
        chosen = GaussianKernel.uniform(z_min, z_max, width)
    profiles = compute_profiles(window, kernel=chosen, block_length=block_length,
                                include_fixed_in_phi=include_fixed_in_phi)
    bulk = analyze_profiles(profiles, confidence=confidence, phi_tolerance=phi_tolerance,
                            min_surface_depth=min_surface_depth)
    warnings.extend(bulk.warnings)
    if steady.reached:
        steady = _window_tests(steady, profiles, bulk.region, window, policy, warnings)
    layering = assess_layering(window)
    if layering.layered:
        warnings.append(f"layered: {layering.reason}")
    result = RunAnalysis(run_dir, steady, profiles, bulk,
                         (profiles.time_first, profiles.time_last), tuple(warnings),
                         stress_contributions=stress_contributions, layering=layering)
    if write:
        profiles_path = profiles.to_csv(run_dir / PROFILES_FILE)
        bulk_path = run_dir / BULK_FILE
        payload = _json_safe(result.to_dict())
        bulk_path.write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
        result = dataclasses.replace(result, profiles_path=profiles_path, bulk_path=bulk_path)
    return result
