"""Import LAMMPS and LIGGGHTS text dumps into a run directory.

Contract: :func:`import_dumps` takes per-atom ``dump custom`` files (one or several, one or many
frames each, columns in any order, plain or gzip / bz2 / xz compressed) and, optionally,
per-contact ``dump local`` files, plus the :class:`ImportSettings` a dump cannot carry; it
writes a run directory (:mod:`bagnold.rundir`) that ``bagnold analyze`` reads::

    RUN_DIR/
      scene.toml          the scene of the imported run ([init] state_file = initial_state.csv,
                          relative to the run directory)
      initial_state.csv   the first frame, so that the run can be continued with any engine
      summary.json        engine = the writer of the dumps, source = "import", the files read,
                          the unit checks, contact_data ("local dump" | "absent"), the frames
                          skipped (skipped_frames), the source model (what is known of the
                          run's contact model, time step, gravity, engine version, and what
                          is not), scene_warnings
      series.csv          one row per atom frame (energies, mean velocities, overlaps, contacts)
      snapshots/          one Snapshot per frame (per frame with contact data, if given)
      final_state.csv     the last frame

Nothing is lost silently. A malformed frame is a :class:`DumpFrameError` naming the file, the
frame and the line; with ``skip_bad_frames`` it is skipped and listed (``skipped_frames``),
as is a truncated last frame. An ``out_dir`` that holds a run is refused unless
``overwrite``, and then replaced whole (its checkpoint, snapshots, analysis, engine files,
exports): the import is written beside it first and moved in only when it succeeded, so a
failed import leaves the old run as it was.

Per-atom columns (LAMMPS names): ``id``; ``type`` (needed when any type is the fixed base);
positions ``x y z`` or unwrapped ``xu yu zu`` or scaled ``xs ys zs`` (``ix iy iz`` image flags
are applied to ``x``); ``vx vy vz``; ``omegax omegay omegaz`` or ``angmomx angmomy angmomz``
(turned into spins with the scene's moment of inertia); ``radius`` or ``diameter``; ``mass``.
Other columns (``element``, computes) are not read, with a note. The box and its periodicity
come from each frame's ``ITEM: BOX BOUNDS``. Frames are read one at a time
(:mod:`bagnold.interop.dumps`): memory is bounded by a frame's size (the first frame is
kept to check the others against), not the file's.

Contact columns are named by role, in the order of the local dump's columns: ``i``, ``j``
(atom ids), ``fx fy fz`` (force on ``i`` exerted by ``j``, or its normal part), ``ftx fty ftz``
(tangential part, added when given) and ``-`` for a column to skip. Defaults: ``i j fx fy fz
ftx fty ftz`` for eight columns (LAMMPS ``compute property/local patom1 patom2`` and ``compute
pair/local fx fy fz p1 p2 p3`` of ``gran/*/history``), ``i j fx fy fz`` for five; LIGGGHTS
``compute pair/gran/local id force`` dumped whole is ``i j - fx fy fz``.

Reduced units (d = m = g = 1) are checked: the flowing particles' mean diameter must be within
``diameter_tolerance`` of 1, and their masses (a ``mass`` column, or the density of
``--density`` or of the input's ``set ... density``) must equal the scene's mass of each
diameter (d^3, or d^2 for 2D disks). Masses that are not known are refused unless
``assume_masses``. Nothing is rescaled.

What the dumps do not record (the contact law and constants, dt, gravity, the engine's
version) comes from the user's input script and log (:mod:`bagnold.interop.lammps_input`:
the model in effect during the dumped steps), a scene file, or flags; two sources that
disagree are refused. What none of them gives is marked unknown in ``summary.json``
(``source_model.unknown``), and ``bagnold audit`` then says that the source model is unknown
instead of rerunning another model; a fully known import it reruns on the engine that wrote
the dumps (:mod:`bagnold.audit.rerun`).
"""

from __future__ import annotations

import math
import os
import shutil
import stat
import sys
import tempfile
import time
import warnings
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
from bagnold.adapters.lammps import from_engine_axes
from bagnold.interop.dumps import DumpFrame, DumpFrameError, DumpImportError, read_dump
from bagnold.interop.lammps_input import (
    CONTACT_KEYS,
    InputError,
    ModelValues,
    read_source_model,
    scene_values,
)
from bagnold.manifest import ExistingRunError, held_run_files, refuse_existing_run
from bagnold.provenance import provenance
from bagnold.rundir import (
    RunDirectory,
    RunSummary,
    SeriesWriter,
    member_path,
    state_hash,
    write_final_state,
    write_snapshot,
    write_summary,
)
from bagnold.scene import ParticleState, Scene, SceneError, SceneWarning, laws, load_scene
from bagnold.scene.contact_physics import moment_of_inertia, sphere_mass
from bagnold.scene.model import check_name

