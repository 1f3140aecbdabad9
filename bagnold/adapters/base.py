"""What every adapter shares: the engine subprocess, deviations, and the run-directory writer.

An adapter (``lammps.py``, ``liggghts.py``, ``yade.py``) only writes its engine's input and
reads its engine's output into :class:`AtomFrame` and :class:`ContactFrame` objects; this
module turns those into the run directory the reference engine writes (:mod:`bagnold.rundir`):
``series.csv`` (kinetic energies, mean velocities, overlaps, contact counts computed here from
positions, the same way for every engine), ``snapshots/``, ``final_state.csv``,
``summary.json``, plus ``scene.toml``, the engine's input file and ``engine.log``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bagnold._lazy import cKDTree
from bagnold.adapters import mapping
from bagnold.manifest import refuse_existing_run
from bagnold.progress import Progress, ProgressMeter
from bagnold.provenance import provenance
from bagnold.rundir import (
    FAILURE_FILE,
    FailureKind,
    RunDirectory,
    RunFailure,
    RunSummary,
    SeriesWriter,
    Snapshot,
    member_path,
    open_new_file,
    read_summary,
    state_hash,
    write_final_state,
    write_snapshot,
)
from bagnold.rundir import series_row as rundir_series_row
from bagnold.scene import ParticleState, Scene, build_initial_state, integrators
from bagnold.scene.generate import read_state_file
from bagnold.scene.model import DEFAULT_PRECISION, SceneError

ENGINE_LOG = "engine.log"
ENGINE_OUTPUT = "engine_output"  # the engine's raw dumps, inside the run directory
FAILURE = FAILURE_FILE


class EngineUnavailableError(RuntimeError):
    """The engine's executable is not installed (or cannot be started)."""


class EngineRunError(RuntimeError):
    """The engine crashed, printed an error or ran past its timeout; the message quotes the
    engine's error lines and names its log. ``failure`` is the typed record
    (:class:`bagnold.rundir.RunFailure`) when the run directory got one."""

    def __init__(self, message: str, failure: RunFailure | None = None) -> None:
        super().__init__(message)
        self.failure = failure


# ---- deviations -------------------------------------------------------------------------
@dataclass(frozen=True)
class Deviation:
    """One way an engine's law differs from the paper's (Ertas et al. 2000, Eqs 1-7).

    ``equation`` names the paper's equation concerned; ``effect`` says how large the
    difference is expected to be, so a report can judge a discrepancy against it.
    """

    id: str
    equation: str
    description: str
    effect: str

    def to_dict(self) -> dict[str, str]:
        return {"id": self.id, "equation": self.equation, "description": self.description,
                "effect": self.effect}


# ---- the engine subprocess --------------------------------------------------------------
@dataclass
class ProcessOutcome:
    returncode: int | None
    wall_seconds: float
    timed_out: bool
    error_lines: list[str]
    log_path: Path


class ProgressReporter(ProgressMeter):
    """The ``progress`` of an engine subprocess (:mod:`bagnold.progress`): ``update`` takes
    the step its log reports, counted from this invocation's start ``offset``; the records
    count from the start of the run. Called on the thread that reads the engine's log."""

    def __init__(self, engine: str, total: int, particles: int, progress: Progress, *,
                 offset: int = 0, dt: float = 0.0) -> None:
        super().__init__(progress, engine=engine, total=total, particles=particles, dt=dt,
                         start=offset)

    def update(self, step: int, kinetic_energy: float | None = None,
               time_now: float | None = None) -> None:
        super().update(self.start + step, kinetic_energy, time_now)


