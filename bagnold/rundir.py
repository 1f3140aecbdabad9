"""The run directory: the one format every engine writes and the analysis reads.

Contract (reduced units d = m = g = 1 throughout)::

    RUN_DIR/
      scene.toml          the resolved scene that was run
      summary.json        engine, engine_version, particles, steps, dt, wall_seconds,
                          particle_steps_per_second, kinetic_energy, max_overlap,
                          deviations, provenance ...
      series.csv          step, time, kinetic_energy, rotational_energy, mean_vx, mean_vz,
                          max_overlap, contacts  (one row per sample; :func:`series_row`)
      final_state.csv     id,x,y,z,vx,vy,vz,wx,wy,wz,diameter,fixed
      snapshots/snapshot_<step:010d>.npz   one Snapshot per sampled step
      checkpoint.npz      engine-specific restart data (reference engine)
      engine.log          the engine's own log (adapters)
      failure.json        after a failed invocation: a :class:`RunFailure` (kind, quantity,
                          value, limit, step, message) and how to continue (checkpoint, ...)

A :class:`Snapshot` holds everything the coarse-graining needs: per-particle state and the
contact list with, per contact, the force on particle ``i`` exerted by ``j`` and the branch
vector ``r_i - r_j`` (minimum image). Positions are unwrapped or wrapped, either is fine:
analysis only uses ``z`` for binning and the branch vector for stresses.

Every writer (the reference engine, each adapter) builds its ``summary.json`` as one
:class:`RunSummary` and its series rows with :func:`series_row`, so the keys and their
meanings are the same for every engine. ``mean_vx`` and ``mean_vz`` are **mass-weighted**
means over the mobile particles: the centre-of-mass velocity of the flowing grains.

This module imports from bagnold only the scene's state-file format
(:mod:`bagnold.scene.state_file`), so that engines (writers) and analysis (readers) both
depend on it and on nothing of each other.
"""

from __future__ import annotations

import csv
import enum
import hashlib
import json
import math
import os
import re
import zipfile
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.manifest import ANALYSIS_FILES as MANIFEST_ANALYSIS_FILES
from bagnold.manifest import write_manifest
from bagnold.safefs import (  # noqa: F401 (re-exported: the run directory's safety rules)
    UnsafePathError,
    check_regular_file,
    member_path,
    open_new_file,
    relative_member,
    remove_member,
    replace_atomically,
    write_member_text,
)
from bagnold.scene.contact_physics import moment_of_inertia
from bagnold.scene.model import Gravity
from bagnold.scene.state_file import FINAL_STATE_COLUMNS, read_state_csv  # noqa: F401 (re-export)

SERIES_COLUMNS = (
    "step",
    "time",
    "kinetic_energy",
    "rotational_energy",
    "mean_vx",
    "mean_vz",
    "max_overlap",
    "contacts",
)
SNAPSHOT_DIR = "snapshots"
SERIES_LINE_END = "\r\n"  # csv's default: every run directory written so far uses it


