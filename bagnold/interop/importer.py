"""Import LAMMPS and LIGGGHTS text dumps into a run directory.

Contract: :func:`import_dumps` takes per-atom ``dump custom`` files (one or several, one or many
frames each, columns in any order) and, optionally, per-contact ``dump local`` files, plus the
:class:`ImportSettings` a dump cannot carry; it writes a run directory (:mod:`bagnold.rundir`)
that ``bagnold analyze`` reads::

    RUN_DIR/
      scene.toml          the scene of the imported run ([init] state_file = initial_state.csv)
      initial_state.csv   the first frame, so that the run can be continued with any engine
      summary.json        engine = the writer of the dumps, source = "import", the files read,
                          the unit checks, contact_data ("local dump" | "absent")
      series.csv          one row per atom frame (energies, mean velocities, overlaps, contacts)
      snapshots/          one Snapshot per frame (per frame with contact data, if given)
      final_state.csv     the last frame

Per-atom columns (LAMMPS names): ``id``; ``type`` (needed when any type is the fixed base);
positions ``x y z`` or unwrapped ``xu yu zu`` or scaled ``xs ys zs`` (``ix iy iz`` image flags
are applied to ``x``); ``vx vy vz``; ``omegax omegay omegaz`` or ``angmomx angmomy angmomz``
(turned into spins with the scene's moment of inertia); ``radius`` or ``diameter``; ``mass``
(optional, checked). The box and its periodicity come from each frame's ``ITEM: BOX BOUNDS``.

Contact columns are named by role, in the order of the local dump's columns: ``i``, ``j``
(atom ids), ``fx fy fz`` (force on ``i`` exerted by ``j``, or its normal part), ``ftx fty ftz``
(tangential part, added when given) and ``-`` for a column to skip. Defaults: ``i j fx fy fz
ftx fty ftz`` for eight columns (LAMMPS ``compute property/local patom1 patom2`` and ``compute
pair/local fx fy fz p1 p2 p3`` of ``gran/*/history``), ``i j fx fy fz`` for five; LIGGGHTS
``compute pair/gran/local id force`` dumped whole is ``i j - fx fy fz``.

Reduced units (d = m = g = 1) are checked: the flowing particles' mean diameter must be within
``diameter_tolerance`` of 1, and a ``mass`` column must equal the scene's mass of each flowing
particle's diameter (d^3, or d^2 for 2D disks). Nothing is rescaled. 2D dumps may hold the
flow in LAMMPS's x-y plane (``dimension 2``; mapped to the paper's x-z plane as the adapters
do) or already in the x-z plane. Without contact data the stress of the analysis is kinetic
only; the summary says so and ``bagnold analyze`` repeats it in bulk.json.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.adapters.base import (
    AtomFrame,
    ContactFrame,
    EngineRunError,
    ParticleTable,
    build_snapshot,
    series_row,
)
from bagnold.adapters.lammps import from_engine_axes, read_dump_blocks
from bagnold.provenance import provenance
from bagnold.rundir import (
    RunDirectory,
    RunSummary,
    SeriesWriter,
    state_hash,
    write_final_state,
    write_snapshot,
    write_summary,
)
from bagnold.scene import ParticleState, Scene, SceneError, load_scene
from bagnold.scene.contact_physics import moment_of_inertia, sphere_mass
from bagnold.scene.model import check_name

CONTACT_ROLES = ("i", "j", "fx", "fy", "fz", "ftx", "fty", "ftz", "-")
DEFAULT_CONTACT_COLUMNS = {
    8: ("i", "j", "fx", "fy", "fz", "ftx", "fty", "ftz"),
    5: ("i", "j", "fx", "fy", "fz"),
}
WRITERS = ("lammps", "liggghts")
INITIAL_STATE = "initial_state.csv"
# Dumps print at least 6 significant digits (the engines' default %g): radius and mass are each
# rounded to 5e-6 relative, d^3 to 1.5e-5. Wrong densities (1 instead of 6/pi: -48 %) or d^2
# against d^3 (5 % at d = 0.95) are far outside.
MASS_RELATIVE_TOLERANCE = 1e-4


class DumpImportError(ValueError):
    """A dump that cannot be imported: the message names the file, the key and the value."""


@dataclass(frozen=True)
class ImportSettings:
    """What a dump cannot say about its run.

    ``fixed_types``: the atom types of the fixed base (``()``: every particle flows).
    ``scene_file``: a scene TOML giving dimension, tilt, g, law, contact constants and dt;
    the other fields override it where given. Without a scene file ``tilt_deg``, ``dt`` and
    ``law`` are required; ``gravity`` defaults to 1 and ``dimension`` to what the positions
    show (a constant coordinate means 2D).
    """

    fixed_types: tuple[int, ...]
    tilt_deg: float | None = None
    gravity: float | None = None
    dt: float | None = None
    law: str | None = None
    dimension: int | None = None
    scene_file: Path | None = None
    contact_columns: tuple[str, ...] | None = None
    writer: str = "lammps"
    diameter_tolerance: float = 0.1
    name: str = "imported"


@dataclass
class _Frame:
    """One per-atom block of a dump, in the paper's axes."""

    step: int
    ids: np.ndarray
    types: np.ndarray | None
    positions: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray | None  # None: the dump has spins as angmom, see below
    angular_momenta: np.ndarray | None
    diameters: np.ndarray
    masses: np.ndarray | None
    box: _Box