__all__ = ["CONTACT_ROLES", "DumpFrameError", "DumpImportError", "ExistingRunError",
           "ImportSettings", "WRITERS", "import_dumps", "parse_contact_columns",
           "parse_fixed_types", "parse_variables"]

CONTACT_ROLES = ("i", "j", "fx", "fy", "fz", "ftx", "fty", "ftz", "-")
DEFAULT_CONTACT_COLUMNS = {
    8: ("i", "j", "fx", "fy", "fz", "ftx", "fty", "ftz"),
    5: ("i", "j", "fx", "fy", "fz"),
}
WRITERS = ("lammps", "liggghts")
INITIAL_STATE = "initial_state.csv"
ATOM_COLUMNS = frozenset({"id", "type", "x", "y", "z", "xu", "yu", "zu", "xs", "ys", "zs",
                          "ix", "iy", "iz", "vx", "vy", "vz", "omegax", "omegay", "omegaz",
                          "angmomx", "angmomy", "angmomz", "radius", "diameter", "mass"})
# Dumps print at least 6 significant digits (the engines' default %g): radius and mass are each
# rounded to 5e-6 relative, d^3 to 1.5e-5. Wrong densities (1 instead of 6/pi: -48 %) or d^2
# against d^3 (5 % at d = 0.95) are far outside.
MASS_RELATIVE_TOLERANCE = 1e-4
# Scene keys a dump cannot record, by where they go in a scene.
MODEL_KEYS = ("dt", "g", "tilt_deg", *CONTACT_KEYS)


