"""Python face of the compiled reference engine: construction from a Scene, stepping,
zero-copy views, snapshots, checkpoints and the run loop that writes a run directory."""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
import zipfile
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.manifest import refuse_existing_run
from bagnold.progress import Progress, ProgressMeter
from bagnold.provenance import provenance
from bagnold.reference_engine import _core
from bagnold.rundir import (
    FailureKind,
    RunDirectory,
    RunFailure,
    RunSummary,
    SeriesWriter,
    Snapshot,
    UnsafePathError,
    check_regular_file,
    member_path,
    open_new_file,
    read_summary,
    series_row,
    state_hash,
    write_final_state,
    write_snapshot,
)
from bagnold.scene import ParticleState, Scene, build_initial_state
from bagnold.scene.contact_physics import moment_of_inertia
from bagnold.scene.stability import (
    ENERGY_GUARD_FACTOR,
    ENERGY_QUANTITY,
    gravity_energy_bound,
)

ENGINE_NAME = "reference"
CHECKPOINT = "checkpoint.npz"


class BlowUpError(RuntimeError):
    """A run diverged: non-finite, overlapped beyond its bound, escaped or gained energy.
    ``failure`` is the typed record (:class:`bagnold.rundir.RunFailure`); the message is its
    message, for people."""

    def __init__(self, failure: RunFailure) -> None:
        super().__init__(failure.message)
        self.failure = failure


# The core's RunOutcome (core/run_status.hpp) as the run directory's FailureKind.
FAILURE_KIND_OF_OUTCOME: dict[_core.RunOutcome, FailureKind] = {
    _core.RunOutcome.non_finite_state: FailureKind.NON_FINITE_STATE,
    _core.RunOutcome.overlap_beyond_bound: FailureKind.OVERLAP_BEYOND_BOUND,
    _core.RunOutcome.particle_escaped: FailureKind.PARTICLE_ESCAPED,
    _core.RunOutcome.box_too_small: FailureKind.BOX_TOO_SMALL,
}


def failure_of_status(status: _core.RunStatus, context: str = "") -> RunFailure:
    """The RunFailure of a core run that did not complete: its fields as the core measured
    them (the quantity by the core's name for it), ``context`` appended to the message."""
    quantity = status.quantity.name
    return RunFailure(
        kind=FAILURE_KIND_OF_OUTCOME[status.outcome], message=status.message + context,
        step=int(status.step), quantity="" if quantity == "none" else quantity,
        value=float(status.value),  # NaN or inf for a non-finite state: what was found
        limit=None if math.isnan(status.limit) else float(status.limit))  # NaN: no bound


def _settings(scene: Scene, threads: int) -> _core.EngineSettings:
    s = _core.EngineSettings()
    s.dimension = scene.dimension
    s.lx = scene.box.lx
    s.ly = scene.box.ly if scene.dimension == 3 else 0.0
    gx, _gy, gz = scene.gravity.vector
    s.gravity_x, s.gravity_z = gx, gz
    s.dt = scene.run.dt
    s.skin = scene.run.skin
    s.integrator = scene.run.integrator
    s.precision = scene.run.precision
    s.threads = threads
    s.max_overlap_bound = scene.run.max_overlap
    s.sort_every = scene.run.sort_every
    c = s.contact
    c.kn = scene.contact.kn
    c.ks = scene.contact.kt
    c.tau_n = scene.contact.tau_n
    c.tau_s = scene.contact.tau_t
    c.mu = scene.contact.mu
    c.clamp_attractive = scene.contact.clamp_attractive
    s.contact = c
    return s