@dataclass(frozen=True)
class _Box:
    bounds: np.ndarray  # (3, 2) lo, hi in the dump's axes
    periodic: tuple[bool, bool, bool]
    source: str = ""

    @property
    def lengths(self) -> np.ndarray:
        return self.bounds[:, 1] - self.bounds[:, 0]


@dataclass
class _Report:
    """What the import found, for summary.json."""

    files: list[str] = field(default_factory=list)
    contact_files: list[str] = field(default_factory=list)
    duplicate_frames: int = 0
    duplicate_contacts: int = 0
    unmatched_contact_steps: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- dump reading


def read_box_headers(path: Path) -> dict[int, _Box]:
    """``ITEM: BOX BOUNDS`` of every frame of a text dump, by step (orthogonal boxes only)."""
    boxes: dict[int, _Box] = {}
    step: int | None = None
    with Path(path).open() as handle:
        lines = iter(handle)
        for line in lines:
            if line.startswith("ITEM: TIMESTEP"):
                try:
                    step = int(next(lines).split()[0])
                except (StopIteration, ValueError, IndexError):
                    break
            elif line.startswith("ITEM: BOX BOUNDS") and step is not None:
                words = line.split()[3:]
                if any(w in ("xy", "xz", "yz") for w in words):
                    raise DumpImportError(f"{path}: step {step} has a triclinic box "
                                          f"({line.strip()!r}); only orthogonal boxes can be "
                                          "imported")
                flags = (words + ["pp", "pp", "pp"])[:3]
                try:
                    bounds = np.array([[float(v) for v in next(lines).split()[:2]]
                                       for _ in range(3)])
                except (StopIteration, ValueError):
                    break
                boxes[step] = _Box(bounds, tuple(f == "pp" for f in flags), line.strip())
    return boxes


def _column(col: dict[str, int], names: Sequence[str]) -> str | None:
    return next((n for n in names if n in col), None)


def _frames_of_file(path: Path) -> Iterator[_Frame]:
    boxes = read_box_headers(path)
    for step, columns, data in read_dump_blocks(path):
        if not columns or "id" not in columns:
            raise DumpImportError(f"{path}: step {step} has columns {columns}; a per-atom "
                                  "dump custom with at least id, x y z, vx vy vz and radius "
                                  "or diameter is needed")
        box = boxes.get(step)
        if box is None:
            raise DumpImportError(f"{path}: step {step} has no ITEM: BOX BOUNDS")
        yield _parse_frame(path, step, columns, data, box)