@dataclass(frozen=True)
class ImportSettings:
    """What a dump cannot say about its run.

    ``fixed_types``: the atom types of the fixed base (``()``: every particle flows).
    ``scene_file``: a scene TOML giving dimension, tilt, g, law, contact constants and dt.
    ``input_file`` / ``log_file``: the user's LAMMPS or LIGGGHTS input script and its
    ``log.lammps`` (``variables``: the ``-var NAME VALUE`` pairs lmp ran with), read for the
    contact model, time step, gravity and engine version. The other fields are flags that
    give one value each; a flag that contradicts the scene file or the input is refused.
    Without a scene file or an input, ``tilt_deg``, ``dt`` and ``law`` are required.
    ``density`` (the engine's particle density, per volume in 3D, per area in 2D) or a
    ``mass`` column gives the masses; without either the import refuses unless
    ``assume_masses``. ``skip_bad_frames``: skip malformed frames, listing them; without it
    the first one stops the import. ``overwrite``: replace a run already in ``out_dir``.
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
    kn: float | None = None
    kt_over_kn: float | None = None
    tau_n: float | None = None
    tau_t_over_tau_n: float | None = None
    mu: float | None = None
    clamp_attractive: bool | None = None
    input_file: Path | None = None
    log_file: Path | None = None
    variables: tuple[tuple[str, str], ...] = ()
    engine_version: str | None = None
    density: float | None = None
    assume_masses: bool = False
    skip_bad_frames: bool = False
    overwrite: bool = False


@dataclass
class _Frame:
    """One per-atom block of a dump, in the dump's axes."""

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
    where: DumpFrame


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
    duplicate_contact_frames: int = 0
    unmatched_contact_steps: list[int] = field(default_factory=list)
    skipped: list[DumpFrameError] = field(default_factory=list)
    ignored_columns: dict[str, list[str]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    skip: bool = False

    def bad(self, error: DumpFrameError) -> None:
        if not self.skip:
            raise error
        self.skipped.append(error)


def _fail(frame: DumpFrame, reason: str, line: int | None = None) -> DumpFrameError:
    return DumpFrameError(frame.file, frame.index, frame.step,
                          frame.line if line is None else line, reason)


def _is_repeat(raw: DumpFrame, last: int, report: Any) -> bool | None:
    """Whether a frame at or before the last step read is a repeat of it (True: the same step,
    to skip), a step back in time (None: reported as a bad frame, to skip), or new (False)."""
    if raw.step > last:
        return False
    if raw.step < last:
        report.bad(_fail(raw, f"step {raw.step} comes after step {last}; frames must go "
                              "forward in time"))
        return None
    return True


# ----------------------------------------------------------------------------- dump reading


def _column(col: Sequence[str], names: Sequence[str]) -> str | None:
    return next((n for n in names if n in col), None)


def _atom_columns(columns: list[str]) -> list[str]:
    return [c for c in columns if c in ATOM_COLUMNS]


def _parse_frame(frame: DumpFrame, report: _Report) -> _Frame:
    """A per-atom frame's columns as arrays (DumpFrameError naming what is missing)."""
    path, step = frame.file, frame.step
    col = frame.used
    ignored = [c for c in frame.columns if c not in ATOM_COLUMNS]
    if ignored and str(path) not in report.ignored_columns:
        report.ignored_columns[str(path)] = ignored
        report.notes.append(f"{path}: per-atom columns {ignored} are not read (ignored)")

    def need(options: Sequence[str], what: str) -> str:
        found = _column(col, options)
        if found is None:
            raise _fail(frame, f"no {what} column (one of {list(options)}); columns are "
                               f"{frame.columns}")
        return found

    need(("id",), "id")
    if frame.bounds is None:
        raise _fail(frame, "no ITEM: BOX BOUNDS")
    words = frame.box_header.split()[3:]
    if any(w in ("xy", "xz", "yz") for w in words):
        raise DumpImportError(f"{path}: step {step} has a triclinic box "
                              f"({frame.box_header!r}); only orthogonal boxes can be imported")
    flags = (list(frame.flags) + ["pp", "pp", "pp"])[:3]
    box = _Box(frame.bounds, (flags[0] == "pp", flags[1] == "pp", flags[2] == "pp"),
               frame.box_header)
    positions = np.empty((frame.count, 3))
    for axis, name in enumerate("xyz"):
        key = need((f"{name}u", name, f"{name}s"), f"{name} position")
        values = frame.column(key)
        lo, length = box.bounds[axis, 0], box.lengths[axis]
        if key == f"{name}s":
            values = lo + values * length
        elif key == name and f"i{name}" in col:
            values = values + frame.column(f"i{name}") * length
        positions[:, axis] = values
    velocities = np.column_stack([frame.column(need((f"v{a}",), f"v{a}")) for a in "xyz"])
    spins = momenta = None
    if all(f"omega{a}" in col for a in "xyz"):
        spins = np.column_stack([frame.column(f"omega{a}") for a in "xyz"])
    elif all(f"angmom{a}" in col for a in "xyz"):
        momenta = np.column_stack([frame.column(f"angmom{a}") for a in "xyz"])
    size = need(("diameter", "radius"), "particle size")
    diameters = frame.column(size) * (2.0 if size == "radius" else 1.0)
    ids = frame.column("id")
    if np.any(diameters <= 0):
        bad = int(np.argmin(diameters))
        raise _fail(frame, f"{size} = {frame.column(size)[bad]:g} of atom {int(ids[bad])}; "
                           "must be > 0", frame.rows_line + 1 + bad)
    if len(np.unique(ids)) != ids.size:
        raise _fail(frame, "an atom id appears twice")
    return _Frame(
        step=step, ids=ids.astype(np.int64),
        types=frame.column("type").astype(np.int64) if "type" in col else None,
        positions=positions, velocities=velocities, angular_velocities=spins,
        angular_momenta=momenta, diameters=diameters,
        masses=frame.column("mass") if "mass" in col else None, box=box, where=frame)


def _first_step(path: Path) -> int:
    """The first TIMESTEP of a dump (-1 when unreadable: the frame reader reports it)."""
    from bagnold.interop.dumps import open_dump

    with open_dump(path) as handle:
        for line in handle:
            if line.startswith(b"ITEM: TIMESTEP"):
                try:
                    return int(next(handle).split()[0])
                except (StopIteration, ValueError, IndexError):
                    return -1
    return -1


def _ordered(paths: Sequence[Path], what: str, report_files: list[str]) -> list[Path]:
    found = []
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{what} file {str(path)!r} does not exist")
        found.append((_first_step(path), str(path), path))
        report_files.append(str(path))
    return [p for _, _, p in sorted(found)]


def _atom_frames(paths: Sequence[Path], report: _Report) -> Iterator[_Frame]:
    """Frames of all files in step order; a step seen twice (a restart) is read once."""
    last = -1
    for path in _ordered(paths, "dump", report.files):
        seen = 0
        skipped_before = len(report.skipped)
        for raw in read_dump(path, wanted=_atom_columns, on_bad=report.bad, kind="ATOMS"):
            seen += 1
            repeat = _is_repeat(raw, last, report)
            if repeat is not False:
                report.duplicate_frames += bool(repeat)
                continue
            try:
                frame = _parse_frame(raw, report)
            except DumpFrameError as error:
                report.bad(error)
                continue
            last = frame.step
            yield frame
        if seen == 0 and len(report.skipped) == skipped_before:
            raise DumpImportError(f"{path}: no dump frame (ITEM: TIMESTEP ... ITEM: ATOMS ...) "
                                  "found")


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


def _masses_from_density(density: float, diameters: np.ndarray, dimension: int) -> np.ndarray:
    """An engine's masses from its density: per volume (pi/6 d^3) in 3D, per area
    (pi/4 d^2, LAMMPS ``density/disc``) in 2D."""
    if dimension == 3:
        return density * math.pi / 6.0 * diameters**3
    return density * math.pi / 4.0 * diameters**2


def _check_reduced_units(frame: _Frame, fixed: np.ndarray, dimension: int, inertia: str,
                         settings: ImportSettings, model: ModelValues, hint: str
                         ) -> dict[str, Any]:
    mobile = ~fixed
    tolerance = settings.diameter_tolerance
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
    power = 2 if inertia == "disk" else 3
    if frame.masses is not None:
        masses, source = frame.masses, "the dump's mass column"
    elif settings.density is not None:
        if not (math.isfinite(settings.density) and settings.density > 0):
            raise DumpImportError(f"--density {settings.density!r}: must be a number > 0")
        masses = _masses_from_density(settings.density, frame.diameters, dimension)
        source = f"--density {settings.density:g}"
    elif model.masses and len(model.masses) == 1:
        (what, entry), = model.masses.items()
        masses = (entry["density"] * math.pi / 4.0 * frame.diameters**2
                  if entry["style"] == "density/disc"
                  else entry["density"] * math.pi / 6.0 * frame.diameters**3)
        source = f"the input's set {what} {entry['style']} {entry['density']:g} ({entry['source']})"
    elif settings.assume_masses:
        checks["masses"] = (f"assumed (--assume-masses): no mass column or density; "
                            f"{sphere_mass(1.0, dimension, inertia):g} for d = 1, scaling as "
                            f"the scene's {inertia} (d^{power})")
        return checks
    else:
        raise DumpImportError(
            f"{hint}: the masses are unknown: the dump has no mass column and no density is "
            "given. Dump them (dump custom ... mass), give the engine's density (--density "
            f"RHO, per {'volume' if dimension == 3 else 'area'}), or --assume-masses to take "
            f"m = d^{power} (reduced units) unchecked")
    expected = np.array([sphere_mass(d, dimension, inertia) for d in frame.diameters])
    relative = np.abs(masses - expected) / expected
    relative[fixed] = 0.0  # the base's mass is an engine choice (the adapters give it m)
    worst = int(np.argmax(relative))
    if relative[worst] > MASS_RELATIVE_TOLERANCE:
        raise DumpImportError(
            f"{hint}: atom {frame.ids[worst]} has mass {masses[worst]:.8g} ({source}) but "
            f"diameter {frame.diameters[worst]:.8g}, whose mass in reduced units is "
            f"{expected[worst]:.8g} (d^{power}); masses are inconsistent with m = 1 for d = 1 "
            f"(in LAMMPS: density {'6/pi' if power == 3 else '4/pi'} with diameter 1)")
    checks["masses"] = f"checked: mobile masses from {source} match d^{power}"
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


@dataclass
class _Model:
    """The imported run's physics: each scene key's value and where it came from, or why
    it is unknown."""

    values: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    unknown: dict[str, str] = field(default_factory=dict)
    assumptions: list[str] = field(default_factory=list)
    commands: list[dict[str, str]] = field(default_factory=list)
    engine_version: str | None = None
    engine_version_from: str | None = None
    inputs: list[str] = field(default_factory=list)
    read: ModelValues = field(default_factory=ModelValues)

    def give(self, key: str, value: Any, source: str) -> None:
        if key in self.values and not _same(self.values[key], value):
            raise DumpImportError(f"{key}: {source} gives {value!r}, but "
                                  f"{self.sources[key]} gives {self.values[key]!r}; the two "
                                  "disagree: leave one out, or make them agree")
        self.values[key] = value
        self.sources[key] = source
        self.unknown.pop(key, None)

    def to_dict(self) -> dict[str, Any]:
        return {
            "known": {k: {"value": self.values[k], "from": self.sources[k]}
                      for k in sorted(self.values)},
            "unknown": dict(sorted(self.unknown.items())),
            "assumptions": self.assumptions,
            "engine_version": self.engine_version,
            "engine_version_from": self.engine_version_from,
            "inputs": self.inputs,
            "commands": self.commands,
        }


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        try:
            return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
        except (TypeError, ValueError):
            return False
    return bool(a == b)


def _source_model(settings: ImportSettings, dimension: int, inertia: str,
                  steps: tuple[int, int | None]) -> _Model:
    """Every model key from the scene file, the input / log and the flags (each checked
    against the others), and the keys none of them gives. The input's model is the one in
    effect during the dumped ``steps`` (first, last; last None: from the first on); one that
    changes inside them is unknown (``model change``)."""
    model = _Model()
    for key in MODEL_KEYS:
        model.unknown[key] = "not in the dumps, and no scene file, input, log or flag gives it"
    if settings.scene_file is not None:
        base = load_scene(settings.scene_file)
        where = f"scene file {settings.scene_file}"
        model.inputs.append(str(settings.scene_file))
        model.give("dt", base.run.dt, where)
        model.give("g", base.gravity.g, where)
        model.give("tilt_deg", base.gravity.tilt_deg, where)
        for key in CONTACT_KEYS:
            model.give(key, getattr(base.contact, key), where)
    if settings.input_file is not None or settings.log_file is not None:
        try:
            source, change = read_source_model(settings.input_file, settings.log_file,
                                               dict(settings.variables)).during(*steps)
            read = scene_values(source, dimension, sphere_mass(1.0, dimension, inertia))
        except InputError as error:
            raise DumpImportError(f"--input/--log: {error}") from None
        model.read = read
        model.inputs += source.files
        model.commands = source.commands()
        model.assumptions += source.notes + read.assumptions
        for key, value in read.known.items():
            model.give(key, value, read.sources[key])
        for key, why in read.unknown.items():
            if key not in model.values:
                model.unknown[key] = why
        if change is not None:
            model.unknown["model change"] = change
        if source.version is not None:
            model.engine_version = source.version
            model.engine_version_from = f"{settings.log_file} (its first line)"
            if source.engine is not None and source.engine != settings.writer:
                raise DumpImportError(f"--engine {settings.writer}: the log {settings.log_file} "
                                      f"was written by {source.engine} ({source.version})")
    for key, value in (("tilt_deg", settings.tilt_deg), ("g", settings.gravity),
                       ("dt", settings.dt), ("law", settings.law), ("kn", settings.kn),
                       ("kt_over_kn", settings.kt_over_kn), ("tau_n", settings.tau_n),
                       ("tau_t_over_tau_n", settings.tau_t_over_tau_n), ("mu", settings.mu),
                       ("clamp_attractive", settings.clamp_attractive)):
        if value is None:
            continue
        flag = "--g" if key == "g" else "--" + ("tilt" if key == "tilt_deg" else
                                                 key.replace("_", "-"))
        if key == "law" and model.values.get("law") not in (None, value):
            # another law's constants do not carry over from a scene file
            if model.sources.get("law", "").startswith("scene file"):
                for k in CONTACT_KEYS:
                    model.values.pop(k, None)
                    model.sources.pop(k, None)
                    model.unknown[k] = f"not given for law {value} (the scene file's are " \
                                       "another law's)"
        model.give(key, value, flag)
    if "tilt_deg" in model.values and "g" in model.values:
        model.unknown.pop("gravity", None)  # an unread fix gravity, replaced by --tilt and --g
    if settings.engine_version is not None:
        if model.engine_version not in (None, settings.engine_version):
            raise DumpImportError(f"--engine-version {settings.engine_version!r}, but the log "
                                  f"says {model.engine_version!r}")
        model.engine_version = settings.engine_version
        model.engine_version_from = "--engine-version"
    if model.engine_version is None:
        model.unknown["engine_version"] = "no --log (its first line) or --engine-version"
    return model


def _import_scene(settings: ImportSettings, model: _Model, dimension: int,
                  box: tuple[float, float], last_step: int, sample_every: int, hint: str,
                  out: Path) -> Scene:
    """The imported run's scene; its ``[init] state_file`` is the initial state written into
    ``out`` (resolved there, not in the current directory). Unknown contact constants take
    the law's defaults in scene.toml (summary.json marks them unknown)."""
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
    missing = [f"{key} ({flag})" for key, flag in (("tilt_deg", "--tilt"), ("dt", "--dt"),
                                                   ("law", "--law"))
               if key not in model.values]
    if missing:
        raise DumpImportError(f"without a scene file the import needs {', '.join(missing)}"
                              ": a dump does not record them (or give the run's input script "
                              "with --input and its log with --log)")
    contact = {k: model.values[k] for k in CONTACT_KEYS if k in model.values}
    gravity = {"tilt_deg": model.values["tilt_deg"], "g": model.values.get("g", 1.0)}
    run = dict(base.get("run", {}))
    run["dt"] = model.values["dt"]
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
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SceneWarning)  # issued once, after the import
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