class ReferenceEngine:
    """The paper's contact law (Eqs 1-7) on a Scene.

    ```python
    >>> from bagnold.scene import Scene
    >>> scene = Scene.from_dict({"dimension": 3, "box": {"lx": 5.0, "ly": 5.0},
    ...     "contact": {"mu": 0.0}, "particles": [{"x": 1.0, "y": 1.0, "z": 1.0}]})
    >>> engine = ReferenceEngine(scene)
    >>> engine.step(100)
    >>> round(float(engine.velocities[0, 2]), 6)  # free fall: v_z = -g t
    -0.01

    ```

    Array properties are read-only views of engine memory (no copies), in the engine's
    internal order (``ids`` maps rows to particle ids; rows are re-sorted spatially now and
    then for cache locality). They change as the engine steps: copy what you keep.
    """

    def __init__(self, scene: Scene, state: ParticleState | None = None,
                 threads: int | None = None) -> None:
        self.scene = scene
        self.threads = threads or scene.run.threads
        state = state if state is not None else build_initial_state(scene)
        self._core = _core.Engine(_settings(scene, self.threads), scene.contact.law)
        masses = state.masses(scene.dimension, scene.inertia)
        inertia = state.moments_of_inertia(scene.dimension, scene.inertia)
        self._core.set_particles(
            np.ascontiguousarray(state.positions, dtype=np.float64),
            np.ascontiguousarray(state.velocities, dtype=np.float64),
            np.ascontiguousarray(state.angular_velocities, dtype=np.float64),
            np.ascontiguousarray(state.diameters, dtype=np.float64),
            np.ascontiguousarray(masses, dtype=np.float64),
            np.ascontiguousarray(inertia, dtype=np.float64),
            np.ascontiguousarray(state.fixed, dtype=np.uint8),
            np.ascontiguousarray(state.ids, dtype=np.int64),
        )
        self._core.initialise_forces()

    # ---- state --------------------------------------------------------------------------
    description = property(lambda self: self._core.description)
    count = property(lambda self: self._core.count)
    step_count = property(lambda self: self._core.step)
    time = property(lambda self: self._core.time)
    positions = property(lambda self: self._core.positions)
    velocities = property(lambda self: self._core.velocities)
    angular_velocities = property(lambda self: self._core.angular_velocities)
    forces = property(lambda self: self._core.forces)
    torques = property(lambda self: self._core.torques)
    diameters = property(lambda self: self._core.diameters)
    masses = property(lambda self: self._core.masses)
    ids = property(lambda self: self._core.ids)
    max_overlap = property(lambda self: self._core.max_overlap)
    contact_count = property(lambda self: self._core.contact_count)

    @property
    def fixed(self) -> np.ndarray:
        return self._core.fixed.view(bool)

    def kinetic_energy(self) -> float:
        return self._core.kinetic_energy()

    def rotational_energy(self) -> float:
        return self._core.rotational_energy()

    def total_energy(self) -> float:
        """Kinetic + rotational + gravitational + elastic contact energy."""
        c = self._core
        return (c.kinetic_energy() + c.rotational_energy() + c.gravitational_energy()
                + c.contact_energy())

    def contacts(self) -> dict[str, np.ndarray]:
        """Contacts recorded on the last step of ``step(n, record=True)``: row indices i, j,
        force on i by j, branch r_i - r_j, overlap. Views, valid until the next step."""
        return self._core.contacts()

    def neighbor_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        return self._core.neighbor_pairs()

    def tangential_history(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Active contacts' (i, j, u_t) with u_t the elastic tangential displacement of i (for a
        law with incremental shear, ``hertz-mindlin-yade``: -F_e/ks, its elastic shear force
        over ks)."""
        return self._core.history()

    # ---- stepping -----------------------------------------------------------------------
    def step(self, steps: int, record: bool = False) -> None:
        """Advance ``steps`` time steps; with ``record`` the last step's contacts are kept."""
        if steps < 0:
            raise ValueError(f"steps = {steps}: must be >= 0")
        if steps == 0:
            return
        status = self._core.run(int(steps), bool(record))
        if not status.completed:
            # the core says what diverged; the time step and its stable bound say why
            raise BlowUpError(failure_of_status(
                status, f"; [run] dt = {self.scene.run.dt:g} "
                        f"(stable bound {self.scene.time_step_bound().describe()})"))

    def snapshot(self) -> Snapshot:
        """A copy of the current state with the contacts recorded on the last step."""
        c = self.contacts()
        ids = np.array(self.ids)
        return Snapshot(
            step=int(self.step_count), time=float(self.time), dimension=self.scene.dimension,
            box=(self.scene.box.lx, self.scene.box.ly), tilt_deg=self.scene.gravity.tilt_deg,
            gravity=self.scene.gravity.g, ids=ids, positions=np.array(self.positions),
            velocities=np.array(self.velocities),
            angular_velocities=np.array(self.angular_velocities),
            diameters=np.array(self.diameters), masses=np.array(self.masses),
            fixed=np.array(self.fixed), contact_i=np.array(c["i"]),
            contact_j=np.array(c["j"]), contact_force=np.array(c["force"]),
            contact_branch=np.array(c["branch"]),
        )

    def series_row(self) -> dict[str, float]:
        """This step's row of ``series.csv`` (:func:`bagnold.rundir.series_row`)."""
        # I = c m d^2 with c fixed by the scene's inertia kind (disk 1/8, sphere 1/10).
        factor = moment_of_inertia(1.0, 1.0, self.scene.inertia)
        inertia = factor * self.masses * self.diameters**2
        return series_row(self.step_count, self.time, self.velocities,
                          self.angular_velocities, self.masses, inertia, self.fixed,
                          self.max_overlap, self.contact_count)

    # ---- checkpoints --------------------------------------------------------------------
    def save_checkpoint(self, path: Path) -> None:
        """Everything needed to continue bit for bit (same thread count), including the
        positions the neighbour list was built from, so that writing a checkpoint changes
        nothing in the run that writes it."""
        hist_i, hist_j, hist_u = self._core.history()
        integ = self._core.integrator_state()
        tmp = Path(path).with_suffix(".tmp.npz")
        try:
            with open_new_file(tmp, binary=True) as handle:
                self._write_checkpoint(handle, hist_i, hist_j, hist_u, integ)
            tmp.replace(path)  # atomic: a crash mid-write leaves the previous checkpoint
        except BaseException:  # disk full, Ctrl-C: no half-written file left behind
            tmp.unlink(missing_ok=True)
            raise

    def _write_checkpoint(self, handle: Any, hist_i: np.ndarray, hist_j: np.ndarray,
                          hist_u: np.ndarray, integ: dict[str, np.ndarray]) -> None:
        np.savez(
            handle, scene_hash=self.scene.hash(), step=self.step_count, time=self.time,
            builds_since_sort=self._core.builds_since_sort, ids=self.ids,
            build_reference=self._core.build_reference(),
            positions=self.positions, velocities=self.velocities,
            angular_velocities=self.angular_velocities, diameters=self.diameters,
            fixed=self.fixed, forces=self.forces, torques=self.torques,
            accel=integ["accel"], jerk=integ["jerk"], angular_accel=integ["angular_accel"],
            angular_jerk=integ["angular_jerk"], history_i=hist_i, history_j=hist_j,
            history_u=hist_u,
        )

    @classmethod
    def from_checkpoint(cls, scene: Scene, path: Path, threads: int | None = None
                        ) -> ReferenceEngine:
        """Continue from a checkpoint written by :meth:`save_checkpoint` for ``scene``.

        A truncated, foreign or mismatched file is a ValueError naming it (never a traceback
        from the zip or array layer)."""
        path = check_regular_file(Path(path), "checkpoint")
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {name: npz[name] for name in _CHECKPOINT_ARRAYS}
        except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as exc:
            raise ValueError(f"checkpoint {path} cannot be read as a reference-engine "
                             f"checkpoint (truncated or foreign file): {exc}") from None
        if str(data["scene_hash"]) != scene.hash():
            raise ValueError(f"checkpoint {path} was written for scene hash "
                             f"{data['scene_hash']}, not {scene.hash()}")
        n = int(np.asarray(data["ids"]).shape[0])
        for name in ("positions", "velocities", "angular_velocities", "forces", "torques"):
            if np.asarray(data[name]).shape != (n, 3):
                raise ValueError(f"checkpoint {path}: array {name} has shape "
                                 f"{np.asarray(data[name]).shape}, expected ({n}, 3)")
        state = ParticleState(
            ids=data["ids"], positions=data["positions"], velocities=data["velocities"],
            angular_velocities=data["angular_velocities"], diameters=data["diameters"],
            fixed=data["fixed"],
        )
        engine = cls.__new__(cls)
        engine.scene = scene
        engine.threads = threads or scene.run.threads
        try:
            engine._core = _core.Engine(_settings(scene, engine.threads), scene.contact.law)
            masses = state.masses(scene.dimension, scene.inertia)
            inertia = state.moments_of_inertia(scene.dimension, scene.inertia)
            engine._core.set_particles(
                np.ascontiguousarray(state.positions, dtype=np.float64),
                np.ascontiguousarray(state.velocities, dtype=np.float64),
                np.ascontiguousarray(state.angular_velocities, dtype=np.float64),
                np.ascontiguousarray(state.diameters, dtype=np.float64), masses, inertia,
                np.ascontiguousarray(state.fixed, dtype=np.uint8),
                np.ascontiguousarray(state.ids, dtype=np.int64),
            )
            engine._core.set_integrator_state(
                np.ascontiguousarray(data["forces"]), np.ascontiguousarray(data["torques"]),
                np.ascontiguousarray(data["accel"]), np.ascontiguousarray(data["jerk"]),
                np.ascontiguousarray(data["angular_accel"]),
                np.ascontiguousarray(data["angular_jerk"]),
            )
            engine._core.restore_counters(int(data["step"]), float(data["time"]),
                                          int(data["builds_since_sort"]))
            engine._core.restore_build_reference(
                np.ascontiguousarray(data["build_reference"], dtype=np.float64))
            engine._core.set_history(
                np.ascontiguousarray(data["history_i"], dtype=np.int64),
                np.ascontiguousarray(data["history_j"], dtype=np.int64),
                np.ascontiguousarray(data["history_u"], dtype=np.float64).reshape(-1, 3),
            )
        except (TypeError, ValueError, RuntimeError, IndexError) as exc:
            raise ValueError(f"checkpoint {path} does not hold a consistent engine state: "
                             f"{exc}") from None
        return engine


