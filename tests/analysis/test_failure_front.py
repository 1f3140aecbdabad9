"""Failure of a static pile on constructed snapshots: a failure that starts at a known
height, and a dilation front that climbs at a known speed, are found with honest errors."""

from __future__ import annotations

import numpy as np
import pytest

from bagnold.analysis.failure import failure_front
from bagnold.rundir import Snapshot

LX, HEIGHT, PER_LAYER = 30.0, 40.0, 30  # a 2D pile: 30 disks per 1 d layer


def _pile(rng: np.random.Generator, time: float, sheared_from: float | None,
          front: float | None, base: int = 15) -> Snapshot:
    """A 2D pile of disks on a fixed bed; between ``sheared_from`` and ``front`` (or the top)
    v_x rises 0.5 per d, above ``front`` the pile rides along as a plug, and below ``front``
    it has dilated (fewer grains per layer)."""
    z = np.concatenate([k + rng.uniform(0.0, 1.0, PER_LAYER) + 1.0
                        for k in range(int(HEIGHT))])
    if front is not None:
        # dilation: drop 10 % of the grains below the front (phi falls by ~0.08)
        keep = (z >= front + 1.0) | (rng.uniform(size=z.size) > 0.10)
        z = z[keep]
    x = rng.uniform(0.0, LX, z.size)
    vx = np.zeros(z.size)
    if sheared_from is not None:
        top = HEIGHT if front is None else max(front, sheared_from + 1.0)
        vx = 0.5 * (np.clip(z - 1.0, sheared_from, top) - sheared_from)
    bed = np.column_stack([np.arange(base) * 2.0, np.zeros(base), np.full(base, 1.0)])
    positions = np.vstack([bed, np.column_stack([x, np.zeros(z.size), z])])
    n = positions.shape[0]
    velocities = np.zeros((n, 3))
    velocities[base:, 0] = vx
    fixed = np.zeros(n, dtype=bool)
    fixed[:base] = True
    diameters = np.ones(n)
    diameters[:base] = 2.0
    return Snapshot(int(time * 1e4), time, 2, (LX, 0.0), 24.0, 1.0, np.arange(n), positions,
                    velocities, np.zeros((n, 3)), diameters, np.ones(n), fixed)


def test_failure_at_the_bottom_and_a_front_climbing_at_a_known_speed() -> None:
    rng = np.random.default_rng(11)
    speed = 2.0  # d per t0
    snaps = [_pile(rng, 0.0, None, None), _pile(rng, 1.0, None, None)]
    for k in range(2, 16):
        t = float(k)
        snaps.append(_pile(rng, t, 0.5, 0.5 + speed * (t - 2.0)))
    front = failure_front(snaps)
    assert front.failed
    assert front.onset_time == 2.0 and front.onset_time_error == 1.0
    # shear starts in the gap just above 0.5 d over the bed
    assert abs(front.onset_height - 1.0) <= front.onset_height_error + 1e-9
    assert front.onset_height_error == 0.5
    assert front.onset_band_top < HEIGHT / 3
    assert front.starts_at_bottom
    assert front.front_speed is not None
    assert front.front_speed.value == pytest.approx(speed, abs=3 * front.front_speed.error
                                                    + 0.1)
    assert "climbed at" in front.reason


def test_a_pile_that_holds_is_not_failed_and_says_so() -> None:
    rng = np.random.default_rng(12)
    front = failure_front([_pile(rng, float(t), None, None) for t in range(5)])
    assert not front.failed and "the pile held" in front.reason
    assert not front.starts_at_bottom


def test_a_pile_seen_sheared_throughout_at_once_cannot_place_its_onset() -> None:
    rng = np.random.default_rng(14)
    snaps = [_pile(rng, 0.0, None, None)] + [_pile(rng, float(t), 0.5, None)
                                             for t in range(1, 4)]
    front = failure_front(snaps)
    assert front.failed and front.onset_height < 2.0
    assert not front.starts_at_bottom and "sample more often" in front.reason


def test_failure_high_in_the_pile_is_not_at_the_bottom() -> None:
    rng = np.random.default_rng(13)
    snaps = [_pile(rng, 0.0, None, None)] + [_pile(rng, float(t), 30.0, None)
                                             for t in range(1, 4)]
    front = failure_front(snaps)
    assert front.failed and front.onset_height > 25.0
    assert not front.starts_at_bottom
    assert front.front_speed is None and "not measured" in front.reason


def test_bad_settings_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="shear_rate"):
        failure_front([], shear_rate=0.0)
    assert "need two" in failure_front([]).reason
