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
  analyze_run_dir`) over the record's steady plateau must be shown *equivalent* (two one-sided
  tests, :func:`judge_equivalence`): bulk phi within +-``phi_margin`` (0.005), mean v_x and
  the stress ratio within +-``flow_margin`` (5 %) of the record's value, the margins of the
  tilt study's engine verdicts (:data:`bagnold.analysis.statistics.DEFAULTS`). A difference
  that is not significant is never read as reproduced: errors too large to show equivalence
  give INCONCLUSIVE. A record that is not steady gives no statistical verdict. An engine
  rerun that happens to be bitwise identical is reported as such.

The rerun follows the record's invocations: a run made in chunks (the study runner) or
resumed is rerun in the same chunks, each continuing as the record did (from the checkpoint on
the reference engine, from the final state on the others), so that an honest chunked run is
bitwise identical to its rerun.

An **imported** run (``bagnold import``: one invocation, ``start = import``) is rerun only
when its source model is fully known (summary.json ``source_model.unknown`` empty, every
model key recorded with where it came from, the engine version known); otherwise the audit
says "cannot rerun: the source model is unknown (...)", naming each unknown part, and never
reruns bagnold's defaults in its place. A scene.toml that disagrees with the recorded source
model fails as an invalid record. The rerun is the recorded scene on the engine that wrote the
dumps (LAMMPS or LIGGGHTS), through bagnold's adapter (never the user's own input script),
from the record's first frame (``initial_state.csv``) for the steps from its first to its last
frame, with series and snapshots at the record's frame steps. As the user's input is not
bagnold's, bitwise equality is not expected; what is compared (docs/interop.md):

* **trajectory** (:func:`follow_record`): at every frame, each particle's position and
  velocity within one unit of the last significant digit the dump printed (at the frame's
  largest coordinate / velocity component). A rerun that follows the record so through
  every frame reproduces it, steady or not; two runs of one model part only when chaos has
  amplified their difference (the dump's rounding, the summation order) past that digit;
* otherwise **statistically**, and only when the analysis finds the record steady: bulk phi,
  the stress ratio (when the record has contact data) and mean v_x over the record's plateau
  (the same steps of both) shown equivalent within the margins above, an observable
  estimated in only one of the two being a difference. A record that is not steady (a pour,
  an accelerating flow) gives no verdict (INCONCLUSIVE, exit 3): one run's time-average
  errors do not cover the spread between two runs of a transient from one start.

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

from bagnold.adapters.base import default_timeout
from bagnold.analysis.statistics import (
    DEFAULTS,
    Equivalence,
    Estimate,
    VerdictPolicy,
    compare_estimates,
)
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
    margin: float | None = None  # the equivalence margin of the rerun - record difference
    agree: bool | None = None    # True: shown equivalent; False: differs; None: no verdict
    note: str = ""
    # "equivalent", "differs" or "inconclusive" (bagnold.analysis.statistics.Equivalence)
    # where a test was made; None where none was (not estimated, or for information)
    outcome: str | None = None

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
        could not be made (verdict COULD NOT RERUN), or was made but allows no verdict
        (INCONCLUSIVE)."""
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
                if c.agree is None and c.outcome is None:
                    out.append(f"    {c.name}: not compared ({c.note})")
                elif c.recorded is None or c.rerun is None:  # estimated in one of the two
                    out.append(f"    {c.name}: {c.note}" + ("" if c.agree else "  DIFFERS"))
                else:
                    rec, new = c.recorded, c.rerun
                    assert rec is not None and new is not None
                    flag = {True: "", False: "  DIFFERS"}.get(c.agree, "  INCONCLUSIVE")
                    out.append(f"    {c.name}: recorded {rec[0]:.6g} +- {rec[1]:.2g}, rerun "
                               f"{new[0]:.6g} +- {new[1]:.2g}: {c.note}{flag}")
        out += [f"  problem: {p}" for p in self.problems]
        verdict = {0: "REPRODUCED" if self.comparison != "none" else "INTACT (not rerun)",
                   1: "NOT REPRODUCED",
                   2: "MANIFEST DOES NOT VERIFY" if not self.verification.ok else
                   "RECORDED SETTINGS INVALID",
                   3: "INCONCLUSIVE" if self.comparison != "none" else
                   "COULD NOT RERUN"}[self.exit_code]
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


def judge_equivalence(name: str, recorded: tuple[float, float, float],
                      rerun: tuple[float, float, float], policy: VerdictPolicy | None = None
                      ) -> Comparison:
    """The rerun against the record for one observable, as an equivalence test: two one-sided
    tests (:func:`bagnold.analysis.statistics.compare_estimates`) of ``rerun - recorded``
    against the margin, bulk phi's ``policy.phi_margin`` (absolute), else
    ``policy.flow_margin`` times the record's ``|value|`` (``policy``: the verdicts' policy,
    :data:`bagnold.analysis.statistics.DEFAULTS`, that of the tilt study's engine verdicts).

    Both errors are time-average errors over a steady plateau: the record and its rerun are
    two runs of one steady flow that chaos has parted, and each window mean's error covers
    its fluctuation about that flow, so their difference's error covers the spread between
    the two. ``agree`` is True only when equivalence is shown, False when a difference is
    (:attr:`Comparison.outcome` ``differs``), None when neither (``inconclusive``)."""
    policy = DEFAULTS if policy is None else policy
    if name == "bulk_phi":
        margin, stated = policy.phi_margin, f"+-{policy.phi_margin:g}"
    else:
        margin = policy.flow_margin * abs(recorded[0])
        stated = f"+-{policy.flow_margin:.0%} of the record's {recorded[0]:.6g}"
    if not (margin > 0 and math.isfinite(margin)):
        return Comparison(name, recorded, rerun, None, None, outcome=str(
            Equivalence.INCONCLUSIVE), note=f"the record's value {recorded[0]:.6g} gives no "
            f"relative margin ({policy.flow_margin:.0%} of it is 0): no equivalence verdict")
    verdict = compare_estimates(Estimate(*recorded), Estimate(*rerun), margin, policy=policy,
                                quantity="rerun - record")
    agree = {Equivalence.EQUIVALENT: True, Equivalence.DIFFERS: False}.get(verdict.outcome)
    text = verdict.text.replace(f"±{margin:g}", stated)
    return Comparison(name, recorded, rerun, margin, agree, note=text,
                      outcome=str(verdict.outcome))


def observables(run_dir: Path) -> dict[str, tuple[float, float, float] | str]:
    """Time averages with errors: mean v_x from series.csv; bulk phi and -sigma_xz/sigma_zz
    from the analysis (a string says why one could not be estimated)."""
    out = {"mean_vx": _mean_vx(run_dir)}
    out.update(_bulk_observables(_analysis(run_dir)))
    return out


def _mean_vx(run_dir: Path, from_step: int | None = None) -> tuple[float, float, float] | str:
    """Mean v_x of series.csv with its error, over the rows at or after ``from_step``
    (default: every row after the first)."""
    from bagnold.analysis import mean_with_error

    series = read_series(run_dir)
    vx = np.asarray(series["mean_vx"], dtype=float)
    if from_step is None:
        vx, where = vx[1:], "after the first"
    else:
        vx = vx[np.asarray(series["step"], dtype=float) >= from_step]
        where = f"from step {from_step}"
    if vx.size < 4:
        return f"{vx.size} series rows {where} (need 4)"
    est = mean_with_error(vx)
    return (est.value, est.error, est.dof)


def _analysis(run_dir: Path) -> Any:
    """The analysis of ``run_dir`` (:func:`bagnold.analysis.analyze_run_dir`, nothing
    written), or a string saying why there is none."""
    from bagnold.analysis import analyze_run_dir

    if len(list_snapshots(run_dir)) < 4:
        return "fewer than 4 snapshots"
    try:
        return analyze_run_dir(run_dir, write=False)
    except (ValueError, RuntimeError) as exc:
        return f"analysis failed: {exc}"


def _bulk_observables(analysis: Any) -> dict[str, tuple[float, float, float] | str]:
    """Bulk phi and the stress ratio of an analysis (or why not, from :func:`_analysis`)."""
    if isinstance(analysis, str):
        return {"bulk_phi": analysis, "stress_ratio": analysis}
    out: dict[str, tuple[float, float, float] | str] = {}
    bulk = analysis.bulk
    for name, est in (("bulk_phi", bulk.phi), ("stress_ratio", bulk.stress_ratio)):
        if est is None or not (math.isfinite(est.value) and math.isfinite(est.error)):
            out[name] = "no bulk region found by the analysis"
        else:
            out[name] = (est.value, est.error, est.dof)
    return out


def compare_statistically(recorded: Path, rerun: Path) -> tuple[list[Comparison], str | None]:
    """An engine's rerun (same steps from the same start) against its record: the
    comparisons of :func:`compare_steady`, and None, or why no verdict can be derived."""
    return compare_steady(recorded, rerun, contacts_recorded=True, first_step=0)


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


# ---- imported runs ---------------------------------------------------------------------------
# The writers of the dumps an import reads: bagnold has an adapter to rerun each.
IMPORT_ENGINES = ("lammps", "liggghts")
# The scene keys that make an import's source model (summary.json source_model.known), and
# where each is in scene.toml; the rerun runs scene.toml, so the two must agree.
IMPORT_MODEL_KEYS: dict[str, tuple[str, str]] = {
    "dt": ("run", "dt"), "g": ("gravity", "g"), "tilt_deg": ("gravity", "tilt_deg"),
    **{key: ("contact", key) for key in ("law", "kn", "kt_over_kn", "tau_n",
                                          "tau_t_over_tau_n", "mu", "clamp_attractive")},
}


def import_rerun_problem(summary: dict[str, Any]) -> str | None:
    """Why an imported run cannot be rerun, or None when it can: its source model is unknown
    (what of it, from ``source_model.unknown`` of summary.json, or a model key it does not
    record), or it was written by an engine bagnold has no adapter for. A different model
    (bagnold's defaults) is never rerun in its place."""
    model = summary.get("source_model")
    if not isinstance(model, dict) or not isinstance(model.get("unknown"), dict):
        return ("cannot rerun: the source model is unknown (the import recorded no "
                "source_model: imported before bagnold recorded what the user ran); an "
                "imported run records the frames of a run made elsewhere (verified only)")
    unknown = dict(model["unknown"])
    known = model.get("known") if isinstance(model.get("known"), dict) else {}
    for key in IMPORT_MODEL_KEYS:
        entry = known.get(key)
        if key not in unknown and not (isinstance(entry, dict) and "value" in entry):
            unknown[key] = "not recorded in summary.json source_model.known"
    if not summary.get("engine_version"):
        unknown.setdefault("engine_version", "not recorded in summary.json")
    if unknown:
        listed = "; ".join(f"{key}: {why}" for key, why in sorted(unknown.items()))
        return ("cannot rerun: the source model is unknown (" + listed + "); rerunning "
                "bagnold's defaults in its place would test another model. Import again "
                "with the run's input script and log (bagnold import --input IN --log LOG) "
                "or the constants as flags (verified only)")
    engine = summary.get("engine")
    if engine not in IMPORT_ENGINES:
        return (f"cannot rerun: the import records engine {engine!r}; bagnold reruns imports "
                f"of {', '.join(IMPORT_ENGINES)} dumps only (verified only)")
    return None


def _same_value(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or isinstance(b, str):
        return bool(a == b)
    try:
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    except (TypeError, ValueError):
        return False


def import_model_mismatches(scene: Any, summary: dict[str, Any]) -> list[str]:
    """The keys where scene.toml (what a rerun runs) disagrees with the source model that
    summary.json records (what the user ran, and where each value came from)."""
    known = summary.get("source_model", {}).get("known", {})
    found = []
    for key, (section, name) in IMPORT_MODEL_KEYS.items():
        entry = known.get(key)
        if not isinstance(entry, dict) or "value" not in entry:
            continue
        value = getattr(getattr(scene, section), name)
        if not _same_value(value, entry["value"]):
            found.append(f"scene.toml [{section}] {name} = {value!r}, but summary.json "
                         f"source_model.known {key} = {entry['value']!r} "
                         f"(from {entry.get('from')!r}): the rerun would run another model")
    return found


def _import_start(summary: dict[str, Any]) -> tuple[int, list[str]]:
    """The step of an import's first frame, and what makes its invocations invalid (an
    import records one invocation: ``start = import``, from its first to its last frame)."""
    invocations = summary.get("invocations")
    if (not isinstance(invocations, list) or len(invocations) != 1
            or not isinstance(invocations[0], dict)
            or invocations[0].get("start") != "import"):
        return 0, [f"recorded invocations = {invocations!r}: an import records exactly one, "
                   "with start = import"]
    first = invocations[0].get("first_step")
    if not isinstance(first, int) or isinstance(first, bool) or first < 0:
        return 0, [f"recorded first_step = {first!r}: must be an integer >= 0"]
    return first, []


def _import_environment(summary: dict[str, Any], manifest: dict[str, Any],
                        version_now: str | None, first: int) -> list[str]:
    """What differs between the user's run and its rerun, beyond the engine build."""
    from bagnold import __version__
    from bagnold.provenance import bagnold_commit

    prov = manifest.get("provenance", {})
    out = []
    pairs = [("engine version", summary.get("engine_version"), version_now),
             ("bagnold version (of the import)", prov.get("bagnold_version"), __version__),
             ("bagnold commit (of the import)", prov.get("bagnold_commit"), bagnold_commit())]
    out += [f"{label}: recorded {a!r}, now {b!r}" for label, a, b in pairs if a != b]
    out.append("the rerun runs the input bagnold's adapter writes from scene.toml, not the "
               "user's script: neighbour lists, atom, fix and summation order differ, and "
               "the initial state is the dump's printed digits")
    if first > 0:
        out.append(f"the record's first frame is step {first} of the user's run: the rerun "
                   "starts from it (its step 0) with no contact history, which a dump does "
                   "not hold")
    return out


@dataclass
class Tracking:
    """How far a rerun follows the record frame by frame (:func:`follow_record`)."""

    digits: int | None  # significant digits the record's dump printed
    frames: int = 0  # frames after the first found in both
    followed: int = 0  # of them, how many in a row from the start agree
    last_step: int | None = None  # the record's step of the last of those
    parted: str | None = None  # the first difference, said in words
    missing: int = 0  # record frames after the first that the rerun has no snapshot of
    record_last: int | None = None  # the step of the record's last frame

    @property
    def whole(self) -> bool:
        """The rerun follows the record through every frame after the first that both have,
        the record's last one among them."""
        return (self.frames >= 1 and self.followed == self.frames
                and self.last_step is not None and self.last_step == self.record_last)

    def describe(self) -> str:
        if self.digits is None or self.frames == 0:
            return "no frame after the first to follow"
        unit = (f"one unit of the last of the dump's {self.digits} printed significant digits "
                "(at the frame's largest coordinate, velocity)")
        if self.whole:
            return (f"every position and velocity within {unit} at all {self.frames} frames "
                    f"after the first (to step {self.last_step})"
                    + (f"; {self.missing} record frame(s) fall between the rerun's snapshots"
                       if self.missing else ""))
        head = (f"followed the record within {unit} for {self.followed} of {self.frames} "
                "frames after the first" + ("" if self.last_step is None else
                                             f" (to step {self.last_step})"))
        if self.parted is not None:
            head += f", then parted: {self.parted}"
        if self.missing:
            head += f"; {self.missing} record frame(s) have no rerun snapshot"
        return head


def _significant_digits(values: np.ndarray) -> int:
    """The most significant digits among the shortest decimal forms of ``values`` (a dump's
    numbers read back: the dump's printed precision, %g's 6 by default)."""
    best = 0
    for value in np.unique(np.abs(values[np.isfinite(values) & (values != 0)]))[-2000:]:
        mantissa = repr(float(value)).split("e")[0].replace(".", "").strip("0")
        best = max(best, len(mantissa))
    return best


def _last_digit_unit(values: np.ndarray, digits: int) -> np.ndarray:
    """One unit of the ``digits``-th significant digit of each value (0 for 0)."""
    magnitude = np.abs(values)
    safe = np.where(magnitude > 0, magnitude, 1.0)
    return np.where(magnitude > 0, 10.0 ** (np.floor(np.log10(safe)) - digits + 1), 0.0)


def follow_record(recorded: Path, rerun: Path, first_step: int) -> Tracking:
    """Compare the rerun with the record frame by frame, at the record's snapshot steps
    (the rerun's step ``step - first_step``): every particle's position (velocity) must lie
    within one unit of the last digit the record's dump printed of the frame's largest
    coordinate (velocity component), differences along the periodic axes taken to the
    nearest image: the two states agree to the dump's precision. Two runs of the same
    model from one start follow each other so until chaos amplifies their difference (the
    dump's rounding of the start, a summation order) past that digit; a different model
    parts as soon as it acts."""
    # one snapshot in memory at a time: a week of dumps does not fit twice
    ours = {int(path.stem.split("_")[-1]): path for path in list_snapshots(rerun)}
    paths = list_snapshots(recorded)
    if not paths:
        return Tracking(None)
    head, tail = Snapshot.load(paths[0]), Snapshot.load(paths[-1])
    # the velocities as dumped (positions may be unwrapped or scaled back: more digits)
    digits = _significant_digits(tail.velocities.ravel()) or _significant_digits(
        head.positions.ravel())
    if digits == 0:
        return Tracking(None)
    track = Tracking(digits, record_last=tail.step)
    columns = ("x", "y", "z", "v_x", "v_y", "v_z")
    for number, record_path in enumerate(paths[1:]):
        if track.parted is not None:  # only counted from here on: the names give the steps
            named = int(record_path.stem.split("_")[-1]) - first_step
            track.frames += named in ours
            track.missing += named not in ours
            continue
        snap = tail if number == len(paths) - 2 else Snapshot.load(record_path)
        path = ours.get(snap.step - first_step)
        if path is None:
            track.missing += 1
            continue
        other = Snapshot.load(path)
        track.frames += 1
        mine, theirs = np.argsort(snap.ids), np.argsort(other.ids)
        if not np.array_equal(snap.ids[mine], other.ids[theirs]):
            track.parted = f"step {snap.step}: the rerun has other particles"
            continue
        rec = np.hstack([snap.positions, snap.velocities])[mine]
        new = np.hstack([other.positions, other.velocities])[theirs]
        diff = rec - new
        for axis, length in enumerate(snap.box[:2] if snap.dimension == 3 else snap.box[:1]):
            if length > 0:
                diff[:, axis] -= length * np.round(diff[:, axis] / length)
        # one unit of the last printed digit at the frame's largest coordinate (velocity)
        scale = np.array([np.max(np.abs(rec[:, :3]), initial=0.0),
                          np.max(np.abs(rec[:, 3:]), initial=0.0)])
        unit = np.repeat(_last_digit_unit(scale, digits), 3)[None, :]
        bad = np.abs(diff) > unit
        if not bad.any():
            track.followed += 1
            track.last_step = snap.step
            continue
        row, col = np.argwhere(bad)[0]
        track.parted = (f"at step {snap.step}, particle {int(snap.ids[mine][row])} "
                        f"{columns[col]} recorded {rec[row, col]:.10g}, rerun "
                        f"{new[row, col]:.10g} (|diff| {abs(diff[row, col]):.4g} > "
                        f"{unit[0, col]:.2g})")
    return track


def _shown(value: tuple[float, float, float] | str) -> str:
    return value if isinstance(value, str) else f"{value[0]:.6g} +- {value[1]:.2g}"


def compare_steady(recorded: Path, rerun: Path, contacts_recorded: bool, first_step: int
                   ) -> tuple[list[Comparison], str | None]:
    """A record against its rerun (whose step 0 is the record's step ``first_step``: an
    import's rerun starts at the record's first frame): the comparisons, and None, or why no
    verdict can be derived.

    Only a record the analysis finds steady is compared: the errors of one run's time
    averages cover its fluctuations about a steady state, and so the spread between two runs
    of it, but not the spread between two runs of a transient from one start (a pour, an
    accelerating flow, a pile coming to rest), which part once chaos amplifies a difference
    (a dump's rounding, a summation order) and end in states further apart than those errors.
    Then mean v_x is averaged over the record's plateau (the same steps of both), bulk phi and
    the stress ratio come from each run's analysis, each pair must be shown equivalent
    (:func:`judge_equivalence`), and an observable estimated in only one of the two differs.
    The stress ratio is compared only when the record has contact data (for an import:
    local dumps). Otherwise every observable is shown for information, not compared."""
    analysis = _analysis(recorded)
    rec = {"mean_vx": _mean_vx(recorded), **_bulk_observables(analysis)}
    regime = None if isinstance(analysis, str) else str(analysis.steady_state.regime)
    start = None if isinstance(analysis, str) else analysis.steady_state.start_step
    if regime != "steady" or start is None:
        new = observables(rerun)
        why = ("the record is not steady (" + (regime or "not analysed") + "): the errors "
               "of one run's time averages do not cover the spread between two runs of a "
               "transient from one start (they part once chaos amplifies a dump's rounding or "
               "a summation order), so no statistical verdict is derived")
        return [Comparison(name, None, None, note=f"record: {_shown(rec[name])}; rerun: "
                           f"{_shown(new[name])}; for information")
                for name in ("bulk_phi", "mean_vx", "stress_ratio")], why
    start = int(start)
    rec["mean_vx"] = _mean_vx(recorded, from_step=start)
    new = {"mean_vx": _mean_vx(rerun, from_step=start - first_step),
           **_bulk_observables(_analysis(rerun))}
    rows = []
    for name in ("bulk_phi", "mean_vx", "stress_ratio"):
        ra, rb = rec[name], new[name]
        if name == "stress_ratio" and not contacts_recorded:
            rows.append(Comparison(name, None, None, note=(
                "the record has no contact data (imported without local dumps): its stress "
                "is kinetic only, the rerun's includes the contacts")))
        elif isinstance(ra, str) and isinstance(rb, str):
            rows.append(Comparison(name, None, None, note=f"record: {ra}; rerun: {rb}"))
        elif isinstance(ra, str) or isinstance(rb, str):
            only, other, why = (("rerun", "record", ra) if isinstance(ra, str) else
                                ("record", "rerun", rb))
            estimate = rb if isinstance(ra, str) else ra
            rows.append(Comparison(
                name, None if isinstance(ra, str) else ra, None if isinstance(rb, str) else rb,
                agree=False, note=f"estimated in the {only} only ({_shown(estimate)}); the "
                                  f"{other}: {why}"))
        else:
            rows.append(judge_equivalence(name, ra, rb))
    return rows, None


def _audit_import(report: AuditReport, run_dir: Path, manifest: dict[str, Any],
                  summary: dict[str, Any], steps: int, limit: int, timeout: float | None
                  ) -> None:
    """Rerun an imported run whose source model is fully known: its scene on the engine
    that wrote the dumps, through bagnold's adapter, from the record's first frame for the
    record's steps, compared statistically (see the module docstring and docs/interop.md)."""
    from bagnold.adapters import EngineUnavailableError, get_adapter

    first, invalid = _import_start(summary)
    if invalid:
        report.invalid += invalid
        return
    problem = import_rerun_problem(summary)
    if problem is not None:
        report.problems.append(problem)
        return
    try:
        scene = _scene_for_rerun(run_dir, manifest)
    except (AuditError, ValueError) as exc:
        report.problems.append(str(exc))
        return
    report.invalid += import_model_mismatches(scene, summary)
    if report.invalid:
        return
    horizon = steps - first
    if horizon > limit:
        report.problems.append(f"not rerun: the record has {horizon} steps, beyond the audit's "
                               f"bound of {limit} steps; pass --max-steps {horizon} to rerun it")
        return
    engine = str(summary["engine"])
    try:
        adapter = get_adapter(engine)
    except (EngineUnavailableError, ValueError) as exc:
        report.problems.append(f"cannot rerun: {exc}")
        return
    report.environment_differences = _import_environment(summary, manifest, adapter.version(),
                                                         first)
    # the rerun's series and snapshots at the record's frames: steps 0, s, 2s, ... of the
    # rerun are steps first, first + s, ... of the record (s = the dumps' interval)
    run = dataclasses.replace(scene.run, steps=horizon, series_every=scene.run.sample_every,
                              threads=1)
    scene = dataclasses.replace(scene, run=run)
    particles = summary.get("particles") if _positive_int(summary.get("particles")) else 1
    with tempfile.TemporaryDirectory(prefix="bagnold-audit-") as scratch:
        out = Path(scratch) / "rerun"
        try:
            adapter.run_scene(scene, out, steps=horizon, threads=1, timeout=(
                timeout if timeout is not None else default_timeout(particles, horizon)))
        except (RuntimeError, ValueError) as exc:
            report.problems.append(f"the rerun failed: {exc}")
            return
        tracking = follow_record(run_dir, out, first)
        if tracking.whole:
            report.comparison = "trajectory"
            report.why = (f"an imported {engine} run, rerun by bagnold's {engine} adapter "
                          f"from the record's first frame (initial_state.csv, step {first}) "
                          f"for its {horizon} steps with the source model it records; the "
                          "rerun must follow the record frame by frame within the digits the "
                          "dump printed")
            report.observables = [Comparison("trajectory", None, None, agree=True,
                                             note=tracking.describe())]
            report.reproduced = True
            return
        report.observables, no_verdict = compare_steady(
            run_dir, out, bool(summary.get("contacts_recorded")), first)
        report.observables.insert(0, Comparison("trajectory", None, None,
                                                note=tracking.describe()))
    report.comparison = "statistical"
    report.why = (f"an imported {engine} run, rerun by bagnold's {engine} adapter from the "
                  f"record's first frame (initial_state.csv, step {first}) for its {horizon} "
                  "steps with the source model it records; the user's input is not bagnold's, "
                  "so the trajectories part (chaos) and no bitwise rerun is expected: the "
                  "rerun does not follow the record through every frame within the dump's "
                  "printed digits, so over the record's steady plateau bulk phi, mean v_x and "
                  "the stress ratio must be shown equivalent (bulk phi within "
                  f"+-{DEFAULTS.phi_margin:g}, the others within +-{DEFAULTS.flow_margin:.0%}), "
                  "and one estimated in only one of the two differs")
    if no_verdict is not None:
        report.problems.append(f"the rerun is inconclusive: {no_verdict}")
        return
    _judge_observables(report)


def _judge_observables(report: AuditReport) -> None:
    """Not reproduced when an observable differs (or is estimated in one run only);
    reproduced when every one tested is shown equivalent; inconclusive (a problem) when one
    is neither, or none could be tested."""
    compared = [c for c in report.observables if c.agree is not None or c.outcome is not None]
    undecided = [c.name for c in compared if c.agree is None]
    if not compared:
        report.reproduced = False
        report.problems.append("no observable could be estimated in both runs (too few "
                               "series rows or snapshots): the rerun is inconclusive")
    elif any(c.agree is False for c in compared):
        report.reproduced = False
    elif undecided:
        report.problems.append(
            f"the rerun is inconclusive: {', '.join(undecided)} neither shown equivalent nor "
            "shown to differ (the errors of the time averages are too large for the margin; "
            "a longer run narrows them)")
    else:
        report.reproduced = True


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
        _audit_import(report, run_dir, manifest, summary, steps, limit, timeout)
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
                report.observables, _ = compare_statistically(run_dir, out)
                report.why += ("; the observables are shown for information, the verdict is "
                               "bitwise")
            return report
        report.comparison = "statistical"
        report.why = (f"engine {engine!r} does not promise a bitwise rerun (another binary or "
                      f"build, MPI rank count {mpi or 1}, parallel summation); over the "
                      "record's steady plateau bulk phi, mean v_x and the stress ratio must be "
                      f"shown equivalent (bulk phi within +-{DEFAULTS.phi_margin:g}, the others "
                      f"within +-{DEFAULTS.flow_margin:.0%})")
        report.observables, no_verdict = compare_statistically(run_dir, out)
        if report.bitwise_identical:
            report.reproduced = True
            report.why += "; the rerun is in fact bitwise identical"
        elif no_verdict is not None:
            report.problems.append(f"the rerun is inconclusive: {no_verdict}")
        else:
            _judge_observables(report)
    return report


__all__ = ["AuditError", "AuditReport", "Comparison", "IMPORT_ENGINES", "MANIFEST", "Tracking",
           "audit_run", "compare_statistically", "compare_steady",
           "first_bitwise_difference", "follow_record", "import_model_mismatches",
           "import_rerun_problem", "judge_equivalence", "observables"]