def _contact_frames(paths: Sequence[Path], settings: ImportSettings, plane: str,
                    report: _Report) -> Iterator[ContactFrame]:
    """Contact frames of all local dumps in step order (a repeated step is read once)."""
    last = -1
    for path in _ordered(paths, "contact dump", report.contact_files):
        found = False

        def wanted(columns: list[str], path: Path = path) -> list[str]:
            roles = _contact_roles(columns, settings, f"{path}")
            return [c for c, r in zip(columns, roles) if r != "-"]

        for raw in read_dump(path, wanted=wanted, on_bad=report.bad, kind="ENTRIES"):
            found = True
            repeat = _is_repeat(raw, last, report)
            if repeat is not False:
                report.duplicate_contact_frames += bool(repeat)
                continue
            last = raw.step
            roles = [r for r in _contact_roles(raw.columns, settings, str(path)) if r != "-"]
            at = {role: k for k, role in enumerate(roles)}
            data = raw.data
            force = data[:, [at["fx"], at["fy"], at["fz"]]]
            if "ftx" in at:
                force = force + data[:, [at["ftx"], at["fty"], at["ftz"]]]
            id_i = data[:, at["i"]].astype(np.int64)
            id_j = data[:, at["j"]].astype(np.int64)
            if id_i.size:
                pair = np.sort(np.column_stack([id_i, id_j]), axis=1)
                _, first = np.unique(pair, axis=0, return_index=True)
                if first.size != id_i.size:
                    report.duplicate_contacts += int(id_i.size - first.size)
                    keep = np.sort(first)
                    id_i, id_j, force = id_i[keep], id_j[keep], force[keep]
            yield ContactFrame(raw.step, id_i, id_j, _to_paper_axes(force, plane))
        if not found and not report.skipped:
            raise DumpImportError(f"{path}: no complete local-dump frame (ITEM: TIMESTEP ... "
                                  "ITEM: ENTRIES ...) found")


