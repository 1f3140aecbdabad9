"""The job runner every study uses: content-keyed jobs, dependency chains, resume, parallelism.

Contract: a study hands :func:`run_jobs` a list of :class:`Job` objects. A job is one run on
one engine: its scene, the engine, a run directory, how long to run (:class:`RunPolicy`: a
step cap, or "until the steady-state detector says steady, or the cap") and, for a
continuation, the job whose final state it starts from (``depends_on``). Each job has a
content key -- sha256 of the scene's physics, the initial state (the dependency's key; or the
sha256 of the *content* of the scene's ``[init] state_file``, never its path; or the scene's
own generated state, which its hash determines), the engine and its installed version, the
bagnold version and the policy -- recorded in ``RUN_DIR/job.json``.

The study directory (``study_dir``, by default the deepest folder holding every job's run
directory) is untrusted input, like a run directory (docs/security.md):

* One study at a time: :func:`run_jobs` holds an exclusive lock on ``STUDY_DIR/.lock``
  (``fcntl.flock``, released when the process ends, however it ends) for its whole run, with
  the holder's pid and command line written in it. A second run into the same directory
  refuses at once with :class:`StudyLockedError`, naming that process (the lock of a study
  killed with ``kill -9`` goes with its processes: a worker finishing its job holds it for
  as long). :func:`bagnold.studies.run_study` holds it across all of a study's rounds.
* Every run directory is created as a checked member of the study directory (no symbolic
  link or other non-folder on the way), and ``job.json`` and ``job_error.txt`` are written
  atomically, refusing links (:func:`bagnold.rundir.write_member_text`).
* Paths in ``job.json`` are relative to the study directory, and the runner takes every path
  from the job itself, never from the record: a copied study directory is self-contained.

Resume and rerun:

* A rerun skips a job only when its ``job.json`` says ``done`` under the same key **and** its
  run directory verifies against its manifest (:func:`bagnold.manifest.verify_manifest`:
  every recorded file intact, nothing added, no link), its analysis files have the sha256
  recorded in ``job.json``, the state it started from has the recorded sha256 and its
  dependency was itself skipped. Otherwise it runs again from scratch (it says why on
  stderr), and so does every job after it.
* ``unsupported`` (the engine cannot express the scene) is final for a key. ``failed`` and
  ``not-run`` are never final: a rerun evaluates them again, so a fault (an exception in a
  worker, a full disk, a dead worker process) never leaves a job ``done`` or ``not-run`` for
  good, and a job whose dependency now succeeds runs.
* An interrupted (or failed) job of the same key and the same initial state is resumed: the
  reference engine from its checkpoint, bit for bit; an adapter from the final state of its
  last completed chunk (contact history reset at that step, recorded).
* Jobs whose dependencies are done run in parallel: a local process pool (``workers``, default
  the number of cores available, at most :data:`WORKERS_PER_CORE` x that; a pool whose worker
  process died is replaced) or a Dask cluster (``dask_address``; ``"local"`` starts a
  ``LocalCluster`` of ``workers`` processes, bounded alike). Both run the same function on the
  same job description.
* A job whose dependency ended in one of its ``skip_after`` regimes is not run (e.g. below an
  angle where the pile stopped, a static pile stays static): it is reported ``not-run`` with
  the reason, and passes its dependency's final state on to the jobs that depend on it (a copy
  in its own run directory, whose sha256 ``job.json`` records).
* Progress of the whole study (jobs done, running, ETA) goes to stderr.

It returns one :class:`JobResult` per job, with the analysis row of the run
(:meth:`bagnold.analysis.RunAnalysis.to_row`), for the study to tabulate.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shlex
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from bagnold import __version__
from bagnold.rundir import (
    ANALYSIS_FILES,
    RUN_FILES,
    UnsafePathError,
    check_regular_file,
    member_path,
    relative_member,
    remove_member,
    remove_snapshots,
    remove_temporaries,
    write_member_text,
)
from bagnold.scene import Scene, SceneError

JOB_FILE = "job.json"
ERROR_FILE = "job_error.txt"
LOCK_FILE = ".lock"
STATE_FILE = "final_state.csv"  # what a job passes on to the jobs that depend on it
JOB_FORMAT = 2  # 2: relative paths, input and output sha256s
NOT_RUN = "not-run"
FAILED = "failed"
UNSUPPORTED = "unsupported"
INTERRUPTED = "interrupted"  # Ctrl-C: resumed by the next run of the study
RUNNING = "running"
WORKERS_PER_CORE = 4  # --workers above this many per available core is refused


@dataclass(frozen=True)
class RunPolicy:
    """How long a job runs: ``chunk_steps`` at a time until ``max_steps``; with
    ``until_steady`` it stops as soon as the series after at least ``min_steps`` is steady
    or stopped (:func:`bagnold.analysis.detect_steady_state`)."""

    max_steps: int
    chunk_steps: int
    min_steps: int = 0
    until_steady: bool = True

    def __post_init__(self) -> None:
        for name in ("max_steps", "chunk_steps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"RunPolicy.{name} = {getattr(self, name)}: must be > 0")
        if not 0 <= self.min_steps <= self.max_steps:
            raise ValueError(f"RunPolicy.min_steps = {self.min_steps}: must be in "
                             f"[0, max_steps = {self.max_steps}]")


@dataclass(frozen=True)
class Job:
    """One run of a study (see the module docstring)."""

    name: str
    engine: str
    scene: Scene
    run_dir: Path
    policy: RunPolicy
    depends_on: str | None = None       # name of the job whose final state starts this one
    skip_after: frozenset[str] = frozenset()
    labels: dict[str, Any] = field(default_factory=dict)  # study columns (system, tilt, ...)
    # False: the run directory is not analysed (a study that reads the run's own files, e.g.
    # two-body collisions, which have no depth profile)
    analyze: bool = True


@dataclass
class JobResult:
    name: str
    key: str
    engine: str
    run_dir: str
    status: str                 # done / not-run / failed / unsupported
    regime: str | None
    steps: int
    wall_seconds: float
    labels: dict[str, Any]
    row: dict[str, Any] = field(default_factory=dict)   # RunAnalysis.to_row() + summary
    reason: str = ""
    state_dir: str | None = None  # where this job's final state lies (a not-run job: its dep's)
    state_regime: str | None = None  # the regime of that state (a not-run job: its dep's)
    skipped: bool = False         # True when a rerun found it done

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---- keys ----------------------------------------------------------------------------------
def _engine_version(engine: str) -> str | None:
    from bagnold.adapters import get_adapter

    return get_adapter(engine).version()


def _sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _sha256_file(path: Path) -> str:
    from bagnold.manifest import sha256_of

    return sha256_of(path)


# Keys of a scene's [run] table that are not physics (Scene.hash leaves them out too).
_NOT_PHYSICS = ("steps", "sample_every", "series_every", "checkpoint_every", "threads")


def scene_content(scene: Scene, *, from_dependency: bool = False) -> dict[str, Any]:
    """The scene's physics as hashed into a job key: :meth:`Scene.to_dict` without the run
    length, output cadence, threads and name (as :meth:`Scene.hash`), and with the
    ``[init] state_file`` path replaced by the sha256 of the file's content, so that a
    changed file changes the key and a moved one does not. With ``from_dependency`` the
    initial state is the dependency's output, which its key stands for."""
    data = scene.to_dict()
    for key in _NOT_PHYSICS:
        data["run"].pop(key, None)
    data.pop("name", None)
    if scene.state_file is not None:
        if from_dependency:
            data["init"] = {"state": "the final state of the job it depends on"}
        else:
            path = scene.resolve_path(scene.state_file)
            what = f"scene {scene.name!r}: [init] state_file = {scene.state_file!r}:"
            try:
                digest: str | None = _sha256_file(check_regular_file(path, what))
            except FileNotFoundError:
                digest = None  # the run reports it; the key changes once the file is there
            data["init"] = {"state_file_sha256": digest}
    return data