def run_engine_process(
    command: list[str],
    cwd: Path,
    log_path: Path,
    *,
    timeout: float | None,
    step_of_line: Callable[[str], int | None],
    is_error_line: Callable[[str], bool],
    progress: ProgressReporter | None = None,
    env: dict[str, str] | None = None,
) -> ProcessOutcome:
    """Run an engine, copying its stdout and stderr into ``log_path`` as they come.

    The engine runs in its own process group, so that a timeout ends it and every process it
    started (mpirun's ranks) and nothing else. Lines for which ``is_error_line`` holds are
    collected for the error message; ``step_of_line`` turns progress lines into step numbers.
    """
    log_path.parent.mkdir(parents=True, exist_ok=True)
    errors: list[str] = []
    t0 = time.perf_counter()
    try:
        proc = subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                                errors="replace", env=env, preexec_fn=_engine_preexec)
    except OSError as exc:
        raise EngineUnavailableError(f"cannot start {command[0]!r}: {exc}") from exc

    def pump() -> None:
        assert proc.stdout is not None
        with open_new_file(log_path) as log:  # a link planted under its name is not followed
            log.write("# command: " + " ".join(command) + "\n")
            for line in proc.stdout:
                log.write(line)
                log.flush()
                if is_error_line(line) and len(errors) < 20:
                    errors.append(line.rstrip())
                if progress is not None:
                    step = step_of_line(line)
                    if step is not None:
                        progress.update(step)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    timed_out = False
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
        _terminate_group(proc)
    except BaseException:  # KeyboardInterrupt: do not leave the engine running
        _terminate_group(proc)
        raise
    reader.join(timeout=10.0)
    return ProcessOutcome(proc.returncode, time.perf_counter() - t0, timed_out, errors,
                          log_path)


