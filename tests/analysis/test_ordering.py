"""The layering verdict on constructed packings: close-packed layers are layered, a random
dense packing is not, and the walls' own layering is left out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bagnold.analysis.ordering import (
    LAYERED_POWER,
    MIN_SLAB_GRAINS,
    assess_layering,
    structure_factor_z,
)
from bagnold.rundir import Snapshot


def _snapshot(z: np.ndarray, rng: np.random.Generator, box: tuple[float, float] = (8.3, 4.7),
              bottom_layers: int = 1) -> Snapshot:
    n = z.size
    base = rng.uniform(0.0, 1.0, (40 * bottom_layers, 3)) * [box[0], box[1], 1.0]
    positions = np.vstack([base, np.column_stack([rng.uniform(0, box[0], n),
                                                  rng.uniform(0, box[1], n), z])])
    total = positions.shape[0]
    fixed = np.zeros(total, dtype=bool)
    fixed[: base.shape[0]] = True
    zeros = np.zeros((total, 3))
    return Snapshot(0, 0.0, 3, box, 22.0, 1.0, np.arange(total), positions, zeros, zeros,
                    np.ones(total), np.ones(total), fixed)


def _random_dense(rng: np.random.Generator, height: float, per_unit_height: float
                  ) -> np.ndarray:
    return rng.uniform(1.0, 1.0 + height, round(height * per_unit_height))


def _layered(rng: np.random.Generator, height: float, per_layer: int, spacing: float,
             jitter: float) -> np.ndarray:
    layers = np.arange(1.0, 1.0 + height, spacing)
    return np.concatenate([z + rng.normal(0.0, jitter, per_layer) for z in layers])


def test_structure_factor_of_perfect_layers_is_n_and_of_no_grains_nan() -> None:
    z = np.repeat(np.arange(10) * 0.816, 20)
    s = structure_factor_z(z, np.array([0.816]))
    assert s[0] == pytest.approx(z.size)
    assert math.isnan(structure_factor_z(np.array([]))[0])


def test_random_dense_pile_is_disordered_and_its_power_is_a_liquids() -> None:
    rng = np.random.default_rng(3)
    # 40 grains per unit height: about the quick cross-section's (8.3 x 4.7 at phi 0.58)
    window = [_snapshot(_random_dense(rng, 36.0, 40.0), rng) for _ in range(10)]
    verdict = assess_layering(window)
    assert not verdict.layered, verdict.reason
    judged = [s for s in verdict.slabs if s.judged]
    assert len(judged) >= 3
    # an ideal gas has S_z = 1 per spacing; the max over 61 spacings of a 10-snapshot mean
    # stays within a few units, i.e. S_z / N of order 3 / N
    for slab in judged:
        assert slab.structure_factor < 10.0
        assert slab.power < LAYERED_POWER / 5


@pytest.mark.parametrize("spacing", [math.sqrt(2 / 3), math.sqrt(3) / 2])
def test_close_packed_layers_are_layered_at_their_spacing(spacing: float) -> None:
    rng = np.random.default_rng(5)
    # 45 grains per close-packed layer of the 8.3 x 4.7 cross-section, thermal jitter 0.08 d
    window = [_snapshot(_layered(rng, 36.0, 45, spacing, 0.08), rng) for _ in range(5)]
    verdict = assess_layering(window)
    assert verdict.layered
    worst = max(verdict.slabs, key=lambda s: s.power)
    assert worst.spacing == pytest.approx(spacing, abs=0.01)
    assert "ordered into layers" in verdict.reason


def test_layers_only_in_the_walls_reach_are_not_judged() -> None:
    rng = np.random.default_rng(7)
    # layering confined to the first 5 d above the bottom (wall-induced), random above
    z = np.concatenate([_layered(rng, 5.0, 45, 0.816, 0.05),
                        rng.uniform(6.0, 37.0, round(31 * 40.0))])
    verdict = assess_layering([_snapshot(z, rng) for _ in range(5)], skip=6.0)
    assert not verdict.layered, verdict.reason


def test_thin_piles_and_sparse_slabs_are_not_judged() -> None:
    rng = np.random.default_rng(9)
    thin = assess_layering([_snapshot(_random_dense(rng, 10.0, 40.0), rng)])
    assert not thin.slabs and "not assessed" in thin.reason
    # 5 grains per unit height: a 6 d slab holds 30 < MIN_SLAB_GRAINS, even if layered
    sparse_z = _layered(rng, 36.0, 4, 0.816, 0.01)
    sparse = assess_layering([_snapshot(sparse_z, rng)])
    assert all(s.grains < MIN_SLAB_GRAINS for s in sparse.slabs)
    assert not sparse.layered
    assert assess_layering([]).reason.startswith("no snapshots")


def test_2d_judges_against_its_own_threshold() -> None:
    """Dense flowing disks layer a little (S_z/N ~ 0.15 measured); only a compacted,
    crystal-like pile (~0.5) is layered in 2D."""
    from bagnold.analysis.ordering import LAYERED_POWER_2D, layered_power

    assert layered_power(2) == LAYERED_POWER_2D > layered_power(3) == LAYERED_POWER
    rng = np.random.default_rng(21)

    def pile(jitter: float) -> Snapshot:
        z = _layered(rng, 36.0, 30, math.sqrt(3) / 2, jitter)
        snap = _snapshot(z, rng, box=(30.0, 0.0))
        return Snapshot(snap.step, snap.time, 2, snap.box, snap.tilt_deg, snap.gravity,
                        snap.ids, snap.positions, snap.velocities, snap.angular_velocities,
                        snap.diameters, snap.masses, snap.fixed)

    # a jitter of 0.2 d gives |A|^2 = exp(-(2 pi 0.2 / 0.866)^2) ~ 0.12: a 2D flow's level
    loose = assess_layering([pile(0.2) for _ in range(5)])
    assert 0.05 < loose.max_power < LAYERED_POWER_2D and not loose.layered
    # a jitter of 0.1 d gives ~0.59: a compacted, crystal-like pile
    tight = assess_layering([pile(0.1) for _ in range(5)])
    assert tight.layered and tight.max_power > LAYERED_POWER_2D