def _parse_frame(path: Path, step: int, columns: list[str], data: np.ndarray,
                 box: _Box) -> _Frame:
    col = {name: k for k, name in enumerate(columns)}
    if not np.all(np.isfinite(data)):
        raise DumpImportError(f"{path}: step {step} holds non-finite numbers (nan or inf)")

    def need(options: Sequence[str], what: str) -> str:
        found = _column(col, options)
        if found is None:
            raise DumpImportError(f"{path}: step {step} has no {what} column (one of "
                                  f"{list(options)}); columns are {columns}")
        return found

    positions = np.empty((data.shape[0], 3))
    for axis, name in enumerate("xyz"):
        key = need((f"{name}u", name, f"{name}s"), f"{name} position")
        values = data[:, col[key]]
        lo, length = box.bounds[axis, 0], box.lengths[axis]
        if key == f"{name}s":
            values = lo + values * length
        elif key == name and f"i{name}" in col:
            values = values + data[:, col[f"i{name}"]] * length
        positions[:, axis] = values
    velocities = np.column_stack([data[:, col[need((f"v{a}",), f"v{a}")]] for a in "xyz"])
    spins = momenta = None
    if all(f"omega{a}" in col for a in "xyz"):
        spins = np.column_stack([data[:, col[f"omega{a}"]] for a in "xyz"])
    elif all(f"angmom{a}" in col for a in "xyz"):
        momenta = np.column_stack([data[:, col[f"angmom{a}"]] for a in "xyz"])
    size = need(("diameter", "radius"), "particle size")
    diameters = data[:, col[size]] * (2.0 if size == "radius" else 1.0)
    if np.any(diameters <= 0):
        bad = int(np.argmin(diameters))
        raise DumpImportError(f"{path}: step {step}: {size} = {data[bad, col[size]]:g} of atom "
                              f"{int(data[bad, col['id']])}; must be > 0")
    return _Frame(
        step=step,
        ids=data[:, col["id"]].astype(np.int64),
        types=data[:, col["type"]].astype(np.int64) if "type" in col else None,
        positions=positions,
        velocities=velocities,
        angular_velocities=spins,
        angular_momenta=momenta,
        diameters=diameters,
        masses=data[:, col["mass"]] if "mass" in col else None,
        box=box,
    )


def _all_frames(paths: Sequence[Path], report: _Report) -> Iterator[_Frame]:
    """Frames of all files in step order; a step seen twice (a restart) is read once."""
    ordered = []
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"dump file {str(path)!r} does not exist")
        first = next(read_dump_blocks(path), None)
        if first is None:
            raise DumpImportError(f"{path}: no complete dump frame (ITEM: TIMESTEP ... "
                                  "ITEM: ATOMS ...) found")
        ordered.append((first[0], path))
        report.files.append(str(path))
    ordered.sort(key=lambda item: item[0])
    last = -1
    for _, path in ordered:
        for frame in _frames_of_file(path):
            if frame.step <= last:
                report.duplicate_frames += frame.step == last
                if frame.step < last:
                    raise DumpImportError(f"{path}: step {frame.step} comes after step {last}; "
                                          "frames must go forward in time")
                continue
            last = frame.step
            yield frame


# ----------------------------------------------------------------------------- geometry


def _plane_of_2d(frame: _Frame, path_hint: str) -> str:
    """Where a 2D dump holds the flow: ``"xy"`` (LAMMPS dimension 2) or ``"xz"``."""
    spread = np.ptp(frame.positions, axis=0)
    if spread[2] == 0.0:
        return "xy"
    if spread[1] == 0.0:
        return "xz"
    raise DumpImportError(f"{path_hint}: a 2D import needs one constant coordinate (z for "
                          f"LAMMPS dimension 2, or y), but y spans {spread[1]:g} and z "
                          f"{spread[2]:g}; is this a 3D dump (dimension = 3)?")


def _infer_dimension(frame: _Frame) -> int:
    spread = np.ptp(frame.positions, axis=0)
    return 2 if (spread[1] == 0.0 or spread[2] == 0.0) else 3


def _to_paper_axes(vectors: np.ndarray, plane: str) -> np.ndarray:
    """Dump axes to the paper's: LAMMPS 2D (x-y plane) as the adapters map it, else as is."""
    return from_engine_axes(vectors, 2) if plane == "xy" else np.asarray(vectors, dtype=float)