def job_keys(jobs: Sequence[Job], versions: dict[str, str | None] | None = None
             ) -> dict[str, str]:
    """Content key of every job; a continuation's key includes its dependency's."""
    by_name = {j.name: j for j in jobs}
    versions = dict(versions or {})
    keys: dict[str, str] = {}

    def key(job: Job) -> str:
        if job.name in keys:
            return keys[job.name]
        if job.engine not in versions:
            versions[job.engine] = _engine_version(job.engine)
        if job.depends_on is not None and job.depends_on not in by_name:
            raise ValueError(f"job {job.name!r} depends on {job.depends_on!r}, which is not "
                             "among the study's jobs")
        initial = ("after:" + key(by_name[job.depends_on]) if job.depends_on
                   else "scene")
        scene = json.dumps(scene_content(job.scene, from_dependency=job.depends_on is not None),
                           sort_keys=True)
        payload = json.dumps({
            "scene": hashlib.sha256(scene.encode()).hexdigest(), "initial": initial,
            "engine": job.engine, "engine_version": versions[job.engine],
            "bagnold": __version__, "policy": asdict(job.policy),
            "skip_after": sorted(job.skip_after),
        }, sort_keys=True)
        keys[job.name] = hashlib.sha256(payload.encode()).hexdigest()[:20]
        return keys[job.name]

    for job in jobs:
        key(job)
    return keys


