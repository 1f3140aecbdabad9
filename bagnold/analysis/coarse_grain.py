"""Coarse-grained fields as MercuryCG users expect them: an x-z grid, time-resolved fields, files.

Contract: takes :class:`bagnold.rundir.Snapshot` objects (any engine's) or a run directory and
returns or writes the coarse-grained fields of :mod:`bagnold.analysis.profiles` on two
geometries, averaged over a window of snapshots or resolved in time:

* depth profiles ``f(z)`` -- the kernels of :mod:`~bagnold.analysis.profiles` (slab,
  Gaussian, Lucy), averaged over ``x`` and ``y``;
* an x-z grid ``f(x, z)`` (:class:`XZGrid`, :func:`compute_xz_fields`), averaged over ``y``
  (the periodic width ``Ly``; 2D runs are in the x-z plane already), periodic in ``x``. Its
  kernels are 2D functions of the x-z distance ``r``:

  ``slab``      cells ``dx x dz`` centred on the nodes, ``1 / (dx dz)`` inside;
  ``gaussian``  ``exp(-r^2 / 2 w^2) / (2 pi w^2 (1 - exp(-R^2 / 2 w^2)))`` for ``r < R``,
                ``w`` the standard deviation, cut at ``R = cutoff w``: by default 8 w, the
                untruncated Gaussian to rounding (``exp(-32) ~ 1e-14``), so a grid's
                x-average is the depth profile's Gaussian; ``cutoff=3`` is MercuryCG's
                truncated, renormalised Gaussian (7 times fewer nodes per particle, but
                its jump at the cutoff makes node sums conserve mass only to ~1e-3);
  ``lucy``      MercuryCG's 2D Lucy ``5 / (pi c^2) (1 + 3 r/c)(1 - r/c)^3`` for ``r < c``.

  Each integrates to 1 over the x-z plane; the fields are per unit volume (3D: the kernel
  divided by ``Ly``) or per unit area (2D). Particles enter at their centres (number, mass,
  momentum, the kinetic stress; ``phi`` is ``sum_i V_i psi(r - r_i)``, MercuryCG's volume
  fraction, not the exact sphere-cell overlap of the depth profiles). A contact's ``f_a b_b``
  is distributed along its branch vector, ``int_0^1 psi(r - r_i + s b) ds``, exactly: the
  piece of the segment in each cell for slabs, the error function (Gaussian) or the Lucy
  polynomial's closed-form line integral (MercuryCG's) otherwise. The contact stress is so
  the same as the depth profiles': the x-average of a slab (Gaussian) grid is the slab
  (Gaussian) depth profile.

Time averages (:func:`compute_xz_fields`, like :func:`~bagnold.analysis.profiles.
compute_profiles`) carry jackknife errors over time blocks; time-resolved fields
(:func:`time_resolved_fields`) average ``average`` consecutive snapshots every ``stride``
snapshots and carry none (a frame is one short average). :func:`select_window` picks the
averaging window by time (``time_first``, ``time_last``) or as the last ``n`` snapshots.

:func:`write_fields` writes, beside the run (reduced units d = m = g = 1; stresses
compressive positive, Eq 10)::

    fields_z.csv, fields_z.parquet      the window's depth profiles (z, fields, <field>_err)
    fields_xz.csv, fields_xz.parquet    the window's x-z grid (x, z, fields, <field>_err)
    fields_time.csv, fields_time.parquet  frames: frame, time, time_first, time_last,
                                        n_snapshots, (x,) z, fields
    fields.json                         units, kernel and width, window, grid, stride and
                                        every column's unit; also the Parquet files' metadata
                                        (key ``bagnold``)

It reads snapshots only; it does not import any engine.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
import pandas as pd
from scipy import sparse

from bagnold import rundir
from bagnold.analysis.profiles import (
    _CHUNK_ELEMENTS,
    FIELD_NAMES,
    LUCY_POLYNOMIAL,
    MAX_SLICES,
    MOMENT_NAMES,
    DepthProfiles,
    Kernel,
    LucyKernel,
    SlabKernel,
    _check_consistent,
    _normal_cdf_difference,
    _validate_snapshot,
    compute_profiles,
    default_width,
    fields_from_moments,
    height_range,
    lucy,
    make_kernel,
    particle_volume,
    snapshot_moments,
)
from bagnold.analysis.profiles import json_safe as _json_safe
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

GRID_KINDS = ("slab", "gaussian", "lucy")
# The x-z grid has no weight-above fields (the momentum balance is a depth-profile check).
GRID_FIELD_NAMES: tuple[str, ...] = tuple(
    n for n in FIELD_NAMES if n not in ("szz_weight", "sxz_weight"))
FIELDS_Z = "fields_z"
FIELDS_XZ = "fields_xz"
FIELDS_TIME = "fields_time"
FIELDS_META = "fields.json"
FIELD_FILES = (*(f"{stem}.{ext}" for stem in (FIELDS_Z, FIELDS_XZ, FIELDS_TIME)
                 for ext in ("csv", "parquet")), FIELDS_META)
FIELDS_FORMAT = 1
PARQUET_METADATA_KEY = b"bagnold"
# Gaussian cut-off on the grid, in standard deviations: exp(-8^2 / 2) ~ 1.3e-14, below
# rounding (MercuryCG cuts at 3).
DEFAULT_GAUSSIAN_CUTOFF = 8.0
# Below this length / width a branch segment is integrated by 3-point Gauss-Legendre (exact
# to O((h/c)^3) ~ 1e-9 across the Lucy's C2 breakpoint) instead of the closed form.
_SHORT_SEGMENT = 1e-3
# Per-snapshot moments kept for the error analysis: 31 numbers per node and snapshot.
_MOMENT_COLUMNS = 31
MAX_STORED_MOMENTS = 50_000_000  # 400 MB
# Nodes whose time series set the statistical inefficiency (a spread-out sample).
_INEFFICIENCY_NODES = 256


# ------------------------------------------------------------------------------ the grid


@dataclass(frozen=True, eq=False)
class XZGrid:
    """Nodes ``(x_i, z_k)``: ``x_i = (i + 1/2) dx`` with ``dx = lx / nx`` (periodic in x),
    ``z_k = z[k]`` equally spaced by ``dz``; the 2D kernel ``kernel`` of ``width`` (Gaussian
    standard deviation or Lucy cutoff; slab cells are ``dx x dz`` and need none). ``cutoff``
    is where the Gaussian is cut, in standard deviations."""

    lx: float
    nx: int
    z: np.ndarray
    kernel: str = "lucy"
    width: float | None = None
    cutoff: float = DEFAULT_GAUSSIAN_CUTOFF
    kinds: ClassVar[tuple[str, ...]] = GRID_KINDS

    def __post_init__(self) -> None:
        require_in_range("lx", self.lx, low=0.0, low_inclusive=False)
        require_in_range("nx", self.nx, low=1)
        z = np.array(self.z, dtype=float)
        if z.ndim != 1 or z.size < 2:
            raise ValueError(f"z must be a 1D array of at least 2 heights, got {z.shape}")
        steps = np.diff(z)
        if not np.all(np.isfinite(z)) or not np.all(steps > 0):
            raise ValueError("z must be finite and strictly increasing")
        if np.ptp(steps) > 1e-9 * steps.mean():
            raise ValueError("z must be equally spaced (the grid's nodes are dz apart)")
        if self.kernel not in GRID_KINDS:
            raise ValueError(f"kernel={self.kernel!r}; allowed values are "
                             + ", ".join(repr(k) for k in GRID_KINDS))
        if self.kernel != "slab":
            if self.width is None:
                raise ValueError(f"width is required for the {self.kernel} kernel")
            require_in_range("width", self.width, low=0.0, low_inclusive=False)
            object.__setattr__(self, "width", float(self.width))
        require_in_range("cutoff", self.cutoff, low=0.0, low_inclusive=False)
        object.__setattr__(self, "cutoff", float(self.cutoff))
        if int(self.nx) * z.size > MAX_SLICES:
            raise ValueError(f"{self.nx} x {z.size} grid nodes; at most {MAX_SLICES} fit in "
                             "memory (choose a coarser dx or dz)")
        z.flags.writeable = False
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "nx", int(self.nx))
        object.__setattr__(self, "lx", float(self.lx))

    @classmethod
    def uniform(cls, lx: float, z_min: float, z_max: float, dx: float, *,
                kernel: str = "lucy", width: float | None = None,
                dz: float | None = None, cutoff: float = DEFAULT_GAUSSIAN_CUTOFF) -> XZGrid:
        """``nx = round(lx / dx)`` nodes in x (so ``dx`` is adjusted to tile ``lx``), nodes in
        z every ``dz`` (default ``dx``) on multiples of ``dz`` (slab: cell centres, cell edges
        on multiples of ``dz``), covering ``z_min`` to ``z_max``."""
        require_in_range("lx", lx, low=0.0, low_inclusive=False)
        require_in_range("dx", dx, low=0.0, low_inclusive=False)
        dz = dx if dz is None else dz
        require_in_range("dz", dz, low=0.0, low_inclusive=False)
        require_in_range("z_max", z_max, low=float(z_min), low_inclusive=False)
        nx = max(1, round(lx / dx))
        if kernel == "slab":
            first = math.floor(z_min / dz)
            count = max(2, math.ceil(z_max / dz) - first)
            start = (first + 0.5) * dz
        else:
            first = math.floor(z_min / dz)
            count = max(2, math.ceil(z_max / dz) - first + 1)
            start = first * dz
        if nx * count > MAX_SLICES:
            raise ValueError(f"dx = {dx!r}, dz = {dz!r}: {nx} x {count} grid nodes; at most "
                             f"{MAX_SLICES} fit in memory (choose a coarser dx or dz)")
        return cls(lx, nx, start + dz * np.arange(count), kernel, width, cutoff)

    @property
    def dx(self) -> float:
        return self.lx / self.nx

    @property
    def dz(self) -> float:
        return float(self.z[1] - self.z[0])

    @property
    def nz(self) -> int:
        return int(self.z.size)

    @property
    def shape(self) -> tuple[int, int]:
        return self.nx, self.nz

    @property
    def x(self) -> np.ndarray:
        return (np.arange(self.nx) + 0.5) * self.dx

    @property
    def reach(self) -> float:
        """Distance beyond which the kernel is zero (slab: half a cell's diagonal)."""
        if self.kernel == "lucy":
            return float(self.width)  # type: ignore[arg-type]
        if self.kernel == "gaussian":
            return self.cutoff * float(self.width)  # type: ignore[arg-type]
        return 0.5 * math.hypot(self.dx, self.dz)

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "geometry": "xz", "kind": self.kernel, "width": self.width, "lx": self.lx,
            "nx": self.nx, "dx": self.dx, "nz": self.nz, "dz": self.dz,
            "z_first": float(self.z[0]), "z_last": float(self.z[-1]), "periodic_x": True,
            "normalisation": _GRID_NORMALISATION[self.kernel],
        }
        if self.kernel == "gaussian":
            out["cutoff"] = self.cutoff
            out["cutoff_distance"] = self.reach
        return out

    @property
    def _gaussian_prefactor(self) -> float:
        w = float(self.width)  # type: ignore[arg-type]
        return 1.0 / (2.0 * math.pi * w**2 * -math.expm1(-0.5 * self.cutoff**2))

    def kernel_value(self, r_squared: np.ndarray) -> np.ndarray:
        """The 2D kernel at squared x-z distance (smooth kernels only)."""
        if self.kernel == "gaussian":
            w = float(self.width)  # type: ignore[arg-type]
            return np.where(r_squared < self.reach**2,
                            self._gaussian_prefactor * np.exp(-0.5 * r_squared / w**2), 0.0)
        if self.kernel == "lucy":
            return lucy(np.sqrt(r_squared), float(self.width), 2)  # type: ignore[arg-type]
        raise ValueError("kernel_value: the slab kernel is a cell, not a function of r")

    # ---- deposits: (nodes x sources) weights, built chunk by chunk

    def point_weights(self, x: np.ndarray, z: np.ndarray) -> sparse.csr_matrix:
        """``W[node, i] = psi(r_node - r_i)`` (periodic in x) as a sparse ``(G, N)`` matrix,
        ``G = nx nz`` in row-major ``(i_x, k_z)`` order."""
        x, z = np.asarray(x, dtype=float), np.asarray(z, dtype=float)
        return _csr(list(self._point_triplets(x, z)), (self.nx * self.nz, x.size))

    def segment_weights(self, x_start: np.ndarray, z_start: np.ndarray, x_end: np.ndarray,
                        z_end: np.ndarray) -> sparse.csr_matrix:
        """``W[node, c] = int_0^1 psi(r_node - (r_start + s (r_end - r_start))) ds``: each
        segment's kernel average along it, exact (see the module docstring), ``(G, M)``."""
        ends = [np.asarray(a, dtype=float) for a in (x_start, z_start, x_end, z_end)]
        return _csr(list(self._segment_triplets(*ends)), (self.nx * self.nz, ends[0].size))

    def deposit_points(self, x: np.ndarray, z: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``sum_i values_i psi(r_node - r_i)`` -> ``(G, C)``."""
        x, z = np.asarray(x, dtype=float), np.asarray(z, dtype=float)
        return self._deposit(self._point_triplets(x, z), _as_columns(values, x.size))

    def deposit_segments(self, x_start: np.ndarray, z_start: np.ndarray, x_end: np.ndarray,
                         z_end: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``sum_c values_c (psi averaged along segment c)`` -> ``(G, C)``."""
        ends = [np.asarray(a, dtype=float) for a in (x_start, z_start, x_end, z_end)]
        return self._deposit(self._segment_triplets(*ends),
                             _as_columns(values, ends[0].size))

    def _deposit(self, triplets: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]],
                 values: np.ndarray) -> np.ndarray:
        result = np.zeros((self.nx * self.nz, values.shape[1]))
        for rows, cols, data in triplets:
            if rows.size:
                used, local = np.unique(cols, return_inverse=True)
                chunk = sparse.csr_matrix((data, (rows, local)),
                                          shape=(result.shape[0], used.size))
                result += chunk @ values[used]
        return result

    def _point_triplets(self, x: np.ndarray, z: np.ndarray
                        ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        if self.kernel == "slab":
            ix = np.floor(x / self.dx).astype(np.int64) % self.nx
            kz = np.floor((z - (self.z[0] - 0.5 * self.dz)) / self.dz).astype(np.int64)
            inside = (kz >= 0) & (kz < self.nz)
            columns = np.nonzero(inside)[0]
            yield (ix[inside] * self.nz + kz[inside], columns,
                   np.full(columns.size, 1.0 / (self.dx * self.dz)))
            return
        reach = self.reach
        sx = int(math.floor(2.0 * reach / self.dx)) + 2
        sz = int(math.floor(2.0 * reach / self.dz)) + 2
        step = max(1, _CHUNK_ELEMENTS // (sx * sz))
        for start in range(0, x.size, step):
            xs, zs = x[start:start + step], z[start:start + step]
            ix = np.ceil((xs - reach) / self.dx - 0.5).astype(np.int64)[:, None] + np.arange(sx)
            kz = (np.ceil((zs - reach - self.z[0]) / self.dz).astype(np.int64)[:, None]
                  + np.arange(sz))
            offset_x = (ix + 0.5) * self.dx - xs[:, None]
            offset_z = self.z[0] + kz * self.dz - zs[:, None]
            r_squared = offset_x[:, :, None] ** 2 + offset_z[:, None, :] ** 2
            keep = (r_squared < reach**2) & ((kz >= 0) & (kz < self.nz))[:, None, :]
            source, i, k = np.nonzero(keep)
            yield ((ix[source, i] % self.nx) * self.nz + kz[source, k], start + source,
                   self.kernel_value(r_squared[keep]))

    def _segment_triplets(self, x0: np.ndarray, z0: np.ndarray, x1: np.ndarray,
                          z1: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        if x0.size == 0:
            return
        if self.kernel == "slab":
            yield from self._slab_segment_triplets(x0, z0, x1, z1)
            return
        length = np.hypot(x1 - x0, z1 - z0)
        short = length < _SHORT_SEGMENT * float(self.width)  # type: ignore[arg-type]
        if np.any(short):
            # 3-point Gauss-Legendre along the short segments, as points.
            nodes = np.array([0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6)])
            weights = np.array([5.0, 8.0, 5.0]) / 18.0
            which = np.nonzero(short)[0]
            px = x0[which, None] + nodes * (x1 - x0)[which, None]
            pz = z0[which, None] + nodes * (z1 - z0)[which, None]
            for rows, cols, data in self._point_triplets(px.ravel(), pz.ravel()):
                yield rows, which[cols // 3], data * weights[cols % 3]
        long = np.nonzero(~short)[0]
        if long.size == 0:
            return
        reach = self.reach
        sx = int(math.floor((2.0 * reach + float(np.max(np.abs(x1 - x0)[long]))) / self.dx)) + 2
        sz = int(math.floor((2.0 * reach + float(np.max(np.abs(z1 - z0)[long]))) / self.dz)) + 2
        step = max(1, _CHUNK_ELEMENTS // (sx * sz))
        for start in range(0, long.size, step):
            chosen = long[start:start + step]
            yield self._line_integrals(chosen, x0[chosen], z0[chosen], x1[chosen], z1[chosen],
                                       length[chosen], sx, sz)

    def _line_integrals(self, index: np.ndarray, x0: np.ndarray, z0: np.ndarray,
                        x1: np.ndarray, z1: np.ndarray, length: np.ndarray, sx: int, sz: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernel integrated along each segment at each node of a stencil around it; only
        the pairs the kernel reaches are evaluated."""
        reach = self.reach
        ix = (np.ceil((np.minimum(x0, x1) - reach) / self.dx - 0.5).astype(np.int64)[:, None]
              + np.arange(sx))
        kz = (np.ceil((np.minimum(z0, z1) - reach - self.z[0]) / self.dz).astype(np.int64)
              [:, None] + np.arange(sz))
        ex, ez = (x1 - x0) / length, (z1 - z0) / length
        dx_ = ((ix + 0.5) * self.dx - x0[:, None])[:, :, None]     # node - start, (M, sx, 1)
        dz_ = (self.z[0] + kz * self.dz - z0[:, None])[:, None, :]  # (M, 1, sz)
        along = dx_ * ex[:, None, None] + dz_ * ez[:, None, None]
        perp = np.abs(dx_ * ez[:, None, None] - dz_ * ex[:, None, None])
        # along the line from the foot of the perpendicular, the segment spans
        # u in [-along, L - along]; the kernel reaches |u| < reach
        span = length[:, None, None]
        keep = ((perp < reach) & (along > -reach) & (along < span + reach)
                & ((kz >= 0) & (kz < self.nz))[:, None, :])
        source, i, k = np.nonzero(keep)
        perp, along = perp[keep], along[keep]
        total = length[source]
        u_low, u_high = -along, total - along
        if self.kernel == "gaussian":
            # the truncated Gaussian along the chord |u| < sqrt(R^2 - p^2) of its disk
            w = float(self.width)  # type: ignore[arg-type]
            chord = np.sqrt(np.maximum(reach**2 - perp**2, 0.0))
            low, high = np.clip(u_low, -chord, chord), np.clip(u_high, -chord, chord)
            weight = (self._gaussian_prefactor * w * math.sqrt(2.0 * math.pi)
                      * np.exp(-0.5 * (perp / w) ** 2)
                      * _normal_cdf_difference(high / w, np.minimum(low, high) / w))
        else:
            weight = _lucy_line_integral(perp, u_low, u_high,
                                         float(self.width))  # type: ignore[arg-type]
        node = (ix[source, i] % self.nx) * self.nz + kz[source, k]
        return node, index[source], weight / total

    def _slab_segment_triplets(self, x0: np.ndarray, z0: np.ndarray, x1: np.ndarray,
                               z1: np.ndarray
                               ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Cut each segment where it crosses a cell edge; each piece lies in one cell and
        counts by its fraction of the segment (its midpoint names the cell)."""
        z_edge = self.z[0] - 0.5 * self.dz
        cuts = [np.zeros((x0.size, 1)), np.ones((x0.size, 1))]
        for start, end, origin, spacing in ((x0, x1, 0.0, self.dx), (z0, z1, z_edge, self.dz)):
            low = np.minimum(start, end)
            count = int(math.floor(float(np.max(np.abs(end - start))) / spacing)) + 1
            edge = origin + spacing * (np.floor((low - origin) / spacing)[:, None] + 1.0
                                       + np.arange(count))
            with np.errstate(invalid="ignore", divide="ignore"):
                s = (edge - start[:, None]) / (end - start)[:, None]
            cuts.append(np.where((s > 0.0) & (s < 1.0), s, 1.0))
        s = np.sort(np.concatenate(cuts, axis=1), axis=1)
        fraction = np.diff(s, axis=1)
        middle = 0.5 * (s[:, 1:] + s[:, :-1])
        px = x0[:, None] + middle * (x1 - x0)[:, None]
        pz = z0[:, None] + middle * (z1 - z0)[:, None]
        per = fraction.shape[1]
        for rows, cols, data in self._point_triplets(px.ravel(), pz.ravel()):
            yield rows, cols // per, data * fraction.ravel()[cols]


_GRID_NORMALISATION = MappingProxyType({
    "slab": "1 / (dx dz) inside the cell centred on the node",
    "gaussian": ("exp(-r^2 / 2 w^2) / (2 pi w^2 (1 - exp(-R^2 / 2 w^2))) for r < R = cutoff w,"
                 " r the x-z distance, w = width"),
    "lucy": "5 / (pi c^2) (1 + 3 r/c) (1 - r/c)^3 for r < c, r the x-z distance, c = width",
})


def _csr(triplets: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
         shape: tuple[int, int]) -> sparse.csr_matrix:
    if not triplets:
        return sparse.csr_matrix(shape)
    rows, cols, data = (np.concatenate(parts) for parts in zip(*triplets))
    return sparse.csr_matrix((data, (rows, cols)), shape=shape)


def _as_columns(values: np.ndarray, n: int) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[0] != n:
        raise ValueError(f"values has {values.shape[0]} rows, expected {n}")
    return values


def _lucy_line_integral(perp: np.ndarray, u_low: np.ndarray, u_high: np.ndarray,
                        cutoff: float) -> np.ndarray:
    """``int_{u_low}^{u_high} w_2(sqrt(p^2 + u^2)) du`` for the 2D Lucy of cutoff c, exact:
    ``P(t) = 1 - 6 t^2 + 8 t^3 - 3 t^4`` integrated along the line at distance p, over the
    chord ``|u| < sqrt(c^2 - p^2)``; the cubic term gives the ``asinh``."""
    p = perp / cutoff
    inside = p < 1.0
    chord = np.sqrt(np.maximum(1.0 - p**2, 0.0))
    low = np.clip(u_low / cutoff, -chord, chord)
    high = np.clip(u_high / cutoff, -chord, chord)
    p2 = p**2

    def primitive(u: np.ndarray) -> np.ndarray:
        u2 = u * u
        rho = np.sqrt(p2 + u2)
        with np.errstate(divide="ignore", invalid="ignore"):
            log_term = np.where(p > 0.0, p2 * p2 * np.arcsinh(u / np.where(p > 0.0, p, 1.0)),
                                0.0)
        a0, _, a2, a3, a4 = LUCY_POLYNOMIAL
        return (a0 * u
                + a2 * (p2 * u + u2 * u / 3.0)
                + a3 * (u * rho * (2.0 * u2 + 5.0 * p2) + 3.0 * log_term) / 8.0
                + a4 * (p2 * p2 * u + 2.0 * p2 * u2 * u / 3.0 + u2 * u2 * u / 5.0))

    value = (primitive(high) - primitive(low)) * (5.0 / (math.pi * cutoff))
    return np.where(inside & (high > low), value, 0.0)


# ---------------------------------------------------------------------- per-snapshot moments


def _y_length(snapshot: Snapshot) -> float:
    """What the x-z kernel is divided by: ``Ly`` in 3D, 1 in 2D (fields per area)."""
    if snapshot.dimension == 3:
        ly = snapshot.box[1]
        require_in_range("box[1] (ly)", ly, low=0.0, low_inclusive=False)
        return float(ly)
    return 1.0


def xz_moments(snapshot: Snapshot, grid: XZGrid, *, include_fixed_in_phi: bool = False,
               include_fixed_fixed_contacts: bool = False) -> dict[str, np.ndarray]:
    """The extensive sums of :func:`~bagnold.analysis.profiles.snapshot_moments` on the grid,
    per unit volume (3D) or area (2D): ``mass, count, volume, number_volume`` ``(nx, nz)``;
    ``momentum, spin`` ``(nx, nz, 3)``; ``second, contact`` ``(nx, nz, 3, 3)``.
    ``mass_above`` is zero (no weight fields on the grid)."""
    _validate_snapshot(snapshot)
    if abs(snapshot.box[0] - grid.lx) > 1e-9 * grid.lx:
        raise ValueError(f"the grid's lx = {grid.lx!r} is not the snapshot's box lx = "
                         f"{snapshot.box[0]!r}")
    ly = _y_length(snapshot)
    nx, nz = grid.shape
    positions = np.asarray(snapshot.positions, dtype=float)
    velocities = np.asarray(snapshot.velocities, dtype=float)
    fixed = np.asarray(snapshot.fixed, dtype=bool)
    masses = np.asarray(snapshot.masses, dtype=float)
    mobile = ~fixed
    m = masses[mobile]
    v = velocities[mobile]
    columns = np.column_stack([
        m, np.ones_like(m), m[:, None] * v,
        (m[:, None, None] * v[:, :, None] * v[:, None, :]).reshape(-1, 9),
        np.asarray(snapshot.angular_velocities, dtype=float)[mobile],
    ]) if m.size else np.zeros((0, 17))
    points = grid.deposit_points(positions[mobile, 0], positions[mobile, 2], columns) / ly

    in_phi = np.ones_like(fixed) if include_fixed_in_phi else mobile
    radius = 0.5 * np.asarray(snapshot.diameters, dtype=float)[in_phi]
    volumes = grid.deposit_points(positions[in_phi, 0], positions[in_phi, 2], np.column_stack(
        [particle_volume(radius, snapshot.dimension), np.ones_like(radius)])) / ly

    contact = np.zeros((nx * nz, 9))
    if snapshot.contact_count:
        ci = np.asarray(snapshot.contact_i, dtype=np.int64)
        cj = np.asarray(snapshot.contact_j, dtype=np.int64)
        keep = np.ones(ci.size, dtype=bool) if include_fixed_fixed_contacts else ~(
            fixed[ci] & fixed[cj])
        force = np.asarray(snapshot.contact_force, dtype=float)[keep]
        branch = np.asarray(snapshot.contact_branch, dtype=float)[keep]
        if force.shape[0]:
            start = positions[ci[keep]]
            contact = grid.deposit_segments(
                start[:, 0], start[:, 2], start[:, 0] - branch[:, 0], start[:, 2] - branch[:, 2],
                (force[:, :, None] * branch[:, None, :]).reshape(-1, 9)) / ly
    return {
        "mass": points[:, 0].reshape(nx, nz),
        "count": points[:, 1].reshape(nx, nz),
        "volume": volumes[:, 0].reshape(nx, nz),
        "number_volume": volumes[:, 1].reshape(nx, nz),
        "momentum": points[:, 2:5].reshape(nx, nz, 3),
        "second": points[:, 5:14].reshape(nx, nz, 3, 3),
        "spin": points[:, 14:17].reshape(nx, nz, 3),
        "contact": contact.reshape(nx, nz, 3, 3),
        "mass_above": np.zeros((nx, nz)),
    }


# ------------------------------------------------------------------------- the time window


def select_window(snapshots: Sequence[Snapshot], *, time_first: float | None = None,
                  time_last: float | None = None, last: int | None = None) -> list[Snapshot]:
    """The snapshots with ``time_first <= time <= time_last`` (either bound optional), or
    the last ``last`` of them; ValueError when none is left."""
    snapshots = list(snapshots)
    if last is not None and (time_first is not None or time_last is not None):
        raise ValueError("give the window as times (time_first, time_last) or as the last "
                         "n snapshots (last), not both")
    if last is not None:
        require_in_range("last", last, low=1)
        chosen = snapshots[-int(last):]
    else:
        if time_first is not None and time_last is not None and time_last < time_first:
            raise ValueError(f"time_last = {time_last!r} is before time_first = "
                             f"{time_first!r}")
        chosen = [s for s in snapshots
                  if (time_first is None or s.time >= time_first - 1e-12 * abs(time_first))
                  and (time_last is None or s.time <= time_last + 1e-12 * abs(time_last))]
    if not chosen:
        times = f"{snapshots[0].time:.6g} to {snapshots[-1].time:.6g}" if snapshots else "none"
        raise ValueError(f"no snapshot in the window time_first = {time_first!r}, time_last = "
                         f"{time_last!r} (the snapshots' times: {times})")
    return chosen


# ----------------------------------------------------------------------- time-averaged grid


@dataclass(frozen=True, eq=False)
class XZFields:
    """Time-averaged fields on an x-z grid with jackknife errors over time blocks.

    ``values[name]`` and ``errors[name]`` are ``(nx, nz)`` arrays for every name of
    :data:`GRID_FIELD_NAMES`; ``table`` is the tidy DataFrame (one row per node, x-major:
    ``x, z``, for slabs ``x_low, x_high, z_low, z_high``, each field and ``<field>_err``).
    """

    table: pd.DataFrame
    values: Mapping[str, np.ndarray]
    errors: Mapping[str, np.ndarray]
    grid: XZGrid
    dimension: int
    tilt_deg: float
    gravity: float
    box: tuple[float, float]
    n_snapshots: int
    block_length: int
    n_blocks: int
    statistical_inefficiency: float
    errors_adequate: bool
    time_first: float
    time_last: float
    options: Mapping[str, Any] = field(default_factory=dict)

    def value(self, name: str) -> np.ndarray:
        return self.values[name]

    def error(self, name: str) -> np.ndarray:
        return self.errors[name]

    def x_average(self, name: str) -> np.ndarray:
        """The field averaged over x: the depth profile of the same kernel (slab, Gaussian)."""
        return self.values[name].mean(axis=0)


def _stack(per_snapshot: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {name: np.stack([m[name] for m in per_snapshot]) for name in MOMENT_NAMES}


def _grid_inefficiency(moments: Mapping[str, np.ndarray]) -> float:
    """The slowest statistical inefficiency of mass, x-momentum and the zz and xz momentum
    fluxes, each the median over (at most 256, evenly spread) occupied nodes."""
    n = moments["mass"].shape[0]
    if n < 4:
        return 1.0
    mass = moments["mass"].reshape(n, -1)
    occupied = np.nonzero(np.mean(mass > 0.0, axis=0) >= 0.5)[0]
    if occupied.size > _INEFFICIENCY_NODES:
        occupied = occupied[np.linspace(0, occupied.size - 1, _INEFFICIENCY_NODES).astype(int)]
    flux = moments["contact"] + moments["second"]
    series = (mass, moments["momentum"][..., 0].reshape(n, -1),
              flux[..., 2, 2].reshape(n, -1), flux[..., 0, 2].reshape(n, -1))
    worst = 1.0
    for values in series:
        per_node = [statistical_inefficiency(values[:, k]) for k in occupied
                    if np.ptp(values[:, k]) > 0.0]
        if per_node:
            worst = max(worst, float(np.median(per_node)))
    return worst


def _check_memory(n_snapshots: int, nodes: int) -> None:
    if n_snapshots * nodes * _MOMENT_COLUMNS > MAX_STORED_MOMENTS:
        raise ValueError(f"{n_snapshots} snapshots x {nodes} grid nodes: the error analysis "
                         f"keeps {n_snapshots * nodes * _MOMENT_COLUMNS * 8 / 1e9:.2g} GB of "
                         "moments, more than 0.4 GB; choose a coarser grid (dx) or a shorter "
                         "window")


def compute_xz_fields(
    snapshots: Sequence[Snapshot],
    grid: XZGrid,
    *,
    block_length: int | None = None,
    block_factor: float = DEFAULT_BLOCK_FACTOR,
    min_blocks: int = DEFAULT_MIN_BLOCKS,
    include_fixed_in_phi: bool = False,
    include_fixed_fixed_contacts: bool = False,
) -> XZFields:
    """Time-averaged fields of ``snapshots`` (one scene, in time order) on ``grid``.

    Errors as in :func:`~bagnold.analysis.profiles.compute_profiles`: contiguous blocks of
    ``block_length`` snapshots (default ``block_factor`` statistical inefficiencies, at least
    ``min_blocks`` blocks), the jackknife over blocks; the earliest snapshots that do not fill
    a block are left out.
    """
    snapshots = list(snapshots)
    if not snapshots:
        raise ValueError("snapshots is empty; at least one snapshot is required")
    _check_consistent(snapshots)
    _check_memory(len(snapshots), grid.nx * grid.nz)
    options = {"include_fixed_in_phi": include_fixed_in_phi,
               "include_fixed_fixed_contacts": include_fixed_fixed_contacts}
    per_snapshot = [xz_moments(s, grid, **options) for s in snapshots]
    return _average_xz(snapshots, grid, per_snapshot, block_length=block_length,
                       block_factor=block_factor, min_blocks=min_blocks, options=options)


def _average_xz(snapshots: Sequence[Snapshot], grid: XZGrid,
                per_snapshot: Sequence[Mapping[str, np.ndarray]], *,
                block_length: int | None, block_factor: float, min_blocks: int,
                options: Mapping[str, bool]) -> XZFields:
    first = snapshots[0]
    moments = _stack(per_snapshot)
    n_samples = len(snapshots)
    g = _grid_inefficiency(moments)
    adequate = True
    if block_length is None:
        if n_samples >= 2:
            block_length, adequate = choose_block_length(
                n_samples, g, block_factor=block_factor, min_blocks=min_blocks)
        else:
            block_length, adequate = 1, False
    else:
        require_in_range("block_length", block_length, low=1, high=n_samples)
        block_length = int(block_length)
    n_blocks = n_samples // block_length
    start = n_samples - n_blocks * block_length
    blocks = {name: block_means(values, block_length) for name, values in moments.items()}
    field_kwargs: dict[str, Any] = {"dimension": first.dimension, "tilt_deg": first.tilt_deg,
                    "gravity": first.gravity, "stations": grid.z}
    values = _grid_fields(fields_from_moments(
        {name: b.mean(axis=0) for name, b in blocks.items()}, **field_kwargs))
    if n_blocks >= 2:
        replicates = _grid_fields(fields_from_moments(
            {name: leave_one_out_means(b) for name, b in blocks.items()}, **field_kwargs))
        errors = {name: jackknife_error(r) for name, r in replicates.items()}
    else:
        adequate = False
        errors = {name: np.full(grid.shape, math.nan) for name in GRID_FIELD_NAMES}
    table = _grid_table(grid)
    for name in GRID_FIELD_NAMES:
        table[name] = values[name].ravel()
        table[f"{name}_err"] = errors[name].ravel()
    for mapping in (values, errors):
        for array in mapping.values():
            array.flags.writeable = False
    used = snapshots[start:]
    return XZFields(
        table=pd.DataFrame(table), values=MappingProxyType(values),
        errors=MappingProxyType(errors), grid=grid, dimension=first.dimension,
        tilt_deg=first.tilt_deg, gravity=first.gravity, box=first.box,
        n_snapshots=len(used), block_length=block_length, n_blocks=n_blocks,
        statistical_inefficiency=g, errors_adequate=adequate,
        time_first=float(used[0].time), time_last=float(used[-1].time),
        options={**options, **grid.describe()},
    )


def _grid_fields(fields: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {name: np.asarray(fields[name]) for name in GRID_FIELD_NAMES}


def _grid_table(grid: XZGrid) -> dict[str, np.ndarray]:
    x, z = np.meshgrid(grid.x, grid.z, indexing="ij")
    table: dict[str, np.ndarray] = {"x": x.ravel(), "z": z.ravel()}
    if grid.kernel == "slab":
        table["x_low"] = table["x"] - 0.5 * grid.dx
        table["x_high"] = table["x"] + 0.5 * grid.dx
        table["z_low"] = table["z"] - 0.5 * grid.dz
        table["z_high"] = table["z"] + 0.5 * grid.dz
    return table


# --------------------------------------------------------------------- time-resolved fields


@dataclass(frozen=True, eq=False)
class TimeResolvedFields:
    """Fields frame by frame: frame ``f`` averages snapshots ``f stride`` to
    ``f stride + average - 1`` of the window. ``values[name]`` is ``(frames, K)`` (depth) or
    ``(frames, nx, nz)`` (grid); ``frames`` the frame table (frame, time = mean time,
    time_first, time_last, step_first, step_last, n_snapshots); ``table`` one row per frame
    and station/node."""

    table: pd.DataFrame
    frames: pd.DataFrame
    values: Mapping[str, np.ndarray]
    geometry: str
    kernel: Kernel | XZGrid
    stride: int
    average: int
    dimension: int
    tilt_deg: float
    gravity: float
    box: tuple[float, float]

    @property
    def times(self) -> np.ndarray:
        return self.frames["time"].to_numpy()


def time_resolved_fields(
    snapshots: Sequence[Snapshot],
    kernel: Kernel | XZGrid,
    *,
    stride: int = 1,
    average: int | None = None,
    include_fixed_in_phi: bool = False,
    include_fixed_fixed_contacts: bool = False,
) -> TimeResolvedFields:
    """Fields of ``snapshots`` at a stride: a frame every ``stride`` snapshots, each the mean
    of ``average`` consecutive snapshots (default ``stride``: contiguous blocks; 1: single
    snapshots). ``kernel`` is a depth kernel (:class:`~bagnold.analysis.profiles.SlabKernel`,
    ``GaussianKernel``, ``LucyKernel``) or an :class:`XZGrid`. Frames that would run past the
    last snapshot are left out."""
    snapshots = list(snapshots)
    if not snapshots:
        raise ValueError("snapshots is empty; at least one snapshot is required")
    _check_consistent(snapshots)
    options = {"include_fixed_in_phi": include_fixed_in_phi,
               "include_fixed_fixed_contacts": include_fixed_fixed_contacts}
    if isinstance(kernel, XZGrid):
        grid = kernel

        def moments_of(index: int) -> Mapping[str, np.ndarray]:
            return xz_moments(snapshots[index], grid, **options)
    else:
        depth = kernel

        def moments_of(index: int) -> Mapping[str, np.ndarray]:
            return snapshot_moments(snapshots[index], depth, **options)
    return _resolve(snapshots, kernel, moments_of, stride=stride, average=average)


def _resolve(snapshots: Sequence[Snapshot], kernel: Kernel | XZGrid,
             moments_of: Callable[[int], Mapping[str, np.ndarray]], *, stride: int,
             average: int | None) -> TimeResolvedFields:
    require_in_range("stride", stride, low=1)
    stride = int(stride)
    average = stride if average is None else average
    require_in_range("average", average, low=1)
    average = int(average)
    starts = list(range(0, len(snapshots) - average + 1, stride))
    if not starts:
        raise ValueError(f"average = {average} snapshots per frame, but the window holds "
                         f"{len(snapshots)}")
    used = sorted({i for s in starts for i in range(s, s + average)})
    first = snapshots[0]
    if isinstance(kernel, XZGrid):
        geometry, names, stations = "xz", GRID_FIELD_NAMES, kernel.z
        _check_memory(len(used), kernel.nx * kernel.nz)
    else:
        geometry, names, stations = "z", FIELD_NAMES, kernel.stations
    per_snapshot = {i: moments_of(i) for i in used}
    frame_moments = _stack([
        {name: np.mean([per_snapshot[i][name] for i in range(s, s + average)], axis=0)
         for name in MOMENT_NAMES} for s in starts])
    fields = fields_from_moments(frame_moments, dimension=first.dimension,
                                 tilt_deg=first.tilt_deg, gravity=first.gravity,
                                 stations=stations)
    values = {name: np.asarray(fields[name]) for name in names}
    frames = pd.DataFrame({
        "frame": np.arange(len(starts)),
        "time": [float(np.mean([snapshots[i].time for i in range(s, s + average)]))
                 for s in starts],
        "time_first": [float(snapshots[s].time) for s in starts],
        "time_last": [float(snapshots[s + average - 1].time) for s in starts],
        "step_first": [int(snapshots[s].step) for s in starts],
        "step_last": [int(snapshots[s + average - 1].step) for s in starts],
        "n_snapshots": average,
    })
    if isinstance(kernel, XZGrid):
        coordinates = pd.DataFrame(_grid_table(kernel))
    else:
        coordinates = pd.DataFrame(_depth_coordinates(kernel))
    per_frame = len(coordinates)
    table = pd.concat([frames.loc[frames.index.repeat(per_frame)].reset_index(drop=True),
                       pd.concat([coordinates] * len(starts), ignore_index=True)], axis=1)
    for name in names:
        table[name] = values[name].reshape(len(starts), -1).ravel()
    for array in values.values():
        array.flags.writeable = False
    return TimeResolvedFields(
        table=table, frames=frames, values=MappingProxyType(values), geometry=geometry,
        kernel=kernel, stride=stride, average=average, dimension=first.dimension,
        tilt_deg=first.tilt_deg, gravity=first.gravity, box=first.box)


def _depth_coordinates(kernel: Kernel) -> dict[str, np.ndarray]:
    table: dict[str, np.ndarray] = {"z": np.asarray(kernel.stations)}
    if isinstance(kernel, SlabKernel):
        table["z_low"] = kernel.edges[:-1]
        table["z_high"] = kernel.edges[1:]
    return table


# ------------------------------------------------------------------------ units, metadata


def units(dimension: int) -> dict[str, str]:
    """The reduced units (d = m = g = 1) of every quantity the field files hold."""
    volume = "d^3" if dimension == 3 else "d^2"
    return {
        "system": "reduced: d = m = g = 1 (particle diameter, particle mass, gravity)",
        "length": "d", "time": "sqrt(d/g)", "velocity": "sqrt(g d)",
        "angular_velocity": "sqrt(g/d)", "shear_rate": "sqrt(g/d)",
        "mass_density": f"m/{volume}", "number_density": f"1/{volume}",
        "packing_fraction": "1",
        "stress": "m g/d^2" if dimension == 3 else "m g/d (2D: force per length)",
        "temperature": "m g d",
    }


def column_units(columns: Sequence[str], dimension: int) -> dict[str, str]:
    """The unit of each column of a field table."""
    u = units(dimension)
    by_name = {
        "x": u["length"], "z": u["length"], "x_low": u["length"], "x_high": u["length"],
        "z_low": u["length"], "z_high": u["length"], "time": u["time"],
        "time_first": u["time"], "time_last": u["time"], "frame": "1", "step_first": "1",
        "step_last": "1", "n_snapshots": "1", "phi": "1", "rho": u["number_density"],
        "count_density": u["number_density"], "mass_density": u["mass_density"],
        "vx": u["velocity"], "vy": u["velocity"], "vz": u["velocity"],
        "wx": u["angular_velocity"], "wy": u["angular_velocity"],
        "wz": u["angular_velocity"], "temperature": u["temperature"],
        "shear_rate": u["shear_rate"],
    }
    out = {}
    for column in columns:
        base = column[:-4] if column.endswith("_err") else column
        out[column] = by_name.get(base, u["stress"] if base.startswith("s") else "")
    return out


def _kernel_metadata(kernel: Kernel | XZGrid) -> dict[str, Any]:
    if isinstance(kernel, XZGrid):
        return kernel.describe()
    out: dict[str, Any] = {"geometry": "z", **kernel.describe()}
    if isinstance(kernel, SlabKernel):
        out["normalisation"] = "1 / (z_high - z_low) inside the slice"
    elif isinstance(kernel, LucyKernel):
        out["normalisation"] = (
            "5/(4c) (1 + 3t)(1 - t)^3, t = |z - z_k|/c < 1, c = width (MercuryCG's 1D Lucy)"
            if kernel.form == "1d" else
            "21/(16c) (1 - 5t^2 + 15t^4 - 16t^5 + 5t^6), t = |z - z_k|/c < 1: the 3D Lucy "
            "105/(16 pi c^3) (1 + 3r/c)(1 - r/c)^3 integrated over x and y")
    else:
        out["normalisation"] = "exp(-(z - z_k)^2 / 2 w^2) / (w sqrt(2 pi)), w = width"
    return out


# ---------------------------------------------------------------------------- the files


@dataclass(frozen=True)
class FieldFiles:
    """What :func:`write_fields` wrote: the paths and the metadata (``fields.json``)."""

    paths: tuple[Path, ...]
    metadata: Mapping[str, Any]
    averaged: DepthProfiles | XZFields
    time_resolved: TimeResolvedFields | None = None


def _write_table(run_dir: Path, stem: str, table: pd.DataFrame,
                 metadata: Mapping[str, Any]) -> list[Path]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    csv_path = rundir.member_path(run_dir, f"{stem}.csv")
    rundir.replace_atomically(csv_path, lambda tmp: table.to_csv(tmp, index=False,
                                                                 float_format="%.10g"))
    arrow = pa.Table.from_pandas(table, preserve_index=False)
    arrow = arrow.replace_schema_metadata({
        **(arrow.schema.metadata or {}),
        PARQUET_METADATA_KEY: json.dumps(_json_safe(metadata), allow_nan=False).encode()})
    parquet_path = rundir.member_path(run_dir, f"{stem}.parquet")
    rundir.replace_atomically(parquet_path, lambda tmp: pq.write_table(arrow, tmp))
    return [csv_path, parquet_path]


def read_field_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata a field Parquet file carries (the content of ``fields.json`` when it was
    written, with this file's columns)."""
    import pyarrow.parquet as pq

    schema = pq.read_schema(path)
    raw = (schema.metadata or {}).get(PARQUET_METADATA_KEY)
    if raw is None:
        raise ValueError(f"{path} carries no bagnold field metadata")
    return dict(json.loads(raw.decode()))


def write_fields(
    run_dir: str | Path,
    *,
    kernel: str = "slab",
    width: float | None = None,
    bin_width: float = 1.0,
    grid: str = "z",
    dx: float | None = None,
    dz: float | None = None,
    window: tuple[float | None, float | None] | None = None,
    last: int | None = None,
    stride: int | None = None,
    average: int | None = None,
    block_length: int | None = None,
    include_fixed_in_phi: bool = False,
    snapshots: Sequence[Snapshot] | None = None,
    progress: Callable[[str], None] | None = None,
) -> FieldFiles:
    """Coarse-grain a run directory's snapshots and write the field files beside the run.

    ``kernel`` (``"slab"``, ``"gaussian"``, ``"lucy"``) of ``width`` (slab width, Gaussian
    standard deviation, Lucy cutoff; default from ``bin_width``,
    :func:`~bagnold.analysis.profiles.default_width`), averaged over ``window`` =
    ``(time_first, time_last)`` (either may be None) or the ``last`` snapshots (default: all).
    ``grid="z"`` writes depth profiles (``fields_z``), ``grid="xz"`` the x-z grid
    (``fields_xz``, node spacing ``dx`` in x and ``dz`` in z; default the depth stations'
    spacing; slab cells are ``dx`` by ``width`` unless ``dz`` is given). ``stride`` adds the
    time-resolved fields (``fields_time``: a frame every ``stride`` snapshots averaging
    ``average``, default ``stride``). Writes ``fields.json`` with the metadata, and removes the
    field files of an earlier call that this one did not write.
    """
    run_dir = Path(run_dir)
    if grid not in ("z", "xz"):
        raise ValueError(f"grid={grid!r}; allowed values are 'z' and 'xz'")
    chosen_width = default_width(kernel, bin_width) if width is None else width
    require_in_range("width", chosen_width, low=0.0, low_inclusive=False)
    if stride is not None:
        require_in_range("stride", stride, low=1)
    if snapshots is None:
        snapshots = rundir.read_snapshots(run_dir)
    if not snapshots:
        raise ValueError(f"run_dir={str(run_dir)!r} holds no snapshots in "
                         f"{rundir.SNAPSHOT_DIR}/; nothing to coarse-grain")
    time_first, time_last = (None, None) if window is None else window
    chosen = select_window(snapshots, time_first=time_first, time_last=time_last, last=last)
    _check_consistent(chosen)
    say = progress or (lambda _message: None)
    z_min, z_max = height_range(chosen)
    depth = make_kernel(kernel, z_min, z_max, chosen_width)
    options = {"include_fixed_in_phi": include_fixed_in_phi}
    averaged: DepthProfiles | XZFields
    geometry: Kernel | XZGrid
    moments_of: Callable[[int], Mapping[str, np.ndarray]] | None = None
    if grid == "z":
        say(f"depth profiles of {len(chosen)} snapshots")
        geometry = depth
        averaged = compute_profiles(chosen, kernel=depth, block_length=block_length, **options)
        averaged_table = averaged.table
        stem = FIELDS_Z
    else:
        spacing = _station_spacing(depth)
        dx = spacing if dx is None else dx
        require_in_range("dx", dx, low=0.0, low_inclusive=False)
        if dz is None:
            dz = chosen_width if kernel == "slab" else spacing
        geometry = XZGrid.uniform(chosen[0].box[0], z_min, z_max, dx, kernel=kernel,
                                  width=None if kernel == "slab" else chosen_width, dz=dz)
        say(f"x-z grid {geometry.nx} x {geometry.nz} of {len(chosen)} snapshots")
        _check_memory(len(chosen), geometry.nx * geometry.nz)
        grid_options = {**options, "include_fixed_fixed_contacts": False}
        per_snapshot = [xz_moments(s, geometry, **grid_options) for s in chosen]
        averaged = _average_xz(chosen, geometry, per_snapshot, block_length=block_length,
                               block_factor=DEFAULT_BLOCK_FACTOR, min_blocks=DEFAULT_MIN_BLOCKS,
                               options=grid_options)
        averaged_table = averaged.table
        moments_of = per_snapshot.__getitem__
        stem = FIELDS_XZ
    first = chosen[0]
    window_meta = {
        "time_first": averaged.time_first, "time_last": averaged.time_last,
        "n_snapshots": averaged.n_snapshots, "block_length": averaged.block_length,
        "n_blocks": averaged.n_blocks, "errors_adequate": averaged.errors_adequate,
        "statistical_inefficiency": averaged.statistical_inefficiency,
        "requested": {"time_first": time_first, "time_last": time_last, "last": last},
    }
    metadata: dict[str, Any] = {
        "format": FIELDS_FORMAT,
        "units": units(first.dimension),
        "dimension": first.dimension,
        "tilt_deg": first.tilt_deg,
        "gravity": first.gravity,
        "box": list(first.box),
        "kernel": _kernel_metadata(geometry),
        "grid": grid,
        "window": window_meta,
        "stress": ("compressive positive; kinetic sum m v' v' psi + contact sum f_a b_b "
                   "along the branch b = r_i - r_j (the force on i by j)"),
        "phi": ("exact volume of each particle in the kernel" if grid == "z" else
                "particle volumes at their centres, sum V_i psi(r - r_i) (MercuryCG's)"),
        "include_fixed_in_phi": include_fixed_in_phi,
        "files": {},
    }
    written = _write_table(run_dir, stem, averaged_table, {
        **metadata, "averaging": "window",
        "columns": column_units(list(averaged_table.columns), first.dimension)})
    metadata["files"][stem] = {
        "averaging": "window", "rows": len(averaged_table),
        "columns": column_units(list(averaged_table.columns), first.dimension)}
    resolved = None
    if stride is not None:
        say(f"time-resolved fields every {stride} snapshots")
        if moments_of is None:
            resolved = time_resolved_fields(chosen, geometry, stride=stride, average=average,
                                            **options)
        else:
            resolved = _resolve(chosen, geometry, moments_of, stride=stride, average=average)
        frames_meta = {"averaging": "frames", "stride": resolved.stride,
                       "average": resolved.average, "frames": len(resolved.frames),
                       "rows": len(resolved.table),
                       "columns": column_units(list(resolved.table.columns), first.dimension)}
        written += _write_table(run_dir, FIELDS_TIME, resolved.table,
                                {**metadata, **frames_meta})
        metadata["files"][FIELDS_TIME] = frames_meta
    written_names = {path.name for path in written}
    for name in FIELD_FILES:
        if name != FIELDS_META and name not in written_names:
            rundir.remove_member(run_dir, name)  # an earlier call's, now stale
    meta_path = rundir.write_member_text(
        run_dir, FIELDS_META, json.dumps(_json_safe(metadata), indent=2, allow_nan=False)
        + "\n")
    return FieldFiles(tuple([*written, meta_path]), MappingProxyType(metadata), averaged,
                      resolved)


def _station_spacing(kernel: Kernel) -> float:
    if isinstance(kernel, SlabKernel):
        return float(np.mean(kernel.widths))
    return float(np.mean(np.diff(kernel.stations)))
