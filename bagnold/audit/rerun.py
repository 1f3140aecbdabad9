"""Rerun a recorded run and compare it with the record.

Contract: :func:`audit_run` takes a run directory (any engine's, possibly copied from another
machine), verifies its manifest (:func:`bagnold.manifest.verify_manifest`) and, unless
``verify_only``, reruns its ``scene.toml`` for the recorded number of steps on the recorded
engine with the recorded threads and MPI ranks in a temporary directory. It then compares:

* **bitwise** (``final_state.csv``, ``series.csv`` and every snapshot array identical): the
  reference engine at the recorded thread count is deterministic (fixed summation order per
  thread count), so anything less is a failure;
* **statistically** for the other engines, which promise no bitwise rerun (another binary,
  MPI rank count, YADE's parallel summation): the time averages of mean v_x (``series.csv``),
  bulk phi and the bulk stress ratio -sigma_xz/sigma_zz (:func:`bagnold.analysis.
  analyze_run_dir`) must agree within the 99 % interval of their combined error (Welch). An
  engine rerun that happens to be bitwise identical is reported as such.

The rerun follows the record's invocations: a run made in chunks (the study runner) or
resumed is rerun in the same chunks, each continuing as the record did (from the checkpoint on
the reference engine, from the final state on the others), so that an honest chunked run is
bitwise identical to its rerun.

The audited directory is untrusted input (docs/security.md). Nothing is written into it; its
scene's initial state is read only from inside it (``initial_state.csv``, or a file found there
by the recorded name and sha256); a recorded setting that cannot be valid (threads or MPI
ranks below 1, a negative or non-integer step count, invocations that do not chain) fails the
audit; a rerun of more than ``max_steps`` steps (default :data:`DEFAULT_MAX_STEPS`) is refused
unless allowed; and every invocation has a timeout (``timeout``, default
:func:`bagnold.adapters.base.default_timeout` of its size), after which the engine's whole
process group is stopped.

The report names the comparison made and why, and every difference in the environment
(engine or bagnold version and commit, CPU, threads).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from bagnold.adapters.base import default_timeout
from bagnold.manifest import MANIFEST, Verification, environment, read_manifest, sha256_of
from bagnold.manifest import verify_manifest as _verify
from bagnold.rundir import (
    Snapshot,
    UnsafePathError,
    list_snapshots,
    member_path,
    read_series,
    read_summary,
)

CONFIDENCE = 0.99
BITWISE_FILES = ("final_state.csv", "series.csv")
# A rerun longer than this needs --max-steps: a received summary.json may record any number
# (10^7 steps of a 1000-grain pile is about 30 min of one core on the reference engine).
DEFAULT_MAX_STEPS = 10_000_000


class AuditError(RuntimeError):
    """The run cannot be rerun (scene or state file missing, engine not installed)."""


@dataclass
class Comparison:
    """One observable of the record against the rerun."""

    name: str
    recorded: tuple[float, float, float] | None  # value, error, dof
    rerun: tuple[float, float, float] | None
    limit: float | None = None
    agree: bool | None = None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class AuditReport:
    run_dir: Path
    verification: Verification
    engine: str | None = None
    comparison: str = "none"  # "bitwise", "statistical" or "none"
    why: str = ""
    reproduced: bool | None = None
    bitwise_identical: bool | None = None
    first_difference: str | None = None
    observables: list[Comparison] = field(default_factory=list)
    environment_differences: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    invalid: list[str] = field(default_factory=list)  # recorded settings that cannot be valid

    @property
    def ok(self) -> bool:
        if not self.verification.ok or self.invalid or self.problems:
            return False
        return self.reproduced is not False

    @property
    def exit_code(self) -> int:
        """0 intact and reproduced (or intact, verify only); 1 not reproduced; 2 the record
        does not verify (manifest, or a recorded setting that cannot be valid); 3 the rerun
        could not be made."""
        if not self.verification.ok or self.invalid:
            return 2
        if self.problems:
            return 3
        return 0 if self.reproduced is not False else 1

    def lines(self) -> list[str]:
        out = [f"audit of {self.run_dir}"]
        v = self.verification
        if v.ok:
            out.append(f"  manifest: {v.checked} files intact")
        else:
            out.append("  manifest: FAILED")
        out += [f"    {m}" for m in v.messages()]
        if self.invalid:
            out.append("  recorded settings: INVALID")
            out += [f"    {m}" for m in self.invalid]
        if self.engine is not None:
            out.append(f"  engine: {self.engine}")
        if self.environment_differences:
            out.append("  environment differs from the record:")
            out += [f"    {d}" for d in self.environment_differences]
        elif self.comparison != "none":
            out.append("  environment: as recorded")
        if self.comparison != "none":
            out.append(f"  comparison: {self.comparison} ({self.why})")
            if self.bitwise_identical is not None:
                out.append("    bitwise identical: " + ("yes" if self.bitwise_identical else
                                                        f"no, {self.first_difference}"))
            for c in self.observables:
                if c.agree is None:
                    out.append(f"    {c.name}: not compared ({c.note})")
                else:
                    rec, new = c.recorded, c.rerun
                    assert rec is not None and new is not None
                    out.append(f"    {c.name}: recorded {rec[0]:.6g} +- {rec[1]:.2g}, rerun "
                               f"{new[0]:.6g} +- {new[1]:.2g}, |diff| {abs(rec[0] - new[0]):.2g}"
                               f" {'<=' if c.agree else '>'} {c.limit:.2g} "
                               f"({CONFIDENCE:.0%} of the combined error)"
                               + ("" if c.agree else "  DIFFERS"))
        out += [f"  problem: {p}" for p in self.problems]
        verdict = {0: "REPRODUCED" if self.comparison != "none" else "INTACT (not rerun)",
                   1: "NOT REPRODUCED",
                   2: "MANIFEST DOES NOT VERIFY" if not self.verification.ok else
                   "RECORDED SETTINGS INVALID",
                   3: "COULD NOT RERUN"}[self.exit_code]
        out.append(f"  verdict: {verdict}")
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"run_dir": str(self.run_dir), "verification": self.verification.to_dict(),
                "engine": self.engine, "comparison": self.comparison, "why": self.why,
                "reproduced": self.reproduced, "bitwise_identical": self.bitwise_identical,
                "first_difference": self.first_difference,
                "observables": [c.to_dict() for c in self.observables],
                "environment_differences": self.environment_differences,
                "problems": self.problems, "invalid": self.invalid,
                "exit_code": self.exit_code}


# ---- the comparisons ------------------------------------------------------------------------
def first_bitwise_difference(recorded: Path, rerun: Path) -> str | None:
    """None when final state, series and all snapshots are bitwise identical, else the first
    difference found (file, and array field for snapshots)."""
    for name in BITWISE_FILES:
        a, b = recorded / name, rerun / name
        if a.exists() != b.exists():
            return f"{name} exists in only one of them"
        if a.exists() and sha256_of(a) != sha256_of(b):
            return f"{name} differs"
    snaps_a = [p.name for p in list_snapshots(recorded)]
    snaps_b = [p.name for p in list_snapshots(rerun)]
    if snaps_a != snaps_b:
        return f"snapshot steps differ ({len(snaps_a)} recorded, {len(snaps_b)} rerun)"
    for pa, pb in zip(list_snapshots(recorded), list_snapshots(rerun)):
        a, b = Snapshot.load(pa), Snapshot.load(pb)
        for f in dataclasses.fields(Snapshot):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if isinstance(va, np.ndarray):
                if va.shape != vb.shape or not np.array_equal(va, vb):
                    return f"{pa.name}: {f.name} differs"
            elif va != vb:
                return f"{pa.name}: {f.name} differs"
    return None


def welch_agree(a: tuple[float, float, float], b: tuple[float, float, float],
                confidence: float = CONFIDENCE) -> tuple[bool, float]:
    """Whether two (value, error, dof) estimates agree within the ``confidence`` interval of
    their difference; Welch-Satterthwaite degrees of freedom."""
    va, vb = a[1] ** 2, b[1] ** 2
    if va + vb == 0.0:
        return a[0] == b[0], 0.0
    dof = (va + vb) ** 2 / (va**2 / max(a[2], 1.0) + vb**2 / max(b[2], 1.0))
    limit = float(stats.t.ppf(0.5 + confidence / 2, dof) * math.sqrt(va + vb))
    return abs(a[0] - b[0]) <= limit, limit


def observables(run_dir: Path) -> dict[str, tuple[float, float, float] | str]:
    """Time averages with errors: mean v_x from series.csv; bulk phi and -sigma_xz/sigma_zz
    from the analysis (a string says why one could not be estimated)."""
    from bagnold.analysis import analyze_run_dir, mean_with_error

    out: dict[str, tuple[float, float, float] | str] = {}
    series = read_series(run_dir)
    vx = np.asarray(series["mean_vx"], dtype=float)[1:]
    if vx.size >= 4:
        est = mean_with_error(vx)
        out["mean_vx"] = (est.value, est.error, est.dof)
    else:
        out["mean_vx"] = f"{vx.size} series rows after the first (need 4)"
    if len(list_snapshots(run_dir)) < 4:
        out["bulk_phi"] = out["stress_ratio"] = "fewer than 4 snapshots"
        return out
    try:
        bulk = analyze_run_dir(run_dir, write=False).bulk
    except (ValueError, RuntimeError) as exc:
        out["bulk_phi"] = out["stress_ratio"] = f"analysis failed: {exc}"
        return out
    for name, est in (("bulk_phi", bulk.phi), ("stress_ratio", bulk.stress_ratio)):
        if est is None or not (math.isfinite(est.value) and math.isfinite(est.error)):
            out[name] = "no bulk region found by the analysis"
        else:
            out[name] = (est.value, est.error, est.dof)
    return out


def compare_statistically(recorded: Path, rerun: Path) -> list[Comparison]:
    a, b = observables(recorded), observables(rerun)
    rows = []
    for name in ("bulk_phi", "mean_vx", "stress_ratio"):
        ra, rb = a[name], b[name]
        if isinstance(ra, str) or isinstance(rb, str):
            why = ra if isinstance(ra, str) else rb
            rows.append(Comparison(name, None, None, note=str(why)))
            continue
        ok, limit = welch_agree(ra, rb)
        rows.append(Comparison(name, ra, rb, limit, ok))
    return rows


# ---- environment -----------------------------------------------------------------------------
def environment_differences(manifest: dict[str, Any], engine_version_now: str | None,
                            threads_now: int | None) -> list[str]:
    from bagnold import __version__
    from bagnold.provenance import bagnold_commit

    prov = manifest.get("provenance", {})
    run = manifest.get("run", {})
    env = manifest.get("environment", {})
    now = environment()
    pairs = [
        ("engine version", run.get("engine_version"), engine_version_now),
        ("bagnold version", prov.get("bagnold_version"), __version__),
        ("bagnold commit", prov.get("bagnold_commit"), bagnold_commit()),
        ("CPU", env.get("cpu"), now["cpu"]),
        ("host", env.get("host"), now["host"]),
        ("CPU count", env.get("cpu_count"), now["cpu_count"]),
        ("Python", env.get("python"), now["python"]),
        ("numpy", env.get("numpy"), now["numpy"]),
        ("threads", prov.get("threads"), threads_now),
    ]
    return [f"{label}: recorded {a!r}, now {b!r}" for label, a, b in pairs if a != b]


# ---- the rerun -------------------------------------------------------------------------------
def _scene_for_rerun(run_dir: Path, manifest: dict[str, Any]) -> Any:
    """The recorded scene; its state file is read only from inside the run directory: by
    the relative name scene.toml gives, or (a run written before run directories stored
    their state) by the recorded file name, and only when its sha256 matches the record."""
    from bagnold.scene import load_scene

    scene_file = member_path(run_dir, "scene.toml")
    if not scene_file.exists():
        raise AuditError(f"{scene_file} is missing: nothing to rerun")
    scene = load_scene(scene_file)
    if scene.state_file is None:
        return scene
    recorded = manifest.get("initial_state", {})
    wanted = recorded.get("sha256")
    names = [Path(scene.state_file).name]
    if not Path(scene.state_file).is_absolute():
        names.insert(0, scene.state_file)
    for name in names:
        try:
            path = member_path(run_dir, name)
        except UnsafePathError:
            continue
        if path.is_file() and (wanted is None or sha256_of(path) == wanted):
            return dataclasses.replace(scene, state_file=str(path.resolve()), source_dir=None)
    raise AuditError(
        f"the initial state file {scene.state_file!r} (sha256 {wanted}) is not inside {run_dir} "
        "with that hash; an audit reads nothing outside the run directory: copy the state "
        "file into it to rerun it")


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def recorded_settings(summary: dict[str, Any], manifest: dict[str, Any]
                      ) -> tuple[int, int | None, int, list[tuple[int, str]], list[str]]:
    """(threads, MPI ranks, steps, chunks, problems) of the record, each checked: a setting
    that cannot be valid is a problem, never rerun. ``chunks`` are the (last step, start) of
    each invocation to rerun, in order."""
    problems: list[str] = []
    prov = manifest.get("provenance", {})
    threads = prov.get("threads", summary.get("threads", 1))
    if not _positive_int(threads):
        problems.append(f"recorded threads = {threads!r}: must be an integer >= 1")
        threads = 1
    mpi = summary.get("mpi_ranks", 1)
    if mpi is not None and not _positive_int(mpi):
        problems.append(f"recorded mpi_ranks = {mpi!r}: must be an integer >= 1")
        mpi = 1
    steps = summary.get("steps")
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
        problems.append(f"recorded steps = {steps!r}: must be an integer >= 0")
        steps = 0
    run_steps = manifest.get("run", {}).get("steps", steps)
    if run_steps != steps:
        problems.append(f"summary.json records {steps!r} steps, manifest.json {run_steps!r}")
    invocations = summary.get("invocations") or [{"first_step": 0, "last_step": steps,
                                                  "start": "fresh"}]
    if not isinstance(invocations, list) or not all(isinstance(i, dict) for i in invocations):
        problems.append(f"recorded invocations = {invocations!r}: must be a list of objects")
        return int(threads), mpi, int(steps), [(int(steps), "fresh")], problems
    firsts = [inv.get("first_step") for inv in invocations]
    lasts = [inv.get("last_step", steps) for inv in invocations]
    starts = [inv.get("start") for inv in invocations]
    for number, (first, last, start) in enumerate(zip(firsts, lasts, starts)):
        if (not isinstance(first, int) or not isinstance(last, int) or not 0 <= first <= last
                or start not in ("fresh", "checkpoint", "final-state", "import")):
            problems.append(f"recorded invocation {number} = {invocations[number]!r}: needs "
                            "integers 0 <= first_step <= last_step and a start of fresh, "
                            "checkpoint, final-state or import")
            return int(threads), mpi, int(steps), [(int(steps), "fresh")], problems
    if starts[0] != "import" and (firsts[0] != 0 or starts[0] != "fresh"):
        problems.append(f"recorded invocation 0 starts at step {firsts[0]} ({starts[0]}); a "
                        "run starts fresh at step 0")
    for number in range(1, len(invocations)):
        # a continuation resumes at or before where the one before it stopped
        if not firsts[number - 1] <= firsts[number] <= lasts[number - 1]:
            problems.append(f"recorded invocation {number} starts at step {firsts[number]}, "
                            f"outside the steps {firsts[number - 1]}-{lasts[number - 1]} of "
                            "the one before it")
    if lasts[-1] != steps:
        problems.append(f"recorded steps = {steps} but the last invocation ends at {lasts[-1]}")
    # Each invocation is rerun to where the next one resumed, the last one to the end.
    ends = [*firsts[1:], steps]
    chunks = [(int(end), str(start)) for end, start in zip(ends, starts)]
    return int(threads), mpi, int(steps), chunks, problems


def import_rerun_problem(summary: dict[str, Any]) -> str:
    """Why an imported run is not rerun: its source model is unknown (what of it, from
    ``source_model.unknown`` of summary.json), or known but made by another program, whose
    rerun bagnold does not make (a different model must never be rerun in its place)."""
    model = summary.get("source_model")
    if not isinstance(model, dict) or not isinstance(model.get("unknown"), dict):
        return ("cannot rerun: the source model is unknown (the import recorded no "
                "source_model: imported before bagnold recorded what the user ran); an "
                "imported run records the frames of a run made elsewhere (verified only)")
    unknown = model["unknown"]
    if unknown:
        listed = "; ".join(f"{key}: {why}" for key, why in sorted(unknown.items()))
        return ("cannot rerun: the source model is unknown (" + listed + "); rerunning "
                "bagnold's defaults in its place would test another model. Import again "
                "with the run's input script and log (bagnold import --input IN --log LOG) "
                "or the constants as flags (verified only)")
    engine = summary.get("engine_version") or summary.get("engine")
    return (f"cannot rerun: an imported run records the frames of a run made elsewhere "
            f"({engine}); its source model is known (summary.json source_model.known), but "
            "bagnold reruns only the runs it made (verified only)")


def audit_run(run_dir: str | Path, verify_only: bool = False, timeout: float | None = None,
              max_steps: int | None = None) -> AuditReport:
    """Verify the manifest of ``run_dir`` and (unless ``verify_only``) rerun and compare.

    ``timeout``: seconds each rerun invocation may take (default: derived from its size);
    ``max_steps``: the longest rerun allowed (default :data:`DEFAULT_MAX_STEPS`)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {run_dir} does not exist")
    if timeout is not None and not timeout > 0:
        raise ValueError(f"--timeout {timeout}: must be > 0 seconds")
    limit = DEFAULT_MAX_STEPS if max_steps is None else int(max_steps)
    if limit < 0:
        raise ValueError(f"--max-steps {max_steps}: must be >= 0")
    report = AuditReport(run_dir, _verify(run_dir))
    if not report.verification.ok and report.verification.problem is not None:
        return report  # a malformed manifest: nothing more can be read from it
    if not report.verification.manifest_found:
        return report
    manifest = read_manifest(run_dir)
    try:
        summary = read_summary(run_dir)
    except (FileNotFoundError, ValueError) as exc:
        summary = {}
        report.problems.append(f"summary.json cannot be read: {exc}")
    engine = manifest.get("run", {}).get("engine") or summary.get("engine")
    report.engine = engine if isinstance(engine, str) else repr(engine)
    threads, mpi, steps, chunks, report.invalid = recorded_settings(summary, manifest)
    if verify_only:
        return report
    if not report.verification.ok or report.invalid:
        report.problems.append("not rerun: the record itself does not verify")
        return report
    if report.problems:
        return report
    if any(start == "import" for _, start in chunks):
        report.problems.append(import_rerun_problem(summary))
        return report
    if steps > limit:
        report.problems.append(f"not rerun: the record has {steps} steps, beyond the audit's "
                               f"bound of {limit} steps; pass --max-steps {steps} to rerun it")
        return report
    from bagnold.adapters import EngineUnavailableError, get_adapter

    try:
        adapter = get_adapter(str(engine))
        scene = _scene_for_rerun(run_dir, manifest)
    except (AuditError, EngineUnavailableError, ValueError) as exc:
        report.problems.append(str(exc))
        return report
    report.environment_differences = environment_differences(manifest, adapter.version(),
                                                             threads)
    restarted = [start for _, start in chunks if start == "final-state"]
    if restarted:
        report.environment_differences.append(
            f"the record was continued {len(restarted)} time(s) from a final state (contact "
            "history reset); the rerun continues at the same steps")
    particles = summary.get("particles") if _positive_int(summary.get("particles")) else 1
    with tempfile.TemporaryDirectory(prefix="bagnold-audit-") as scratch:
        out = Path(scratch) / "rerun"
        done = 0
        try:
            for last, start in chunks:
                kwargs: dict[str, Any] = {"steps": last, "threads": threads,
                                          "resume": start in ("checkpoint", "final-state"),
                                          "timeout": (timeout if timeout is not None else
                                                      default_timeout(particles, last - done))}
                if engine != "reference":
                    kwargs["mpi_ranks"] = mpi if mpi and mpi > 1 else None
                adapter.run_scene(scene, out, **kwargs)
                done = last
        except (RuntimeError, ValueError) as exc:
            report.problems.append(f"the rerun failed: {exc}")
            return report
        report.first_difference = first_bitwise_difference(run_dir, out)
        report.bitwise_identical = report.first_difference is None
        if engine == "reference":
            report.comparison = "bitwise"
            report.why = (f"the reference engine is deterministic at a given thread count "
                          f"({threads} recorded and rerun)")
            report.reproduced = report.bitwise_identical
            if not report.reproduced:
                report.observables = compare_statistically(run_dir, out)
                report.why += ("; the observables are shown for information, the verdict is "
                               "bitwise")
            return report
        report.comparison = "statistical"
        report.why = (f"engine {engine!r} does not promise a bitwise rerun (another binary or "
                      f"build, MPI rank count {mpi or 1}, parallel summation); bulk phi, mean "
                      f"v_x and the stress ratio must agree within the {CONFIDENCE:.0%} "
                      "interval of their combined error")
        report.observables = compare_statistically(run_dir, out)
        compared = [c for c in report.observables if c.agree is not None]
        if report.bitwise_identical:
            report.reproduced = True
            report.why += "; the rerun is in fact bitwise identical"
        elif not compared:
            report.reproduced = False
            report.problems.append("no observable could be estimated in both runs (too few "
                                   "series rows or snapshots): the rerun is inconclusive")
        else:
            report.reproduced = all(c.agree for c in compared)
    return report


__all__ = ["AuditError", "AuditReport", "Comparison", "audit_run", "compare_statistically",
           "first_bitwise_difference", "observables", "welch_agree", "MANIFEST"]
