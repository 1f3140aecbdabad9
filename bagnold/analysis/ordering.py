"""Layering: has the pile ordered into close-packed layers parallel to the bottom?

The paper's steady flows (region ii, Ertas et al. 2000) are disordered: phi is constant with
depth and the stress follows Bagnold scaling. A pile in a small periodic box can instead
order into crystalline layers parallel to the bottom that slide over one another -- a plug
over a shear band, with a lower effective friction, that keeps accelerating (measured here:
a 39-layer pile on the quick preset's 8.3 x 4.7 cross-section ordered within about
300 sqrt(d/g) at 21-22 deg and sped up after a tilt was *lowered*, `docs/studies.md`). Such
a run says nothing about the paper's claims, so the tilt study labels it and never fits it.

The measure is the structure factor along z of the grains of one slab,

    S_z(lambda) = N |<exp(2 pi i z / lambda)>|^2,

averaged over the window's snapshots and maximised over layer spacings lambda from 0.7 to
1.0 d (close-packed layers are sqrt(2/3) = 0.816 d apart in 3D, sqrt(3)/2 = 0.866 d in 2D).
It is taken slab by slab (``slab_thickness`` d) between ``skip`` d above the bottom and
``skip`` d below the surface, where the walls themselves layer the grains.

For a disordered dense packing S_z is the liquid's structure factor at k = 2 pi / lambda,
whose first peak stays below about 3 (Hansen and Verlet: a simple liquid freezes when its
peak reaches 2.85); the maximum over the spacings and the finite window add noise of order
one. For layers it grows with N: perfectly layered grains give S_z = N. The verdict is on the
*power* per grain, ``S_z / N``: a slab is layered when ``S_z / N >= LAYERED_POWER`` (0.1,
i.e. a layering amplitude of 0.32), far above a liquid's ``~3 / N`` (0.013 for the 230 grains
of a 6 d slab of the quick cross-section) and below the ordered piles measured (0.13 at the
onset, 0.7-1.0 when crystalline). Slabs of fewer than ``MIN_SLAB_GRAINS`` grains are not
judged (a liquid's noise 3/N would approach the threshold).

In 2D the threshold is 0.3 (``LAYERED_POWER_2D``). Monodisperse disks at the paper's flowing
phi ~ 0.81 lie above the hard-disk freezing fraction (~0.72) and layer even while they flow:
the quick preset's flowing 2D pile (18.5-19 deg, phi 0.808-0.811) gives S_z/N = 0.14-0.16,
while the pile that compacted to the paper's "polycrystalline triangular lattice" (phi
0.85-0.88, stopping) gives 0.50-0.52. 0.3 lies between the two (their geometric mean is 0.28),
so a 2D run is labelled layered only once it has compacted towards the crystal, as the paper
describes below theta_r.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bagnold.analysis.statistics import require_in_range
from bagnold.rundir import Snapshot

LAYERED_POWER = 0.1      # 3D
LAYERED_POWER_2D = 0.3   # 2D: flowing dense disks layer a little (see the module)


def layered_power(dimension: int) -> float:
    """The S_z / N above which a slab of a ``dimension``-D pile is layered."""
    return LAYERED_POWER_2D if dimension == 2 else LAYERED_POWER
MIN_SLAB_GRAINS = 60
SPACINGS = np.linspace(0.70, 1.0, 61)


@dataclass(frozen=True)
class SlabLayering:
    """One slab: its height range, mean grain count, and the window-averaged S_z at the
    spacing where it peaks."""

    z_low: float
    z_high: float
    grains: float
    structure_factor: float
    spacing: float
    threshold: float = LAYERED_POWER

    @property
    def power(self) -> float:
        return self.structure_factor / self.grains if self.grains > 0 else math.nan

    @property
    def judged(self) -> bool:
        return self.grains >= MIN_SLAB_GRAINS

    @property
    def layered(self) -> bool:
        return self.judged and self.power >= self.threshold

    def to_dict(self) -> dict[str, Any]:
        return {"z_low": self.z_low, "z_high": self.z_high, "grains": self.grains,
                "structure_factor": self.structure_factor, "spacing": self.spacing,
                "power": self.power, "judged": self.judged, "layered": self.layered}


@dataclass(frozen=True)
class Layering:
    """The verdict over a window: ``layered`` when any judged slab is."""

    slabs: tuple[SlabLayering, ...]
    n_snapshots: int
    reason: str
    threshold: float = LAYERED_POWER

    @property
    def layered(self) -> bool:
        return any(s.layered for s in self.slabs)

    @property
    def max_power(self) -> float:
        powers = [s.power for s in self.slabs if s.judged]
        return max(powers) if powers else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {"layered": self.layered, "max_power": self.max_power,
                "threshold_power": self.threshold, "n_snapshots": self.n_snapshots,
                "reason": self.reason, "slabs": [s.to_dict() for s in self.slabs]}


def structure_factor_z(z: np.ndarray, spacings: np.ndarray = SPACINGS) -> np.ndarray:
    """``S_z(lambda) = N |<exp(2 pi i z / lambda)>|^2`` for each spacing (NaN for no grains)."""
    z = np.asarray(z, dtype=float)
    if z.size == 0:
        return np.full(len(spacings), math.nan)
    phase = np.exp(2j * np.pi * np.outer(1.0 / np.asarray(spacings, dtype=float), z))
    return z.size * np.abs(phase.mean(axis=1)) ** 2


def _bottom_and_surface(snap: Snapshot) -> tuple[float, float]:
    z = snap.positions[~snap.fixed, 2]
    bottom = float(snap.positions[snap.fixed, 2].max()) if snap.fixed.any() else float(z.min())
    # the surface: the height below which 99 % of the mobile grains lie (a few ejected grains
    # must not move it)
    return bottom, float(np.quantile(z, 0.99))


def assess_layering(window: Sequence[Snapshot], *, slab_thickness: float = 6.0,
                    skip: float = 6.0) -> Layering:
    """Slab-by-slab layering of the mobile grains over ``window`` (see the module)."""
    require_in_range("slab_thickness", slab_thickness, low=0.0, low_inclusive=False)
    require_in_range("skip", skip, low=0.0)
    if not window:
        return Layering((), 0, "no snapshots: layering not assessed")
    heights = [_bottom_and_surface(s) for s in window if (~s.fixed).any()]
    if not heights:
        return Layering((), 0, "no mobile grains: layering not assessed")
    bottom = float(np.median([h[0] for h in heights]))
    surface = float(np.median([h[1] for h in heights]))
    edges = []
    low = bottom + skip
    while low + slab_thickness <= surface - skip + 1e-12:
        edges.append((low, low + slab_thickness))
        low += slab_thickness
    if not edges:
        return Layering((), len(window),
                        f"pile too thin for a {slab_thickness:g} d slab between {skip:g} d "
                        "above the bottom and below the surface: layering not assessed")
    threshold = layered_power(window[0].dimension)
    slabs = []
    for z_low, z_high in edges:
        factors, counts = [], []
        for snap in window:
            z = snap.positions[~snap.fixed, 2]
            inside = z[(z >= z_low) & (z < z_high)]
            counts.append(inside.size)
            if inside.size:
                factors.append(structure_factor_z(inside))
        if not factors:
            slabs.append(SlabLayering(z_low, z_high, 0.0, math.nan, math.nan, threshold))
            continue
        mean = np.mean(factors, axis=0)
        peak = int(np.nanargmax(mean))
        slabs.append(SlabLayering(float(z_low), float(z_high), float(np.mean(counts)),
                                  float(mean[peak]), float(SPACINGS[peak]), threshold))
    layered = [s for s in slabs if s.layered]
    if layered:
        worst = max(layered, key=lambda s: s.power)
        reason = (f"ordered into layers parallel to the bottom: S_z/N = {worst.power:.2f} "
                  f"(>= {threshold}) at spacing {worst.spacing:.3f} d in z = "
                  f"{worst.z_low:.1f}-{worst.z_high:.1f} ({len(layered)} of {len(slabs)} "
                  "slabs): a sliding crystal, not the paper's disordered flow")
    else:
        judged = [s for s in slabs if s.judged]
        top = max((s.power for s in judged), default=math.nan)
        reason = (f"disordered: S_z/N at most {top:.3f} < {threshold} in "
                  f"{len(judged)} slab(s)" if judged else
                  f"no slab holds {MIN_SLAB_GRAINS} grains: layering not assessed")
    return Layering(tuple(slabs), len(window), reason, threshold)
