"""Initial particle configurations of a Scene, reproducible from its seed.

- 3D bottom ``rough-rcp``: a dense random packing of identical spheres, periodic in x, y and
  z, made by overlap relaxation of random points (:func:`dense_random_packing`); the spheres
  whose centres lie in a slab of the given thickness are kept and fixed (the paper's
  "cross-section of a random close packing"). A slab two diameters thick has no hole a
  flowing sphere can pass.
- 2D bottom ``regular-array``: fixed disks of diameter 2 d in a row, touching, so that flowing
  disks cannot slip (the paper's 2D bottom).
- Flowing particles: a loose random fill above the bottom (random sequential addition at
  packing fraction 0.3 in 3D, 0.4 in 2D), at rest; or read from a state file; or listed.

Every engine receives the same :class:`ParticleState`, so differences between engines come
from the engines alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagnold._lazy import cKDTree
from bagnold.scene import contact_physics
from bagnold.scene.model import Scene, SceneError
from bagnold.scene.state_file import read_state_csv

# Overlap tolerated between mobile particles of an input configuration (units of d): a state
# written by an engine carries contact overlaps of order mg depth/kn.
MAX_INPUT_OVERLAP = 0.05


@dataclass
class ParticleState:
    """Per-particle arrays; positions etc. are (N, 3), with y = 0 in 2D."""

    ids: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray
    diameters: np.ndarray
    fixed: np.ndarray

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])

    def masses(self, dimension: int, inertia: str) -> np.ndarray:
        return np.array(
            [contact_physics.sphere_mass(d, dimension, inertia) for d in self.diameters]
        )

    def moments_of_inertia(self, dimension: int, inertia: str) -> np.ndarray:
        m = self.masses(dimension, inertia)
        return np.array(
            [contact_physics.moment_of_inertia(mi, d, inertia) for mi, d in zip(m, self.diameters)]
        )

    @classmethod
    def concatenate(cls, parts: list[ParticleState]) -> ParticleState:
        parts = [p for p in parts if p.count]
        if not parts:
            return empty_state()
        state = cls(
            ids=np.arange(sum(p.count for p in parts), dtype=np.int64),
            positions=np.concatenate([p.positions for p in parts]),
            velocities=np.concatenate([p.velocities for p in parts]),
            angular_velocities=np.concatenate([p.angular_velocities for p in parts]),
            diameters=np.concatenate([p.diameters for p in parts]),
            fixed=np.concatenate([p.fixed for p in parts]),
        )
        return state


def empty_state() -> ParticleState:
    return _at_rest(np.zeros((0, 3)), np.zeros(0), fixed=False)


def _at_rest(positions: np.ndarray, diameters: np.ndarray, fixed: bool) -> ParticleState:
    n = positions.shape[0]
    return ParticleState(
        ids=np.arange(n, dtype=np.int64),
        positions=np.ascontiguousarray(positions, dtype=np.float64),
        velocities=np.zeros((n, 3)),
        angular_velocities=np.zeros((n, 3)),
        diameters=np.asarray(diameters, dtype=np.float64),
        fixed=np.full(n, fixed, dtype=bool),
    )


def regular_array_bottom(lx: float, diameter: float, spacing: float | None = None) -> ParticleState:
    """Row of fixed disks along x at z = 0; spacing rounded so that the row is periodic."""
    wanted = diameter if spacing is None else spacing
    n = max(1, int(round(lx / wanted)))
    pitch = lx / n
    x = (np.arange(n) + 0.5) * pitch
    pos = np.column_stack([x, np.zeros(n), np.zeros(n)])
    return _at_rest(pos, np.full(n, diameter), fixed=True)


def dense_random_packing(
    box: tuple[float, float, float],
    diameter: float,
    rng: np.random.Generator,
    packing_fraction: float = 0.62,
    overlap_tolerance: float = 0.01,
    max_sweeps: int = 20000,
) -> np.ndarray:
    """Centres of a dense random packing of equal spheres (disks, for a 2-long ``box``) in a
    fully periodic box.

    Random points are relaxed by moving every overlapping pair apart (each by half its overlap,
    along the line of centres) until the largest overlap is below ``overlap_tolerance`` d.
    This is the frictionless soft-sphere route to random close packing; at 0.62 it converges in
    a few hundred sweeps and leaves no crystalline order.
    """
    lengths = np.asarray(box, dtype=float)
    volume = float(np.prod(lengths))
    unit = np.pi * diameter**3 / 6.0 if len(lengths) == 3 else np.pi * diameter**2 / 4.0
    n = int(round(packing_fraction * volume / unit))
    pos = rng.uniform(0.0, 1.0, size=(n, len(lengths))) * lengths
    for _sweep in range(max_sweeps):
        tree = cKDTree(pos, boxsize=lengths)
        pairs = tree.query_pairs(diameter, output_type="ndarray")
        if pairs.size == 0:
            return pos
        delta = pos[pairs[:, 0]] - pos[pairs[:, 1]]
        delta -= lengths * np.round(delta / lengths)
        dist = np.linalg.norm(delta, axis=1)
        overlap = diameter - dist
        if overlap.max() < overlap_tolerance * diameter:
            return pos
        direction = delta / np.maximum(dist, 1e-12)[:, None]
        push = 0.5 * (overlap + 1e-3 * diameter)[:, None] * direction
        move = np.zeros_like(pos)
        np.add.at(move, pairs[:, 0], push)
        np.add.at(move, pairs[:, 1], -push)
        pos = np.mod(pos + move, lengths)
    raise RuntimeError(
        f"dense_random_packing: overlaps still above {overlap_tolerance} d after {max_sweeps} "
        f"sweeps at packing fraction {packing_fraction}"
    )


def rough_rcp_bottom(
    lx: float, ly: float, diameter: float, thickness: float, rng: np.random.Generator
) -> ParticleState:
    """Slab of ``thickness`` (centres in [0, thickness]) cut from a dense random packing."""
    height = thickness + 2.0 * diameter
    pos = dense_random_packing((lx, ly, height), diameter, rng)
    keep = pos[:, 2] < thickness
    slab = pos[keep]
    return _at_rest(slab, np.full(len(slab), diameter), fixed=True)


def random_fill(
    count: int,
    diameter: float,
    dimension: int,
    lx: float,
    ly: float,
    z_floor: float,
    packing_fraction: float,
    rng: np.random.Generator,
) -> ParticleState:
    """Random sequential addition of ``count`` non-overlapping particles above ``z_floor``
    (lowest centre height) at the given mean packing fraction; all at rest."""
    if count == 0:
        return empty_state()
    if dimension == 3:
        unit = np.pi * diameter**3 / 6.0
        height = count * unit / (packing_fraction * lx * ly)
        lengths = np.array([lx, ly, height])
    else:
        unit = np.pi * diameter**2 / 4.0
        height = count * unit / (packing_fraction * lx)
        lengths = np.array([lx, height])
    # cKDTree needs a periodic box in every dimension: pad z so that no image wraps.
    tree_box = lengths.copy()
    tree_box[-1] = 4.0 * height + 4.0 * diameter
    accepted = np.zeros((0, len(lengths)))
    attempts = 0
    while accepted.shape[0] < count:
        attempts += 1
        if attempts > 10000:
            raise SceneError(
                f"scene key [fill] packing_fraction = {packing_fraction}: random fill of "
                f"{count} particles did not fit; lower it"
            )
        batch = rng.uniform(0.0, 1.0, size=(max(64, 2 * (count - accepted.shape[0])),
                                             len(lengths))) * lengths
        if accepted.shape[0]:
            dist, _ = cKDTree(accepted, boxsize=tree_box).query(batch, k=1)
            batch = batch[dist >= diameter]
        if batch.shape[0] == 0:
            continue
        pairs = cKDTree(batch, boxsize=tree_box).query_pairs(diameter, output_type="ndarray")
        reject = np.zeros(batch.shape[0], dtype=bool)
        for a, b in pairs:  # greedy: keep the earlier of each conflicting pair
            if not reject[a]:
                reject[b] = True
        batch = batch[~reject]
        accepted = np.vstack([accepted, batch[: count - accepted.shape[0]]])
    accepted[:, -1] += z_floor
    if dimension == 3:
        pos = accepted
    else:
        pos = np.column_stack([accepted[:, 0], np.zeros(count), accepted[:, 1]])
    return _at_rest(pos, np.full(count, diameter), fixed=False)


def build_initial_state(scene: Scene) -> ParticleState:
    """The complete initial configuration of a scene (bottom + flowing particles)."""
    rng = np.random.Generator(np.random.PCG64(scene.seed))
    parts: list[ParticleState] = []
    b = scene.bottom
    if b.kind == "regular-array":
        parts.append(regular_array_bottom(scene.box.lx, b.diameter, b.spacing))
    elif b.kind == "rough-rcp":
        parts.append(rough_rcp_bottom(scene.box.lx, scene.box.ly, b.diameter, b.thickness, rng))
    bottom_top = max((float(np.max(p.positions[:, 2] + 0.5 * p.diameters)) for p in parts),
                     default=0.0)
    if b.kind == "regular-array":
        _check_array_gap(scene, parts[0])
    if b.kind == "rough-rcp":
        _check_rough_bottom_holes(scene, parts[0])

    if scene.fill.count:
        phi = scene.fill.packing_fraction or (0.3 if scene.dimension == 3 else 0.4)
        z_floor = bottom_top + 0.5 * scene.fill.diameter + 0.05 * scene.fill.diameter
        parts.append(random_fill(scene.fill.count, scene.fill.diameter, scene.dimension,
                                 scene.box.lx, scene.box.ly, z_floor, phi, rng))
    elif scene.state_file is not None:
        parts = [_state_from_file(scene)]  # a state file carries its own bottom
        read = parts[0]
        mobile = read.diameters[~read.fixed]
        if mobile.size:  # the dt bound of the particles actually read
            where = f"[init] state_file {scene.state_file!r}"
            scene.check_time_step(float(mobile.min()), where=where)
            speeds = np.linalg.norm(read.velocities[~read.fixed], axis=1)
            k = int(np.argmax(speeds))
            scene.check_step_displacement(
                float(speeds[k]), float(mobile.min()),
                f"{where} (id {int(read.ids[~read.fixed][k])})")
    elif scene.particles:
        p = scene.particles
        explicit = ParticleState(
            ids=np.arange(len(p), dtype=np.int64),
            positions=np.array([[q.x, q.y, q.z] for q in p], dtype=float),
            velocities=np.array([[q.vx, q.vy, q.vz] for q in p], dtype=float),
            angular_velocities=np.array([[q.wx, q.wy, q.wz] for q in p], dtype=float),
            diameters=np.array([q.diameter for q in p], dtype=float),
            fixed=np.array([q.fixed for q in p], dtype=bool),
        )
        parts.append(explicit)
    state = ParticleState.concatenate(parts) if len(parts) != 1 else parts[0]
    if scene.dimension == 2:
        _check_planar(state)
    check_no_overlaps(state, scene)
    check_above_bottom(state, scene)
    return state


def check_above_bottom(state: ParticleState, scene: Scene) -> None:
    """Refuse a flowing particle below or inside the bottom (the fixed particles), under
    gravity: one whose centre is below every fixed centre falls away from the bottom for
    ever, and one with a fixed particle straight above its centre (horizontal distance below
    that particle's radius) lies under the bottom's surface, where no flowing grain can have
    come from above. A grain resting in a hollow of a rough bottom has its supports beside
    and below it, never over its centre, so it passes."""
    fixed = state.fixed
    if scene.gravity.g == 0 or not np.any(fixed) or np.all(fixed):
        return
    mobile = np.nonzero(~fixed)[0]
    base = np.nonzero(fixed)[0]
    z = state.positions[:, 2]
    lowest = float(z[base].min())
    below = mobile[z[mobile] < lowest]
    if below.size:
        k = int(below[np.argmin(z[below])])
        raise SceneError(
            f"initial configuration: flowing particle id {int(state.ids[k])} at z = "
            f"{z[k]:.6g} is below the bottom (its lowest fixed centre is at z = {lowest:.6g}); "
            "under gravity it falls away for ever: place flowing particles above the bottom")
    lx, ly = scene.box.lx, scene.box.ly
    if scene.dimension == 3:
        plane = np.column_stack([np.mod(state.positions[:, 0], lx),
                                 np.mod(state.positions[:, 1], ly)])
        plane[plane[:, 0] >= lx, 0] = 0.0
        plane[plane[:, 1] >= ly, 1] = 0.0
        box: list[float] = [lx, ly]
    else:
        plane = np.column_stack([np.mod(state.positions[:, 0], lx), np.zeros(state.count)])
        plane[plane[:, 0] >= lx, 0] = 0.0
        box = [lx, 1.0]
    radius = 0.5 * float(state.diameters[base].max())
    pairs = cKDTree(plane[mobile], boxsize=box).sparse_distance_matrix(
        cKDTree(plane[base], boxsize=box), radius, output_type="ndarray")
    if pairs.size == 0:
        return
    rows, cols = mobile[pairs["i"]], base[pairs["j"]]
    covered = (pairs["v"] < 0.5 * state.diameters[cols]) & (z[cols] > z[rows])
    if np.any(covered):
        k = int(np.argmax(covered))
        row, j = int(rows[k]), int(cols[k])
        raise SceneError(
            f"initial configuration: flowing particle id {int(state.ids[row])} at z = "
            f"{z[row]:.6g} is inside the bottom: fixed particle id {int(state.ids[j])} lies "
            f"straight above its centre (at z = {z[j]:.6g}); place flowing particles above "
            "the bottom's surface")


def read_state_file(path: str | Path) -> ParticleState:
    """The particles of a ``final_state.csv``-style file (ValueError naming the file and the
    fault: missing columns, non-positive diameters, repeated ids)."""
    path = Path(path)
    cols = read_state_csv(path)
    state = ParticleState(
        ids=cols["id"],
        positions=np.column_stack([cols["x"], cols["y"], cols["z"]]),
        velocities=np.column_stack([cols["vx"], cols["vy"], cols["vz"]]),
        angular_velocities=np.column_stack([cols["wx"], cols["wy"], cols["wz"]]),
        diameters=cols["diameter"],
        fixed=cols["fixed"],
    )
    if np.any(state.diameters <= 0):
        raise ValueError(f"state file {path}: diameters must be > 0")
    if len(np.unique(state.ids)) != state.count:
        raise ValueError(f"state file {path}: ids are not unique")
    return state


def _state_from_file(scene: Scene) -> ParticleState:
    path = scene.resolve_path(scene.state_file or "")
    if not path.exists():
        raise SceneError(f"scene key [init] state_file = {scene.state_file!r}: file {path} "
                         "does not exist")
    try:
        return read_state_file(path)
    except ValueError as exc:
        raise SceneError(f"scene key [init] state_file = {scene.state_file!r}: {exc}") from None


def _check_planar(state: ParticleState) -> None:
    off = (np.abs(state.positions[:, 1]) > 0) | (np.abs(state.velocities[:, 1]) > 0)
    off |= np.any(np.abs(state.angular_velocities[:, [0, 2]]) > 0, axis=1)
    if np.any(off):
        i = int(np.argmax(off))
        raise SceneError(
            f"2D scene: particle id {int(state.ids[i])} has y, vy, wx or wz != 0; 2D motion is "
            "confined to the x-z plane (y = vy = wx = wz = 0)"
        )


def _check_array_gap(scene: Scene, bottom: ParticleState) -> None:
    if bottom.count < 2 or not scene.fill.count:
        return
    pitch = scene.box.lx / bottom.count
    gap = pitch - scene.bottom.diameter
    if gap >= scene.fill.diameter:
        raise SceneError(
            f"scene key [bottom] spacing = {scene.bottom.spacing!r}: the gap {gap:g} between "
            f"bottom particles lets flowing particles of diameter {scene.fill.diameter:g} fall "
            "through; it must be smaller than the flowing diameter"
        )


def _check_rough_bottom_holes(scene: Scene, bottom: ParticleState) -> None:
    """Refuse a rough bottom with a hole a flowing particle falls through.

    Seen from above, a flowing sphere of diameter d_f passes a bottom of spheres d_b where
    some point of the (periodic) x-y plane lies at least (d_b + d_f)/2 from every bottom
    centre. The largest such distance is sampled on a grid of spacing h = d_f/10: the grid
    maximum is a lower bound of the true one, so a hole found is a hole (no thick bottom is
    refused); one missed is short of passing by at most h/sqrt(2) = 0.07 d_f.
    """
    mobile = [p.diameter for p in scene.particles if not p.fixed]
    if scene.fill.count:
        mobile.append(scene.fill.diameter)
    if not mobile:
        return
    d_f, d_b = min(mobile), scene.bottom.diameter
    lx, ly = scene.box.lx, scene.box.ly
    pass_radius = 0.5 * (d_b + d_f)
    if bottom.count == 0:
        distance, where = math.inf, (0.0, 0.0)
    else:
        h = 0.1 * d_f
        gx = (np.arange(max(1, int(math.ceil(lx / h)))) + 0.5) * (lx / math.ceil(lx / h))
        gy = (np.arange(max(1, int(math.ceil(ly / h)))) + 0.5) * (ly / math.ceil(ly / h))
        grid = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        centres = np.mod(bottom.positions[:, :2], [lx, ly])
        dist, _ = cKDTree(centres, boxsize=[lx, ly]).query(grid, k=1)
        k = int(np.argmax(dist))
        distance, where = float(dist[k]), (float(grid[k, 0]), float(grid[k, 1]))
    if distance >= pass_radius:
        raise SceneError(
            f"scene key [bottom] thickness = {scene.bottom.thickness!r}: the rough bottom has a "
            f"hole at (x, y) = ({where[0]:.3g}, {where[1]:.3g}) that a flowing particle of "
            f"diameter {d_f:g} falls through (it is {distance:.3g} from every bottom centre, "
            f">= (d_b + d_f)/2 = {pass_radius:g}); make the bottom thicker (2 d has no hole)")


def check_no_overlaps(state: ParticleState, scene: Scene) -> None:
    """Refuse configurations whose mobile particles overlap (fixed-fixed overlaps allowed)."""
    if state.count < 2:
        return
    lx, ly = scene.box.lx, scene.box.ly
    pos = state.positions.copy()
    # mod of a tiny negative number rounds to L itself: wrap that to 0 (as the engine does)
    pos[:, 0] = np.mod(pos[:, 0], lx)
    pos[pos[:, 0] >= lx, 0] = 0.0
    if scene.dimension == 3:
        pos[:, 1] = np.mod(pos[:, 1], ly)
        pos[pos[:, 1] >= ly, 1] = 0.0
        zspan = np.ptp(pos[:, 2]) + 4.0 * state.diameters.max()
        box = np.array([lx, ly, zspan * 2 + 1.0])
    else:
        pos[:, 1] = 0.0
        zspan = np.ptp(pos[:, 2]) + 4.0 * state.diameters.max()
        box = np.array([lx, 1.0, zspan * 2 + 1.0])
    pos[:, 2] = pos[:, 2] - pos[:, 2].min()
    tree = cKDTree(pos, boxsize=box)
    pairs = tree.query_pairs(float(state.diameters.max()), output_type="ndarray")
    if pairs.size == 0:
        return
    i, j = pairs[:, 0], pairs[:, 1]
    delta = pos[i] - pos[j]
    delta -= box * np.round(delta / box)
    overlap = 0.5 * (state.diameters[i] + state.diameters[j]) - np.linalg.norm(delta, axis=1)
    mobile = ~(state.fixed[i] & state.fixed[j])
    bad = mobile & (overlap > MAX_INPUT_OVERLAP * np.minimum(state.diameters[i],
                                                              state.diameters[j]))
    if np.any(bad):
        k = int(np.argmax(np.where(bad, overlap, -np.inf)))
        if state.fixed[i[k]] != state.fixed[j[k]]:
            flowing, base = (i[k], j[k]) if state.fixed[j[k]] else (j[k], i[k])
            raise SceneError(
                f"initial configuration: flowing particle id {int(state.ids[flowing])} is "
                f"inside the bottom: it overlaps fixed particle id {int(state.ids[base])} by "
                f"{overlap[k]:.4g} d; mobile particles may overlap by at most "
                f"{MAX_INPUT_OVERLAP} d")
        raise SceneError(
            f"initial configuration: particles id {int(state.ids[i[k]])} and "
            f"id {int(state.ids[j[k]])} overlap by {overlap[k]:.4g} d; mobile particles may "
            f"overlap by at most {MAX_INPUT_OVERLAP} d"
        )