@dataclass(frozen=True)
class Snapshot:
    """One sampled instant of a granular system.

    Arrays: ``ids (N,)``, ``positions, velocities, angular_velocities (N, 3)``,
    ``diameters, masses (N,)``, ``fixed (N,) bool``; contacts: ``contact_i, contact_j (M,)``
    row indices into the particle arrays, ``contact_force (M, 3)`` force on ``i`` by ``j``,
    ``contact_branch (M, 3)`` = ``r_i - r_j``. Scalars: ``step``, ``time``, ``dimension``,
    ``box = (lx, ly)``, ``tilt_deg``, ``gravity`` (magnitude g).
    """

    step: int
    time: float
    dimension: int
    box: tuple[float, float]
    tilt_deg: float
    gravity: float
    ids: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray
    diameters: np.ndarray
    masses: np.ndarray
    fixed: np.ndarray
    contact_i: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    contact_j: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    contact_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_branch: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def particle_count(self) -> int:
        return int(self.ids.shape[0])

    @property
    def gravity_vector(self) -> np.ndarray:
        """Eq 7: ``g (sin(theta), 0, -cos(theta))`` -- the tilted gravity the run felt, from
        its recorded tilt and magnitude (one formula: :attr:`bagnold.scene.Gravity.vector`)."""
        return np.array(Gravity(self.gravity, self.tilt_deg).vector)

    def moments_of_inertia(self, inertia: str | None = None) -> np.ndarray:
        """Each grain's moment of inertia: solid spheres (m d^2 / 10) in 3D, disks (m d^2 / 8)
        in 2D unless ``inertia`` (the scene's ``inertia`` key) says otherwise."""
        kind = inertia or ("disk" if self.dimension == 2 else "sphere")
        return np.asarray(moment_of_inertia(self.masses, self.diameters, kind))  # type: ignore[arg-type]

    @property
    def contact_count(self) -> int:
        return int(self.contact_i.shape[0])

    def save(self, path: Any) -> None:
        """Write the arrays to ``path`` (a file name or an open binary file)."""
        np.savez_compressed(
            path,
            step=np.int64(self.step),
            time=np.float64(self.time),
            dimension=np.int64(self.dimension),
            box=np.asarray(self.box, dtype=np.float64),
            tilt_deg=np.float64(self.tilt_deg),
            gravity=np.float64(self.gravity),
            ids=self.ids,
            positions=self.positions,
            velocities=self.velocities,
            angular_velocities=self.angular_velocities,
            diameters=self.diameters,
            masses=self.masses,
            fixed=self.fixed.astype(np.bool_),
            contact_i=self.contact_i,
            contact_j=self.contact_j,
            contact_force=self.contact_force,
            contact_branch=self.contact_branch,
        )

    @classmethod
    def load(cls, path: Path) -> Snapshot:
        """Read a snapshot; a truncated or foreign file is a ValueError naming it."""
        try:
            check_regular_file(Path(path), "snapshot")
        except UnsafePathError:
            raise
        except OSError as exc:
            raise ValueError(f"snapshot {path} cannot be read: {exc}") from None
        try:
            return cls._load(path)
        except (OSError, EOFError, KeyError, ValueError, IndexError, zipfile.BadZipFile) as exc:
            raise ValueError(f"snapshot {path} cannot be read (truncated or not a bagnold "
                             f"snapshot): {exc}") from None

    @classmethod
    def _load(cls, path: Path) -> Snapshot:
        with np.load(path, allow_pickle=False) as data:
            return cls(
                step=int(data["step"]),
                time=float(data["time"]),
                dimension=int(data["dimension"]),
                box=(float(data["box"][0]), float(data["box"][1])),
                tilt_deg=float(data["tilt_deg"]),
                gravity=float(data["gravity"]),
                ids=data["ids"],
                positions=data["positions"],
                velocities=data["velocities"],
                angular_velocities=data["angular_velocities"],
                diameters=data["diameters"],
                masses=data["masses"],
                fixed=data["fixed"].astype(bool),
                contact_i=data["contact_i"],
                contact_j=data["contact_j"],
                contact_force=data["contact_force"],
                contact_branch=data["contact_branch"],
            )


def snapshot_name(step: int) -> str:
    return f"{SNAPSHOT_DIR}/snapshot_{step:010d}.npz"