_CHECKPOINT_ARRAYS = (
    "scene_hash", "step", "time", "builds_since_sort", "ids", "build_reference", "positions",
    "velocities", "angular_velocities", "diameters", "fixed", "forces", "torques", "accel",
    "jerk", "angular_accel", "angular_jerk", "history_i", "history_j", "history_u",
)


class EnergyGuard:
    """Stops a run whose energy grows beyond what gravity can supply (an unstable step):
    E_kin + E_rot beyond :data:`ENERGY_GUARD_FACTOR` times
    :func:`bagnold.scene.stability.gravity_energy_bound` (the derivation is there; the
    stability study judges every engine's runs with the same bound).
    """

    def __init__(self, engine: ReferenceEngine) -> None:
        c = engine._core
        mobile = ~engine.fixed
        self.mass = float(np.asarray(engine.masses)[mobile].sum())
        self.g = engine.scene.gravity.g
        self.t0 = float(engine.time)
        self.step0 = int(engine.step_count)
        self.k0 = c.kinetic_energy() + c.rotational_energy() + max(c.contact_energy(), 0.0)

    def allowed(self, time_now: float) -> float:
        return float(gravity_energy_bound(self.k0, self.mass, self.g, time_now - self.t0))

    def check(self, engine: ReferenceEngine) -> None:
        energy = engine.kinetic_energy() + engine.rotational_energy()
        allowed = self.allowed(float(engine.time))
        if not energy <= ENERGY_GUARD_FACTOR * allowed:
            scene = engine.scene
            bound = scene.time_step_bound()
            raise BlowUpError(RunFailure(
                kind=FailureKind.ENERGY_RUNAWAY, quantity=ENERGY_QUANTITY,
                value=float(energy), limit=ENERGY_GUARD_FACTOR * allowed,
                step=int(engine.step_count),
                message=f"energy runaway at step {engine.step_count}: kinetic + rotational "
                        f"energy {energy:.4g} exceeds {ENERGY_GUARD_FACTOR:g} x {allowed:.4g}, "
                        f"the most that gravity can supply since step {self.step0} "
                        f"(dissipative contacts); the integration is unstable at [run] dt = "
                        f"{scene.run.dt:g} (stable bound {bound.describe()})"))