def _lateral_box(frame: _Frame, dimension: int, plane: str, hint: str) -> tuple[float, float]:
    """(lx, ly) of the paper's axes, refusing boxes that are not periodic along the flow."""
    box = frame.box
    lateral = [0] if dimension == 2 else [0, 1]
    for axis in lateral:
        if not box.periodic[axis]:
            raise DumpImportError(f"{hint}: box axis {'xyz'[axis]} is not periodic "
                                  f"({box.source!r}); a chute is periodic along x (and y in 3D)")
    lx = float(box.lengths[0])
    ly = float(box.lengths[1]) if dimension == 3 else 0.0
    return lx, ly


# ----------------------------------------------------------------------------- units


def _check_reduced_units(frame: _Frame, fixed: np.ndarray, dimension: int, inertia: str,
                         tolerance: float, hint: str) -> dict[str, Any]:
    mobile = ~fixed
    if not np.any(mobile):
        raise DumpImportError(f"{hint}: every particle is of a fixed type; nothing flows")
    mean_d = float(np.mean(frame.diameters[mobile]))
    if abs(mean_d - 1.0) > tolerance:
        raise DumpImportError(
            f"{hint}: the flowing particles' mean diameter is {mean_d:.6g} (range "
            f"{frame.diameters[mobile].min():.6g} to {frame.diameters[mobile].max():.6g}); "
            f"bagnold works in reduced units with d = 1 and accepts |mean d - 1| <= "
            f"{tolerance:g}: rescale the run (e.g. LAMMPS units lj with diameter 1)")
    checks: dict[str, Any] = {
        "convention": "reduced units: lengths in d, masses in m, accelerations in g",
        "mean_mobile_diameter": mean_d,
        "diameter_tolerance": tolerance,
    }
    if frame.masses is None:
        checks["masses"] = (f"assumed: no mass column; {sphere_mass(1.0, dimension, inertia):g}"
                            f" for d = 1, scaling as the scene's {inertia}")
        return checks
    expected = np.array([sphere_mass(d, dimension, inertia) for d in frame.diameters])
    relative = np.abs(frame.masses - expected) / expected
    relative[fixed] = 0.0  # the base's mass is an engine choice (the adapters give it m)
    worst = int(np.argmax(relative))
    if relative[worst] > MASS_RELATIVE_TOLERANCE:
        raise DumpImportError(
            f"{hint}: atom {frame.ids[worst]} has mass {frame.masses[worst]:.8g} but diameter "
            f"{frame.diameters[worst]:.8g}, whose mass in reduced units is "
            f"{expected[worst]:.8g} (d^{2 if inertia == 'disk' else 3}); masses are "
            "inconsistent with m = 1 for d = 1 (in LAMMPS: density 6/pi with diameter 1)")
    checks["masses"] = f"checked: mobile masses match d^{2 if inertia == 'disk' else 3}"
    return checks


def _fixed_flags(frame: _Frame, fixed_types: tuple[int, ...], hint: str) -> np.ndarray:
    if frame.types is None:
        if fixed_types:
            raise DumpImportError(f"{hint}: fixed_types = {list(fixed_types)} but the dump has "
                                  "no type column")
        return np.zeros(frame.ids.shape[0], dtype=bool)
    present = sorted(set(frame.types.tolist()))
    missing = [t for t in fixed_types if t not in present]
    if missing:
        raise DumpImportError(f"{hint}: fixed_types = {list(fixed_types)}, but type(s) "
                              f"{missing} do not occur; the dump has types {present}")
    fixed = np.isin(frame.types, fixed_types)
    if not fixed_types:
        still = np.all(frame.velocities == 0.0, axis=1)
        moving_types = set(frame.types[~still].tolist())
        resting = [t for t in present if t not in moving_types]
        if moving_types and resting:
            raise DumpImportError(
                f"{hint}: no fixed types given, but every particle of type(s) {resting} is at "
                f"rest while others move; if they are the base give fixed_types "
                f"(--fixed-types {','.join(map(str, resting))}), or --fixed-types none to "
                "import them as flowing")
    return fixed


# ----------------------------------------------------------------------------- scene


