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
    ``snapshots.extxyz``: extended XYZ that ``ase.io.read(path, index=":")`` and OVITO read,
    one frame per snapshot, in the paper's axes (x down the chute, z up), particles in id
    order. Columns ``species pos velo omega diameter mass fixed id radius type``: ``species``
    is a stand-in element that readers require, not chemistry (``H`` flowing, ``He`` fixed;
    ``type`` 1 and 2 say the same), ``radius`` is diameter / 2. Comment line: ``Lattice``
    (the box: L_x, L_y and the z extent of :func:`_box_z`; a 2D run's y is a unit slab
    around y = 0), ``Origin``, ``pbc`` (``"T T F"`` in 3D, ``"T F F"`` in 2D), ``Time``
    (:func:`exact_times`), ``Step``, ``dimension``, ``tilt_deg``, ``gravity``.
``vtk``
    ``snapshot_<step>.vtu`` per snapshot (vertex cells, point data velocity, omega, diameter,
    radius, mass, fixed, id, type) written by ``meshio``, with VTK field data
    (:data:`FRAME_FIELDS`: ``box_origin``, ``box_lengths``, ``periodic`` per axis as 1 or 0,
    ``dimension``, ``tilt_deg``, ``gravity``, ``step``, ``TimeValue``); ``box.vtu``, the box
    outline (8 corners, 12 line cells, field data :data:`BOX_FIELDS`); and ``snapshots.pvd``,
    the ParaView time series of the frames, its ``timestep`` values those of
    :func:`exact_times`. Steps are zero-padded to one width
    (10 digits, more when a step has more), so that file names sort as the steps do.

and, whatever the format, the depth profiles of ``bagnold analyze`` (``profiles.csv``) as
``profiles.csv`` and ``profiles.parquet`` (``pyarrow``) when the run has been analysed.
Values are copied exactly (17 significant digits in text); nothing is recomputed but
``radius`` (diameter / 2) and the time (:func:`exact_times`).
Snapshots are exported in step order (numeric, whatever their file names). An export into a
folder that holds an earlier export first removes the earlier VTU frames of its own naming
(``snapshot_<digits>.vtu``), so that no stale frame of another run stays beside the new ones;
every file is written atomically through :func:`bagnold.rundir.member_path` (a link or FIFO in
its place is refused, never written through).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from bagnold.adapters.lammps import to_engine_axes
from bagnold.rundir import (
    SNAPSHOT_DIR,
    Snapshot,
    UnsafePathError,
    list_snapshots,
    member_path,
    open_new_file,
    read_summary,
    remove_member,
    replace_atomically,
)

EXPORT_FORMATS = ("lammps-dump", "extxyz", "vtk")
MOBILE_TYPE, FIXED_TYPE = 1, 2
PROFILES_FILE = "profiles.csv"
_FLOAT = "%.17g"
VTU_FRAME = re.compile(r"snapshot_\d+\.vtu")
BOX_FILE = "box.vtu"
# extended XYZ needs element symbols: stand-ins, documented in docs/interop.md
SPECIES = {MOBILE_TYPE: "H", FIXED_TYPE: "He"}
BOX_FIELDS = ("box_origin", "box_lengths", "periodic", "dimension", "tilt_deg", "gravity")
FRAME_FIELDS = (*BOX_FIELDS, "step", "TimeValue")
TIME_AGREEMENT = 1e-6  # relative: step * dt replaces a recorded time only as close as this


class ExportError(ValueError):
    """A run directory that cannot be exported as asked (the message says which key)."""


def _box_z(snapshots: Sequence[Snapshot]) -> tuple[float, float]:
    """Non-periodic bounds that hold every particle of every snapshot, a diameter of margin."""
    low = min(float((s.positions[:, 2] - s.diameters / 2).min()) for s in snapshots)
    high = max(float((s.positions[:, 2] + s.diameters / 2).max()) for s in snapshots)
    return low - 1.0, high + 1.0


