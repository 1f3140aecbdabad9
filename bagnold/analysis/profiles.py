"""Depth profiles: the continuum fields of a chute flow as functions of height ``z``.

Contract: takes :class:`bagnold.rundir.Snapshot` objects (from any engine) and a coarse-graining
kernel in ``z``; returns :class:`DepthProfiles`, a time average over the snapshots with a
statistical error for every field (:mod:`bagnold.analysis.statistics`). The paper averages "both
temporally and spatially over slices of constant z" (Ertas et al. 2000); two kernels do that:

* :class:`SlabKernel` -- slices ``[z_k, z_{k+1})`` of any widths;
* :class:`GaussianKernel` -- a normalised Gaussian of width ``w`` (standard deviation) centred on
  each station, the 1D version of MercuryDPM's / Goldhirsch's coarse graining;
* :class:`LucyKernel` -- the Lucy polynomial of cutoff ``c`` (MercuryCG's default), in
  MercuryCG's 1D form ``5/(4c) (1 + 3t)(1 - t)^3`` or as the 3D Lucy integrated over ``x-y``.

:func:`make_kernel` builds any of them by name. All are applied through four exact operations:
a particle centre (mass, momentum), a segment (a contact's branch vector), a particle's volume,
and the step "centre above z". The x-z grid and time-resolved fields built on the same sums are
in :mod:`bagnold.analysis.coarse_grain`. Fields, per unit area of the ``x-y`` plane
(``A = Lx Ly`` in 3D, ``A = Lx`` in 2D, where volumes are areas):

``phi``
    packing fraction from the exact volume of each sphere inside each slice (spherical caps in
    3D, circular segments in 2D: ``phi_2D = pi rho d^2 / 4``), or its Gaussian convolution.
``rho``
    number density consistent with ``phi``: each particle counted by the fraction of its volume
    in the slice, so ``phi = rho pi d^3 / 6`` (3D) exactly for monodisperse spheres.
``mass_density``, ``count_density``
    by particle centres (the mass that gravity acts on, Eq 10); ``count_density`` likewise.
``vx, vy, vz``
    mass-weighted mean velocity ``sum m v / sum m`` by centres; ``wx, wy, wz`` mean spin.
``temperature``
    ``sum m |v - v(z)|^2 / (D sum 1)`` in ``D`` dimensions: kinetic energy of the fluctuations
    per degree of freedom (``<dv^2>/D`` for unit masses).
``shear_rate``
    ``d vx / dz``, second-order finite differences of ``vx`` on the stations.
``s<ab>`` (``sxx syy szz sxy sxz syz``), with ``_kinetic`` and ``_contact`` parts
    the stress tensor, compressive positive (Eq 10's ``sigma_zz > 0`` for a pile at rest)::

        sigma_ab = (1/A) [ sum_i m_i v'_ia v'_ib w(z_i)
                           + sum_contacts f_a b_b <w>_branch ]

    ``v'`` the velocity about the local mean, ``f`` the force on ``i`` by ``j``, ``b = r_i - r_j``
    and ``<w>_branch`` the kernel averaged along the branch segment: for slabs, the fraction of
    the segment inside the slab divided by its thickness. Index ``a`` is the force component,
    ``b`` the normal of the plane it acts across, so ``sigma_az`` is the ``a``-force per area
    across planes of constant ``z``. The slab average of the force transmitted across each plane
    is exact, hence the momentum balance holds slice by slice (``szz_weight`` below; tested by
    :func:`bagnold.analysis.fits.check_eq10`).
    Convention: for flow down the chute (``+x``) the layer above drags the layer below forward,
    so ``sigma_xz < 0`` here; Eq 11 of the paper quotes its magnitude, ``-sigma_xz = sigma_zz
    tan(theta)``.
``szz_weight``, ``sxz_weight``
    what the momentum balance requires of ``szz`` and ``sxz`` in steady state: the weight of
    the mobile mass above ``z`` per area, ``g cos(theta) M_above / A`` and
    ``-g sin(theta) M_above / A`` (first equality of Eq 10; Eq 11), coarse grained with the
    same kernel.

Fixed (bottom) particles are excluded from every field but ``phi`` (optionally included there);
contacts between a mobile and a fixed particle count in the contact stress, fixed-fixed contacts
not (optionally included). The effective momentum balance holds only where no fixed particle
sits above the plane: :attr:`DepthProfiles.fixed_top` marks that height.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
import pandas as pd
from scipy import special

from bagnold.analysis.statistics import (
    DEFAULT_BLOCK_FACTOR,
    DEFAULT_MIN_BLOCKS,
    block_means,
    choose_block_length,
    jackknife_error,
    leave_one_out_means,
    require_in_range,
    statistical_inefficiency,
)
from bagnold.rundir import Snapshot
from bagnold.scene.model import Gravity

# Most slices a profile may have: the analysis keeps about 30 arrays of this length per
# snapshot window (densities, velocities, stress components, their errors), 8 bytes each,
# so 10^6 slices is ~250 MB; a finer bin holds no particle anyway (a pile of 10^6 d is
# 10^4 times the paper's).
MAX_SLICES = 1_000_000
STRESS_COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")
_AXIS = {"x": 0, "y": 1, "z": 2}
FIELD_NAMES: tuple[str, ...] = (
    "phi",
    "rho",
    "mass_density",
    "count_density",
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "temperature",
    "shear_rate",
    *(f"s{c}" for c in STRESS_COMPONENTS),
    *(f"s{c}_kinetic" for c in STRESS_COMPONENTS),
    *(f"s{c}_contact" for c in STRESS_COMPONENTS),
    "szz_weight",
    "sxz_weight",
)
_SQRT_2PI = math.sqrt(2.0 * math.pi)
# Below this branch length / width, the Gaussian averaged along a branch uses its Taylor series
# (the error-function difference loses digits); the series is good to O((dz/w)^6) ~ 1e-18.
_TAYLOR_SEGMENT = 1e-3
_CHUNK_ELEMENTS = 4_000_000


# ----------------------------------------------------------------------------- exact geometry


def _checked_stations(values: Any) -> np.ndarray:
    """A kernel's stations: a 1D array of at least two finite, strictly increasing heights."""
    stations = np.array(values, dtype=float)
    if stations.ndim != 1 or stations.size < 2:
        raise ValueError(
            f"stations must be a 1D array of at least 2 heights, got {stations.shape}")
    if not np.all(np.isfinite(stations)) or not np.all(np.diff(stations) > 0):
        raise ValueError("stations must be finite and strictly increasing")
    return stations


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON: mappings and sequences recursively, numpy scalars as numbers,
    NaN and inf as null, paths as strings."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def sphere_volume_below(
    plane_z: np.ndarray, centre_z: np.ndarray, radius: np.ndarray
) -> np.ndarray:
    """Volume of a sphere below the plane ``z = plane_z`` (spherical cap, exact).

    ``V(u) = pi (R^2 u - u^3 / 3 + 2 R^3 / 3)`` with ``u = clip(plane_z - centre_z, -R, R)``.
    Arrays broadcast.
    """
    radius = np.asarray(radius, dtype=float)
    u = np.clip(np.asarray(plane_z, dtype=float) - centre_z, -radius, radius)
    return math.pi * (radius**2 * u - u**3 / 3.0 + 2.0 * radius**3 / 3.0)


