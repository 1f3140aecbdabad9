"""Initial configurations: reproducible from the seed, dense bottoms without holes."""

from __future__ import annotations

import numpy as np

from bagnold.scene import Scene, build_initial_state
from tests.reference_engine.chutes import chute_scene


def test_same_seed_same_state_other_seed_other_state() -> None:
    a = build_initial_state(chute_scene(3, "hertz", count=200))
    b = build_initial_state(chute_scene(3, "hertz", count=200))
    assert np.array_equal(a.positions, b.positions)
    data = chute_scene(3, "hertz", count=200).to_dict()
    data["seed"] = 12
    c = build_initial_state(Scene.from_dict(data))
    assert a.count != c.count or not np.array_equal(a.positions, c.positions)


def test_scene_round_trips_through_toml() -> None:
    import tomllib

    scene = chute_scene(2, "linear", count=50, steps=123)
    again = Scene.from_dict(tomllib.loads(scene.to_toml()))
    assert again == scene
    assert again.hash() == scene.hash()
    assert scene.with_run(steps=999).hash() == scene.hash()  # run length is not physics
    assert scene.with_tilt(10.0).hash() != scene.hash()


def test_rough_bottom_is_dense_and_fill_is_above_it() -> None:
    scene = chute_scene(3, "hertz", count=200)
    state = build_initial_state(scene)
    base = state.positions[state.fixed]
    # a slab of centres 2 d thick cut from a packing at phi = 0.62 holds ~0.62 * 2 lx ly / v
    expected = 0.62 * 2.0 * scene.box.lx * scene.box.ly / (np.pi / 6)
    assert abs(len(base) - expected) < 4 * np.sqrt(expected)  # counting statistics
    # no hole: every point of the top surface has a base sphere within one diameter
    grid = np.stack(np.meshgrid(np.linspace(0, scene.box.lx, 25),
                                np.linspace(0, scene.box.ly, 25)), -1).reshape(-1, 2)
    delta = grid[:, None, :] - base[None, :, :2]
    delta -= np.array([scene.box.lx, scene.box.ly]) * np.round(
        delta / np.array([scene.box.lx, scene.box.ly]))
    near_top = base[:, 2] > 1.0
    lateral = np.linalg.norm(delta[:, near_top], axis=2).min(axis=1)
    assert lateral.max() < 1.0
    flowing = state.positions[~state.fixed]
    assert flowing[:, 2].min() - 0.5 > base[:, 2].max() + 0.5  # fill starts above the bed