def _import_scene(settings: ImportSettings, dimension: int, box: tuple[float, float],
                  first_step: int, last_step: int, sample_every: int, hint: str,
                  out: Path) -> Scene:
    """The imported run's scene; its ``[init] state_file`` is the initial state written into
    ``out`` (resolved there, not in the current directory)."""
    base: dict[str, Any] = {}
    if settings.scene_file is not None:
        base = load_scene(settings.scene_file).to_dict()
        if base["dimension"] != dimension:
            raise DumpImportError(f"{hint}: the scene file {settings.scene_file} has dimension "
                                  f"{base['dimension']}, the dump {dimension}")
        scene_box = (base["box"]["lx"], base["box"]["ly"] if dimension == 3 else 0.0)
        if not np.allclose(scene_box, box, rtol=1e-6, atol=1e-9):
            raise DumpImportError(f"{hint}: the dump's box (lx, ly) = {box} differs from the "
                                  f"scene file's {scene_box}")
    else:
        missing = [flag for flag, value in (("tilt_deg (--tilt)", settings.tilt_deg),
                                            ("dt (--dt)", settings.dt),
                                            ("law (--law)", settings.law)) if value is None]
        if missing:
            raise DumpImportError(f"without a scene file the import needs {', '.join(missing)}"
                                  ": a dump does not record them")
    contact = dict(base.get("contact", {}))
    if settings.law is not None:
        if contact.get("law", settings.law) != settings.law:
            contact = {}  # the constants of another law do not carry over
        contact["law"] = settings.law  # its other constants default to the law's (Table I)
    gravity = dict(base.get("gravity", {}))
    if settings.tilt_deg is not None:
        gravity["tilt_deg"] = settings.tilt_deg
    if settings.gravity is not None:
        gravity["g"] = settings.gravity
    run = dict(base.get("run", {}))
    if settings.dt is not None:
        run["dt"] = settings.dt
    run.update(steps=int(last_step), sample_every=max(1, int(sample_every)),
               # the imported run is not run again by the import; its dt was the user's choice
               allow_large_dt=True)
    run.pop("series_every", None)
    run.pop("checkpoint_every", None)
    data = {
        "name": base.get("name", settings.name),
        "dimension": dimension,
        "seed": base.get("seed", 0),
        "box": {"lx": box[0], "ly": box[1]} if dimension == 3 else {"lx": box[0]},
        "gravity": gravity,
        "contact": contact,
        "run": run,
        "init": {"state_file": INITIAL_STATE},
    }
    if "inertia" in base:
        data["inertia"] = base["inertia"]
    try:
        return Scene.from_dict(data, source_dir=out)
    except SceneError as error:
        raise DumpImportError(f"import settings: {error}") from None


# ----------------------------------------------------------------------------- contacts


def _contact_roles(columns: list[str], settings: ImportSettings, hint: str) -> tuple[str, ...]:
    roles = settings.contact_columns or DEFAULT_CONTACT_COLUMNS.get(len(columns))
    if roles is None:
        raise DumpImportError(f"{hint}: a local dump with {len(columns)} columns {columns}: "
                              f"name each column's role (contact_columns / --contact-columns, "
                              f"from {list(CONTACT_ROLES)})")
    unknown = [r for r in roles if r not in CONTACT_ROLES]
    if unknown:
        raise DumpImportError(f"contact_columns = {list(roles)}: unknown role(s) {unknown}; "
                              f"allowed are {list(CONTACT_ROLES)}")
    if len(roles) != len(columns):
        raise DumpImportError(f"{hint}: contact_columns names {len(roles)} columns "
                              f"{list(roles)}, the local dump has {len(columns)}: {columns}")
    for needed in ("i", "j", "fx", "fy", "fz"):
        if roles.count(needed) != 1:
            raise DumpImportError(f"contact_columns = {list(roles)}: role {needed!r} must "
                                  "appear exactly once")
    for extra in ("ftx", "fty", "ftz"):
        if roles.count(extra) > 1:
            raise DumpImportError(f"contact_columns = {list(roles)}: role {extra!r} appears "
                                  "more than once")
    tangential = [r for r in ("ftx", "fty", "ftz") if r in roles]
    if tangential and len(tangential) != 3:
        raise DumpImportError(f"contact_columns = {list(roles)}: give all of ftx fty ftz or "
                              "none")
    return tuple(roles)