class _ContactCursor:
    """Walks the contact frames alongside the atom frames (both in step order)."""

    def __init__(self, frames: Iterator[ContactFrame] | None, report: _Report) -> None:
        self.frames, self.report = frames, report
        self.pending: ContactFrame | None = None
        self.matched = 0

    def at(self, step: int) -> ContactFrame | None:
        if self.frames is None:
            return None
        while True:
            if self.pending is None:
                self.pending = next(self.frames, None)
                if self.pending is None:
                    return None
            if self.pending.step < step:
                self.report.unmatched_contact_steps.append(int(self.pending.step))
                self.pending = None
                continue
            if self.pending.step == step:
                found, self.pending = self.pending, None
                self.matched += 1
                return found
            return None

    def finish(self) -> None:
        if self.frames is None:
            return
        if self.pending is not None:
            self.report.unmatched_contact_steps.append(int(self.pending.step))
        for frame in self.frames:
            self.report.unmatched_contact_steps.append(int(frame.step))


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


def _check_settings(settings: ImportSettings) -> None:
    if settings.writer not in WRITERS:
        raise DumpImportError(f"writer = {settings.writer!r}; allowed values are {WRITERS}")
    if settings.dimension not in (None, 2, 3):
        raise DumpImportError(f"dimension = {settings.dimension!r}; allowed values are 2 and 3")
    if not 0 < settings.diameter_tolerance < 1:
        raise DumpImportError(f"diameter_tolerance = {settings.diameter_tolerance!r}; must be "
                              "in (0, 1)")
    if settings.law is not None and settings.law not in laws.names():
        raise DumpImportError(f"law = {settings.law!r}; allowed values are {laws.names()}")
    try:  # the scene contract's rule, before any dump is read (the name reaches engines)
        check_name("name (--name)", settings.name)
    except SceneError as error:
        raise DumpImportError(f"import settings: {error}") from None
    if settings.assume_masses and settings.density is not None:
        raise DumpImportError("--assume-masses with --density: give one (the density gives "
                              "the masses)")
    for path, flag in ((settings.input_file, "--input"), (settings.log_file, "--log")):
        if path is not None and not Path(path).is_file():
            raise FileNotFoundError(f"{flag} file {str(path)!r} does not exist")