# ---- the job record -------------------------------------------------------------------------
def _read_job_file(run_dir: Path) -> dict[str, Any] | None:
    """``job.json``, or None when absent or unreadable (a damaged record is no record: the job
    runs again). A link or FIFO in its place is an UnsafePathError."""
    path = member_path(run_dir, JOB_FILE)
    try:
        record = json.loads(check_regular_file(path, "job record").read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return record if isinstance(record, dict) else None


def _write_job_file(run_dir: Path, record: dict[str, Any]) -> None:
    write_member_text(run_dir, JOB_FILE, json.dumps({"format": JOB_FORMAT, **record},
                                                     indent=2, default=str) + "\n")


def _relative(path: str | Path | None, study_dir: Path) -> str | None:
    if path is None:
        return None
    return Path(os.path.relpath(os.path.abspath(path), study_dir)).as_posix()


def _recorded_result(record: dict[str, Any], job: Job) -> JobResult | None:
    """The record's result, its paths taken from the job (the record's own are relative to
    the study directory, and only informative); None when it is not a result."""
    data = record.get("result")
    if not isinstance(data, dict):
        return None
    names = {f.name for f in fields(JobResult)}
    try:
        result = JobResult(**{k: v for k, v in data.items() if k in names})
    except TypeError:
        return None
    result.run_dir = str(job.run_dir)
    result.state_dir = str(job.run_dir) if result.state_dir is not None else None
    if not isinstance(result.row, dict) or not isinstance(result.labels, dict):
        return None
    if "run_dir" in result.row:
        result.row["run_dir"] = str(job.run_dir)
    return result


def _file_sha256(run_dir: Path, name: str) -> str | None:
    """sha256 of member ``name`` of ``run_dir``; None when absent (links refused)."""
    try:
        return _sha256_file(check_regular_file(member_path(run_dir, name), name))
    except FileNotFoundError:
        return None


def _analysis_sha256(run_dir: Path) -> dict[str, str | None]:
    return {name: _file_sha256(run_dir, name) for name in ANALYSIS_FILES}


def _verification_problems(run_dir: Path) -> list[str]:
    """What is wrong with ``run_dir`` against its manifest; empty when it verifies."""
    from bagnold.manifest import verify_manifest

    try:
        verification = verify_manifest(run_dir)
    except (OSError, ValueError) as exc:
        return [f"its files cannot be verified: {exc}"]
    if verification.ok:
        return []
    if not verification.manifest_found:
        return ["it has no manifest.json"]
    out = [verification.problem] if verification.problem else []
    for label in ("edited", "truncated", "missing", "added", "unsafe"):
        names = getattr(verification, label, None) or []
        if names:
            out.append(f"{label}: {', '.join(names)}")
    return out or ["its files do not verify against its manifest"]


def _done_problems(record: dict[str, Any], run_dir: Path, dependency: JobResult | None,
                   initial_sha256: str | None) -> list[str]:
    """Why a job recorded ``done`` under its key cannot be taken as done; empty when it can."""
    if dependency is not None and not dependency.skipped:
        return [f"{dependency.name}, whose final state it starts from, ran again"]
    if record.get("input_sha256") != initial_sha256:
        return ["the state it starts from is not the one it ran from"]
    problems = _verification_problems(run_dir)
    outputs = record.get("outputs")
    if not isinstance(outputs, dict):
        problems.append("its record lacks the sha256 of its analysis files")
    else:
        try:
            now = _analysis_sha256(run_dir)
        except (OSError, ValueError) as exc:
            now = {}
            problems.append(f"its analysis files cannot be read: {exc}")
        changed = [n for n in ANALYSIS_FILES if n in now and now[n] != outputs.get(n)]
        if changed:
            problems.append(f"analysis files changed: {', '.join(changed)}")
    return problems


# ---- one job, in a worker -----------------------------------------------------------------
def _regime_of(run_dir: Path) -> tuple[str, str]:
    from bagnold.analysis import detect_steady_state
    from bagnold.rundir import read_series

    try:
        verdict = detect_steady_state(read_series(run_dir))
    except ValueError as exc:  # too few samples yet
        return "transient", str(exc)
    if str(verdict.regime) != "steady":
        return str(verdict.regime), verdict.reason
    # The series alone says steady: the run stops only if the analysis agrees (bulk phi
    # shown flat and the window's profile errors adequate), else it runs its next chunk.
    from bagnold.analysis import analyze_run_dir

    try:
        full = analyze_run_dir(run_dir, write=False).steady_state
    except (ValueError, RuntimeError) as exc:
        return "transient", f"series steady, but the analysis could not confirm it: {exc}"
    return str(full.regime), full.reason


def _checked_run_dir(study_dir: Path, run_dir: Path) -> Path:
    """Create ``run_dir`` as a member of ``study_dir``: every folder on the way a real one
    (a link planted in the study directory is refused, never followed)."""
    name = _relative(run_dir, study_dir) or ""
    member_path(study_dir, name, directory=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    return member_path(study_dir, name, directory=True)


def _write_member_bytes(run_dir: Path, name: str, data: bytes) -> None:
    """Write ``run_dir/name`` atomically, refusing a link or FIFO in its place or the tmp's."""
    target = member_path(run_dir, name)
    tmp = target.with_name(target.name + ".tmp")
    if os.path.lexists(tmp):
        os.unlink(tmp)  # a killed writer's leftover, or a planted link: never written through
    descriptor = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL
                         | getattr(os, "O_NOFOLLOW", 0), 0o644)
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _clear_run_files(run_dir: Path) -> None:
    """Remove what an earlier run of a job left (a not-run job holds only what it passes on)."""
    remove_temporaries(run_dir)
    remove_snapshots(run_dir)
    for name in (*RUN_FILES, ERROR_FILE):
        remove_member(run_dir, name)


def execute_job(job: Job, key: str, dependency: JobResult | None,
                study_dir: str | Path | None = None) -> JobResult:
    """Run (or skip, or resume) one job; safe to call in a separate process. ``study_dir``
    (default: the run directory's parent) is where the job's run directory must lie."""
    run_dir = Path(os.path.abspath(job.run_dir))
    given = str(job.run_dir)  # results name the run directory as the study did
    study = Path(os.path.abspath(study_dir)) if study_dir is not None else run_dir.parent
    t0 = time.perf_counter()
    _checked_run_dir(study, run_dir)
    record = _read_job_file(run_dir)
    same_key = record is not None and record.get("key") == key
    status = record.get("status") if record is not None else None
    if same_key and status == UNSUPPORTED:
        result = _recorded_result(record or {}, job)
        if result is not None:
            result.skipped = True
            return result

    def finish(status: str, regime: str | None, steps: int, reason: str = "",
               row: dict[str, Any] | None = None, state_dir: Path | None = None,
               state_regime: str | None = None, skipped: bool = False,
               **extra: Any) -> JobResult:
        result = JobResult(job.name, key, job.engine, given, status, regime, steps,
                           time.perf_counter() - t0, dict(job.labels), row or {}, reason,
                           None if state_dir is None else given, state_regime, skipped)
        stored = result.to_dict() | {"run_dir": _relative(run_dir, study),
                                     "state_dir": _relative(state_dir, study),
                                     "skipped": False}
        if "run_dir" in stored["row"]:  # the analysis names it too
            stored["row"] = stored["row"] | {"run_dir": stored["run_dir"]}
        _write_job_file(run_dir, {"key": key, "status": status, "result": stored, **extra})
        return result

    # the state this job starts from: its dependency's final state, by content
    initial: Path | None = None
    initial_sha256: str | None = None
    if dependency is not None:
        if dependency.state_dir is None:  # it failed, or could not be expressed
            return finish(NOT_RUN, None, 0, f"its initial state would come from "
                          f"{dependency.name}, which is {dependency.status}: "
                          f"{dependency.reason}")
        initial = check_regular_file(Path(dependency.state_dir) / STATE_FILE,
                                     f"the final state of {dependency.name}")
        data = initial.read_bytes()
        initial_sha256 = _sha256_bytes(data)
        if dependency.state_regime in job.skip_after:
            why = (dependency.reason if dependency.status == NOT_RUN else
                   f"{dependency.name} ended {dependency.state_regime}")
            passes_on = {STATE_FILE: initial_sha256}
            unchanged = (same_key and status == NOT_RUN and dependency.skipped
                         and record is not None and record.get("passes_on") == passes_on
                         and _file_sha256(run_dir, STATE_FILE) == initial_sha256)
            if not unchanged:
                # pass the state on as this job's own final state, so that the jobs after
                # it start from a file their scene.toml names
                _clear_run_files(run_dir)
                _write_member_bytes(run_dir, STATE_FILE, data)
            return finish(NOT_RUN, None, 0, why, state_dir=run_dir,
                          state_regime=dependency.state_regime, skipped=unchanged,
                          passes_on=passes_on, input_sha256=initial_sha256)

    if same_key and status == "done":
        problems = _done_problems(record or {}, run_dir, dependency, initial_sha256)
        result = _recorded_result(record or {}, job) if not problems else None
        if result is not None:
            result.skipped = True
            return result
        why = "; ".join(problems) or "its record is damaged"
        print(f"runner: {job.name}: recorded done, but {why}: running it again",
              file=sys.stderr)

    from bagnold.adapters import get_adapter
    from bagnold.analysis import analyze_run_dir
    from bagnold.reference_engine.engine import RunInterrupted
    from bagnold.rundir import read_summary
    from bagnold.scene.generate import read_state_file

    adapter = get_adapter(job.engine)
    # an interrupted (or failed) job of the same content and the same initial state continues
    # from whatever its engine can resume; a record without the initial state's sha256 (an
    # older runner's) is taken at its word
    resumable = (same_key and status in (RUNNING, INTERRUPTED, FAILED) and record is not None
                 and record.get("input_sha256", initial_sha256) == initial_sha256)
    resume_step = adapter.resume_point(run_dir) if resumable else None
    resume = resume_step is not None
    if record and record.get("key") != key and run_dir.exists():
        print(f"runner: {job.name}: content changed, running again", file=sys.stderr)
    policy = job.policy
    done_steps = 0
    regime, reason = "transient", "not run yet"
    try:
        state = read_state_file(initial) if initial is not None else None
        stop = False
        if resume:
            done_steps = int(resume_step or 0)
        resumed_from = done_steps  # what this invocation ran: steps beyond it, in its wall time
        if resume:
            at_decision = done_steps >= policy.max_steps or done_steps % policy.chunk_steps == 0
            if at_decision and done_steps > 0:
                # killed at a chunk's end before its analysis: finish that invocation (zero
                # steps) and take the decision the uninterrupted run took there
                if _summary_steps(run_dir) != done_steps:
                    adapter.run_scene(job.scene, run_dir, steps=done_steps, state=state,
                                      resume=True)
                regime, reason = _regime_of(run_dir)
                stop = (policy.until_steady and done_steps >= policy.min_steps
                        and regime in ("steady", "stopped"))
        while not stop and done_steps < policy.max_steps:
            target = min(policy.max_steps, (done_steps // policy.chunk_steps + 1)
                         * policy.chunk_steps)
            _write_job_file(run_dir, {"key": key, "status": RUNNING, "steps": done_steps,
                                      "target": target, "input_sha256": initial_sha256})
            summary = adapter.run_scene(job.scene, run_dir, steps=target, state=state,
                                        resume=resume, overwrite=not resume)
            resume = True
            done_steps = int(summary["steps"])
            regime, reason = _regime_of(run_dir)
            if (policy.until_steady and done_steps >= policy.min_steps
                    and regime in ("steady", "stopped")):
                break
        analysis = analyze_run_dir(run_dir) if job.analyze else None
        summary_dict = read_summary(run_dir)
    except SceneError as exc:
        return finish(UNSUPPORTED, None, done_steps, str(exc))
    except (KeyboardInterrupt, RunInterrupted) as exc:
        # Ctrl-C is not a result: the job stays resumable, and the study stops
        _write_job_file(run_dir, {"key": key, "status": INTERRUPTED, "steps": done_steps,
                                  "input_sha256": initial_sha256})
        raise KeyboardInterrupt(str(exc)) from None
    except Exception as exc:  # a failing engine is a result of the study, not a crash
        reason = f"{type(exc).__name__}: {exc}"
        try:
            write_member_text(run_dir, ERROR_FILE, traceback.format_exc())
            return finish(FAILED, None, done_steps, reason, input_sha256=initial_sha256)
        except OSError:  # a full disk: the result is still reported, and is never final
            return JobResult(job.name, key, job.engine, given, FAILED, None,
                             done_steps, time.perf_counter() - t0, dict(job.labels),
                             reason=reason)
    row = analysis.to_row() if analysis is not None else {}
    row.update({
        "engine_version": summary_dict.get("engine_version"),
        "particles": summary_dict.get("particles"),
        "steps": summary_dict.get("steps"),
        "run_wall_seconds": summary_dict.get("wall_seconds"),
        "steps_run": done_steps - resumed_from,
        "particle_steps_per_second": summary_dict.get("particle_steps_per_second"),
        "deviations": len(summary_dict.get("deviations") or []),
        "initial_state_hash": summary_dict.get("initial_state_hash"),
        "mean_vx": _mean_vx(analysis) if analysis is not None else None,
        "surface_vx": _surface_vx(analysis) if analysis is not None else None,
        "steady_reason": reason,
    })
    final_regime = str(analysis.steady_state.regime) if analysis is not None else regime
    remove_member(run_dir, ERROR_FILE)  # an earlier failure's traceback no longer applies
    return finish("done", final_regime, done_steps, reason, row, state_dir=run_dir,
                  state_regime=final_regime, input_sha256=initial_sha256,
                  outputs=_analysis_sha256(run_dir))


def _summary_steps(run_dir: Path) -> int | None:
    from bagnold.rundir import read_summary

    try:
        return int(read_summary(run_dir)["steps"])
    except (FileNotFoundError, ValueError, KeyError):
        return None


def _mean_vx(analysis: Any) -> float | None:
    table = analysis.profiles.table
    mobile = table[table["rho"] > 0]
    if not len(mobile):
        return None
    return float((mobile["vx"] * mobile["rho"]).sum() / mobile["rho"].sum())


def _surface_vx(analysis: Any) -> float | None:
    table = analysis.profiles.table
    mobile = table[table["rho"] > 0.5 * table["rho"].max()] if len(table) else table
    return float(mobile["vx"].iloc[-1]) if len(mobile) else None


# ---- the scheduler --------------------------------------------------------------------------
class _Progress:
    def __init__(self, total: int) -> None:
        self.total, self.t0, self.done, self.durations = total, time.perf_counter(), 0, []

    def report(self, result: JobResult, running: int, workers: int) -> None:
        self.done += 1
        if not result.skipped and result.status == "done":
            self.durations.append(result.wall_seconds)
        left = self.total - self.done
        mean = sum(self.durations) / len(self.durations) if self.durations else None
        eta = f"{left * mean / max(workers, 1) / 60:.1f} min" if mean and left else "-"
        tag = "skipped (done before)" if result.skipped else result.status
        print(f"study: [{self.done}/{self.total}] {result.name}: {tag}"
              f"{' ' + result.regime if result.regime else ''} after {result.steps} steps "
              f"({result.wall_seconds:.0f} s); {running} in flight, "
              f"elapsed {(time.perf_counter() - self.t0) / 60:.1f} min, ETA {eta}",
              file=sys.stderr, flush=True)


def _work(job: Job, by_name: dict[str, Job]) -> float:
    """A rough cost of a job, for dispatch order only: particle count x step cap, a 3D
    particle-step about 3x a 2D one, an external engine about 2x the reference engine
    (the throughputs measured in benchmarks/RESULTS.md and the engine notes)."""
    root = job
    while root.depends_on is not None:
        root = by_name[root.depends_on]
    particles = max(root.scene.fill.count, 1)
    return (particles * job.policy.max_steps * (3.0 if job.scene.dimension == 3 else 1.0)
            * (1.0 if job.engine == "reference" else 2.0))


def _remaining_work(jobs: Sequence[Job]) -> dict[str, float]:
    """Each job's own work plus that of the longest chain of jobs depending on it."""
    by_name = {j.name: j for j in jobs}
    children: dict[str, list[str]] = {j.name: [] for j in jobs}
    for j in jobs:
        if j.depends_on in children:
            children[j.depends_on].append(j.name)
    memo: dict[str, float] = {}

    def total(name: str) -> float:
        if name not in memo:
            memo[name] = _work(by_name[name], by_name) + max(
                (total(c) for c in children[name]), default=0.0)
        return memo[name]

    return {j.name: total(j.name) for j in jobs}


# ---- limits and the study lock ----------------------------------------------------------------
def available_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):  # not Linux
        return max(os.cpu_count() or 1, 1)


def check_workers(workers: int | None, dask_address: str | None = None,
                  name: str = "workers") -> int | None:
    """``workers`` if it is a number of processes this machine can run: 1 to
    :data:`WORKERS_PER_CORE` x the available cores (a remote Dask cluster decides its own
    slots, so it is only checked to be >= 1). ValueError naming ``name``, the value and the
    allowed range otherwise."""
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise ValueError(f"{name} = {workers!r}: must be a whole number of processes")
    if dask_address not in (None, "local"):
        if workers < 1:
            raise ValueError(f"{name} = {workers}: must be >= 1")
        return workers
    cores = available_cores()
    limit = WORKERS_PER_CORE * cores
    if not 1 <= workers <= limit:
        raise ValueError(f"{name} = {workers}: must be in [1, {limit}] ({WORKERS_PER_CORE} x "
                         f"the {cores} cores available here): each worker is a process "
                         "running one job")
    return workers


class StudyLockedError(OSError):
    """Another process is running a study in the same directory."""


# The locks this process holds: (st_dev, st_ino) of the lock file -> [study folder, depth]
_HELD_LOCKS: dict[tuple[int, int], list[Any]] = {}


def _command_line() -> str:
    argv = getattr(sys, "orig_argv", None) or [sys.executable, *sys.argv]
    text = shlex.join(argv)
    return text if len(text) <= 400 else text[:400] + " ..."


@contextlib.contextmanager
def study_lock(study_dir: str | Path) -> Iterator[Path]:
    """Hold the exclusive lock of ``study_dir`` (``.lock`` in it, ``fcntl.flock``) while the
    block runs; re-entrant within a process. The lock goes with the process however it ends
    (a ``kill -9`` included), so a stale lock file never blocks; the worker processes of a
    study hold it too, until they end. StudyLockedError naming the holder's pid and command
    line when another process holds it: at once while that process runs (see
    :func:`_acquire`)."""
    folder = Path(os.path.abspath(study_dir))
    folder.mkdir(parents=True, exist_ok=True)
    path = member_path(folder, LOCK_FILE)  # a link or FIFO in its place is refused
    descriptor = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
                         | getattr(os, "O_CLOEXEC", 0), 0o644)
    try:
        check_regular_file(path, "study lock")
        info = os.fstat(descriptor)
        ident = (info.st_dev, info.st_ino)
        if ident in _HELD_LOCKS:  # this process holds it already (a study's later round)
            _HELD_LOCKS[ident][1] += 1
            os.close(descriptor)
            descriptor = -1
            try:
                yield path
            finally:
                _HELD_LOCKS[ident][1] -= 1
            return
        _acquire(descriptor, folder, path)
        holder = {"pid": os.getpid(), "command": _command_line(),
                  "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        os.ftruncate(descriptor, 0)
        os.pwrite(descriptor, (json.dumps(holder) + "\n").encode(), 0)
        _HELD_LOCKS[ident] = [folder, 1]
        try:
            yield path
        finally:
            del _HELD_LOCKS[ident]
            os.ftruncate(descriptor, 0)  # no stale holder named once it is released
    finally:
        if descriptor >= 0:
            os.close(descriptor)  # releases the lock


# How long a lock whose named holder has ended (killed: its worker processes, which hold the
# lock too, are ending) or has not written its name yet is waited for before refusing.
ORPHAN_WAIT_S = 10.0


def _acquire(descriptor: int, folder: Path, path: Path) -> None:
    """Take the lock, or StudyLockedError: at once when the holder named in the lock file is
    alive; after :data:`ORPHAN_WAIT_S` when it has ended but processes it started still hold
    the lock (a worker of a killed study finishing its job)."""
    deadline = time.monotonic() + ORPHAN_WAIT_S
    while True:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            pass
        holder = _holder(descriptor)
        pid = holder.get("pid")
        alive = isinstance(pid, int) and not isinstance(pid, bool) and _alive(pid)
        if alive or time.monotonic() > deadline:
            raise StudyLockedError(errno.EBUSY, _holder_message(folder, holder, alive),
                                   str(path)) from None
        time.sleep(0.05)


def _holder(descriptor: int) -> dict[str, Any]:
    try:
        holder = json.loads(os.pread(descriptor, 4096, 0).decode() or "{}")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return holder if isinstance(holder, dict) else {}


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, which holds no file, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:  # pid out of range
        return False
    try:
        stat_line = Path(f"/proc/{pid}/stat").read_text()
        return stat_line.rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _holder_message(folder: Path, holder: dict[str, Any], alive: bool) -> str:
    named = (f"process {holder.get('pid')} ({holder.get('command')}), running since "
             f"{holder.get('since')}")
    if alive:
        who = f"is in use by {named}"
    elif holder.get("pid"):
        who = (f"is still locked by processes that {named} started (it has ended; they end "
               "with the jobs they are running)")
    else:
        who = "is in use by another process (it has not written its pid in the lock file)"
    return (f"study directory {folder} {who}: two studies writing into one directory would "
            "mix their jobs' files; wait for it to end, stop it, or choose another --out")


def _study_dir(jobs: Sequence[Job], study_dir: str | Path | None) -> Path:
    """The study directory: ``study_dir``; else the study directory this process holds the
    lock of (:func:`bagnold.studies.run_study` locks ``OUT/<study>-<preset>``) if it holds
    every run directory; else the deepest folder that holds them all and is no job's run
    directory. Every run directory must lie inside it (ValueError naming the job)."""
    run_dirs = {j.name: os.path.abspath(j.run_dir) for j in jobs}
    if study_dir is None:
        parents = [os.path.dirname(d) for d in run_dirs.values()]
        folder = Path(os.path.commonpath(parents))
        held = [Path(f) for f, _ in _HELD_LOCKS.values()
                if os.path.commonpath([str(f), str(folder)]) == str(f)]
        if held:
            folder = min(held, key=lambda f: len(f.parts))  # the study's own, outermost
        while (folder.parent != folder
               and any(os.path.lexists(folder / n) for n in (JOB_FILE, "manifest.json"))):
            folder = folder.parent  # some other call's run directory: not the study's
    else:
        folder = Path(os.path.abspath(study_dir))
    for name, run_dir in run_dirs.items():
        relative = os.path.relpath(run_dir, folder)
        try:
            relative_member(Path(relative).as_posix())
        except UnsafePathError:
            raise ValueError(f"job {name!r}: run_dir = {run_dir}: must lie inside the study "
                             f"directory {folder}") from None
    return folder


def _executor(workers: int, dask_address: str | None
              ) -> tuple[cf.Executor, Callable[[], None], int]:
    """The executor, its closer and how many jobs it runs at once."""
    if dask_address is None:
        return cf.ProcessPoolExecutor(max_workers=workers), lambda: None, workers
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise RuntimeError("--dask needs the 'distributed' package: pip install "
                           "'bagnold[dask]'") from exc
    if dask_address == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)

        def close() -> None:
            client.close()
            cluster.close()
    else:
        client = Client(dask_address)
        close = client.close
    slots = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
    return client.get_executor(pure=False), close, max(slots, 1)


