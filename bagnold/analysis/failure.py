"""Where a static pile fails, and how the failure climbs (Ertas et al. 2000, 2D hysteresis:
"Initial failure always occurs at the bottom of the pile, followed by movement of a dilation
front towards the top of the pile").

Contract: takes the snapshots of one run that starts from a static (e.g. crystallised) pile at
a tilt where it fails, and returns a :class:`FailureFront`:

* **onset**: the first snapshot in which any layer (``layer`` d thick, from the top of the
  fixed bed) is *sheared*: the difference of mean v_x between it and the layer below, over
  their distance, exceeds ``shear_rate`` (in 1/t0). Velocity alone cannot place it: once the
  bottom yields, everything above slides with it. The onset height is the middle of the
  lowest sheared gap, to half a layer (the resolution); the highest sheared gap of that
  snapshot is kept too (``onset_band_top``): the failure began somewhere in that band within
  one sampling interval, so "it starts at the bottom" needs the whole band in the lowest
  third of the pile (a coarse sampling that sees the whole pile sheared at once cannot say).
* **front**: in each later snapshot, the highest layer that has *dilated*: its packing
  fraction has fallen by at least ``dilation`` below the same layer's in the first snapshot
  (the static pile). The front's climb speed is the slope of its height against time while it
  is below the surface, with its standard error (at least three snapshots; else not measured,
  and the reason says so).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bagnold.analysis.statistics import Estimate, require_in_range
from bagnold.rundir import Snapshot


@dataclass(frozen=True)
class FailureFront:
    """The onset (time, height above the bed and its error, fraction of the pile's height)
    and the dilation front's heights over time and its climb speed. Fields are NaN / None
    where not measured; ``reason`` says why."""

    failed: bool
    onset_time: float
    onset_time_error: float
    onset_height: float
    onset_height_error: float
    pile_height: float
    onset_band_top: float = math.nan
    front_times: tuple[float, ...] = ()
    front_heights: tuple[float, ...] = ()
    front_speed: Estimate | None = None
    reason: str = ""
    settings: dict[str, float] = field(default_factory=dict)

    @property
    def onset_fraction(self) -> float:
        return self.onset_height / self.pile_height if self.pile_height > 0 else math.nan

    @property
    def starts_at_bottom(self) -> bool:
        """The whole sheared band of the onset snapshot, error included, lies in the lowest
        third of the pile."""
        return bool(self.failed and math.isfinite(self.onset_band_top)
                    and self.onset_band_top + self.onset_height_error < self.pile_height / 3.0)

    def to_dict(self) -> dict[str, Any]:
        speed = None if self.front_speed is None else self.front_speed.to_dict()
        return {"failed": self.failed, "onset_time": self.onset_time,
                "onset_time_error": self.onset_time_error, "onset_height": self.onset_height,
                "onset_height_error": self.onset_height_error,
                "onset_band_top": self.onset_band_top,
                "onset_fraction": self.onset_fraction, "pile_height": self.pile_height,
                "starts_at_bottom": self.starts_at_bottom,
                "front_times": list(self.front_times),
                "front_heights": list(self.front_heights), "front_speed": speed,
                "reason": self.reason, "settings": dict(self.settings)}


def _layers(snap: Snapshot, bottom: float, top: float, layer: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per layer from ``bottom`` to ``top``: mid height, mean v_x (NaN if empty), packing
    fraction (grain volumes, or areas in 2D, whose centres lie in it)."""
    mobile = ~snap.fixed
    z = snap.positions[mobile, 2]
    vx = snap.velocities[mobile, 0]
    d = snap.diameters[mobile]
    edges = np.arange(bottom, top + 1e-9, layer)
    n = len(edges) - 1
    index = np.digitize(z, edges) - 1
    inside = (index >= 0) & (index < n)
    counts = np.bincount(index[inside], minlength=n)
    sums = np.bincount(index[inside], weights=vx[inside], minlength=n)
    mean_vx = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    if snap.dimension == 3:
        grain, section = np.pi / 6.0 * d**3, snap.box[0] * snap.box[1]
    else:
        grain, section = np.pi / 4.0 * d**2, snap.box[0]
    volume = np.bincount(index[inside], weights=grain[inside], minlength=n)
    return 0.5 * (edges[:-1] + edges[1:]), mean_vx, volume / (section * layer)


def failure_front(snapshots: Sequence[Snapshot], *, layer: float = 1.0,
                  shear_rate: float = 0.05, dilation: float = 0.02) -> FailureFront:
    """The failure of a static pile over ``snapshots`` (see the module)."""
    require_in_range("layer", layer, low=0.0, low_inclusive=False)
    require_in_range("shear_rate", shear_rate, low=0.0, low_inclusive=False)
    require_in_range("dilation", dilation, low=0.0, high=1.0, low_inclusive=False)
    settings = {"layer": layer, "shear_rate": shear_rate, "dilation": dilation}
    nan = math.nan
    snaps = [s for s in snapshots if (~s.fixed).any()]
    if len(snaps) < 2:
        return FailureFront(False, nan, nan, nan, nan, nan,
                            reason=f"{len(snaps)} snapshot(s) with mobile grains: need two "
                                   "or more", settings=settings)
    first = snaps[0]
    bottom = (float(first.positions[first.fixed, 2].max()) if first.fixed.any()
              else float(first.positions[:, 2].min()))
    # the static pile's top: the height below which 99 % of its mobile grains lie
    top = float(np.quantile(first.positions[~first.fixed, 2], 0.99))
    height = top - bottom
    if height < 3 * layer:
        return FailureFront(False, nan, nan, nan, nan, height,
                            reason=f"pile {height:.3g} d high: fewer than three layers",
                            settings=settings)
    mids, _, phi_static = _layers(first, bottom, top, layer)
    times = [s.time for s in snaps]
    interval = float(np.median(np.diff(times)))
    onset_index = None
    for k, snap in enumerate(snaps):
        _, vx, _ = _layers(snap, bottom, top, layer)
        rate = np.abs(np.diff(vx)) / layer
        sheared = np.flatnonzero(np.nan_to_num(rate, nan=0.0) > shear_rate)
        if sheared.size:
            onset_index = k
            gaps = 0.5 * (mids[sheared] + mids[sheared + 1]) - bottom
            break
    if onset_index is None:
        return FailureFront(False, nan, nan, nan, nan, height,
                            reason=f"no layer sheared faster than {shear_rate:g} / t0 over "
                                   f"t = {times[0]:.6g} to {times[-1]:.6g}: the pile held",
                            settings=settings)
    onset_height, band_top = float(gaps.min()), float(gaps.max())
    height_error = 0.5 * layer
    onset_time = float(times[onset_index])
    time_error = interval if onset_index > 0 else nan
    front_t, front_h = [], []
    for snap in snaps[onset_index:]:
        _, _, phi = _layers(snap, bottom, top, layer)
        dilated = np.flatnonzero(phi_static - phi >= dilation)
        # the surface layers thin out as the pile moves: only layers below them count
        dilated = dilated[mids[dilated] < top - 2 * layer]
        if dilated.size:
            front_t.append(float(snap.time))
            front_h.append(float(mids[dilated.max()] - bottom))
    speed, reason = None, ""
    below = [(t, h) for t, h in zip(front_t, front_h) if h < height - 3 * layer]
    if len(below) >= 3 and np.ptp([t for t, _ in below]) > 0:
        t = np.array([t for t, _ in below])
        h = np.array([h for _, h in below])
        slope, intercept = np.polyfit(t, h, 1)
        residual = h - (slope * t + intercept)
        dof = t.size - 2
        s_tt = float(np.sum((t - t.mean()) ** 2))
        error = (math.sqrt(float(np.sum(residual**2)) / dof / s_tt) if dof > 0
                 else math.inf)
        speed = Estimate(float(slope), float(error), float(dof))
        reason = (f"failure began at {onset_height:.3g} +- {height_error:.2g} d above the bed "
                  f"({onset_height / height:.2f} of the pile's height) at t = "
                  f"{onset_time:.6g}; the dilation front climbed at {slope:.3g} +- "
                  f"{error:.2g} d / t0")
    else:
        reason = (f"failure began at {onset_height:.3g} +- {height_error:.2g} d above the bed "
                  f"({onset_height / height:.2f} of the pile's height) at t = "
                  f"{onset_time:.6g}; the front's climb is not measured: {len(below)} "
                  "snapshot(s) of it below the surface, need 3 (sample more often)")
    if band_top - onset_height > height / 3.0:
        reason += (f"; at that sample the pile was already sheared from {onset_height:.3g} "
                   f"to {band_top:.3g} d: sample more often to place the onset")
    return FailureFront(True, onset_time, time_error, onset_height, height_error, height,
                        band_top, tuple(front_t), tuple(front_h), speed, reason, settings)