def disk_area_below(
    plane_z: np.ndarray, centre_z: np.ndarray, radius: np.ndarray
) -> np.ndarray:
    """Area of a disk below the line ``z = plane_z`` (circular segment, exact).

    ``A(u) = u sqrt(R^2 - u^2) + R^2 arcsin(u / R) + pi R^2 / 2``, ``u`` clipped to ``[-R, R]``.
    """
    radius = np.asarray(radius, dtype=float)
    u = np.clip(np.asarray(plane_z, dtype=float) - centre_z, -radius, radius)
    ratio = np.clip(u / radius, -1.0, 1.0)
    return (
        u * np.sqrt(np.maximum(radius**2 - u**2, 0.0))
        + radius**2 * np.arcsin(ratio)
        + 0.5 * math.pi * radius**2
    )


def particle_volume(radius: np.ndarray, dimension: int) -> np.ndarray:
    """``4 pi R^3 / 3`` in 3D, ``pi R^2`` (an area) in 2D."""
    radius = np.asarray(radius, dtype=float)
    return 4.0 * math.pi * radius**3 / 3.0 if dimension == 3 else math.pi * radius**2


def _gaussian(u: np.ndarray, width: float) -> np.ndarray:
    return np.exp(-0.5 * (u / width) ** 2) / (width * _SQRT_2PI)