def snapshot_path(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / snapshot_name(step)


def write_snapshot(run_dir: Path, snapshot: Snapshot) -> Path:
    """Write a snapshot atomically: a crash or a full disk leaves no half-written file."""
    member_path(run_dir, SNAPSHOT_DIR, directory=True)
    (Path(run_dir) / SNAPSHOT_DIR).mkdir(parents=True, exist_ok=True)
    path = member_path(run_dir, snapshot_name(snapshot.step))
    tmp = path.with_name(path.stem + ".tmp.npz")
    try:
        with open_new_file(tmp, binary=True) as handle:
            snapshot.save(handle)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


_SNAPSHOT_NAME = re.compile(r"snapshot_(\d+)\.npz")


def list_snapshots(run_dir: Path) -> list[Path]:
    """The run's snapshot files in step order; a temporary file that a killed writer left
    (``snapshot_N.tmp.npz``) is not a snapshot. A ``snapshots`` link, or a snapshot that is
    not a regular file, is an UnsafePathError."""
    folder = member_path(run_dir, SNAPSHOT_DIR, directory=True)
    if not folder.is_dir():
        return []
    found = sorted((p for p in folder.glob("snapshot_*.npz") if _SNAPSHOT_NAME.fullmatch(p.name)),
                   key=lambda p: int(p.stem.split("_")[-1]))  # by step: 10^10 has 11 digits
    for path in found:
        member_path(run_dir, f"{SNAPSHOT_DIR}/{path.name}")
    return found


def remove_temporaries(run_dir: Path) -> None:
    """Delete the temporary files of an atomic write that a ``kill -9`` interrupted (they
    are never read, but they must not pile up beside the data)."""
    run_dir = Path(run_dir)
    member_path(run_dir, SNAPSHOT_DIR, directory=True)
    for folder in (run_dir, run_dir / SNAPSHOT_DIR):
        if folder.is_dir():
            for leftover in list(folder.glob("*.tmp.npz")) + list(folder.glob("*.tmp")):
                leftover.unlink(missing_ok=True)  # a link is removed itself, never followed


def remove_snapshots(run_dir: Path, after_step: int = -1) -> None:
    """Delete the run's snapshots of steps after ``after_step`` (all by default)."""
    for snap in list_snapshots(run_dir):
        if int(snap.stem.split("_")[-1]) > after_step:
            snap.unlink()


def read_snapshots(run_dir: Path, first_step: int = 0) -> list[Snapshot]:
    """All snapshots of a run at or after ``first_step``, in step order."""
    snaps = [Snapshot.load(p) for p in list_snapshots(run_dir)]
    return [s for s in snaps if s.step >= first_step]


def write_summary(run_dir: Path, summary: dict[str, Any]) -> None:
    text = json.dumps(summary, indent=2, sort_keys=True, default=_json_default) + "\n"
    write_member_text(Path(run_dir), "summary.json", text)


def read_summary(run_dir: Path) -> dict[str, Any]:
    """``summary.json``; FileNotFoundError when absent, ValueError naming it when damaged."""
    path = member_path(Path(run_dir), "summary.json")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"summary {path} is not valid JSON (truncated?): {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"summary {path} is not a JSON object")
    return data


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_final_state(run_dir: Path, snapshot: Snapshot, name: str = "final_state.csv") -> None:
    """``final_state.csv`` (or ``name``) sorted by particle id; also a valid ``[init]
    state_file``."""
    order = np.argsort(snapshot.ids, kind="stable")
    table = np.column_stack(
        [
            snapshot.ids[order],
            snapshot.positions[order],
            snapshot.velocities[order],
            snapshot.angular_velocities[order],
            snapshot.diameters[order],
            snapshot.fixed[order].astype(np.int64),
        ]
    )
    def write(tmp: Path) -> None:
        with open_new_file(tmp) as handle:
            writer = csv.writer(handle)
            writer.writerow(FINAL_STATE_COLUMNS)
            for row in table:
                writer.writerow(
                    [int(row[0])] + [repr(float(v)) for v in row[1:11]] + [int(row[11])]
                )

    replace_atomically(member_path(Path(run_dir), name), write)


class SeriesWriter:
    """Append-only ``series.csv`` (step-resolved scalars for steady-state detection)."""

    def __init__(self, run_dir: Path, append: bool = False) -> None:
        self.path = member_path(Path(run_dir), "series.csv")
        exists = self.path.exists() and append
        if exists:  # O_NOFOLLOW: a link planted after the check is not written through
            descriptor = os.open(self.path, os.O_WRONLY | os.O_APPEND
                                 | getattr(os, "O_NOFOLLOW", 0))
            self._handle = os.fdopen(descriptor, "a", newline="")
        else:
            self.path.unlink(missing_ok=True)
            self._handle = open_new_file(self.path)
        # one line ending for the whole file: csv's default, CRLF, as every earlier run wrote
        self._writer = csv.writer(self._handle, lineterminator=SERIES_LINE_END)
        if not exists:
            self._writer.writerow(SERIES_COLUMNS)

    def write(self, row: dict[str, float]) -> None:
        self._writer.writerow([row[c] for c in SERIES_COLUMNS])
        self._handle.flush()

    def close(self) -> None:
        self._handle.close()


def truncate_after(run_dir: Path, step: int) -> None:
    """Drop the snapshots and series rows a run wrote after ``step`` (where it resumes), so
    that an interrupted invocation leaves nothing that the resumed one would write twice.
    The rows kept are kept byte for byte, with the file's one line ending, so that a resumed
    run's ``series.csv`` is the same bytes as an uninterrupted one's."""
    remove_temporaries(run_dir)
    remove_snapshots(run_dir, after_step=step)
    series = member_path(Path(run_dir), "series.csv")
    if series.exists():
        lines = series.read_bytes().splitlines()
        width = len(SERIES_COLUMNS)
        end = SERIES_LINE_END.encode()
        kept = [lines[0]] if lines else [",".join(SERIES_COLUMNS).encode()]
        for line in lines[1:]:  # a line cut short by a crash is dropped, not parsed
            cells = line.decode("ascii", "replace").split(",")
            if len(cells) == width and _finite(cells[0]) and float(cells[0]) <= step:
                kept.append(line)
        data = b"".join(line + end for line in kept)

        def write(tmp: Path) -> None:
            with open_new_file(tmp, binary=True) as handle:
                handle.write(data)

        replace_atomically(series, write)


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def read_series(run_dir: Path) -> dict[str, np.ndarray]:
    """``series.csv`` as columns; a truncated or foreign file is a ValueError naming the file
    and the row (lines of the file, header line 1)."""
    path = check_regular_file(member_path(Path(run_dir), "series.csv"), "series file")
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError:
        raise ValueError(f"series file {path} is not a text (CSV) file") from None
    if not lines:
        raise ValueError(f"series file {path} is empty; expected header {SERIES_COLUMNS}")
    header = [h.strip() for h in lines[0].split(",")]
    if "step" not in header or "time" not in header:
        raise ValueError(f"series file {path}: header {header} lacks step and time")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(header):
            raise ValueError(f"series file {path}, row {number}: {len(cells)} values, the "
                             f"header has {len(header)} (a truncated file?)")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            raise ValueError(f"series file {path}, row {number}: {line!r} holds a value that "
                             "is not a number") from None
    table = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: table[:, k] for k, name in enumerate(header)}