def run_jobs(jobs: Sequence[Job], *, workers: int | None = None,
             dask_address: str | None = None,
             study_dir: str | Path | None = None) -> list[JobResult]:
    """Run a study's jobs in dependency order, in parallel where they are independent, holding
    the lock of the study directory (``study_dir``, default: the deepest folder holding every
    run directory) throughout; see the module docstring."""
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError("job names must be unique within a study")
    workers = check_workers(workers, dask_address) or available_cores()
    if not jobs:
        return []
    study = _study_dir(jobs, study_dir)
    with study_lock(study):
        keys = job_keys(jobs)
        return _schedule(jobs, keys, study, workers, dask_address)


def _schedule(jobs: Sequence[Job], keys: dict[str, str], study: Path, workers: int,
              dask_address: str | None) -> list[JobResult]:
    names = [j.name for j in jobs]
    by_name = {j.name: j for j in jobs}
    pending = dict(by_name)
    results: dict[str, JobResult] = {}
    running: dict[cf.Future[JobResult], str] = {}
    progress = _Progress(len(jobs))
    remaining = _remaining_work(jobs)
    executor, close, slots = _executor(workers, dask_address)
    broken = False  # a worker process died: the pool is replaced once its futures are in
    try:
        while pending or running:
            if broken and not running:
                executor.shutdown(wait=True)
                close()
                executor, close, slots = _executor(workers, dask_address)
                broken = False
            ready = [j for j in pending.values()
                     if j.depends_on is None or j.depends_on in results]
            # Dispatch at most one job per worker, longest remaining chain first, so that the
            # slowest chain (the critical path) never waits behind a short one.
            ready.sort(key=lambda j: -remaining[j.name])
            free = 0 if broken else max(slots - len(running), 0)
            for job in ready[:free]:
                del pending[job.name]
                dependency = results.get(job.depends_on) if job.depends_on else None
                future = executor.submit(execute_job, job, keys[job.name], dependency, study)
                running[future] = job.name
            if not running:
                missing = sorted(pending)
                raise RuntimeError(f"jobs {missing} wait on dependencies that never run")
            finished, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
            for future in finished:
                name = running.pop(future)
                try:
                    result = future.result()
                except Exception as exc:  # the worker itself died, or the job could not start
                    broken = broken or (isinstance(exc, BrokenProcessPool)
                                        and dask_address is None)
                    job = by_name[name]
                    # not recorded: its job.json still says running (or nothing), so the
                    # next run of the study evaluates it again
                    result = JobResult(name, keys[name], job.engine, str(job.run_dir),
                                       FAILED, None, 0, 0.0, dict(job.labels),
                                       reason=f"worker failed: {type(exc).__name__}: {exc}")
                results[name] = result
                progress.report(result, len(running), slots)
    finally:
        for future in running:  # interrupted: do not leave queued jobs behind
            future.cancel()
        executor.shutdown(wait=True)
        close()
    return [results[n] for n in names]