def _normal_cdf_difference(upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """``Phi(upper) - Phi(lower)`` for ``upper >= lower``, evaluated on the accurate tail."""
    upper, lower = np.broadcast_arrays(upper, lower)
    right_tail = lower > 0.0
    return np.where(
        right_tail,
        special.ndtr(-lower) - special.ndtr(-upper),
        special.ndtr(upper) - special.ndtr(lower),
    )


# ----------------------------------------------------------------------------------- kernels


def _as_column_values(values: np.ndarray, n: int) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[0] != n:
        raise ValueError(f"values has {values.shape[0]} rows, expected {n}")
    return values


@dataclass(frozen=True, eq=False)
class SlabKernel:
    """Slices ``[edges[k], edges[k+1])`` in ``z``; fields are slice averages."""

    edges: np.ndarray
    kind: ClassVar[str] = "slab"

    def __post_init__(self) -> None:
        edges = np.array(self.edges, dtype=float)
        if edges.ndim != 1 or edges.size < 3:
            raise ValueError(
                f"edges must be a 1D array of at least 3 bin edges (2 slices), got {edges.shape}"
            )
        if not np.all(np.isfinite(edges)) or not np.all(np.diff(edges) > 0):
            raise ValueError("edges must be finite and strictly increasing")
        edges.flags.writeable = False
        object.__setattr__(self, "edges", edges)

    @classmethod
    def uniform(
        cls, z_min: float, z_max: float, bin_width: float, origin: float = 0.0
    ) -> SlabKernel:
        """Slices of ``bin_width``, edges at ``origin + k bin_width``, covering the range."""
        require_in_range("bin_width", bin_width, low=0.0, low_inclusive=False)
        require_in_range("z_min", z_min)
        require_in_range("z_max", z_max, low=float(z_min), low_inclusive=False)
        first = math.floor((z_min - origin) / bin_width)
        last = math.ceil((z_max - origin) / bin_width)
        last = max(last, first + 2)
        if last - first > MAX_SLICES:
            raise ValueError(
                f"bin_width = {bin_width!r}: {last - first} slices over z = {z_min:.4g} to "
                f"{z_max:.4g}; at most {MAX_SLICES} (bin_width >= "
                f"{(z_max - z_min) / MAX_SLICES:.3g}) fit in memory")
        return cls(origin + bin_width * np.arange(first, last + 1))

    @property
    def stations(self) -> np.ndarray:
        return 0.5 * (self.edges[1:] + self.edges[:-1])

    @property
    def widths(self) -> np.ndarray:
        return np.diff(self.edges)

    @property
    def size(self) -> int:
        return self.edges.size - 1

    def describe(self) -> dict[str, Any]:
        widths = self.widths
        return {"kind": self.kind, "bin_width": float(widths.mean()), "stations": self.size}

    def deposit_points(self, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``sum_i values_i [z_i in slice k] / width_k`` -> ``(K, C)``."""
        z = np.asarray(z, dtype=float)
        values = _as_column_values(values, z.size)
        index = np.searchsorted(self.edges, z, side="right") - 1
        inside = (index >= 0) & (index < self.size)
        out = np.zeros((self.size, values.shape[1]))
        np.add.at(out, index[inside], values[inside])
        return out / self.widths[:, None]

    def deposit_segments(self, z_start: np.ndarray, z_end: np.ndarray,
                         values: np.ndarray) -> np.ndarray:
        """``sum_c values_c (fraction of segment c inside slice k) / width_k`` -> ``(K, C)``.

        A segment of zero height (a horizontal branch) counts wholly in the slice holding it.
        """
        z_start = np.asarray(z_start, dtype=float)
        z_end = np.asarray(z_end, dtype=float)
        values = _as_column_values(values, z_start.size)
        low = np.minimum(z_start, z_end)
        high = np.maximum(z_start, z_end)
        length = high - low
        flat = length == 0.0
        result = np.zeros((self.size, values.shape[1]))
        if np.any(flat):
            result += self.deposit_points(low[flat], values[flat])
        tilted = np.nonzero(~flat)[0]
        step = max(1, _CHUNK_ELEMENTS // self.size)
        for start in range(0, tilted.size, step):
            chosen = tilted[start:start + step]
            overlap = np.minimum(high[None, chosen], self.edges[1:, None]) - np.maximum(
                low[None, chosen], self.edges[:-1, None]
            )
            fraction = np.clip(overlap, 0.0, None) / length[None, chosen]
            result += (fraction @ values[chosen]) / self.widths[:, None]
        return result

    def deposit_volumes(self, z: np.ndarray, radius: np.ndarray, dimension: int,
                        values: np.ndarray) -> np.ndarray:
        """``sum_i values_i (volume of particle i inside slice k) / width_k`` -> ``(K, C)``."""
        z = np.asarray(z, dtype=float)
        radius = np.broadcast_to(np.asarray(radius, dtype=float), z.shape)
        values = _as_column_values(values, z.size)
        below = sphere_volume_below if dimension == 3 else disk_area_below
        result = np.zeros((self.size, values.shape[1]))
        step = max(1, _CHUNK_ELEMENTS // (self.size + 1))
        for start in range(0, z.size, step):
            stop = start + step
            cumulative = below(self.edges[:, None], z[None, start:stop], radius[None, start:stop])
            result += np.diff(cumulative, axis=0) @ values[start:stop]
        return result / self.widths[:, None]

    def deposit_above(self, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Slice average of ``sum_i values_i [z_i > z]`` -> ``(K, C)``."""
        z = np.asarray(z, dtype=float)
        values = _as_column_values(values, z.size)
        fraction = np.clip((z[None, :] - self.edges[:-1, None]) / self.widths[:, None], 0.0, 1.0)
        return fraction @ values


@dataclass(frozen=True, eq=False)
class GaussianKernel:
    """Gaussian coarse graining ``psi(z) = exp(-z^2 / 2 w^2) / (w sqrt(2 pi))`` at ``stations``.

    ``width`` is the standard deviation ``w``. Fields are exact convolutions: a particle's volume
    profile (closed form in 3D, Gauss-Legendre quadrature in 2D) and each branch segment
    (error functions) are convolved with ``psi``, so the momentum balance holds at every station.
    Near the bottom the kernel overlaps the wall; no boundary correction is applied.
    """

    stations: np.ndarray
    width: float
    kind: ClassVar[str] = "gaussian"

    def __post_init__(self) -> None:
        stations = _checked_stations(self.stations)
        require_in_range("width", self.width, low=0.0, low_inclusive=False)
        stations.flags.writeable = False
        object.__setattr__(self, "stations", stations)
        object.__setattr__(self, "width", float(self.width))

    @classmethod
    def uniform(cls, z_min: float, z_max: float, width: float,
                spacing: float | None = None) -> GaussianKernel:
        """Stations every ``spacing`` (default ``width / 2``) from ``z_min`` to ``z_max``."""
        require_in_range("width", width, low=0.0, low_inclusive=False)
        spacing = 0.5 * width if spacing is None else spacing
        require_in_range("spacing", spacing, low=0.0, low_inclusive=False)
        require_in_range("z_max", z_max, low=float(z_min), low_inclusive=False)
        count = max(2, math.floor((z_max - z_min) / spacing + 1e-9) + 1)
        if count > MAX_SLICES:
            raise ValueError(
                f"spacing = {spacing!r}: {count} stations over z = {z_min:.4g} to {z_max:.4g}; "
                f"at most {MAX_SLICES} (spacing >= {(z_max - z_min) / MAX_SLICES:.3g}) fit in "
                "memory")
        return cls(z_min + spacing * np.arange(count), width)

    @property
    def size(self) -> int:
        return self.stations.size

    def describe(self) -> dict[str, Any]:
        spacing = float(np.diff(self.stations).mean())
        return {"kind": self.kind, "width": self.width, "spacing": spacing, "stations": self.size}

    def deposit_points(self, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        values = _as_column_values(values, z.size)
        return _gaussian(self.stations[:, None] - z[None, :], self.width) @ values

    def deposit_segments(self, z_start: np.ndarray, z_end: np.ndarray,
                         values: np.ndarray) -> np.ndarray:
        """``sum_c values_c * (psi averaged along segment c)`` -> ``(K, C)``."""
        z_start = np.asarray(z_start, dtype=float)
        z_end = np.asarray(z_end, dtype=float)
        values = _as_column_values(values, z_start.size)
        w = self.width
        low = np.minimum(z_start, z_end)[None, :]
        high = np.maximum(z_start, z_end)[None, :]
        length = high - low
        station = self.stations[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            exact = _normal_cdf_difference((station - low) / w, (station - high) / w) / length
        u = (station - 0.5 * (low + high)) / w
        h2 = (length / w) ** 2
        series = (
            _gaussian(u * w, w)
            * (1.0 + h2 / 24.0 * (u**2 - 1.0) + h2**2 / 1920.0 * (u**4 - 6.0 * u**2 + 3.0))
        )
        weights = np.where(length / w < _TAYLOR_SEGMENT, series, exact)
        return weights @ values

    def deposit_volumes(self, z: np.ndarray, radius: np.ndarray, dimension: int,
                        values: np.ndarray) -> np.ndarray:
        """``sum_i values_i (psi convolved with particle i's cross-section)`` -> ``(K, C)``."""
        z = np.asarray(z, dtype=float)
        radius = np.broadcast_to(np.asarray(radius, dtype=float), z.shape)
        values = _as_column_values(values, z.size)
        offset = self.stations[:, None] - z[None, :]  # t = z_k - z_i
        if dimension == 3:
            density = _sphere_gaussian_profile(offset, radius[None, :], self.width)
        else:
            density = _disk_gaussian_profile(offset, radius, self.width)
        return density @ values

    def deposit_above(self, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        values = _as_column_values(values, z.size)
        return special.ndtr((z[None, :] - self.stations[:, None]) / self.width) @ values


def _sphere_gaussian_profile(offset: np.ndarray, radius: np.ndarray, w: float) -> np.ndarray:
    """``int pi (R^2 - s^2) psi(t - s) ds`` over ``|s| < R`` in closed form (Gaussian moments)."""
    t = offset
    alpha = -radius - t
    beta = radius - t
    m0 = _normal_cdf_difference(beta / w, alpha / w)
    psi_a = _gaussian(alpha, w)
    psi_b = _gaussian(beta, w)
    m1 = w**2 * (psi_a - psi_b)
    m2 = w**2 * m0 + w**2 * (alpha * psi_a - beta * psi_b)
    return math.pi * ((radius**2 - t**2) * m0 - 2.0 * t * m1 - m2)


def _disk_gaussian_profile(offset: np.ndarray, radius: np.ndarray, w: float) -> np.ndarray:
    """``int 2 sqrt(R^2 - s^2) psi(t - s) ds`` with ``s = R sin(a)``: a smooth integrand
    ``2 R^2 cos(a)^2 psi(t - R sin a)`` integrated by Gauss-Legendre on ``[-pi/2, pi/2]``."""
    nodes_count = int(min(1024, max(64, math.ceil(24.0 * float(np.max(radius)) / w) + 32)))
    nodes, weights = np.polynomial.legendre.leggauss(nodes_count)
    angle = 0.5 * math.pi * nodes
    weights = 0.5 * math.pi * weights
    result = np.empty(offset.shape)
    step = max(1, _CHUNK_ELEMENTS // (offset.shape[0] * nodes_count))
    for start in range(0, offset.shape[1], step):
        stop = start + step
        r = radius[None, start:stop, None]
        s = r * np.sin(angle)[None, None, :]
        integrand = 2.0 * r**2 * np.cos(angle)[None, None, :] ** 2 * _gaussian(
            offset[:, start:stop, None] - s, w
        )
        result[:, start:stop] = integrand @ weights
    return result


# ------------------------------------------------------------------------------ Lucy kernel

# The Lucy polynomial (Lucy 1977), MercuryCG's default coarse-graining function, of cutoff c:
# P(t) = (1 + 3t)(1 - t)^3 = 1 - 6t^2 + 8t^3 - 3t^4 for t = r / c < 1, zero beyond. Normalised
# in D dimensions, w_D(r) = N_D P(r / c) / c^D with N_1 = 5/4, N_2 = 5/pi, N_3 = 105/(16 pi).
LUCY_POLYNOMIAL: tuple[float, ...] = (1.0, 0.0, -6.0, 8.0, -3.0)
LUCY_NORMALISATION: Mapping[int, float] = MappingProxyType(
    {1: 5.0 / 4.0, 2: 5.0 / math.pi, 3: 105.0 / (16.0 * math.pi)})
# c psi(u) as a polynomial in t = |u| / c, for the two 1D forms a depth profile can use:
# "1d" -- MercuryCG's Lucy in the one coarse-grained coordinate (its CG<Z, Lucy>):
#     psi(u) = (5 / 4c) (1 - 6t^2 + 8t^3 - 3t^4);
# "projected" -- the 3D Lucy w_3 integrated over the x-y plane, 2 pi int_{|u|}^c w_3(r) r dr:
#     psi(u) = (21 / 16c) (1 - 5t^2 + 15t^4 - 16t^5 + 5t^6).
# Both integrate to 1 over u; their standard deviations are c sqrt(2/21) and c / sqrt(12).
LUCY_1D_COEFFICIENTS: Mapping[str, tuple[float, ...]] = MappingProxyType({
    "1d": tuple(1.25 * a for a in LUCY_POLYNOMIAL),
    "projected": tuple(21.0 / 16.0 * a for a in (1.0, 0.0, -5.0, 0.0, 15.0, -16.0, 5.0)),
})
LUCY_FORMS = tuple(LUCY_1D_COEFFICIENTS)
_LUCY_VOLUME_NODES = np.polynomial.legendre.leggauss(8)   # exact for the 3D integrand
_LUCY_AREA_NODES = np.polynomial.legendre.leggauss(24)    # smooth 2D integrand, per piece


def lucy(r: np.ndarray, cutoff: float, dimension: int = 3) -> np.ndarray:
    """The Lucy function normalised in ``dimension`` (1, 2 or 3) dimensions, at distance r."""
    t = np.abs(np.asarray(r, dtype=float)) / cutoff
    value = np.where(t < 1.0, (1.0 + 3.0 * t) * (1.0 - np.minimum(t, 1.0)) ** 3, 0.0)
    return LUCY_NORMALISATION[dimension] * value / cutoff**dimension


def _polynomial(coefficients: Sequence[float], t: np.ndarray) -> np.ndarray:
    value = np.zeros_like(t)
    for a in reversed(coefficients):
        value = value * t + a
    return value


@dataclass(frozen=True, eq=False)
class LucyKernel:
    """The Lucy polynomial of cutoff ``width`` = ``c`` (MercuryCG's default) at ``stations``.

    ``form="1d"`` (default) is MercuryCG's depth coarse graining, the Lucy polynomial in ``z``
    normalised in one dimension: ``psi(u) = 5/(4c) (1 + 3t)(1 - t)^3``, ``t = |u|/c < 1``.
    ``form="projected"`` is the 3D Lucy ``w(r) = 105/(16 pi c^3) (1 + 3r/c)(1 - r/c)^3``
    integrated over ``x`` and ``y``: ``psi(u) = 21/(16c) (1 - 5t^2 + 15t^4 - 16t^5 + 5t^6)``,
    what a full 3D Lucy coarse graining averaged over the periodic plane gives. Both integrate
    to 1. Like :class:`GaussianKernel` every operation is exact: branch segments through the
    antiderivative of ``psi``, particle volumes by Gauss-Legendre quadrature on the pieces
    between the kernel's breakpoints (exact for spheres, to rounding for disks). The support
    is compact: no weight reaches farther than ``c``.
    """

    stations: np.ndarray
    width: float
    form: str = "1d"
    kind: ClassVar[str] = "lucy"

    def __post_init__(self) -> None:
        stations = _checked_stations(self.stations)
        require_in_range("width", self.width, low=0.0, low_inclusive=False)
        if self.form not in LUCY_FORMS:
            raise ValueError(f"form={self.form!r}; allowed values are "
                             + " and ".join(repr(f) for f in LUCY_FORMS))
        stations.flags.writeable = False
        object.__setattr__(self, "stations", stations)
        object.__setattr__(self, "width", float(self.width))

    @classmethod
    def uniform(cls, z_min: float, z_max: float, width: float, spacing: float | None = None,
                form: str = "1d") -> LucyKernel:
        """Stations every ``spacing`` (default ``width / 4``) from ``z_min`` to ``z_max``."""
        require_in_range("width", width, low=0.0, low_inclusive=False)
        spacing = 0.25 * width if spacing is None else spacing
        stations = GaussianKernel.uniform(z_min, z_max, width, spacing).stations
        return cls(stations, width, form)

    @property
    def size(self) -> int:
        return self.stations.size

    @property
    def coefficients(self) -> tuple[float, ...]:
        """``c psi`` as polynomial coefficients in ``t = |u| / c`` (constant term first)."""
        return LUCY_1D_COEFFICIENTS[self.form]

    @property
    def standard_deviation(self) -> float:
        second = sum(2.0 * a / (n + 3) for n, a in enumerate(self.coefficients))
        return self.width * math.sqrt(second)

    def describe(self) -> dict[str, Any]:
        spacing = float(np.diff(self.stations).mean())
        return {"kind": self.kind, "width": self.width, "spacing": spacing,
                "stations": self.size, "form": self.form,
                "standard_deviation": self.standard_deviation}

    def psi(self, u: np.ndarray) -> np.ndarray:
        """``psi(u)``, zero for ``|u| >= c``."""
        t = np.abs(np.asarray(u, dtype=float)) / self.width
        return np.where(t < 1.0, _polynomial(self.coefficients, np.minimum(t, 1.0)),
                        0.0) / self.width

    def integral(self, u: np.ndarray) -> np.ndarray:
        """``int_0^u psi`` (odd in u, +-1/2 beyond the cutoff)."""
        u = np.asarray(u, dtype=float)
        t = np.minimum(np.abs(u) / self.width, 1.0)
        primitive = [a / (n + 1) for n, a in enumerate(self.coefficients)]
        return np.sign(u) * t * _polynomial(primitive, t)

    def _second_derivative(self, u: np.ndarray) -> np.ndarray:
        t = np.abs(np.asarray(u, dtype=float)) / self.width
        curvature = [n * (n - 1) * a for n, a in enumerate(self.coefficients)][2:]
        return np.where(t < 1.0, _polynomial(curvature, np.minimum(t, 1.0)),
                        0.0) / self.width**3

    def deposit_points(self, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        values = _as_column_values(values, z.size)
        return self.psi(self.stations[:, None] - z[None, :]) @ values

    def deposit_segments(self, z_start: np.ndarray, z_end: np.ndarray,
                         values: np.ndarray) -> np.ndarray:
        """``sum_c values_c * (psi averaged along segment c)`` -> ``(K, C)``."""
        z_start = np.asarray(z_start, dtype=float)
        z_end = np.asarray(z_end, dtype=float)
        values = _as_column_values(values, z_start.size)
        low = np.minimum(z_start, z_end)[None, :]
        high = np.maximum(z_start, z_end)[None, :]
        length = high - low
        station = self.stations[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            exact = (self.integral(station - low) - self.integral(station - high)) / length
        middle = station - 0.5 * (low + high)
        # Short segments: midpoint and its curvature correction, good to O((h/c)^4) ~ 1e-12
        # where the antiderivative difference would lose digits.
        series = self.psi(middle) + length**2 / 24.0 * self._second_derivative(middle)
        weights = np.where(length / self.width < _TAYLOR_SEGMENT, series, exact)
        return weights @ values

    def deposit_volumes(self, z: np.ndarray, radius: np.ndarray, dimension: int,
                        values: np.ndarray) -> np.ndarray:
        """``sum_i values_i (psi convolved with particle i's cross-section)`` -> ``(K, C)``."""
        z = np.asarray(z, dtype=float)
        radius = np.broadcast_to(np.asarray(radius, dtype=float), z.shape)
        values = _as_column_values(values, z.size)
        result = np.zeros((self.size, values.shape[1]))
        step = max(1, _CHUNK_ELEMENTS // (self.size * 4 * 24))
        for start in range(0, z.size, step):
            stop = start + step
            offset = self.stations[:, None] - z[None, start:stop]
            density = self._volume_profile(offset, radius[None, start:stop], dimension)
            result += density @ values[start:stop]
        return result

    def _volume_profile(self, offset: np.ndarray, radius: np.ndarray,
                        dimension: int) -> np.ndarray:
        """``int A(s) psi(t - s) ds`` over ``|s| < R`` (``A`` the cross-section at height
        ``s``: ``pi (R^2 - s^2)`` or ``2 sqrt(R^2 - s^2)``), split where ``psi`` has its
        breakpoints (``s = t`` and ``s = t +- c``), Gauss-Legendre on each piece; 2D pieces
        in the angle ``s = R sin(a)``, where the integrand is smooth."""
        c = self.width
        radius = np.broadcast_to(radius, offset.shape)
        points = np.stack([-radius, radius, offset - c, offset, offset + c], axis=-1)
        points = np.sort(np.clip(points, -radius[..., None], radius[..., None]), axis=-1)
        if dimension == 3:
            nodes, weights = _LUCY_VOLUME_NODES
        else:
            nodes, weights = _LUCY_AREA_NODES
            with np.errstate(invalid="ignore", divide="ignore"):
                points = np.arcsin(np.clip(points / radius[..., None], -1.0, 1.0))
        low, high = points[..., :-1], points[..., 1:]
        half = 0.5 * (high - low)
        variable = 0.5 * (high + low)[..., None] + half[..., None] * nodes
        if dimension == 3:
            s = variable
            integrand = math.pi * (radius[..., None, None] ** 2 - s**2)
        else:
            s = radius[..., None, None] * np.sin(variable)
            integrand = 2.0 * radius[..., None, None] ** 2 * np.cos(variable) ** 2
        integrand = integrand * self.psi(offset[..., None, None] - s)
        return np.sum((integrand @ weights) * half, axis=-1)

    def deposit_above(self, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        values = _as_column_values(values, z.size)
        return (0.5 + self.integral(z[None, :] - self.stations[:, None])) @ values


Kernel = SlabKernel | GaussianKernel | LucyKernel
KERNEL_KINDS = ("slab", "gaussian", "lucy")


def default_width(kind: str, bin_width: float = 1.0) -> float:
    """The width a kernel of ``kind`` gets from ``bin_width`` when none is given: the slab
    width itself, a Gaussian of standard deviation ``bin_width / 2``, a Lucy of cutoff
    ``2 bin_width`` (standard deviation 0.62 ``bin_width``)."""
    factors = {"slab": 1.0, "gaussian": 0.5, "lucy": 2.0}
    if kind not in factors:
        raise ValueError(f"kernel={kind!r}; allowed values are "
                         + ", ".join(repr(k) for k in KERNEL_KINDS))
    return factors[kind] * bin_width


def make_kernel(kind: str, z_min: float, z_max: float, width: float | None = None, *,
                bin_width: float = 1.0) -> Kernel:
    """A depth kernel of ``kind`` (``"slab"``, ``"gaussian"``, ``"lucy"``) covering
    ``z_min`` to ``z_max``: slices of ``width`` aligned on 0, or Gaussian / Lucy stations every
    half standard deviation / quarter cutoff. ``width=None``: :func:`default_width`."""
    chosen = default_width(kind, bin_width) if width is None else width
    require_in_range("width", chosen, low=0.0, low_inclusive=False)
    if kind == "slab":
        return SlabKernel.uniform(z_min, z_max, chosen)
    if kind == "gaussian":
        return GaussianKernel.uniform(z_min, z_max, chosen)
    return LucyKernel.uniform(z_min, z_max, chosen)


# ------------------------------------------------------------------------- per-snapshot sums


def snapshot_area(snapshot: Snapshot) -> float:
    """Area of the periodic cross-section: ``Lx Ly`` in 3D, ``Lx`` in 2D."""
    lx, ly = snapshot.box
    require_in_range("box[0] (lx)", lx, low=0.0, low_inclusive=False)
    if snapshot.dimension == 3:
        require_in_range("box[1] (ly)", ly, low=0.0, low_inclusive=False)
        return float(lx * ly)
    return float(lx)


def _validate_snapshot(snapshot: Snapshot) -> None:
    if snapshot.dimension not in (2, 3):
        raise ValueError(f"snapshot.dimension={snapshot.dimension!r}; allowed values are 2 and 3")
    n = snapshot.particle_count
    for name in ("positions", "velocities", "angular_velocities"):
        shape = np.shape(getattr(snapshot, name))
        if shape != (n, 3):
            raise ValueError(f"snapshot.{name} has shape {shape}; expected ({n}, 3)")
    for name in ("diameters", "masses", "fixed"):
        shape = np.shape(getattr(snapshot, name))
        if shape != (n,):
            raise ValueError(f"snapshot.{name} has shape {shape}; expected ({n},)")
    if n and not np.all(np.asarray(snapshot.diameters) > 0):
        raise ValueError("snapshot.diameters must all be > 0")
    if n and not np.all(np.asarray(snapshot.masses) > 0):
        raise ValueError("snapshot.masses must all be > 0")
    m = snapshot.contact_count
    if np.shape(snapshot.contact_j) != (m,):
        raise ValueError(f"snapshot.contact_j has shape {np.shape(snapshot.contact_j)}; "
                         f"expected ({m},)")
    for name in ("contact_force", "contact_branch"):
        shape = np.shape(getattr(snapshot, name))
        if shape != (m, 3):
            raise ValueError(f"snapshot.{name} has shape {shape}; expected ({m}, 3)")
    if m:
        for name in ("contact_i", "contact_j"):
            index = np.asarray(getattr(snapshot, name))
            if index.min() < 0 or index.max() >= n:
                raise ValueError(f"snapshot.{name} has indices outside [0, {n - 1}]")
    require_in_range("snapshot.tilt_deg", snapshot.tilt_deg, low=-90.0, high=90.0)
    require_in_range("snapshot.gravity", snapshot.gravity, low=0.0)


MOMENT_NAMES = (
    "mass", "count", "volume", "number_volume", "momentum", "second", "spin", "contact",
    "mass_above",
)


def snapshot_moments(
    snapshot: Snapshot,
    kernel: Kernel,
    *,
    include_fixed_in_phi: bool = False,
    include_fixed_fixed_contacts: bool = False,
) -> dict[str, np.ndarray]:
    """Coarse-grained extensive sums of one snapshot, per unit area, at the kernel's stations.

    Returns ``mass, count, volume, number_volume, mass_above`` ``(K,)``; ``momentum, spin``
    ``(K, 3)``; ``second`` (``sum m v_a v_b``) and ``contact`` (``sum f_a b_b``) ``(K, 3, 3)``.
    These are linear in the particles, so time averages of them are unbiased; the fields
    (velocity, stress, ...) follow from :func:`fields_from_moments`.
    """
    _validate_snapshot(snapshot)
    area = snapshot_area(snapshot)
    k = kernel.size
    positions = np.asarray(snapshot.positions, dtype=float)
    velocities = np.asarray(snapshot.velocities, dtype=float)
    fixed = np.asarray(snapshot.fixed, dtype=bool)
    masses = np.asarray(snapshot.masses, dtype=float)
    mobile = ~fixed
    z = positions[mobile, 2]
    m = masses[mobile]
    v = velocities[mobile]
    columns = np.column_stack(
        [
            m,
            np.ones_like(m),
            m[:, None] * v,
            (m[:, None, None] * v[:, :, None] * v[:, None, :]).reshape(-1, 9),
            np.asarray(snapshot.angular_velocities, dtype=float)[mobile],
        ]
    ) if m.size else np.zeros((0, 17))
    points = kernel.deposit_points(z, columns) / area if m.size else np.zeros((k, 17))

    in_phi = np.ones_like(fixed) if include_fixed_in_phi else mobile
    radius = 0.5 * np.asarray(snapshot.diameters, dtype=float)[in_phi]
    if radius.size:
        unit_volume = particle_volume(radius, snapshot.dimension)
        volumes = kernel.deposit_volumes(
            positions[in_phi, 2], radius, snapshot.dimension,
            np.column_stack([np.ones_like(radius), 1.0 / unit_volume]),
        ) / area
    else:
        volumes = np.zeros((k, 2))

    contact = np.zeros((k, 9))
    if snapshot.contact_count:
        ci = np.asarray(snapshot.contact_i, dtype=np.int64)
        cj = np.asarray(snapshot.contact_j, dtype=np.int64)
        keep = np.ones(ci.size, dtype=bool) if include_fixed_fixed_contacts else ~(
            fixed[ci] & fixed[cj]
        )
        force = np.asarray(snapshot.contact_force, dtype=float)[keep]
        branch = np.asarray(snapshot.contact_branch, dtype=float)[keep]
        if force.shape[0]:
            z_i = positions[ci[keep], 2]
            z_j = z_i - branch[:, 2]
            products = (force[:, :, None] * branch[:, None, :]).reshape(-1, 9)
            contact = kernel.deposit_segments(z_i, z_j, products) / area

    above = kernel.deposit_above(z, m) / area if m.size else np.zeros((k, 1))
    return {
        "mass": points[:, 0],
        "count": points[:, 1],
        "volume": volumes[:, 0],
        "number_volume": volumes[:, 1],
        "momentum": points[:, 2:5],
        "second": points[:, 5:14].reshape(k, 3, 3),
        "spin": points[:, 14:17],
        "contact": contact.reshape(k, 3, 3),
        "mass_above": above[:, 0],
    }


def fields_from_moments(
    moments: Mapping[str, np.ndarray],
    *,
    dimension: int,
    tilt_deg: float,
    gravity: float,
    stations: np.ndarray,
) -> dict[str, np.ndarray]:
    """The fields of :data:`FIELD_NAMES` from (averaged) moments; leading axes broadcast.

    Where a station holds no mobile mass, velocities, spin and temperature are NaN and the
    kinetic stress is 0.
    """
    mass = moments["mass"]
    count = moments["count"]
    momentum = moments["momentum"]
    occupied = mass > 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        velocity = np.where(occupied[..., None], momentum / mass[..., None], np.nan)
        spin = np.where(occupied[..., None], moments["spin"] / count[..., None], np.nan)
        mean_flux = momentum[..., :, None] * np.nan_to_num(velocity)[..., None, :]
    kinetic = np.where(occupied[..., None, None], moments["second"] - mean_flux, 0.0)
    contact = moments["contact"]
    total = kinetic + contact
    axes = (0, 2) if dimension == 2 else (0, 1, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        temperature = np.where(
            occupied, sum(kinetic[..., a, a] for a in axes) / (dimension * count), np.nan
        )
    # Eq 7's vector, one formula for every stage (bagnold.scene.Gravity)
    g_x, _, g_z = Gravity(gravity, tilt_deg).vector
    fields: dict[str, np.ndarray] = {
        "phi": moments["volume"],
        "rho": moments["number_volume"],
        "mass_density": mass,
        "count_density": count,
        "vx": velocity[..., 0],
        "vy": velocity[..., 1],
        "vz": velocity[..., 2],
        "wx": spin[..., 0],
        "wy": spin[..., 1],
        "wz": spin[..., 2],
        "temperature": temperature,
        "shear_rate": np.gradient(velocity[..., 0], stations, axis=-1),
        "szz_weight": -g_z * moments["mass_above"],
        "sxz_weight": -g_x * moments["mass_above"],
    }
    for name in STRESS_COMPONENTS:
        a, b = _AXIS[name[0]], _AXIS[name[1]]
        fields[f"s{name}"] = total[..., a, b]
        fields[f"s{name}_kinetic"] = kinetic[..., a, b]
        fields[f"s{name}_contact"] = contact[..., a, b]
    return {name: fields[name] for name in FIELD_NAMES}


# ------------------------------------------------------------------------------ the profiles


@dataclass(frozen=True, eq=False)
class DepthProfiles:
    """Time-averaged depth profiles with jackknife errors.

    ``table`` is the tidy DataFrame (``z`` and, for slabs, ``z_low, z_high``; each field of
    :data:`FIELD_NAMES` and ``<field>_err``). ``replicates[name]`` holds the leave-one-block-out
    values ``(n_blocks, K)`` from which any derived quantity's error follows
    (:meth:`jackknife`). Errors are NaN when fewer than two blocks exist (e.g. one snapshot).
    """

    table: pd.DataFrame
    values: Mapping[str, np.ndarray]
    errors: Mapping[str, np.ndarray]
    replicates: Mapping[str, np.ndarray]
    kernel: Kernel
    dimension: int
    tilt_deg: float
    gravity: float
    box: tuple[float, float]
    area: float
    n_snapshots: int
    block_length: int
    n_blocks: int
    statistical_inefficiency: float
    errors_adequate: bool
    time_first: float
    time_last: float
    fixed_top: float
    bed_top: float
    mobile_bottom: float
    mobile_top: float
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def z(self) -> np.ndarray:
        return self.table["z"].to_numpy()

    @property
    def size(self) -> int:
        return int(self.table.shape[0])

    def value(self, name: str) -> np.ndarray:
        return self.values[name]

    def error(self, name: str) -> np.ndarray:
        return self.errors[name]

    def jackknife(
        self, estimator: Callable[[Mapping[str, np.ndarray]], Any]
    ) -> tuple[np.ndarray, np.ndarray]:
        """``estimator(fields)`` on the full average and its jackknife error over the blocks.

        ``estimator`` receives a mapping ``name -> (K,)`` array and returns a number or array.
        """
        full = np.asarray(estimator(self.values), dtype=float)
        if self.n_blocks < 2:
            return full, np.full(full.shape, math.nan)
        replicate_values = [
            np.asarray(estimator({n: r[b] for n, r in self.replicates.items()}), dtype=float)
            for b in range(self.n_blocks)
        ]
        return full, jackknife_error(np.stack(replicate_values))

    def balance_region(self) -> np.ndarray:
        """Stations where the momentum balance is exact: no fixed centre above the kernel.

        The reaction of a fixed particle above the plane is not part of the balance; slices
        must start above the highest fixed centre, Gaussian stations lie ``8 w`` above it
        (its weight there, ``Phi(-8) ~ 6e-16``, is below rounding), Lucy stations a cutoff
        ``c`` above it.
        """
        if isinstance(self.kernel, SlabKernel):
            return self.kernel.edges[:-1] >= self.fixed_top
        if isinstance(self.kernel, LucyKernel):
            return self.kernel.stations - self.kernel.width >= self.fixed_top
        return self.kernel.stations - 8.0 * self.kernel.width >= self.fixed_top

    def to_csv(self, path: str | Path) -> Path:
        path = Path(path)
        self.table.to_csv(path, index=False, float_format="%.10g")
        return path


def _stack_moments(per_snapshot: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {name: np.stack([m[name] for m in per_snapshot]) for name in MOMENT_NAMES}


def _inefficiency_of_fields(moments: Mapping[str, np.ndarray]) -> float:
    """Slowest statistical inefficiency among per-station series of mass, x-momentum, and the
    zz and xz momentum fluxes (contact + kinetic); each the median over occupied stations."""
    n_samples = moments["mass"].shape[0]
    if n_samples < 4:
        return 1.0
    occupied = np.mean(moments["mass"] > 0.0, axis=0) >= 0.5
    series = {
        "mass": moments["mass"],
        "momentum_x": moments["momentum"][..., 0],
        "flux_zz": moments["contact"][..., 2, 2] + moments["second"][..., 2, 2],
        "flux_xz": moments["contact"][..., 0, 2] + moments["second"][..., 0, 2],
    }
    worst = 1.0
    for values in series.values():
        per_station = [
            statistical_inefficiency(values[:, k])
            for k in np.nonzero(occupied)[0]
            if np.ptp(values[:, k]) > 0.0
        ]
        if per_station:
            worst = max(worst, float(np.median(per_station)))
    return worst


def _check_consistent(snapshots: Sequence[Snapshot]) -> None:
    first = snapshots[0]
    for snap in snapshots[1:]:
        for name in ("dimension", "box", "tilt_deg", "gravity"):
            if getattr(snap, name) != getattr(first, name):
                raise ValueError(
                    f"snapshots disagree on {name}: {getattr(first, name)!r} at step "
                    f"{first.step} but {getattr(snap, name)!r} at step {snap.step}; profiles "
                    "average snapshots of one scene only"
                )


def height_range(snapshots: Iterable[Snapshot]) -> tuple[float, float]:
    """Lowest particle bottom and highest particle top over the snapshots."""
    low, high = math.inf, -math.inf
    for snap in snapshots:
        if snap.particle_count:
            z = np.asarray(snap.positions)[:, 2]
            r = 0.5 * np.asarray(snap.diameters)
            low = min(low, float(np.min(z - r)))
            high = max(high, float(np.max(z + r)))
    if not math.isfinite(low):
        raise ValueError("snapshots hold no particles; cannot choose a height range")
    return low, high


def compute_profiles(
    snapshots: Sequence[Snapshot],
    *,
    kernel: Kernel | None = None,
    bin_width: float = 1.0,
    bin_origin: float = 0.0,
    block_length: int | None = None,
    block_factor: float = DEFAULT_BLOCK_FACTOR,
    min_blocks: int = DEFAULT_MIN_BLOCKS,
    include_fixed_in_phi: bool = False,
    include_fixed_fixed_contacts: bool = False,
) -> DepthProfiles:
    """Time-averaged depth profiles of ``snapshots`` (one scene, in time order).

    ``kernel=None`` uses slices of ``bin_width`` (in d) aligned on ``bin_origin`` and covering
    every particle. Errors: snapshots are grouped into contiguous blocks of ``block_length``
    (default ``block_factor`` times the slowest statistical inefficiency of the per-station
    series, keeping at least ``min_blocks`` blocks), and every field's error is the jackknife
    over blocks. The earliest snapshots that do not fill a block are left out.
    """
    snapshots = list(snapshots)
    if not snapshots:
        raise ValueError("snapshots is empty; at least one snapshot is required")
    _check_consistent(snapshots)
    first = snapshots[0]
    _validate_snapshot(first)
    if kernel is None:
        z_min, z_max = height_range(snapshots)
        kernel = SlabKernel.uniform(z_min, z_max, bin_width, bin_origin)
    options = {
        "include_fixed_in_phi": include_fixed_in_phi,
        "include_fixed_fixed_contacts": include_fixed_fixed_contacts,
        **kernel.describe(),
    }
    per_snapshot = [
        snapshot_moments(
            s, kernel, include_fixed_in_phi=include_fixed_in_phi,
            include_fixed_fixed_contacts=include_fixed_fixed_contacts,
        )
        for s in snapshots
    ]
    moments = _stack_moments(per_snapshot)
    n_samples = len(snapshots)
    g = _inefficiency_of_fields(moments)
    adequate = True
    if block_length is None:
        if n_samples >= 2:
            block_length, adequate = choose_block_length(
                n_samples, g, block_factor=block_factor, min_blocks=min_blocks
            )
        else:
            block_length, adequate = 1, False
    else:
        require_in_range("block_length", block_length, low=1, high=n_samples)
        block_length = int(block_length)
    n_blocks = n_samples // block_length
    kept = n_blocks * block_length
    start = n_samples - kept
    blocks = {name: block_means(values, block_length) for name, values in moments.items()}
    full = {name: values.mean(axis=0) for name, values in blocks.items()}
    field_kwargs = {
        "dimension": first.dimension,
        "tilt_deg": first.tilt_deg,
        "gravity": first.gravity,
        "stations": kernel.stations,
    }
    values = fields_from_moments(full, **field_kwargs)
    if n_blocks >= 2:
        loo = {name: leave_one_out_means(b) for name, b in blocks.items()}
        replicates = fields_from_moments(loo, **field_kwargs)
        errors = {name: jackknife_error(r) for name, r in replicates.items()}
    else:
        adequate = False
        replicates = {name: np.zeros((0, kernel.size)) for name in FIELD_NAMES}
        errors = {name: np.full(kernel.size, math.nan) for name in FIELD_NAMES}

    table: dict[str, np.ndarray] = {"z": kernel.stations}
    if isinstance(kernel, SlabKernel):
        table["z_low"] = kernel.edges[:-1]
        table["z_high"] = kernel.edges[1:]
    for name in FIELD_NAMES:
        table[name] = values[name]
        table[f"{name}_err"] = errors[name]

    for mapping in (values, errors, replicates):
        for array in mapping.values():
            array.flags.writeable = False
    used = snapshots[start:]
    fixed_top, bed_top = -math.inf, -math.inf
    mobile_bottom, mobile_top = math.inf, -math.inf
    for snap in used:
        fixed = np.asarray(snap.fixed, dtype=bool)
        z = np.asarray(snap.positions)[:, 2]
        r = 0.5 * np.asarray(snap.diameters)
        if np.any(fixed):
            fixed_top = max(fixed_top, float(np.max(z[fixed])))
            bed_top = max(bed_top, float(np.max(z[fixed] + r[fixed])))
        if np.any(~fixed):
            mobile_bottom = min(mobile_bottom, float(np.min(z[~fixed] - r[~fixed])))
            mobile_top = max(mobile_top, float(np.max(z[~fixed] + r[~fixed])))
    return DepthProfiles(
        table=pd.DataFrame(table),
        values=MappingProxyType(values),
        errors=MappingProxyType(errors),
        replicates=MappingProxyType(replicates),
        kernel=kernel,
        dimension=first.dimension,
        tilt_deg=first.tilt_deg,
        gravity=first.gravity,
        box=first.box,
        area=snapshot_area(first),
        n_snapshots=kept,
        block_length=block_length,
        n_blocks=n_blocks,
        statistical_inefficiency=g,
        errors_adequate=adequate,
        time_first=float(used[0].time),
        time_last=float(used[-1].time),
        fixed_top=fixed_top,
        bed_top=bed_top,
        mobile_bottom=mobile_bottom,
        mobile_top=mobile_top,
        options=options,
    )