# ---- the series row and the summary: one definition for every writer ------------------------
def series_row(step: int, time: float, velocities: np.ndarray, angular_velocities: np.ndarray,
               masses: np.ndarray, inertia: np.ndarray, fixed: np.ndarray, max_overlap: float,
               contacts: int) -> dict[str, float]:
    """One row of ``series.csv`` from per-particle arrays (any row order).

    Energies are summed over the mobile particles; ``mean_vx``/``mean_vz`` are their
    mass-weighted means (centre-of-mass velocity). ``max_overlap`` is δ/d of the deepest
    contact, ``contacts`` the number of touching pairs.
    """
    mobile = ~np.asarray(fixed, dtype=bool)
    v = np.asarray(velocities)[mobile]
    w = np.asarray(angular_velocities)[mobile]
    m = np.asarray(masses, dtype=float)[mobile]
    inertia_mobile = np.asarray(inertia, dtype=float)[mobile]
    total_mass = float(m.sum())
    if total_mass > 0:
        momentum = m @ v
        mean_vx, mean_vz = float(momentum[0] / total_mass), float(momentum[2] / total_mass)
    else:
        mean_vx = mean_vz = 0.0
    return {
        "step": int(step), "time": float(time),
        "kinetic_energy": float(0.5 * np.sum(m * np.sum(v * v, axis=1))),
        "rotational_energy": float(0.5 * np.sum(inertia_mobile * np.sum(w * w, axis=1))),
        "mean_vx": mean_vx, "mean_vz": mean_vz,
        "max_overlap": float(max_overlap), "contacts": int(contacts),
    }


