"""Neighbour list against brute force after many rebuilds, wraps and re-sorts; contact
history survives all of them."""

from __future__ import annotations

import numpy as np

from bagnold.reference_engine import ReferenceEngine
from tests.reference_engine.chutes import chute_scene, settled_chute


def brute_force_touching(engine: ReferenceEngine, lx: float, ly: float) -> set[tuple[int, int]]:
    pos, d, fixed, ids = engine.positions, engine.diameters, engine.fixed, engine.ids
    pairs = set()
    n = len(d)
    for i in range(n):
        delta = pos[i] - pos
        delta[:, 0] -= lx * np.round(delta[:, 0] / lx)
        if ly > 0:
            delta[:, 1] -= ly * np.round(delta[:, 1] / ly)
        dist = np.linalg.norm(delta, axis=1)
        touching = np.nonzero(dist < 0.5 * (d[i] + d))[0]
        for j in touching:
            if j > i and not (fixed[i] and fixed[j]):
                pairs.add((int(min(ids[i], ids[j])), int(max(ids[i], ids[j]))))
    return pairs


def test_contacts_equal_brute_force_after_rebuilds_and_wraps() -> None:
    scene = chute_scene(3, "hertz", tilt=30.0, count=400, sort_every=2)
    engine = ReferenceEngine(scene)
    builds0 = engine._core.builds
    checked = 0
    for _ in range(6):
        engine.step(10000, record=True)
        c = engine.contacts()
        ids = engine.ids
        listed = {(int(min(ids[a], ids[b])), int(max(ids[a], ids[b])))
                  for a, b in zip(c["i"], c["j"])}
        assert listed == brute_force_touching(engine, scene.box.lx, scene.box.ly)
        checked += len(listed)
    assert checked > 500
    assert engine._core.builds - builds0 > 50  # many rebuilds (and re-sorts) happened
    # particles crossed the periodic boundary: wrapped positions stay in the box
    assert np.all((engine.positions[:, 0] >= 0) & (engine.positions[:, 0] < scene.box.lx + 1))


def test_history_survives_rebuilds_and_resorting() -> None:
    """Rebuilding every step and re-sorting at every build must give the same trajectory as
    rebuilding rarely: if history were lost or mismatched at a rebuild, F_t would jump."""
    results = []
    for skin, sort_every in ((0.02, 1), (0.8, 0)):
        engine = settled_chute(3, "hertz", 24.0, skin=skin, sort_every=sort_every)
        engine.step(2000)
        order = np.argsort(engine.ids)
        results.append((np.array(engine.velocities)[order], engine._core.builds))
    (v_often, builds_often), (v_rare, builds_rare) = results
    assert builds_often > 10 * builds_rare
    # Only the summation order differs (rounding ~1e-16, amplified by the dynamics over
    # 2000 steps); a lost history would change velocities by O(mu g dt) per step.
    np.testing.assert_allclose(v_often, v_rare, rtol=0, atol=1e-7)


def test_neighbor_list_holds_every_pair_within_cutoff_at_build() -> None:
    engine = settled_chute(2, "linear", 21.0)
    engine._core.rebuild()
    i, j = engine.neighbor_pairs()
    listed = {(int(a), int(b)) for a, b in zip(i, j)}
    pos, d, fixed = engine.positions, engine.diameters, engine.fixed
    lx, skin = engine.scene.box.lx, engine.scene.run.skin
    for a in range(len(d)):
        delta = pos[a] - pos
        delta[:, 0] -= lx * np.round(delta[:, 0] / lx)
        near = np.nonzero(np.linalg.norm(delta, axis=1) < 0.5 * (d[a] + d) + skin)[0]
        for b in near:
            if b > a and not (fixed[a] and fixed[b]):
                assert (a, int(b)) in listed
    assert not any(fixed[a] and fixed[b] for a, b in listed)  # fixed pairs never listed


def test_neighbor_list_is_the_same_for_every_thread_count() -> None:
    """Threads list blocks of rows that are joined in row order: the list (pairs and their
    order, which fixes the summation order of the forces) must not depend on the count."""
    lists = []
    for threads in (1, 2, 3):
        engine = settled_chute(3, "hertz", 24.0, threads=threads)
        assert engine.threads == threads
        engine._core.rebuild()
        i, j = engine.neighbor_pairs()
        lists.append((np.array(i), np.array(j)))
    assert len(lists[0][0]) > 1000
    for i, j in lists[1:]:
        assert np.array_equal(i, lists[0][0]) and np.array_equal(j, lists[0][1])


def test_threads_get_rows_of_even_pair_work_not_even_row_counts() -> None:
    """Rows are sorted by cell, z first: in a pile under gravity the lower rows are the
    compressed ones, with the most touching pairs, and the rough bottom's rows list no pair
    among themselves. The pair loop's threads are cut at each build for even estimated work,
    so thread 0 must take fewer rows than thread 1 where its rows hold more touching
    pairs, and the cuts must cover every row once, in order."""
    engine = settled_chute(3, "hertz", 24.0, threads=2)
    engine.step(200)
    rows = engine._core.thread_rows()
    n = len(engine.ids)
    assert rows[0] == 0 and rows[-1] == n and rows[0] < rows[1] < rows[2]
    i, j = (np.asarray(a) for a in engine.neighbor_pairs())
    pos, d = engine.positions, engine.diameters
    scene = engine.scene
    delta = pos[i] - pos[j]
    delta[:, 0] -= scene.box.lx * np.round(delta[:, 0] / scene.box.lx)
    delta[:, 1] -= scene.box.ly * np.round(delta[:, 1] / scene.box.ly)
    touching = np.linalg.norm(delta, axis=1) < 0.5 * (d[i] + d[j])
    lower = i < n // 2
    # the lower half of the rows holds more of the touching pairs ...
    assert touching[lower].sum() > 1.2 * touching[~lower].sum()
    # ... so the cut lies below the middle row, and the touching pairs split more evenly
    # than at the middle row
    cut = rows[1]
    assert cut < n // 2
    first = touching[i < cut].sum() / touching.sum()
    middle = touching[lower].sum() / touching.sum()
    assert abs(first - 0.5) < abs(middle - 0.5)