def _terminate_group(proc: subprocess.Popen[str], grace: float = 5.0) -> None:
    """SIGTERM to the engine's whole process group (mpirun forwards it to its ranks), then,
    after ``grace`` seconds, SIGKILL to whatever of the group is left: no orphan survives,
    even a child that ignores SIGTERM after its parent exited."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=grace)


_PR_SET_PDEATHSIG = 1


def _engine_preexec() -> None:
    """In the engine's child process, before exec: a session (process group) of its own, and
    on Linux SIGTERM when bagnold dies, so that an engine never outlives a killed bagnold."""
    os.setsid()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - not glibc
            pass
        if os.getppid() == 1:  # bagnold already died between fork and prctl
            os._exit(1)


# The slowest engine measured here is YADE's Hertz-Mindlin at 0.85 M particle-steps/s on one
# core (docs/adapters.md); a run slower than a tenth of that is hung, not slow.
SLOWEST_THROUGHPUT = 0.85e5  # particle-steps per second
TIMEOUT_FLOOR = 120.0  # seconds: start-up (YADE ~1.5 s), input, output, a busy machine


def default_timeout(particles: int, steps: int) -> float:
    """Seconds an engine invocation of ``steps`` steps on ``particles`` particles may take
    before it counts as hung: the floor plus the run at a tenth of the slowest engine."""
    return TIMEOUT_FLOOR + max(int(particles), 1) * max(int(steps), 0) / SLOWEST_THROUGHPUT


def mpi_prefix(ranks: int | None) -> list[str]:
    """``mpirun -np N`` (with the flags a root user and a small machine need), or nothing."""
    if ranks is None or ranks <= 1:
        return []
    launcher = shutil.which("mpirun") or shutil.which("mpiexec")
    if launcher is None:
        raise EngineUnavailableError(f"{ranks} MPI ranks requested but neither mpirun nor "
                                     "mpiexec is installed")
    prefix = [launcher]
    if os.geteuid() == 0:
        prefix.append("--allow-run-as-root")
    if ranks > (os.cpu_count() or 1):
        prefix.append("--oversubscribe")
    return prefix + ["-np", str(int(ranks))]


def engine_environment(threads: int = 1) -> dict[str, str]:
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = str(max(1, threads))
    return env


# ---- what adapters read back ------------------------------------------------------------
@dataclass
class AtomFrame:
    """Per-particle state at one step, in scene coordinates (2D: the x-z plane)."""

    step: int
    ids: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray


@dataclass
class ContactFrame:
    """Contacts at one step: particle ids, and the force on ``id_i`` exerted by ``id_j``."""

    step: int
    id_i: np.ndarray
    id_j: np.ndarray
    force: np.ndarray


@dataclass
class EngineJob:
    """An engine run prepared by an adapter."""

    command: list[str]
    input_file: Path
    env: dict[str, str]
    step_of_line: Callable[[str], int | None]
    is_error_line: Callable[[str], bool]
    variant: str
    integrator: str
    extra: dict[str, Any] = field(default_factory=dict)


class ParticleTable:
    """Scene-side facts about the particles: masses, diameters, fixed flags, by id."""

    def __init__(self, scene: Scene, state: ParticleState) -> None:
        self.scene = scene
        self.ids = np.asarray(state.ids, dtype=np.int64)
        self.diameters = np.asarray(state.diameters, dtype=float)
        self.fixed = np.asarray(state.fixed, dtype=bool)
        self.masses = state.masses(scene.dimension, scene.inertia)
        self.inertia = state.moments_of_inertia(scene.dimension, scene.inertia)
        self.row_of_id = {int(i): k for k, i in enumerate(self.ids)}
        self.initial_positions = np.asarray(state.positions, dtype=float)

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])

    def rows(self, ids: np.ndarray) -> np.ndarray:
        try:
            return np.array([self.row_of_id[int(i)] for i in ids], dtype=np.int64)
        except KeyError as exc:
            raise EngineRunError(f"engine output names particle id {exc.args[0]}, which the "
                                 "scene does not have") from None

    def in_scene_order(self, frame: AtomFrame) -> AtomFrame:
        """The frame's rows reordered to the scene's particle order (missing rows: error)."""
        if frame.ids.shape[0] != self.count:
            raise EngineRunError(f"engine output at step {frame.step} has {frame.ids.shape[0]} "
                                 f"particles, the scene {self.count} (particles lost?)")
        order = np.argsort(self.rows(frame.ids))
        return AtomFrame(frame.step, frame.ids[order], frame.positions[order],
                         frame.velocities[order], frame.angular_velocities[order])


def minimum_image(delta: np.ndarray, scene: Scene) -> np.ndarray:
    """Branch vectors folded into the periodic box (x, and y in 3D); z is not periodic."""
    out = np.array(delta, dtype=float, copy=True)
    lx = scene.box.lx
    out[:, 0] -= lx * np.round(out[:, 0] / lx)
    if scene.dimension == 3:
        ly = scene.box.ly
        out[:, 1] -= ly * np.round(out[:, 1] / ly)
    return out


def overlapping_pairs(positions: np.ndarray, diameters: np.ndarray, fixed: np.ndarray,
                      scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (i, j, overlap delta, Eq 1) in contact, fixed-fixed pairs excluded (the
    reference engine never lets fixed particles interact)."""
    n = positions.shape[0]
    empty = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
    if n < 2:
        return empty
    lx = scene.box.lx
    pos = np.array(positions, dtype=float, copy=True)
    pos[:, 0] = np.mod(pos[:, 0], lx)
    if scene.dimension == 3:
        ly = scene.box.ly
        pos[:, 1] = np.mod(pos[:, 1], ly)
    else:
        ly = 1.0
        pos[:, 1] = 0.0
    pos[:, 1] = np.minimum(pos[:, 1], np.nextafter(ly, 0))
    pos[:, 0] = np.minimum(pos[:, 0], np.nextafter(lx, 0))
    pos[:, 2] -= pos[:, 2].min()
    d_max = float(diameters.max())
    zbox = 2.0 * float(pos[:, 2].max()) + 4.0 * d_max + 1.0
    box = np.array([lx, ly, zbox])
    tree = cKDTree(pos, boxsize=box)
    pairs = tree.query_pairs(d_max, output_type="ndarray")
    if pairs.size == 0:
        return empty
    i, j = pairs[:, 0], pairs[:, 1]
    delta = pos[i] - pos[j]
    delta -= box * np.round(delta / box)
    overlap = 0.5 * (diameters[i] + diameters[j]) - np.linalg.norm(delta, axis=1)
    keep = (overlap > 0) & ~(fixed[i] & fixed[j])
    return i[keep], j[keep], overlap[keep]