def _read_contacts(paths: Sequence[Path], settings: ImportSettings, plane: str,
                   report: _Report) -> dict[int, ContactFrame]:
    contacts: dict[int, ContactFrame] = {}
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"contact dump file {str(path)!r} does not exist")
        report.contact_files.append(str(path))
        found = False
        for step, columns, data in read_dump_blocks(path):
            found = True
            roles = _contact_roles(columns, settings, f"{path} step {step}")
            at = {role: k for k, role in enumerate(roles)}
            if not np.all(np.isfinite(data)):
                raise DumpImportError(f"{path}: step {step} holds non-finite numbers")
            force = data[:, [at["fx"], at["fy"], at["fz"]]]
            if "ftx" in at:
                force = force + data[:, [at["ftx"], at["fty"], at["ftz"]]]
            id_i = data[:, at["i"]].astype(np.int64)
            id_j = data[:, at["j"]].astype(np.int64)
            pair = np.sort(np.column_stack([id_i, id_j]), axis=1)
            _, first = np.unique(pair, axis=0, return_index=True)
            if first.size != id_i.size:
                report.duplicate_contacts += int(id_i.size - first.size)
                keep = np.sort(first)
                id_i, id_j, force = id_i[keep], id_j[keep], force[keep]
            if step not in contacts:
                contacts[step] = ContactFrame(step, id_i, id_j, _to_paper_axes(force, plane))
        if not found:
            raise DumpImportError(f"{path}: no complete local-dump frame (ITEM: TIMESTEP ... "
                                  "ITEM: ENTRIES ...) found")
    return contacts


# ----------------------------------------------------------------------------- the import


def _atom_frame(frame: _Frame, plane: str, spin_inertia: np.ndarray | None) -> AtomFrame:
    if frame.angular_velocities is not None:
        spins = frame.angular_velocities
    elif frame.angular_momenta is not None and spin_inertia is not None:
        spins = frame.angular_momenta / spin_inertia[:, None]
    else:
        spins = np.zeros_like(frame.velocities)
    return AtomFrame(frame.step, frame.ids, _to_paper_axes(frame.positions, plane),
                     _to_paper_axes(frame.velocities, plane), _to_paper_axes(spins, plane))