# The guard is checked at least every this many steps (a chunk of run() never runs longer),
# so an exploding run stops within a few thousand steps whatever the output cadence.
GUARD_EVERY = 1000


# ---- the run loop: Scene -> run directory --------------------------------------------------
def _next_event(step: int, every: int) -> int:
    return (step // every + 1) * every


@contextlib.contextmanager
def _whole_writes() -> Iterator[None]:
    """Ctrl-C waits until the run's outputs of this step are written whole: a SIGINT that
    arrives inside a snapshot, series row or checkpoint write is delivered after it (a
    KeyboardInterrupt raised inside numpy's zip writer would leave a half-closed archive,
    and Python's complaint about it, behind the run's one-line message)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread receives signals
        return
    previous = signal.getsignal(signal.SIGINT)
    if not callable(previous):  # ignored or the OS default: nothing to defer
        yield
        return
    received: list[Any] = []
    signal.signal(signal.SIGINT, lambda signum, frame: received.append((signum, frame)))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:
            previous(*received[0])  # the default handler raises KeyboardInterrupt here


def checkpoint_step(out_dir: Path) -> int | None:
    """The step of ``out_dir/checkpoint.npz``, or None when there is none or it is unreadable
    (a resume would then have nothing to continue from)."""
    try:
        path = check_regular_file(member_path(Path(out_dir), CHECKPOINT), "checkpoint")
    except (FileNotFoundError, UnsafePathError):
        return None
    try:
        with np.load(path, allow_pickle=False) as npz:
            return int(npz["step"])
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def run_scene(scene: Scene, out_dir: str | Path, steps: int | None = None,
              threads: int | None = None, resume: bool = False, progress: Progress = False,
              state: ParticleState | None = None, timeout: float | None = None,
              overwrite: bool = False) -> RunSummary:
    """Run a scene on the reference engine and write a run directory (bagnold.rundir).

    ``steps`` overrides ``[run] steps`` (the total step count of the run). ``state`` is the
    initial configuration (default: the scene's own, :func:`build_initial_state`). With
    ``resume``, continue bit for bit from ``out_dir/checkpoint.npz`` to that total.
    ``timeout`` (seconds of wall time) stops the run between steps, as a failure with its
    last checkpoint kept (:class:`RunTimeout`, resumable). A fresh run into a directory that
    already holds a run is refused unless ``overwrite`` (ExistingRunError). Returns the summary.

    ``progress``: ``False`` or ``None`` (default) is silent; ``True`` shows a ``tqdm`` bar on
    a terminal or in Jupyter and plain lines in a log
    (:class:`bagnold.progress.ProgressDisplay`); a callable is called with a
    :class:`bagnold.progress.RunProgress` (step, total steps, time, kinetic energy,
    particle-steps/s, ETA) after each chunk of steps (at every output event, at least every
    1000 steps) and at the end, steps increasing, the last at ``total`` for a completed run:

        seen = []
        run_scene(scene, "runs/a", progress=seen.append)
        [p.step for p in seen]   # ..., scene.run.steps

    An exception raised by the callback stops the run between steps like Ctrl-C (the run
    directory written, with a checkpoint at that step: resumable) and is then raised from
    ``run_scene``; a KeyboardInterrupt raised by it is Ctrl-C (:class:`RunInterrupted`).
    """
    out = Path(out_dir)
    if not resume:
        refuse_existing_run(out, overwrite)
    run_directory = RunDirectory(out).create()
    total = scene.run.steps if steps is None else int(steps)
    if total < 0:
        raise ValueError(f"steps = {total}: must be >= 0")
    if timeout is not None and not timeout > 0:
        raise ValueError(f"timeout = {timeout}: must be > 0 seconds (or None: no limit)")
    threads = threads or scene.run.threads
    if not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads = {threads!r}: must be an integer >= 1")
    checkpoint = run_directory.member(CHECKPOINT)
    wall0 = time.perf_counter()
    invocations: list[dict[str, Any]] = []
    initial_hash: str | None = None
    if resume:
        if not checkpoint.exists():
            raise FileNotFoundError(f"cannot resume: {checkpoint} does not exist")
        engine = ReferenceEngine.from_checkpoint(scene, checkpoint, threads)
        start = engine.step_count
        if total < start:
            raise ValueError(f"--steps {total}: the checkpoint {checkpoint} is at step {start}; "
                             f"a resumed run continues to a total of at least {start} steps")
        run_directory.prepare_resume(start)
        previous = _previous_summary(out)
        if previous is not None:
            invocations = list(previous.get("invocations") or [])
            initial_hash = previous.get("initial_state_hash")
        how = "checkpoint"
    else:
        state = state if state is not None else build_initial_state(scene)
        initial_hash = state_hash(state.ids, state.positions, state.velocities,
                                  state.angular_velocities, state.diameters, state.fixed)
        engine = ReferenceEngine(scene, state=state, threads=threads)
        start = 0
        run_directory.start_fresh(scene)
        how = "fresh"
    run = scene.run
    bar = ProgressMeter(progress, engine=ENGINE_NAME, total=total, start=start,
                        particles=engine.count, dt=scene.run.dt)
    guard = EnergyGuard(engine)
    stepping = 0.0
    failure: RunFailure | None = None
    step = start
    checkpoint_step = start if resume else None
    series: SeriesWriter | None = None
    try:
        series = SeriesWriter(out, append=resume)
        if not resume:
            series.write(engine.series_row())
        while step < total:
            events = [_next_event(step, run.sample_every), _next_event(step, run.series_interval),
                      _next_event(step, run.checkpoint_interval),
                      _next_event(step, GUARD_EVERY), total]
            target = min(events)
            sample = target % run.sample_every == 0
            t0 = time.perf_counter()
            try:
                engine.step(target - step, record=sample)
            finally:
                stepping += time.perf_counter() - t0
                step = engine.step_count
            guard.check(engine)
            with _whole_writes():
                if sample:
                    write_snapshot(out, engine.snapshot())
                if target % run.series_interval == 0 or target == total:
                    series.write(engine.series_row())
                if target % run.checkpoint_interval == 0 or target == total:
                    engine.save_checkpoint(checkpoint)
                    checkpoint_step = step
            if bar.enabled:
                bar.update(step, engine.kinetic_energy(), float(engine.time))
            if bar.error is not None and step < total:  # the callback raised: stop as Ctrl-C
                failure = RunFailure(kind=FailureKind.INTERRUPTED, step=int(step),
                                     message=f"stopped by the progress callback at step "
                                             f"{step} ({type(bar.error).__name__}: "
                                             f"{bar.error})")
                if checkpoint_step != step:  # a clean stop between steps: resumable from it
                    with _whole_writes():
                        engine.save_checkpoint(checkpoint)
                    checkpoint_step = step
                break
            elapsed = time.perf_counter() - wall0
            if timeout is not None and elapsed > timeout and step < total:
                failure = RunFailure(
                    kind=FailureKind.TIMEOUT, quantity="wall_seconds", value=elapsed,
                    limit=float(timeout), step=int(step),
                    message=f"ran past its timeout of {timeout:g} s at step {step} of {total} "
                            "and was stopped")
                break
    except BlowUpError as exc:
        failure = exc.failure
    except KeyboardInterrupt:
        failure = RunFailure(kind=FailureKind.INTERRUPTED, step=int(step),
                             message=f"interrupted at step {step}")
    except OSError as exc:  # disk full, output made read-only under the run
        failure = _write_failure(out, exc, step)
    finally:
        try:
            if series is not None:
                series.close()
        except OSError as exc:  # the rows that could not be flushed: the same fault
            failure = failure or _write_failure(out, exc, step)
    bar.finish(step, engine.kinetic_energy(), float(engine.time))
    done = step - start
    invocations.append({"first_step": int(start), "last_step": int(step), "start": how,
                        "target": int(total)})
    last = engine.series_row()
    summary = RunSummary(
        engine=ENGINE_NAME, engine_version=_engine_version(),
        engine_variant=engine.description, scene=scene.name, dimension=scene.dimension,
        particles=engine.count, mobile_particles=int((~engine.fixed).sum()),
        steps=int(step), steps_this_invocation=int(done), dt=scene.run.dt,
        time=float(engine.time), integrator=scene.run.integrator,
        wall_seconds=time.perf_counter() - wall0, stepping_seconds=stepping,
        particle_steps_per_second=engine.count * done / stepping if stepping > 0 else None,
        kinetic_energy=last["kinetic_energy"], rotational_energy=last["rotational_energy"],
        max_overlap=last["max_overlap"], contacts=int(last["contacts"]), deviations=[],
        threads=threads, completed=failure is None and step >= total,
        failure=None if failure is None else failure.message,
        provenance=provenance(threads, scene.seed, scene.hash()),
        initial_state_hash=initial_hash, engine_parameters=None,
        invocations=invocations, scene_warnings=[w.to_dict() for w in scene.suspicious()],
    )
    resume_hint = (f"resume with: bagnold run --resume {out}" if checkpoint_step is not None
                   else "no checkpoint was written yet; start again")
    try:
        if failure is None:
            write_final_state(out, engine.snapshot())
        else:
            run_directory.write_failure(failure, checkpoint=str(checkpoint),
                                        checkpoint_step=checkpoint_step, resume=resume_hint)
        summary.write(out)
        run_directory.finish()
    except OSError as exc:
        failure = failure or _write_failure(out, exc, step)
        raise RunWriteError(f"{failure.message}; and the summary could not be written either "
                            f"({exc.strerror or exc}); {resume_hint}") from None
    bar.raise_error(f"the run completed ({out})" if failure is None
                    else f"the run stopped at step {step}; {resume_hint}")
    if failure is not None and failure.kind is FailureKind.INTERRUPTED:
        raise RunInterrupted(f"interrupted at step {step}; {resume_hint}"
                             + (f" (from the checkpoint at step {checkpoint_step})"
                                if checkpoint_step is not None else ""))
    if failure is not None:
        where = (f"the last good checkpoint is {checkpoint} (step {checkpoint_step})"
                 if checkpoint_step is not None else "no checkpoint was written")
        if failure.kind is FailureKind.WRITE_ERROR:
            raise RunWriteError(f"{failure.message}; {where}")
        if failure.kind is FailureKind.TIMEOUT:
            raise RunTimeout(f"{failure.message}; {where}")
        raise BlowUpError(replace(failure, message=f"{failure.message}; {where}"))
    return summary


def _write_failure(out: Path, exc: OSError, step: int) -> RunFailure:
    return RunFailure(kind=FailureKind.WRITE_ERROR, step=int(step),
                      message=f"cannot write the run directory {out}: {exc.strerror or exc}")


class RunInterrupted(RuntimeError):
    """Ctrl-C: the run stopped between steps; the message says where and how to resume."""


class RunWriteError(RuntimeError):
    """The run directory could not be written (disk full, read-only)."""


class RunTimeout(RuntimeError):
    """The run took longer than its ``timeout``; it stopped between steps, resumable."""


def _previous_summary(out: Path) -> dict[str, Any] | None:
    try:
        return read_summary(out)
    except (FileNotFoundError, ValueError):
        return None


def _engine_version() -> str:
    from bagnold import __version__

    return f"bagnold-reference {__version__}"