def series_row(frame: AtomFrame, table: ParticleTable) -> dict[str, float]:
    """The series row of an engine's frame (:func:`bagnold.rundir.series_row`), with overlaps
    and contacts counted here from positions, the same way for every engine."""
    _, _, overlap = overlapping_pairs(frame.positions, table.diameters, table.fixed, table.scene)
    return rundir_series_row(frame.step, frame.step * table.scene.run.dt, frame.velocities,
                             frame.angular_velocities, table.masses, table.inertia,
                             table.fixed, overlap.max() if overlap.size else 0.0, overlap.size)


def build_snapshot(frame: AtomFrame, contacts: ContactFrame | None, table: ParticleTable
                   ) -> Snapshot:
    """A :class:`Snapshot` from an engine's frame (scene order) and its contact list.

    Branch vectors r_i - r_j are the minimum images of the frame's positions; contacts
    between two fixed particles are dropped, as the reference engine has none.
    """
    scene = table.scene
    if contacts is not None and contacts.id_i.size:
        ci, cj = table.rows(contacts.id_i), table.rows(contacts.id_j)
        keep = ~(table.fixed[ci] & table.fixed[cj])
        ci, cj, force = ci[keep], cj[keep], np.asarray(contacts.force, dtype=float)[keep]
        branch = minimum_image(frame.positions[ci] - frame.positions[cj], scene)
    else:
        ci = cj = np.zeros(0, dtype=np.int64)
        force = branch = np.zeros((0, 3))
    return Snapshot(
        step=int(frame.step), time=float(frame.step * scene.run.dt), dimension=scene.dimension,
        box=(scene.box.lx, scene.box.ly), tilt_deg=scene.gravity.tilt_deg,
        gravity=scene.gravity.g, ids=table.ids.copy(), positions=frame.positions,
        velocities=frame.velocities, angular_velocities=frame.angular_velocities,
        diameters=table.diameters.copy(), masses=table.masses.copy(),
        fixed=table.fixed.copy(), contact_i=ci.astype(np.int64), contact_j=cj.astype(np.int64),
        contact_force=force.reshape(-1, 3), contact_branch=branch.reshape(-1, 3),
    )