@dataclass(frozen=True)
class ExportBox:
    """The box an export draws: ``origin + [0, lengths]`` per axis, ``periodic`` per axis.

    3D: x and y periodic (L_x, L_y), z free. 2D (positions ``(x, 0, z)``, z up): x periodic,
    y a unit slab around 0, z free. The free z extent is :func:`_box_z`.
    """

    origin: tuple[float, float, float]
    lengths: tuple[float, float, float]
    periodic: tuple[bool, bool, bool]

    @classmethod
    def of(cls, snap: Snapshot, z_bounds: tuple[float, float]) -> ExportBox:
        z_low, z_high = z_bounds
        lx, ly = (float(v) for v in snap.box)
        if snap.dimension == 3:
            return cls((0.0, 0.0, z_low), (lx, ly, z_high - z_low), (True, True, False))
        return cls((0.0, -0.5, z_low), (lx, 1.0, z_high - z_low), (True, False, False))

    def corners(self) -> np.ndarray:
        """The 8 corners, corner ``k`` at ``origin + lengths * bits(k)`` (x the lowest bit)."""
        bits = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], dtype=np.float64)
        return np.asarray(self.origin) + bits * np.asarray(self.lengths)

    def edges(self) -> np.ndarray:
        """The 12 edges as pairs of :meth:`corners` indices."""
        return np.array([(k, k | (1 << a)) for a in range(3) for k in range(8)
                         if not k & (1 << a)], dtype=np.int64)


def _summary_dt(run_dir: Path) -> float | None:
    """``summary.json``'s dt when it is a positive finite number; None when there is none.

    A link or FIFO in its place is refused (:class:`UnsafePathError`), never read.
    """
    try:
        dt = read_summary(run_dir).get("dt")
    except UnsafePathError:
        raise
    except (FileNotFoundError, ValueError):
        return None
    if isinstance(dt, bool) or not isinstance(dt, (int, float)):
        return None
    return float(dt) if math.isfinite(dt) and dt > 0 else None


def exact_time(step: int, dt: float) -> float:
    """``step * dt`` rounded once: the float nearest the product of ``step`` and the decimal
    that ``repr(dt)`` writes (``5000 * 1e-4`` is 0.5, ``3 * 0.1`` is 0.3)."""
    return float(Fraction(int(step)) * Fraction(repr(float(dt))))


def exact_times(snapshots: Sequence[Snapshot], dt: float | None) -> list[float]:
    """Each snapshot's time as :func:`exact_time` of its step and the run's dt, where that
    agrees with the recorded time to :data:`TIME_AGREEMENT` (relative; an engine that
    accumulates ``t += dt`` records 0.49999999999996125 for 0.5); otherwise, or without a
    dt, the recorded time as it is."""
    times = []
    for snap in snapshots:
        recorded = float(snap.time)
        if dt is None:
            times.append(recorded)
            continue
        exact = exact_time(snap.step, dt)
        close = abs(exact - recorded) <= TIME_AGREEMENT * max(abs(exact), dt)
        times.append(exact if close else recorded)
    return times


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


def _extxyz(snapshots: Sequence[Snapshot], times: Sequence[float], path: Path) -> None:
    _write_text(path, lambda handle: _extxyz_frames(snapshots, times, handle))


def _floats(values: Any) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _extxyz_frames(snapshots: Sequence[Snapshot], times: Sequence[float], handle: Any
                   ) -> None:
    z_bounds = _box_z(snapshots)
    for snap, time in zip(snapshots, times):
        box = ExportBox.of(snap, z_bounds)
        lattice = _floats(np.diag(box.lengths))
        pbc = " ".join("T" if p else "F" for p in box.periodic)
        handle.write(f"{snap.particle_count}\n")
        handle.write(
            f'Lattice="{lattice}" Origin="{_floats(box.origin)}" pbc="{pbc}" Time={time!r} '
            f"Step={int(snap.step)} dimension={int(snap.dimension)} "
            f"tilt_deg={float(snap.tilt_deg)!r} gravity={float(snap.gravity)!r} "
            f"Properties=species:S:1:pos:R:3:velo:R:3:omega:R:3:diameter:R:1:mass:R:1:"
            f"fixed:I:1:id:I:1:radius:R:1:type:I:1\n")
        order = np.argsort(snap.ids, kind="stable")
        for k in order:
            kind = FIXED_TYPE if snap.fixed[k] else MOBILE_TYPE
            numbers = " ".join(_FLOAT % v for v in (*snap.positions[k], *snap.velocities[k],
                                                     *snap.angular_velocities[k],
                                                     snap.diameters[k], snap.masses[k]))
            radius = _FLOAT % (0.5 * float(snap.diameters[k]))
            handle.write(f"{SPECIES[kind]} {numbers} {int(snap.fixed[k])} {int(snap.ids[k])} "
                         f"{radius} {kind}\n")