def _check_out(out: Path, settings: ImportSettings) -> None:
    if out.exists() and not out.is_dir():
        raise DumpImportError(f"out = {str(out)!r} (--out) is a file, not a directory")
    refuse_existing_run(out, settings.overwrite, "import")
    if (out / "scene.toml").exists() and not held_run_files(out):
        raise DumpImportError(f"--out {out} holds a scene.toml that is not a run's; the import "
                              "would write over it: choose another --out")


def import_dumps(dumps: Sequence[str | Path], out_dir: str | Path, settings: ImportSettings,
                 contact_dumps: Sequence[str | Path] = ()) -> dict[str, Any]:
    """Write the run directory ``out_dir`` from LAMMPS / LIGGGHTS dumps; returns the summary.

    Raises :class:`DumpImportError` (a ``ValueError``) for dumps that cannot be imported,
    naming the file, the frame, the line and the offending value (:class:`DumpFrameError`
    for a malformed frame), ``FileNotFoundError`` for a missing file and
    :class:`ExistingRunError` for an ``out_dir`` holding a run without ``overwrite``.
    """
    _check_settings(settings)
    if not dumps:
        raise DumpImportError("no dump files given")
    out = Path(out_dir)
    _check_out(out, settings)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.import-", dir=out.parent))
    try:
        summary = _import_into(work, out, [Path(p) for p in dumps],
                               [Path(p) for p in contact_dumps], settings)
        _replace_run(out, work)
    finally:
        if work.exists():
            shutil.rmtree(work)
    RunDirectory(out).finish()  # an imported run can be audited (--verify-only) like any other
    for entry in summary["scene_warnings"]:
        warnings.warn(SceneWarning(entry["check"], entry["key"], entry["value"],
                                   entry["reason"]), stacklevel=2)
    return summary