# ---- the adapter --------------------------------------------------------------------------
class Adapter(ABC):
    """One real engine behind the reference engine's interface.

    Subclasses give ``name``, ``executable``, :meth:`version`, :meth:`deviations`,
    :meth:`mapping`, :meth:`check_scene`, :meth:`prepare` (write the input, return the
    command) and :meth:`read_output` (frames back); :meth:`run_scene` is common.
    """

    name: str = ""
    # Capabilities (the engine registry, bagnold.adapters.capabilities): the Scene
    # integrators this engine can express, and whether it runs MPI ranks.
    integrators: tuple[str, ...] = (integrators.VELOCITY_VERLET.name,)
    mpi: bool = False
    # The laws it can express (None: the keys of its mapping table,
    # bagnold.adapters.mapping.ENGINE_MAPPINGS), and the law it runs in place of a law it
    # cannot express (system law -> its own law; a study compares it under its own law)
    laws: tuple[str, ...] | None = None
    own_laws: dict[str, str] = {}
    executable: str = ""
    install_hint: str = ""
    # seconds each engine invocation may take; None: :func:`default_timeout` of its size
    invocation_timeout: float | None = None

    # -- discovery ------------------------------------------------------------------------
    def executable_path(self) -> str | None:
        return shutil.which(self.executable)

    def available(self) -> bool:
        return self.executable_path() is not None

    def unavailable_reason(self) -> str | None:
        if self.available():
            return None
        return (f"executable {self.executable!r} not found on PATH"
                + (f" (install: {self.install_hint})" if self.install_hint else ""))

    def require_available(self) -> None:
        reason = self.unavailable_reason()
        if reason is not None:
            raise EngineUnavailableError(f"engine {self.name!r} is not available: {reason}")

    # How to ask the engine its version: arguments after the executable, a regular expression
    # whose first group is the version, and a prefix for the reported string.
    version_arguments: tuple[str, ...] = ("--version",)
    version_pattern: str = r"(\S+)"
    version_prefix: str = ""
    _versions: dict[str, str | None] = {}  # probed once per engine and process

    def version(self) -> str | None:
        """The installed engine's version string (None when not installed)."""
        if self.name not in Adapter._versions:
            found = run_version_command([self.executable, *self.version_arguments],
                                        self.version_pattern)
            Adapter._versions[self.name] = f"{self.version_prefix}{found}" if found else None
        return Adapter._versions[self.name]

    @classmethod
    def expressible_laws(cls) -> tuple[str, ...]:
        """The registered laws this engine can express: :attr:`laws`, else its mapping
        table's."""
        if cls.laws is not None:
            return tuple(cls.laws)
        table = mapping.ENGINE_MAPPINGS.get(cls.name)
        return table.laws if table is not None else ()

    @abstractmethod
    def deviations(self, scene: Scene) -> list[dict[str, str]]:
        """Where this engine cannot express the paper's law for this scene."""

    @abstractmethod
    def mapping(self, scene: Scene) -> dict[str, Any]:
        """Engine parameter name -> value, and ``derivation`` (text)."""

    @abstractmethod
    def check_scene(self, scene: Scene, mpi_ranks: int | None) -> None:
        """Raise :class:`SceneError` for scenes this engine cannot run at all."""

    @abstractmethod
    def prepare(self, scene: Scene, state: ParticleState, out: Path, total_steps: int,
                threads: int, mpi_ranks: int | None) -> EngineJob:
        """Write the engine's input into ``out`` and return how to run it."""

    @abstractmethod
    def read_output(self, job: EngineJob, scene: Scene, out: Path
                    ) -> tuple[Iterable[AtomFrame], Iterable[AtomFrame], dict[int, ContactFrame]]:
        """(series frames, sample frames, contacts by step) of a finished or failed run;
        frames in step order; an incomplete last frame is dropped."""

    def engine_timing(self, out: Path) -> float | None:
        """Seconds the engine spent stepping, from its log, when it reports them."""
        return None

    # -- the run --------------------------------------------------------------------------
    def run_scene(self, scene: Scene, out_dir: str | Path, steps: int | None = None,
                  threads: int | None = None, progress: Progress = False,
                  mpi_ranks: int | None = None, timeout: float | None = None, *,
                  state: ParticleState | None = None, resume: bool = False,
                  overwrite: bool = False) -> RunSummary:
        """Run ``scene`` on this engine and write a run directory like the reference engine's.

        ``progress`` as for :func:`bagnold.reference_engine.run_scene` (False/None: silent;
        True: a bar or plain lines; a callable: called with a
        :class:`bagnold.progress.RunProgress` at each progress line of the engine's log,
        from the thread that reads it, and at the end; ``kinetic_energy`` is None there).
        An exception raised by the callback stops further calls and is raised once the
        engine has finished and the run directory is written.

        ``state`` is the initial configuration (default: the scene's own,
        :func:`build_initial_state`); the caller passes one object to every engine. With
        ``resume``, a completed run in ``out_dir`` continues to ``steps`` in total from its
        ``final_state.csv``: positions, velocities and spins carry over, the engine's contact
        history starts again from zero (recorded as a ``final-state`` invocation in the
        summary); series and snapshots are appended with steps counted on.

        Returns the summary. Raises :class:`EngineUnavailableError` when the engine is not
        installed, :class:`SceneError` for scenes it cannot express, and
        :class:`EngineRunError` when it fails (after writing what it produced, ``failure.json``
        and ``summary.json`` with ``completed = false``). A fresh run into a directory that
        already holds a run is refused unless ``overwrite`` (ExistingRunError).
        """
        if not resume:
            refuse_existing_run(out_dir, overwrite)
        self.require_available()
        self.check_scene(scene, mpi_ranks)
        total = scene.run.steps if steps is None else int(steps)
        if total < 0:
            raise ValueError(f"steps = {total}: must be >= 0")
        threads = threads or scene.run.threads
        out = Path(out_dir)
        run_directory = RunDirectory(out).create()
        wall0 = time.perf_counter()
        offset = 0
        invocations: list[dict[str, Any]] = []
        if resume:
            previous = self._resumable(out, total)
            offset = int(previous["steps"])
            invocations = list(previous.get("invocations") or [])
            initial_hash = previous.get("initial_state_hash")
            state = read_state_file(run_directory.member("final_state.csv"))
            run_directory.prepare_resume(offset)  # what an interrupted invocation left beyond it
        else:
            state = state if state is not None else build_initial_state(scene)
            initial_hash = state_hash(state.ids, state.positions, state.velocities,
                                      state.angular_velocities, state.diameters, state.fixed)
            run_directory.start_fresh(scene, extra_files=(ENGINE_LOG,))
        raw = member_path(out, ENGINE_OUTPUT, directory=True)
        if raw.exists():
            shutil.rmtree(raw)  # a real folder (checked): rmtree removes links, follows none
        raw.mkdir()
        table = ParticleTable(scene, state)
        remaining = total - offset
        if timeout is None:  # every invocation is bounded: an engine that hangs is stopped
            timeout = (self.invocation_timeout if self.invocation_timeout is not None
                       else default_timeout(table.count, remaining))
        job = self.prepare(scene, state, out, remaining, threads, mpi_ranks)
        reporter = ProgressReporter(self.name, total, table.count, progress, offset=offset,
                                    dt=scene.run.dt)
        outcome = run_engine_process(job.command, out, member_path(out, ENGINE_LOG),
                                     timeout=timeout,
                                     step_of_line=job.step_of_line,
                                     is_error_line=job.is_error_line, progress=reporter,
                                     env=job.env)
        last_step, final, last_row, read_error = self._write_outputs(job, scene, out, table,
                                                                     offset)
        failure = self._failure(outcome, timeout, last_step, total, read_error)
        reporter.finish(last_step - offset)  # the log's count, as update takes it
        stepping = self.engine_timing(out) or outcome.wall_seconds
        done = last_step - offset
        invocations.append({"first_step": offset, "last_step": int(last_step),
                            "start": "final-state" if resume else "fresh",
                            "target": int(total)})
        summary = RunSummary(
            engine=self.name, engine_version=self.version(), engine_variant=job.variant,
            scene=scene.name, dimension=scene.dimension, particles=table.count,
            mobile_particles=int((~table.fixed).sum()), steps=int(last_step),
            steps_this_invocation=int(done), dt=scene.run.dt,
            time=float(last_step * scene.run.dt), integrator=job.integrator,
            wall_seconds=time.perf_counter() - wall0, stepping_seconds=stepping,
            particle_steps_per_second=(table.count * done / stepping
                                       if stepping > 0 and done > 0 else None),
            kinetic_energy=last_row.get("kinetic_energy") if last_row else None,
            rotational_energy=last_row.get("rotational_energy") if last_row else None,
            max_overlap=last_row.get("max_overlap") if last_row else None,
            contacts=int(last_row["contacts"]) if last_row else None,
            deviations=self.deviations(scene), threads=threads, completed=failure is None,
            failure=None if failure is None else failure.message,
            provenance=provenance(threads, scene.seed, scene.hash()),
            initial_state_hash=initial_hash, mpi_ranks=mpi_ranks or 1,
            engine_parameters=self.mapping(scene), engine_command=" ".join(job.command),
            engine_input=job.input_file.name, engine_seconds=outcome.wall_seconds,
            invocations=invocations, scene_warnings=[w.to_dict() for w in scene.suspicious()],
        )
        if failure is None and final is not None:
            write_final_state(out, final)
        else:
            run_directory.write_failure(failure, log=str(outcome.log_path))
        summary.write(out)
        run_directory.finish()
        reporter.raise_error(f"engine {self.name} ran to step {last_step} of {total} ({out})")
        if failure is not None:
            raise EngineRunError(failure.message, failure)
        return summary

    def resume_point(self, out_dir: str | Path) -> int | None:
        """The step a ``resume=True`` run in ``out_dir`` would continue from, or None when
        there is nothing to continue (an adapter resumes from the final state of a completed
        invocation only; an invocation killed mid-run restarts from the one before)."""
        out = Path(out_dir)
        try:
            previous = read_summary(out)
        except (FileNotFoundError, ValueError):
            return None
        if not previous.get("completed") or not (out / "final_state.csv").exists():
            return None
        return int(previous["steps"])

    def _resumable(self, out: Path, total: int) -> dict[str, Any]:
        """The summary of the completed run in ``out`` that a resume continues."""
        try:
            previous = read_summary(out)
        except FileNotFoundError:
            raise FileNotFoundError(f"cannot resume: {out / 'summary.json'} does not "
                                    "exist") from None
        if not previous.get("completed") or not (out / "final_state.csv").exists():
            raise EngineRunError(f"cannot resume {out}: its last invocation did not complete "
                                 f"({previous.get('failure')}); an adapter resumes from the "
                                 "final state of a completed invocation only")
        if total < int(previous["steps"]):
            raise ValueError(f"steps = {total}: below the {previous['steps']} steps the run "
                             f"in {out} has already done")
        return previous

    def _failure(self, outcome: ProcessOutcome, timeout: float | None, last_step: int,
                 total: int, read_error: str | None) -> RunFailure | None:
        """The invocation's RunFailure, from the engine's process and output (None: it
        completed). In order: the timeout, the engine's error lines (what they mean for this
        engine: :meth:`failure_from_output`, else an engine error), a non-zero exit status,
        output that could not be read, fewer steps than asked."""
        log = outcome.log_path
        if outcome.timed_out:
            return RunFailure(
                kind=FailureKind.TIMEOUT, quantity="wall_seconds", value=outcome.wall_seconds,
                limit=None if timeout is None else float(timeout), step=int(last_step),
                message=f"engine {self.name} ran past its timeout of {timeout} s and was "
                        f"stopped; see {log}")
        if outcome.error_lines:
            quoted = "; ".join(outcome.error_lines[:3])
            message = f"engine {self.name} reported an error: {quoted} (log: {log})"
            known = self.failure_from_output(outcome, int(last_step), message)
            return known or RunFailure(kind=FailureKind.ENGINE_ERROR, step=int(last_step),
                                       message=message)
        if outcome.returncode not in (0, None):
            return RunFailure(
                kind=FailureKind.ENGINE_EXIT_STATUS, quantity="exit_status",
                value=float(outcome.returncode), limit=0.0, step=int(last_step),
                message=f"engine {self.name} exited with status {outcome.returncode}; "
                        f"see {log}")
        if read_error is not None:
            return RunFailure(kind=FailureKind.UNREADABLE_OUTPUT, step=int(last_step),
                              message=read_error)
        if last_step != total:
            return RunFailure(
                kind=FailureKind.STOPPED_EARLY, quantity="steps", value=float(last_step),
                limit=float(total), step=int(last_step),
                message=f"engine {self.name} stopped at step {last_step} of {total} without "
                        f"an error message; see {log}")
        return None

    def failure_from_output(self, outcome: ProcessOutcome, step: int, message: str
                            ) -> RunFailure | None:
        """What this engine's error output means, as a RunFailure with ``message``, when it
        is one the engine reports in a form of its own (LAMMPS: lost atoms; the YADE driver:
        a record line); None: a plain engine error. ``step`` is the last step written."""
        return None

    def _write_outputs(self, job: EngineJob, scene: Scene, out: Path, table: ParticleTable,
                       offset: int = 0
                       ) -> tuple[int, Snapshot | None, dict[str, float] | None, str | None]:
        """Series, snapshots and the final frame from whatever the engine produced; the
        engine counts steps from 0, the run directory from ``offset`` (a resumed run)."""
        series = SeriesWriter(out, append=offset > 0)
        last_step, final, last_row = offset, None, None
        read_error: str | None = None
        try:
            series_frames, sample_frames, contacts = self.read_output(job, scene, out)
            seen: set[int] = set()
            for frame in _in_step_order(series_frames):
                if frame.step in seen or (offset and frame.step == 0):
                    continue  # a resumed run's step 0 is the row already written
                seen.add(frame.step)
                frame = _shifted(table.in_scene_order(frame), offset)
                last_row = series_row(frame, table)
                series.write(last_row)
                if frame.step >= last_step:
                    last_step = frame.step
                    final = build_snapshot(frame, None, table)
            sample_every = scene.run.sample_every
            for frame in _in_step_order(sample_frames):
                if frame.step == 0 or frame.step % sample_every:
                    continue
                contact = contacts.get(frame.step)
                frame = _shifted(table.in_scene_order(frame), offset)
                write_snapshot(out, build_snapshot(frame, contact, table))
        except EngineRunError as exc:
            read_error = str(exc)
        finally:
            series.close()
        return last_step, final, last_row, read_error