def state_hash(ids: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
               angular_velocities: np.ndarray, diameters: np.ndarray, fixed: np.ndarray) -> str:
    """sha256 (16 hex digits) of an initial state's arrays, in particle-id order, so that
    "the same initial state for every engine" can be checked, not assumed."""
    order = np.argsort(np.asarray(ids), kind="stable")
    digest = hashlib.sha256()
    for array, dtype in ((ids, np.int64), (positions, np.float64), (velocities, np.float64),
                         (angular_velocities, np.float64), (diameters, np.float64),
                         (fixed, np.uint8)):
        digest.update(np.ascontiguousarray(np.asarray(array)[order], dtype=dtype).tobytes())
    return digest.hexdigest()[:16]


@dataclass
class RunSummary:
    """``summary.json``: what ran, how far, how fast and whether it completed.

    ``steps`` is the run's total step count so far (all invocations), ``steps_this_invocation``
    those of the last invocation (a resumed run continues where the previous one stopped);
    ``invocations`` lists each invocation's first and last step and how it started
    (``fresh``, ``checkpoint``: bit-for-bit, or ``final-state``: positions and velocities
    only, contact history reset). ``particle_steps_per_second`` uses ``stepping_seconds``
    (time spent stepping, without start-up and output).
    """

    engine: str
    engine_version: str | None
    engine_variant: str
    scene: str
    dimension: int
    particles: int
    mobile_particles: int
    steps: int
    steps_this_invocation: int
    dt: float
    time: float
    integrator: str
    wall_seconds: float
    stepping_seconds: float
    particle_steps_per_second: float | None
    kinetic_energy: float | None
    rotational_energy: float | None
    max_overlap: float | None
    contacts: int | None
    deviations: list[dict[str, str]]
    threads: int
    completed: bool
    failure: str | None
    provenance: dict[str, Any]
    initial_state_hash: str | None = None
    mpi_ranks: int = 1
    engine_parameters: dict[str, Any] | None = None
    engine_command: str | None = None
    engine_input: str | None = None
    engine_seconds: float | None = None
    invocations: list[dict[str, Any]] = field(default_factory=list)
    # the scene's accepted-but-suspicious settings (Scene.suspicious, docs/scene.md), each
    # {check, key, value, reason}: they stay with the run, not only on a terminal
    scene_warnings: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def __getitem__(self, key: str) -> Any:
        """``summary["steps"]`` reads like the JSON file it is written to."""
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key: object) -> bool:
        return key in self._names()

    def get(self, key: str, default: Any = None) -> Any:
        return getattr(self, key) if key in self._names() else default

    @classmethod
    def _names(cls) -> set[str]:
        return {f.name for f in fields(cls)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunSummary:
        known = cls._names()
        return cls(**{k: v for k, v in data.items() if k in known})

    def write(self, run_dir: Path) -> None:
        write_summary(run_dir, self.to_dict())

    @classmethod
    def read(cls, run_dir: Path) -> RunSummary:
        return cls.from_dict(read_summary(run_dir))


# ---- the lifecycle: one writer for every engine and the importer ---------------------------
FAILURE_FILE = "failure.json"
CHECKPOINT_FILE = "checkpoint.npz"
SCENE_FILE = "scene.toml"
INITIAL_STATE_FILE = "initial_state.csv"  # a scene's [init] state_file, as the run read it
# Files that later stages write beside a run (the analysis; the study runner's job record):
# never part of a run's own record, so a fresh run or a resume removes the analysis' ones.
ANALYSIS_FILES = MANIFEST_ANALYSIS_FILES
# Every file a run writes; a fresh start removes all of them first, so nothing of an earlier
# run in the same directory stays beside the new data.
RUN_FILES = ("series.csv", "final_state.csv", INITIAL_STATE_FILE, "summary.json", FAILURE_FILE,
             CHECKPOINT_FILE, "manifest.json", *ANALYSIS_FILES)


class RunDirectory:
    """A run directory's lifecycle, for every writer (the reference engine, each adapter,
    the importer): fresh start, resume, failure, and the manifest at the end.

    Every file is read, written and deleted through :func:`member_path`: regular files inside
    the directory only, so a link or a FIFO planted in a received run directory is refused,
    never followed. Writes are atomic.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def member(self, name: str) -> Path:
        return member_path(self.path, name)

    def create(self) -> RunDirectory:
        self.path.mkdir(parents=True, exist_ok=True)
        return self

    def write_text(self, name: str, text: str) -> Path:
        return write_member_text(self.path, name, text)

    def remove(self, *names: str) -> None:
        for name in names:
            remove_member(self.path, name)

    def start_fresh(self, scene: Any, extra_files: tuple[str, ...] = ()) -> None:
        """Remove every file an earlier run left here (its snapshots, temporaries, checkpoint,
        manifest and analysis) and write the scene that this run runs (a
        :class:`bagnold.scene.Scene`). A scene's state file is stored beside it as
        ``initial_state.csv`` (byte for byte), and ``scene.toml`` names it so: the run
        directory holds all it needs to be rerun, wherever it is copied."""
        state_bytes = None
        if scene.state_file is not None:  # read before the clean-up: it may be our own copy
            source = check_regular_file(scene.resolve_path(scene.state_file), "state file")
            state_bytes = source.read_bytes()
        self.clear(extra_files)
        if state_bytes is not None:
            def write(tmp: Path) -> None:
                with open_new_file(tmp, binary=True) as handle:
                    handle.write(state_bytes)

            replace_atomically(self.member(INITIAL_STATE_FILE), write)
            self.write_text(SCENE_FILE, scene.to_toml(state_file_as=INITIAL_STATE_FILE))
        else:
            self.write_text(SCENE_FILE, scene.to_toml())

    def clear(self, extra_files: tuple[str, ...] = ()) -> None:
        """Create the directory, or remove every file an earlier run left in it."""
        self.create()
        remove_temporaries(self.path)
        remove_snapshots(self.path)
        self.remove(*RUN_FILES, *extra_files)

    def prepare_resume(self, step: int) -> None:
        """Drop what an interrupted invocation wrote after ``step``, and the failure and
        analysis files that no longer describe the run."""
        truncate_after(self.path, step)
        self.remove(FAILURE_FILE, *ANALYSIS_FILES)

    def write_failure(self, failure: RunFailure, **details: Any) -> None:
        """``failure.json``: the typed record and ``details`` (how to continue: checkpoint,
        checkpoint_step, resume; the engine's log)."""
        if not isinstance(failure, RunFailure):
            raise TypeError(f"write_failure: failure = {failure!r}: must be a RunFailure")
        record = {**failure.to_dict(), **details}
        self.write_text(FAILURE_FILE, json.dumps(record, indent=2, default=_json_default,
                                                 allow_nan=False))

    def read_failure(self) -> RunFailure | None:
        """The run's :class:`RunFailure`, or None when it has no ``failure.json``."""
        return read_failure(self.path)

    def finish(self) -> Path:
        """Write ``manifest.json`` last: the sha256 of every file the run wrote."""
        return write_manifest(self.path)


# ---- failures: one typed record, written by every engine, read by every study ---------------
class FailureKind(enum.Enum):
    """Why a run stopped before its last step. The value is what ``failure.json`` stores.

    The reference engine's core reports the first four (``_core.RunOutcome``), its Python
    guard the energy runaway; adapters report what their engine's output says.
    """

    NON_FINITE_STATE = "non-finite-state"          # a position, velocity, spin or overlap NaN/inf
    OVERLAP_BEYOND_BOUND = "overlap-beyond-bound"  # max overlap > [run] max_overlap
    PARTICLE_ESCAPED = "particle-escaped"          # a particle left the range the engine handles
    BOX_TOO_SMALL = "box-too-small"                # periodic box shorter than two neighbour cells
    ENERGY_RUNAWAY = "energy-runaway"              # more energy than gravity can supply
    PARTICLES_LOST = "particles-lost"              # the engine lost particles (LAMMPS lost atoms)
    # a particle left the region the engine's set-up simulates (YADE's cell, periodic in z
    # too, is made only so tall): a limit of the set-up, which a sound trajectory can reach
    OUTSIDE_DOMAIN = "outside-domain"
    TIMEOUT = "timeout"                            # wall time beyond the invocation's limit
    INTERRUPTED = "interrupted"                    # Ctrl-C
    WRITE_ERROR = "write-error"                    # the run directory could not be written
    ENGINE_ERROR = "engine-error"                  # the engine printed an error
    ENGINE_EXIT_STATUS = "engine-exit-status"      # the engine exited with a non-zero status
    STOPPED_EARLY = "stopped-early"                # fewer steps than asked, no error
    UNREADABLE_OUTPUT = "unreadable-output"        # the engine's output could not be read
    # a failure.json written before failures were typed (main 9fb74bd and earlier): only its
    # message and step are known
    UNRECORDED = "unrecorded"

    @property
    def diverged(self) -> bool:
        """Whether this stop means the integration diverged (a blow-up), not a fault of the
        set-up, the machine or the engine's process."""
        return self in DIVERGENCES


DIVERGENCES = frozenset({FailureKind.NON_FINITE_STATE, FailureKind.OVERLAP_BEYOND_BOUND,
                         FailureKind.PARTICLE_ESCAPED, FailureKind.ENERGY_RUNAWAY,
                         FailureKind.PARTICLES_LOST})


@dataclass(frozen=True)
class RunFailure:
    """How a run failed, as fields: ``kind``; the ``quantity`` the stopping check measured
    (a series column such as ``max_overlap``, a per-particle array such as ``position``, a
    scene key such as ``lx``, or "" when no quantity applies); the ``value`` it found and the
    ``limit`` it broke (None when not measured; NaN and infinities are kept); the ``step``
    at which the run stopped; and the ``message`` for people, which no program parses.

    Stored in ``failure.json`` (:meth:`RunDirectory.write_failure`) under these keys beside
    the older ``message`` and ``step``; non-finite numbers as the strings ``"nan"``,
    ``"inf"``, ``"-inf"`` so that the file stays strict JSON.
    """

    kind: FailureKind
    message: str
    step: int
    quantity: str = ""
    value: float | None = None
    limit: float | None = None

    @property
    def diverged(self) -> bool:
        return self.kind.diverged

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind.value, "quantity": self.quantity,
                "value": _number_to_json(self.value), "limit": _number_to_json(self.limit),
                "step": int(self.step), "message": self.message}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "failure record") -> RunFailure:
        """Read a record; one without ``kind`` (written before failures were typed) is
        :attr:`FailureKind.UNRECORDED` with its message and step. A damaged one is a
        ValueError naming the key, the value and what is allowed."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: not a JSON object")
        allowed = [k.value for k in FailureKind]
        raw_kind = data.get("kind", FailureKind.UNRECORDED.value)
        try:
            kind = FailureKind(raw_kind)
        except ValueError:
            raise ValueError(f"{source}: key 'kind' = {raw_kind!r}: must be one of "
                             f"{allowed}") from None
        step = data.get("step", 0)
        if isinstance(step, bool) or not isinstance(step, int):
            raise ValueError(f"{source}: key 'step' = {step!r}: must be an integer")
        message = data.get("message", "")
        if not isinstance(message, str):
            raise ValueError(f"{source}: key 'message' = {message!r}: must be a string")
        quantity = data.get("quantity", "") or ""
        if not isinstance(quantity, str):
            raise ValueError(f"{source}: key 'quantity' = {quantity!r}: must be a string")
        return cls(kind=kind, message=message, step=step, quantity=quantity,
                   value=_number_from_json(data.get("value"), f"{source}: key 'value'"),
                   limit=_number_from_json(data.get("limit"), f"{source}: key 'limit'"))


def read_failure(run_dir: Path) -> RunFailure | None:
    """``failure.json`` of a run directory as a :class:`RunFailure` (None when absent);
    a damaged file is a ValueError naming it."""
    path = member_path(Path(run_dir), FAILURE_FILE)
    if not path.exists():
        return None
    check_regular_file(path, "failure record")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"failure record {path} is not valid JSON (truncated?): {exc}"
                         ) from None
    return RunFailure.from_dict(data, f"failure record {path}")


_NON_FINITE_TEXT = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _number_to_json(value: float | None) -> float | str | None:
    if value is None:
        return None
    value = float(value)
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def _number_from_json(value: Any, where: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, str) and value in _NON_FINITE_TEXT:
        return _NON_FINITE_TEXT[value]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where} = {value!r}: must be a number, null, or one of "
                         f"{sorted(_NON_FINITE_TEXT)}")
    return float(value)
