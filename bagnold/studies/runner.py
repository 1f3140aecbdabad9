"""The job runner every study uses: content-keyed jobs, dependency chains, resume, parallelism.

Contract: a study hands :func:`run_jobs` a list of :class:`Job` objects. A job is one run on
one engine: its scene, the engine, a run directory, how long to run (:class:`RunPolicy`: a
step cap, or "until the steady-state detector says steady, or the cap") and, for a
continuation, the job whose final state it starts from (``depends_on``). Each job has a
content key -- sha256 of the scene hash, the initial state (the dependency's key, or the
scene's own generated state, which its hash determines), the engine and its installed version,
the bagnold version and the policy -- recorded in ``RUN_DIR/job.json``.

* A rerun skips every job whose ``job.json`` says ``done`` under the same key, and resumes an
  interrupted one: the reference engine from its checkpoint, bit for bit; an adapter from the
  final state of its last completed chunk (contact history reset at that step, recorded).
* Jobs whose dependencies are done run in parallel: a local process pool (``workers``, default
  the number of cores) or a Dask cluster (``dask_address``; ``"local"`` starts a
  ``LocalCluster``). Both run the same function on the same job description.
* A job whose dependency ended in one of its ``skip_after`` regimes is not run (e.g. below an
  angle where the pile stopped, a static pile stays static): it is reported ``not-run`` with
  the reason, and passes its dependency's final state on to the jobs that depend on it.
* Progress of the whole study (jobs done, running, ETA) goes to stderr.

It returns one :class:`JobResult` per job, with the analysis row of the run
(:meth:`bagnold.analysis.RunAnalysis.to_row`), for the study to tabulate.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from bagnold import __version__
from bagnold.scene import Scene, SceneError

JOB_FILE = "job.json"
NOT_RUN = "not-run"
FAILED = "failed"
UNSUPPORTED = "unsupported"
INTERRUPTED = "interrupted"  # Ctrl-C: resumed by the next run of the study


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
                   else "scene-generated")
        payload = json.dumps({
            "scene": job.scene.hash(), "initial": initial, "engine": job.engine,
            "engine_version": versions[job.engine], "bagnold": __version__,
            "policy": asdict(job.policy), "skip_after": sorted(job.skip_after),
        }, sort_keys=True)
        keys[job.name] = hashlib.sha256(payload.encode()).hexdigest()[:20]
        return keys[job.name]

    for job in jobs:
        key(job)
    return keys


# ---- one job, in a worker -----------------------------------------------------------------
def _read_job_file(run_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((run_dir / JOB_FILE).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _write_job_file(run_dir: Path, record: dict[str, Any]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / (JOB_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=2, default=str) + "\n")
    tmp.replace(run_dir / JOB_FILE)


def _regime_of(run_dir: Path) -> tuple[str, str]:
    from bagnold.analysis import detect_steady_state
    from bagnold.rundir import read_series

    try:
        verdict = detect_steady_state(read_series(run_dir))
    except ValueError as exc:  # too few samples yet
        return "transient", str(exc)
    return str(verdict.regime), verdict.reason


def execute_job(job: Job, key: str, dependency: JobResult | None) -> JobResult:
    """Run (or skip, or resume) one job; safe to call in a separate process."""
    run_dir = Path(job.run_dir)
    t0 = time.perf_counter()
    record = _read_job_file(run_dir)
    if record and record.get("key") == key and record.get("status") in (
            "done", NOT_RUN, UNSUPPORTED):
        result = JobResult(**record["result"])
        result.skipped = True
        return result

    def finish(status: str, regime: str | None, steps: int, reason: str = "",
               row: dict[str, Any] | None = None, state_dir: str | None = None,
               state_regime: str | None = None) -> JobResult:
        result = JobResult(job.name, key, job.engine, str(run_dir), status, regime, steps,
                           time.perf_counter() - t0, dict(job.labels), row or {}, reason,
                           state_dir, state_regime)
        _write_job_file(run_dir, {"key": key, "status": status, "result": result.to_dict()})
        return result

    if dependency is not None:
        if dependency.state_dir is None:  # it failed, or could not be expressed
            return finish(NOT_RUN, None, 0, f"its initial state would come from "
                          f"{dependency.name}, which is {dependency.status}: "
                          f"{dependency.reason}")
        if dependency.state_regime in job.skip_after:
            why = (dependency.reason if dependency.status == NOT_RUN else
                   f"{dependency.name} ended {dependency.state_regime}")
            # pass the state on as this job's own final state, so that the jobs after it
            # start from a file their scene.toml names
            run_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(dependency.state_dir) / "final_state.csv",
                            run_dir / "final_state.csv")
            return finish(NOT_RUN, None, 0, why, state_dir=str(run_dir),
                          state_regime=dependency.state_regime)

    from bagnold.adapters import get_adapter
    from bagnold.analysis import analyze_run_dir
    from bagnold.reference_engine.engine import RunInterrupted
    from bagnold.scene.generate import read_state_file

    adapter = get_adapter(job.engine)
    # an interrupted job of the same content continues from whatever its engine can resume
    resume_step = adapter.resume_point(run_dir) if record and record.get("key") == key else None
    resume = resume_step is not None
    if record and record.get("key") != key and run_dir.exists():
        print(f"runner: {job.name}: content changed, running again", file=sys.stderr)
    state = None
    if dependency is not None:
        state = read_state_file(Path(dependency.state_dir or dependency.run_dir)
                                / "final_state.csv")
    policy = job.policy
    done_steps = 0
    regime, reason = "transient", "not run yet"
    try:
        stop = False
        if resume:
            done_steps = int(resume_step or 0)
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
            _write_job_file(run_dir, {"key": key, "status": "running", "steps": done_steps,
                                      "target": target})
            summary = adapter.run_scene(job.scene, run_dir, steps=target, state=state,
                                        resume=resume)
            resume = True
            done_steps = int(summary["steps"])
            regime, reason = _regime_of(run_dir)
            if (policy.until_steady and done_steps >= policy.min_steps
                    and regime in ("steady", "stopped")):
                break
        analysis = analyze_run_dir(run_dir) if job.analyze else None
    except SceneError as exc:
        return finish(UNSUPPORTED, None, done_steps, str(exc))
    except (KeyboardInterrupt, RunInterrupted) as exc:
        # Ctrl-C is not a result: the job stays resumable, and the study stops
        _write_job_file(run_dir, {"key": key, "status": INTERRUPTED, "steps": done_steps})
        raise KeyboardInterrupt(str(exc)) from None
    except Exception as exc:  # a failing engine is a result of the study, not a crash
        (run_dir / "job_error.txt").parent.mkdir(parents=True, exist_ok=True)
        (run_dir / "job_error.txt").write_text(traceback.format_exc())
        return finish(FAILED, None, done_steps, f"{type(exc).__name__}: {exc}")
    from bagnold.rundir import read_summary

    summary_dict = read_summary(run_dir)
    row = analysis.to_row() if analysis is not None else {}
    row.update({
        "engine_version": summary_dict.get("engine_version"),
        "particles": summary_dict.get("particles"),
        "steps": summary_dict.get("steps"),
        "run_wall_seconds": summary_dict.get("wall_seconds"),
        "particle_steps_per_second": summary_dict.get("particle_steps_per_second"),
        "deviations": len(summary_dict.get("deviations") or []),
        "initial_state_hash": summary_dict.get("initial_state_hash"),
        "mean_vx": _mean_vx(analysis) if analysis is not None else None,
        "surface_vx": _surface_vx(analysis) if analysis is not None else None,
        "steady_reason": reason,
    })
    final_regime = str(analysis.steady_state.regime) if analysis is not None else regime
    return finish("done", final_regime, done_steps, reason, row, state_dir=str(run_dir),
                  state_regime=final_regime)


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
             dask_address: str | None = None) -> list[JobResult]:
    """Run a study's jobs in dependency order, in parallel where they are independent."""
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError("job names must be unique within a study")
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"workers = {workers}: must be >= 1")
    keys = job_keys(jobs)
    pending = {j.name: j for j in jobs}
    results: dict[str, JobResult] = {}
    running: dict[cf.Future[JobResult], str] = {}
    progress = _Progress(len(jobs))
    remaining = _remaining_work(jobs)
    executor, close, workers = _executor(workers, dask_address)
    try:
        while pending or running:
            ready = [j for j in pending.values()
                     if j.depends_on is None or j.depends_on in results]
            # Dispatch at most one job per worker, longest remaining chain first, so that the
            # slowest chain (the critical path) never waits behind a short one.
            ready.sort(key=lambda j: -remaining[j.name])
            for job in ready[:max(workers - len(running), 0)]:
                del pending[job.name]
                dependency = results.get(job.depends_on) if job.depends_on else None
                future = executor.submit(execute_job, job, keys[job.name], dependency)
                running[future] = job.name
            if not running:
                missing = sorted(pending)
                raise RuntimeError(f"jobs {missing} wait on dependencies that never run")
            finished, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
            for future in finished:
                name = running.pop(future)
                try:
                    result = future.result()
                except Exception as exc:  # the worker itself died
                    job = next(j for j in jobs if j.name == name)
                    result = JobResult(name, keys[name], job.engine, str(job.run_dir), FAILED,
                                       None, 0, 0.0, dict(job.labels),
                                       reason=f"worker failed: {type(exc).__name__}: {exc}")
                results[name] = result
                progress.report(result, len(running), workers)
    finally:
        for future in running:  # interrupted: do not leave queued jobs behind
            future.cancel()
        executor.shutdown(wait=True)
        close()
    return [results[n] for n in names]
