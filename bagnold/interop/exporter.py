"""Export a run directory for the field's viewers: OVITO, ParaView, data-frame tools.

Contract: :func:`export_run` reads a run directory (:mod:`bagnold.rundir`) and writes, into
``out_dir`` (default ``RUN_DIR/export``), one of

``lammps-dump``
    ``snapshots.dump``: every snapshot as a frame of a LAMMPS ``dump custom`` text file with
    ``id type x y z vx vy vz omegax omegay omegaz diameter mass fixed`` (bagnold's ids;
    type 1 flowing, 2 fixed), periodic box bounds from the snapshot. 2D runs are written as
    LAMMPS writes them (``dimension 2``: the flow in the x-y plane), so that ``bagnold
    import`` and OVITO read them as a LAMMPS 2D dump. Positions outside the box are written
    as unwrapped ``xu yu zu``.
``extxyz``
    ``snapshots.extxyz``: extended XYZ (OVITO, ASE), one frame per snapshot with
    ``Lattice``, ``pbc``, ``Time``, ``Step`` and ``species pos velo omega diameter mass fixed``,
    in the paper's axes (x down the chute, z up).
``vtk``
    ``snapshot_<step>.vtu`` per snapshot (vertex cells, point data velocity, omega, diameter,
    radius, mass, fixed, id) written by ``meshio``, and ``snapshots.pvd``, the ParaView time
    series that opens them all. Steps are zero-padded to one width (10 digits, more when a
    step has more), so that file names sort as the steps do.

and, whatever the format, the depth profiles of ``bagnold analyze`` (``profiles.csv``) as
``profiles.csv`` and ``profiles.parquet`` (``pyarrow``) when the run has been analysed.
Values are copied exactly (17 significant digits in text); nothing is recomputed.
Snapshots are exported in step order (numeric, whatever their file names). An export into a
folder that holds an earlier export first removes the earlier VTU frames of its own naming
(``snapshot_<digits>.vtu``), so that no stale frame of another run stays beside the new ones;
every file is written atomically through :func:`bagnold.rundir.member_path` (a link or FIFO in
its place is refused, never written through).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from bagnold.adapters.lammps import to_engine_axes
from bagnold.rundir import (
    SNAPSHOT_DIR,
    Snapshot,
    list_snapshots,
    member_path,
    open_new_file,
    remove_member,
    replace_atomically,
)

EXPORT_FORMATS = ("lammps-dump", "extxyz", "vtk")
MOBILE_TYPE, FIXED_TYPE = 1, 2
PROFILES_FILE = "profiles.csv"
_FLOAT = "%.17g"
VTU_FRAME = re.compile(r"snapshot_\d+\.vtu")


class ExportError(ValueError):
    """A run directory that cannot be exported as asked (the message says which key)."""


def _box_z(snapshots: Sequence[Snapshot]) -> tuple[float, float]:
    """Non-periodic bounds that hold every particle of every snapshot, a diameter of margin."""
    low = min(float((s.positions[:, 2] - s.diameters / 2).min()) for s in snapshots)
    high = max(float((s.positions[:, 2] + s.diameters / 2).max()) for s in snapshots)
    return low - 1.0, high + 1.0


def _write_text(path: Path, write: Callable[[Any], None]) -> None:
    """Write ``path`` atomically: ``write(handle)`` into a new file, then renamed."""
    def into(tmp: Path) -> None:
        with open_new_file(tmp) as handle:
            write(handle)

    replace_atomically(path, into)


def _lammps_dump(snapshots: Sequence[Snapshot], path: Path) -> None:
    _write_text(path, lambda handle: _lammps_frames(snapshots, handle))


def _lammps_frames(snapshots: Sequence[Snapshot], handle: Any) -> None:
    z_low, z_high = _box_z(snapshots)
    for snap in snapshots:
        dim = snap.dimension
        pos = to_engine_axes(snap.positions, dim)
        vel = to_engine_axes(snap.velocities, dim)
        spin = to_engine_axes(snap.angular_velocities, dim)
        lx, ly = snap.box
        if dim == 3:
            bounds = [(0.0, lx), (0.0, ly), (z_low, z_high)]
            flags = "pp pp fm"
        else:  # LAMMPS 2D: the paper's z is the engine's y; engine z is the unit slab
            bounds = [(0.0, lx), (z_low, z_high), (-0.5, 0.5)]
            flags = "pp fm pp"
        periodic = [True, dim == 3, False] if dim == 3 else [True, False, True]
        inside = all(
            not periodic[a] or bool(np.all((pos[:, a] >= bounds[a][0])
                                           & (pos[:, a] < bounds[a][1])))
            for a in range(3)
        )
        names = "x y z" if inside else "xu yu zu"
        order = np.argsort(snap.ids, kind="stable")
        handle.write(f"ITEM: TIMESTEP\n{snap.step}\n")
        handle.write(f"ITEM: NUMBER OF ATOMS\n{snap.particle_count}\n")
        handle.write(f"ITEM: BOX BOUNDS {flags}\n")
        for lo, hi in bounds:
            handle.write(f"{lo!r} {hi!r}\n")
        handle.write(f"ITEM: ATOMS id type {names} vx vy vz omegax omegay omegaz "
                     "diameter mass fixed\n")
        types = np.where(snap.fixed, FIXED_TYPE, MOBILE_TYPE)
        table = np.column_stack([pos, vel, spin, snap.diameters, snap.masses])[order]
        for k, row in zip(order, table):
            numbers = " ".join(_FLOAT % v for v in row)
            handle.write(f"{int(snap.ids[k])} {types[k]} {numbers} "
                         f"{int(snap.fixed[k])}\n")


def _extxyz(snapshots: Sequence[Snapshot], path: Path) -> None:
    _write_text(path, lambda handle: _extxyz_frames(snapshots, handle))


def _extxyz_frames(snapshots: Sequence[Snapshot], handle: Any) -> None:
    z_low, z_high = _box_z(snapshots)
    for snap in snapshots:
        lx, ly = snap.box
        ly_cell = ly if snap.dimension == 3 else 1.0
        lattice = f"{lx!r} 0 0 0 {ly_cell!r} 0 0 0 {z_high - z_low!r}"
        pbc = "T T F" if snap.dimension == 3 else "T F F"
        handle.write(f"{snap.particle_count}\n")
        handle.write(
            f'Lattice="{lattice}" Origin="0 0 {z_low!r}" pbc="{pbc}" Time={snap.time!r} '
            f"Step={snap.step} tilt_deg={snap.tilt_deg!r} gravity={snap.gravity!r} "
            f"Properties=species:S:1:pos:R:3:velo:R:3:omega:R:3:diameter:R:1:mass:R:1:"
            f"fixed:I:1:id:I:1\n")
        order = np.argsort(snap.ids, kind="stable")
        for k in order:
            species = "Fixed" if snap.fixed[k] else "Grain"
            numbers = " ".join(_FLOAT % v for v in (*snap.positions[k], *snap.velocities[k],
                                                     *snap.angular_velocities[k],
                                                     snap.diameters[k], snap.masses[k]))
            handle.write(f"{species} {numbers} {int(snap.fixed[k])} {int(snap.ids[k])}\n")


def vtu_name(step: int, width: int = 10) -> str:
    """``snapshot_<step>.vtu``, the step zero-padded to ``width`` digits."""
    return f"snapshot_{step:0{width}d}.vtu"


def _vtk(snapshots: Sequence[Snapshot], out: Path) -> list[Path]:
    import meshio

    for old in sorted(out.glob("snapshot_*.vtu")):  # an earlier export's frames
        if VTU_FRAME.fullmatch(old.name):
            remove_member(out, old.name)
    width = max([10] + [len(str(snap.step)) for snap in snapshots])
    written = []
    entries = []
    for snap in snapshots:
        n = snap.particle_count
        mesh = meshio.Mesh(
            points=np.asarray(snap.positions, dtype=np.float64),
            cells=[("vertex", np.arange(n, dtype=np.int64).reshape(n, 1))],
            point_data={
                "velocity": np.asarray(snap.velocities, dtype=np.float64),
                "omega": np.asarray(snap.angular_velocities, dtype=np.float64),
                "diameter": np.asarray(snap.diameters, dtype=np.float64),
                "radius": 0.5 * np.asarray(snap.diameters, dtype=np.float64),
                "mass": np.asarray(snap.masses, dtype=np.float64),
                "fixed": snap.fixed.astype(np.int32),
                "id": np.asarray(snap.ids, dtype=np.int64),
            },
        )
        name = vtu_name(snap.step, width)
        path = member_path(out, name)
        replace_atomically(path, lambda tmp, mesh=mesh: meshio.write(tmp, mesh,
                                                                    file_format="vtu"))
        written.append(path)
        entries.append(f'    <DataSet timestep="{snap.time!r}" group="" part="0" '
                       f"file={quoteattr(name)}/>")
    pvd = member_path(out, "snapshots.pvd")
    _write_text(pvd, lambda handle: handle.write(
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
        "  <Collection>\n" + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n"))
    return [pvd, *written]


def _profiles(run_dir: Path, out: Path) -> list[Path]:
    source = run_dir / PROFILES_FILE
    if not source.exists():
        return []
    import pandas as pd

    data = member_path(run_dir, PROFILES_FILE).read_bytes()
    table = pd.read_csv(source)
    csv_path = member_path(out, PROFILES_FILE)
    if csv_path.resolve() != source.resolve():
        _write_text(csv_path, lambda handle: handle.write(data.decode()))
    parquet_path = member_path(out, "profiles.parquet")
    replace_atomically(parquet_path, lambda tmp: table.to_parquet(tmp, engine="pyarrow",
                                                                  index=False))
    return [csv_path, parquet_path]


def export_run(run_dir: str | Path, fmt: str, out_dir: str | Path | None = None
               ) -> dict[str, Any]:
    """Export the snapshots of ``run_dir`` as ``fmt`` (one of :data:`EXPORT_FORMATS`), and its
    profiles if analysed; returns ``{"files": [...], "snapshots": n, "profiles": bool}``."""
    run_dir = Path(run_dir)
    if fmt not in EXPORT_FORMATS:
        raise ExportError(f"format = {fmt!r}; allowed values are {list(EXPORT_FORMATS)}")
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {str(run_dir)!r} does not exist")
    if not list_snapshots(run_dir):
        raise ExportError(f"run_dir = {str(run_dir)!r} holds no snapshots in {SNAPSHOT_DIR}/; "
                          "nothing to export")
    snapshots = sorted((Snapshot.load(p) for p in list_snapshots(run_dir)),
                       key=lambda snap: snap.step)  # numeric: names of steps >= 1e10 are longer
    if out_dir is None:
        out = member_path(run_dir, "export", directory=True)  # a planted link is refused
    else:
        out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if fmt == "lammps-dump":
        files = [member_path(out, "snapshots.dump")]
        _lammps_dump(snapshots, files[0])
    elif fmt == "extxyz":
        files = [member_path(out, "snapshots.extxyz")]
        _extxyz(snapshots, files[0])
    else:
        files = _vtk(snapshots, out)
    profiles = _profiles(run_dir, out)
    return {"files": [str(f) for f in files + profiles], "snapshots": len(snapshots),
            "profiles": bool(profiles)}