def _import_into(work: Path, out: Path, dumps: list[Path], contact_dumps: list[Path],
                 settings: ImportSettings) -> dict[str, Any]:
    wall0 = time.perf_counter()
    report = _Report(skip=settings.skip_bad_frames)
    frames = _atom_frames(dumps, report)
    first = next(frames, None)
    if first is None:
        raise DumpImportError(f"every frame of {report.files} is malformed: "
                              + "; ".join(str(e) for e in report.skipped[:3]))
    hint = f"{first.where.file} step {first.step}"
    dimension = settings.dimension or (
        load_scene(settings.scene_file).dimension if settings.scene_file else
        _infer_dimension(first))
    plane = _plane_of_2d(first, hint) if dimension == 2 else "xyz"
    fixed = _fixed_flags(first, tuple(settings.fixed_types), hint)
    lateral_box = _lateral_box(first, dimension, plane, hint)
    inertia = "disk" if dimension == 2 else "sphere"
    if settings.scene_file is not None:
        inertia = load_scene(settings.scene_file).inertia
    model = _source_model(settings, dimension, inertia, (first.step, None))
    scene = _import_scene(settings, model, dimension, lateral_box, first.step, 1, hint, work)
    inertia = scene.inertia
    units = _check_reduced_units(first, fixed, dimension, inertia, settings, model.read, hint)
    if not units["masses"].startswith("checked"):
        model.unknown["masses"] = units["masses"]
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

    state = ParticleState(ids=first.ids.copy(), positions=np.zeros((first.ids.size, 3)),
                          velocities=np.zeros((first.ids.size, 3)),
                          angular_velocities=np.zeros((first.ids.size, 3)),
                          diameters=first.diameters.copy(), fixed=fixed)
    table = ParticleTable(scene, state)
    contacts = _ContactCursor(
        _contact_frames(contact_dumps, settings, plane, report) if contact_dumps else None,
        report)
    order_first = np.argsort(first.ids)
    diameters_by_id = first.diameters[order_first]
    series = SeriesWriter(work)
    snapshot_steps: list[int] = []
    imported = 0
    last_row: dict[str, float] | None = None
    final = None
    try:
        for frame in _chain(first, frames):
            problem = _mismatch(frame, first, diameters_by_id)
            if problem is not None:
                report.bad(_fail(frame.where, problem))
                continue
            atom = table.in_scene_order(_atom_frame(frame, plane, _in_frame_order(
                spin_inertia, first.ids, frame.ids)))
            if imported == 0:
                write_final_state(work, build_snapshot(atom, None, table), INITIAL_STATE)
            last_row = series_row(atom, table)
            series.write(last_row)
            final = atom
            imported += 1
            found = contacts.at(frame.step)
            if not contact_dumps or found is not None:
                write_snapshot(work, build_snapshot(atom, found, table))
                snapshot_steps.append(int(frame.step))
        contacts.finish()
    except EngineRunError as error:
        raise DumpImportError(f"{report.files}: {error}") from None
    finally:
        series.close()
    assert final is not None
    if contact_dumps and not snapshot_steps:
        raise DumpImportError(f"the contact dumps' steps ({report.unmatched_contact_steps[:5]} "
                              f"...) match no step of the atom dumps ({first.step} ... "
                              f"{final.step})")
    intervals = np.diff(snapshot_steps)
    sample_every = int(np.min(intervals)) if intervals.size else max(1, int(final.step))
    if settings.input_file is not None or settings.log_file is not None:
        # the model of the steps the frames cover, now that the last one is known
        masses = model.unknown.get("masses")
        model = _source_model(settings, dimension, inertia, (first.step, int(final.step)))
        if masses is not None:
            model.unknown["masses"] = masses
    scene = _import_scene(settings, model, dimension, lateral_box, int(final.step),
                          sample_every, hint, work)
    write_final_state(work, build_snapshot(final, None, table))
    # the state file named relative to the run directory: it resolves wherever the run goes
    RunDirectory(work).write_text("scene.toml", scene.to_toml(state_file_as=INITIAL_STATE))
    contact_data = ("local dump: contact stress included" if contact_dumps else
                    "absent: no per-contact data, the stress of the analysis is kinetic only")
    initial = read_state_columns(work / INITIAL_STATE)
    common = RunSummary(
        engine=settings.writer, engine_version=model.engine_version,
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
    skipped = [e.to_dict() for e in report.skipped]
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
        "snapshots": len(snapshot_steps),
        "frames": imported,
        "skipped_frames": skipped,
        "ignored_columns": report.ignored_columns,
        "duplicate_frames_skipped": report.duplicate_frames,
        "duplicate_contact_frames_skipped": report.duplicate_contact_frames,
        "duplicate_contacts_dropped": report.duplicate_contacts,
        "contact_steps_without_atom_frame": report.unmatched_contact_steps,
        "source_model": model.to_dict(),
        "scene_warnings": [w.to_dict() for w in scene.suspicious()],
        "notes": report.notes,
    }
    write_summary(work, summary)
    return summary