def _shifted(frame: AtomFrame, offset: int) -> AtomFrame:
    if not offset:
        return frame
    return AtomFrame(frame.step + offset, frame.ids, frame.positions, frame.velocities,
                     frame.angular_velocities)


def _in_step_order(frames: Iterable[AtomFrame]) -> Iterator[AtomFrame]:
    previous = -1
    for frame in frames:
        if frame.step < previous:
            raise EngineRunError(f"engine output goes back from step {previous} to {frame.step}")
        previous = frame.step
        yield frame


# ---- small helpers for adapters -----------------------------------------------------------
def run_version_command(command: list[str], pattern: str, timeout: float = 30.0) -> str | None:
    """First match of ``pattern`` (group 1) in a command's output, run in a scratch folder
    so that engines that write a log on start (LIGGGHTS) leave nothing behind."""
    import tempfile

    if shutil.which(command[0]) is None:
        return None
    with tempfile.TemporaryDirectory(prefix="bagnold-version-") as scratch:
        try:
            proc = subprocess.Popen(command, cwd=scratch, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, errors="replace",
                                    stdin=subprocess.DEVNULL, preexec_fn=_engine_preexec)
        except OSError:
            return None
        try:
            output, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:  # a hung binary: its whole group goes
            _terminate_group(proc, grace=1.0)  # type: ignore[arg-type]
            return None
    match = re.search(pattern, output or "")
    return match.group(1).strip() if match else None


def run_setting_notes(scene: Scene, engine_integrator: str) -> list[Deviation]:
    """Deviations when the scene asks for an integrator the engine does not have, or for the
    reference engine's mixed-precision kernel (an engine runs its own double arithmetic)."""
    out = []
    verlet = integrators.VELOCITY_VERLET.name
    if not (scene.run.integrator == verlet and engine_integrator in (verlet, "leapfrog")):
        out.append(Deviation(
            "integrator", "Eqs 5-7 (time integration)",
            f"the scene asks for {scene.run.integrator!r}; this engine integrates with "
            f"{engine_integrator}",
            "trajectories differ at O(dt^2) per step; time averages agree within their errors",
        ))
    if scene.run.precision != DEFAULT_PRECISION:
        out.append(Deviation(
            "precision", "Eqs 1-6 (arithmetic)",
            f"the scene asks for precision {scene.run.precision!r} (the reference engine's "
            "float batch kernel); this engine computes every contact in double",
            "none beyond the float kernel's own error, which the accuracy study prices",
        ))
    return out


def unsupported(key: str, value: Any, engine: str, why: str) -> SceneError:
    return SceneError(f"scene key {key} = {value!r}: engine {engine!r} cannot run it ({why})")