def import_dumps(dumps: Sequence[str | Path], out_dir: str | Path, settings: ImportSettings,
                 contact_dumps: Sequence[str | Path] = ()) -> dict[str, Any]:
    """Write the run directory ``out_dir`` from LAMMPS / LIGGGHTS dumps; returns the summary.

    Raises :class:`DumpImportError` (a ``ValueError``) for dumps that cannot be imported,
    naming the file, the step and the offending value, and ``FileNotFoundError`` for a missing
    file. An existing run directory's snapshots and tables are replaced.
    """
    if settings.writer not in WRITERS:
        raise DumpImportError(f"writer = {settings.writer!r}; allowed values are {WRITERS}")
    if settings.dimension not in (None, 2, 3):
        raise DumpImportError(f"dimension = {settings.dimension!r}; allowed values are 2 and 3")
    if not 0 < settings.diameter_tolerance < 1:
        raise DumpImportError(f"diameter_tolerance = {settings.diameter_tolerance!r}; must be "
                              "in (0, 1)")
    try:  # the scene contract's rule, before any dump is read (the name reaches engines)
        check_name("name (--name)", settings.name)
    except SceneError as error:
        raise DumpImportError(f"import settings: {error}") from None
    if not dumps:
        raise DumpImportError("no dump files given")
    wall0 = time.perf_counter()
    report = _Report()
    frames = _all_frames([Path(p) for p in dumps], report)
    first = next(frames)
    hint = f"{report.files[0]} step {first.step}"
    dimension = settings.dimension or (
        load_scene(settings.scene_file).dimension if settings.scene_file else
        _infer_dimension(first))
    plane = _plane_of_2d(first, hint) if dimension == 2 else "xyz"
    fixed = _fixed_flags(first, tuple(settings.fixed_types), hint)
    lateral_box = _lateral_box(first, dimension, plane, hint)

    # The scene needs the last step and the sampling interval: read the steps once, cheaply.
    steps = sorted({step for path in report.files for step in read_box_headers(Path(path))})
    contacts = _read_contacts([Path(p) for p in contact_dumps], settings, plane, report)
    snapshot_steps = sorted(set(steps) & set(contacts)) if contact_dumps else steps
    if contact_dumps and not snapshot_steps:
        raise DumpImportError(f"the contact dumps' steps ({sorted(contacts)[:5]} ...) match no "
                              f"step of the atom dumps ({steps[:5]} ...)")
    report.unmatched_contact_steps = sorted(set(contacts) - set(steps))
    intervals = np.diff(snapshot_steps)
    sample_every = int(np.min(intervals)) if intervals.size else max(1, steps[-1])
    scene = _import_scene(settings, dimension, lateral_box, steps[0], steps[-1], sample_every,
                          hint, Path(out_dir))
    inertia = scene.inertia
    units = _check_reduced_units(first, fixed, dimension, inertia, settings.diameter_tolerance,
                                 hint)
    spin_inertia = None
    spins_from = "omega"
    if first.angular_velocities is None:
        if first.angular_momenta is not None:
            masses = first.masses if first.masses is not None else np.array(
                [sphere_mass(d, dimension, inertia) for d in first.diameters])
            spin_inertia = np.array([moment_of_inertia(m, d, inertia)
                                     for m, d in zip(masses, first.diameters)])
            spins_from = f"angmom / I (I of a solid {inertia})"
        else:
            spins_from = "absent: spins set to 0 (no omega or angmom columns)"
            report.notes.append("no omega or angmom columns: angular velocities are 0")

    out = Path(out_dir)
    run_directory = RunDirectory(out)
    run_directory.clear()

    state = ParticleState(ids=first.ids.copy(), positions=np.zeros((first.ids.size, 3)),
                          velocities=np.zeros((first.ids.size, 3)),
                          angular_velocities=np.zeros((first.ids.size, 3)),
                          diameters=first.diameters.copy(), fixed=fixed)
    table = ParticleTable(scene, state)
    series = SeriesWriter(out)
    wanted = set(snapshot_steps)
    written = 0
    last_row: dict[str, float] | None = None
    final = None
    try:
        for number, frame in enumerate(_chain(first, frames)):
            where = f"step {frame.step}"
            if frame.ids.shape != first.ids.shape or not np.array_equal(
                    np.sort(frame.ids), np.sort(first.ids)):
                raise DumpImportError(f"{where}: {frame.ids.size} atoms, the first frame has "
                                      f"{first.ids.size} (or other ids): atoms lost or added")
            if frame.box.lengths[0] != first.box.lengths[0]:
                raise DumpImportError(f"{where}: box length x {frame.box.lengths[0]:g} differs "
                                      f"from the first frame's {first.box.lengths[0]:g}")
            order = np.argsort(frame.ids)
            rank = np.argsort(np.argsort(first.ids))
            if not np.array_equal(frame.diameters[order][rank], first.diameters):
                raise DumpImportError(f"{where}: particle diameters changed between frames")
            atom = table.in_scene_order(_atom_frame(frame, plane, _in_frame_order(
                spin_inertia, first.ids, frame.ids)))
            if number == 0:
                _write_state(out, build_snapshot(atom, None, table), INITIAL_STATE)
            last_row = series_row(atom, table)
            series.write(last_row)
            final = atom
            if frame.step in wanted:
                write_snapshot(out, build_snapshot(atom, contacts.get(frame.step), table))
                written += 1
    except EngineRunError as error:
        raise DumpImportError(f"{report.files}: {error}") from None
    finally:
        series.close()
    assert final is not None
    write_final_state(out, build_snapshot(final, None, table))
    # the state file named relative to the run directory: it resolves wherever the run goes
    run_directory.write_text("scene.toml", scene.to_toml(state_file_as=INITIAL_STATE))
    contact_data = ("local dump: contact stress included" if contact_dumps else
                    "absent: no per-contact data, the stress of the analysis is kinetic only")
    initial = read_state_columns(out / INITIAL_STATE)
    common = RunSummary(
        engine=settings.writer, engine_version=None,
        engine_variant=f"imported {settings.writer} dump ({plane})", scene=scene.name,
        dimension=dimension, particles=table.count,
        mobile_particles=int((~table.fixed).sum()), steps=int(final.step),
        steps_this_invocation=int(final.step - first.step), dt=scene.run.dt,
        time=float(final.step * scene.run.dt), integrator="unknown (imported)",
        wall_seconds=time.perf_counter() - wall0, stepping_seconds=0.0,
        particle_steps_per_second=None,
        kinetic_energy=last_row.get("kinetic_energy") if last_row else None,
        rotational_energy=last_row.get("rotational_energy") if last_row else None,
        max_overlap=last_row.get("max_overlap") if last_row else None,
        contacts=int(last_row["contacts"]) if last_row else None,
        deviations=[], threads=1, completed=True, failure=None,
        provenance=provenance(1, scene.seed, scene.hash()),
        initial_state_hash=state_hash(*initial),
        invocations=[{"first_step": int(first.step), "last_step": int(final.step),
                      "start": "import"}],
    )
    # RunSummary's keys, plus what only an import can say
    summary: dict[str, Any] = {
        **common.to_dict(),
        "source": "import",
        "imported_from": report.files,
        "contact_files": report.contact_files,
        "contact_data": contact_data,
        "contacts_recorded": bool(contact_dumps),
        "spins_from": spins_from,
        "units": units,
        "dump_plane": plane,
        "fixed_types": list(settings.fixed_types),
        "first_step": int(first.step),
        "snapshots": written,
        "frames": len(steps),
        "duplicate_frames_skipped": report.duplicate_frames,
        "duplicate_contacts_dropped": report.duplicate_contacts,
        "contact_steps_without_atom_frame": report.unmatched_contact_steps,
        "notes": report.notes,
    }
    write_summary(out, summary)
    run_directory.finish()  # an imported run can be audited (--verify-only) like any other
    return summary