def _mismatch(frame: _Frame, first: _Frame, diameters_by_id: np.ndarray) -> str | None:
    """Why ``frame`` is not a frame of the same particles as ``first`` (None if it is)."""
    if frame is first:
        return None
    if frame.ids.shape != first.ids.shape or not np.array_equal(np.sort(frame.ids),
                                                                np.sort(first.ids)):
        return (f"{frame.ids.size} atoms, the first frame has {first.ids.size} (or other ids): "
                "atoms lost or added")
    if frame.box.lengths[0] != first.box.lengths[0]:
        return (f"box length x {frame.box.lengths[0]:g} differs from the first frame's "
                f"{first.box.lengths[0]:g}")
    if not np.array_equal(frame.diameters[np.argsort(frame.ids)], diameters_by_id):
        return "particle diameters changed between frames"
    return None


def _replace_run(out: Path, work: Path) -> None:
    """Move the import written in ``work`` into ``out``, replacing a run there whole (a
    folder holding no run keeps its other files)."""
    if held_run_files(out):
        _clear_folder(out)
    out.mkdir(exist_ok=True)
    for entry in sorted(work.iterdir()):
        os.replace(entry, out / entry.name)


def _clear_folder(folder: Path) -> None:
    """Remove everything a run left in ``folder`` (checkpoint, snapshots, analysis, engine
    files, exports): a link or FIFO is removed itself, never followed or opened."""
    for entry in sorted(folder.iterdir()):
        mode = os.lstat(entry).st_mode
        if stat.S_ISDIR(mode):
            member_path(folder, entry.name, directory=True)  # a real folder, not a link
            shutil.rmtree(entry)  # removes links inside, follows none
        else:
            entry.unlink()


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


def parse_variables(pairs: Sequence[Sequence[str]]) -> tuple[tuple[str, str], ...]:
    """``--var NAME VALUE`` pairs (as lmp's ``-var``), names checked."""
    out = []
    for pair in pairs:
        name, value = pair
        if not name.isidentifier():
            raise DumpImportError(f"--var {name} {value}: {name!r} is not a variable name")
        out.append((name, value))
    return tuple(out)


def print_report(summary: dict[str, Any], stream: Any = None) -> None:
    """What the command line says on stderr about an import: each skipped frame, ignored
    columns, unknown parts of the source model, scene warnings."""
    stream = stream or sys.stderr
    for entry in summary.get("skipped_frames", []):
        print(f"bagnold: skipped frame: {entry['file']}: frame {entry['frame']} (step "
              f"{entry['step']}), line {entry['line']}: {entry['reason']}", file=stream)
    for path, columns in summary.get("ignored_columns", {}).items():
        print(f"bagnold: note: {path}: per-atom columns {columns} are not read (ignored)",
              file=stream)
    for key, why in summary.get("source_model", {}).get("unknown", {}).items():
        print(f"bagnold: note: source model: {key} unknown: {why}", file=stream)
    for note in summary.get("source_model", {}).get("assumptions", []):
        print(f"bagnold: note: {note}", file=stream)
    for entry in summary.get("scene_warnings", []):
        print(f"bagnold: warning: {entry['message']}", file=stream)