def vtu_name(step: int, width: int = 10) -> str:
    """``snapshot_<step>.vtu``, the step zero-padded to ``width`` digits."""
    return f"snapshot_{step:0{width}d}.vtu"


def _box_fields(snap: Snapshot, box: ExportBox) -> dict[str, np.ndarray]:
    """The field data :data:`BOX_FIELDS` of a frame and of the box outline."""
    return {
        "box_origin": np.asarray(box.origin, dtype=np.float64),
        "box_lengths": np.asarray(box.lengths, dtype=np.float64),
        "periodic": np.asarray(box.periodic, dtype=np.int32),
        "dimension": np.asarray([snap.dimension], dtype=np.int32),
        "tilt_deg": np.asarray([snap.tilt_deg], dtype=np.float64),
        "gravity": np.asarray([snap.gravity], dtype=np.float64),
    }


def _field_data_xml(fields: dict[str, np.ndarray]) -> str:
    """A VTK XML ``<FieldData>`` element, ASCII (floats as ``repr``: read back exactly)."""
    arrays = []
    for name, values in fields.items():
        if values.dtype.kind == "f":
            kind, text = "Float64", _floats(values)
        else:
            kind, text = ("Int64" if values.dtype.itemsize == 8 else "Int32",
                          " ".join(str(int(v)) for v in values))
        arrays.append(f'<DataArray type="{kind}" Name={quoteattr(name)} '
                      f'NumberOfTuples="{values.size}" format="ascii">{text}</DataArray>')
    return "<FieldData>\n" + "\n".join(arrays) + "\n</FieldData>\n"


def _write_vtu(path: Path, mesh: Any, fields: dict[str, np.ndarray]) -> None:
    """``mesh`` as VTU through meshio (which writes no field data), then ``fields`` as the
    grid's ``<FieldData>``; atomic, through :func:`open_new_file`."""
    import meshio

    def write(tmp: Path) -> None:
        meshio.write(tmp, mesh, file_format="vtu")
        text = tmp.read_text()
        grid = "<UnstructuredGrid>\n"
        if text.count(grid) != 1:
            raise ExportError(f"meshio wrote {path.name} without one {grid.strip()} element")
        text = text.replace(grid, grid + _field_data_xml(fields))
        with open_new_file(tmp) as handle:
            handle.write(text)

    replace_atomically(path, write)


def _vtk(snapshots: Sequence[Snapshot], times: Sequence[float], out: Path) -> list[Path]:
    import meshio

    for old in sorted(out.glob("snapshot_*.vtu")):  # an earlier export's frames
        if VTU_FRAME.fullmatch(old.name):
            remove_member(out, old.name)
    width = max([10] + [len(str(snap.step)) for snap in snapshots])
    z_bounds = _box_z(snapshots)
    written = []
    entries = []
    for snap, time in zip(snapshots, times):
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
                "type": np.where(snap.fixed, FIXED_TYPE, MOBILE_TYPE).astype(np.int32),
            },
        )
        fields = {**_box_fields(snap, ExportBox.of(snap, z_bounds)),
                  "step": np.asarray([snap.step], dtype=np.int64),
                  "TimeValue": np.asarray([time], dtype=np.float64)}
        name = vtu_name(snap.step, width)
        path = member_path(out, name)
        _write_vtu(path, mesh, fields)
        written.append(path)
        entries.append(f"    <DataSet timestep={quoteattr(repr(float(time)))} group=\"\" "
                       f'part="0" file={quoteattr(name)}/>')
    last = snapshots[-1]
    box = ExportBox.of(last, z_bounds)
    outline = meshio.Mesh(points=box.corners(), cells=[("line", box.edges())])
    box_path = member_path(out, BOX_FILE)
    _write_vtu(box_path, outline, _box_fields(last, box))
    pvd = member_path(out, "snapshots.pvd")
    _write_text(pvd, lambda handle: handle.write(
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
        "  <Collection>\n" + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n"))
    return [pvd, box_path, *written]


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
        _extxyz(snapshots, exact_times(snapshots, _summary_dt(run_dir)), files[0])
    else:
        files = _vtk(snapshots, exact_times(snapshots, _summary_dt(run_dir)), out)
    profiles = _profiles(run_dir, out)
    return {"files": [str(f) for f in files + profiles], "snapshots": len(snapshots),
            "profiles": bool(profiles)}