def read_state_columns(path: Path) -> tuple[np.ndarray, ...]:
    """(ids, positions, velocities, spins, diameters, fixed) of a state file, for
    :func:`bagnold.rundir.state_hash`."""
    from bagnold.rundir import read_state_csv

    c = read_state_csv(path)
    return (c["id"], np.column_stack([c["x"], c["y"], c["z"]]),
            np.column_stack([c["vx"], c["vy"], c["vz"]]),
            np.column_stack([c["wx"], c["wy"], c["wz"]]), c["diameter"], c["fixed"])


def _chain(first: _Frame, rest: Iterator[_Frame]) -> Iterator[_Frame]:
    yield first
    yield from rest


def _in_frame_order(values: np.ndarray | None, first_ids: np.ndarray,
                    frame_ids: np.ndarray) -> np.ndarray | None:
    """Per-particle values given in the first frame's row order, in ``frame_ids`` order."""
    if values is None:
        return None
    row_of = {int(i): k for k, i in enumerate(first_ids)}
    return values[[row_of[int(i)] for i in frame_ids]]


def _write_state(out: Path, snapshot: Any, name: str) -> None:
    """A state file in final_state.csv's format (one writer: :func:`write_final_state`)."""
    write_final_state(out, snapshot, name)


def parse_fixed_types(text: str) -> tuple[int, ...]:
    """``"2"``, ``"2,3"`` or ``"none"`` (the ``--fixed-types`` flag)."""
    if text.strip().lower() == "none":
        return ()
    try:
        types = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise DumpImportError(f"--fixed-types {text!r}: give atom types as integers "
                              "separated by commas (e.g. 2 or 2,3), or none") from None
    if not types or any(t < 1 for t in types):
        raise DumpImportError(f"--fixed-types {text!r}: atom types are integers >= 1, or none")
    return types


def parse_contact_columns(text: str) -> tuple[str, ...]:
    """``"i,j,fx,fy,fz,ftx,fty,ftz"`` or space-separated (the ``--contact-columns`` flag)."""
    roles = tuple(r for r in text.replace(",", " ").split())
    unknown = [r for r in roles if r not in CONTACT_ROLES]
    if unknown:
        raise DumpImportError(f"--contact-columns {text!r}: unknown role(s) {unknown}; allowed "
                              f"are {list(CONTACT_ROLES)}")
    return roles
