"""Suites of check cases and their results: ``fast`` (impacts, clouds; under 2 minutes per
engine here) and ``full`` (adds the dense-pile cases: Coulomb bound on every contact of a
flowing pile, missed contacts in it, Eqs 10-11 in a static pile).

Impacts run with the paper's two laws on every engine, and with each engine's own law
(:data:`ENGINE_OWN_LAWS`: ``hertz-mindlin-yade``, YADE's Hertz-Mindlin) on every engine that
runs it: the reference engine and YADE, which is then judged against the law it really runs.

With a user's input script (``setup``, :func:`bagnold.check.user_input.read_check_input`)
the groups are those of :func:`bagnold.check.user_input.input_groups`: the impacts of the
script's law, the clouds and (full) the piles at its constants and dt, and a ``paper
conformance`` group comparing those constants with Table I.

Contract: :func:`run_suite` runs every case of a suite on one engine in a scratch directory
and returns a :class:`SuiteResult` (``passed`` only when every case passed); a case that
cannot run (engine failure) is a failed case with the reason, never an exception.
"""

from __future__ import annotations

import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bagnold.check import cases
from bagnold.check.cases import CaseResult
from bagnold.scene import laws

SUITES = ("fast", "full")

Group = tuple[str, Callable[[Any, Path], list[CaseResult]]]


@dataclass(frozen=True)
class PlannedGroup:
    """A group of cases that run together (one scene or a few), and the names of the cases it
    reports, known before anything runs (so a test runner can list them)."""

    label: str
    run: Callable[[Any, Path], list[CaseResult]]
    case_names: tuple[str, ...]


# Laws that are an engine's own rather than the paper's, checked on each engine that runs
# them (:func:`runs_law`) with no deviation switched on for what the law itself says.
ENGINE_OWN_LAWS = (laws.HERTZ_MINDLIN_YADE.name,)


def runs_law(engine: str | None, law: str) -> bool:
    """Whether engine ``engine`` runs ``law`` as registered: the reference engine every law
    with a C++ policy, another engine a law it has a mapping table for."""
    from bagnold.adapters import mapping

    if engine == "reference":
        return bool(laws.get(law).cpp_policy)
    table = mapping.ENGINE_MAPPINGS.get(engine or "")
    return table is not None and law in table.laws


def _impact_group(label: str, law: str) -> PlannedGroup:
    return PlannedGroup(label, lambda e, w: cases.impact_cases(e, w, law),
                        tuple(cases.impact_case_names(law)))


def planned_groups(suite: str, engine: str | None = None, setup: Any = None
                   ) -> list[PlannedGroup]:
    """The groups of ``suite`` for engine ``engine`` (its own laws' impacts included where
    it runs them; None: the paper's laws only); with ``setup`` (an ``InputSetup``), the
    groups at a user's input script's constants and dt."""
    if suite not in SUITES:
        raise ValueError(f"--suite {suite!r}: allowed {list(SUITES)}")
    if setup is not None:
        from bagnold.check.user_input import input_groups

        return input_groups(suite, setup)
    linear, hertz = laws.LINEAR.name, laws.HERTZ.name
    fast = [
        _impact_group("linear impacts", linear),
        _impact_group("Hertz impacts", hertz),
        *(_impact_group(f"{law} impacts", law) for law in ENGINE_OWN_LAWS
          if runs_law(engine, law)),
        PlannedGroup("free clouds", lambda e, w: cases.cloud_cases(e, w),
                     cases.CLOUD_CASE_NAMES),
    ]
    if suite == "fast":
        return fast
    return fast + [PlannedGroup("dense piles", lambda e, w: cases.pile_cases(e, w, hertz),
                                cases.PILE_CASE_NAMES)]


def groups(suite: str, engine: str | None = None) -> list[Group]:
    return [(g.label, g.run) for g in planned_groups(suite, engine)]


def run_group(engine: Any, group: PlannedGroup, folder: Path) -> list[CaseResult]:
    """The group's cases; an engine failure fails each of its cases, with the reason (never
    an exception)."""
    folder.mkdir(parents=True, exist_ok=True)
    try:
        return group.run(engine, folder)
    except Exception as exc:
        reason = f"{type(exc).__name__}: {exc}"
        if not isinstance(exc, (RuntimeError, ValueError, OSError)):
            reason += " | " + traceback.format_exc(limit=3).replace("\n", " ")
        return [CaseResult(name, "-", 0.0, float("nan"), 0.0, "-", error=reason)
                for name in group.case_names]


@dataclass
class SuiteResult:
    engine: str
    engine_version: str | None
    executable: str | None
    suite: str
    results: list[CaseResult] = field(default_factory=list)
    seconds: float = 0.0
    source: dict[str, Any] | None = None  # the user's input (InputSetup.to_dict), if any

    @property
    def passed(self) -> bool:
        return bool(self.results) and all(r.passed for r in self.results)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"engine": self.engine, "engine_version": self.engine_version,
                               "executable": self.executable, "suite": self.suite,
                               "passed": self.passed, "seconds": self.seconds,
                               "cases": [r.to_dict() for r in self.results]}
        if self.source is not None:
            out["input"] = self.source
        return out


def run_suite(engine: Any, suite: str = "fast", workdir: str | Path | None = None,
              progress: Callable[[str], None] | None = None, setup: Any = None
              ) -> SuiteResult:
    """Run ``suite`` on ``engine`` (:func:`bagnold.check.engines.engine_under_test`), at a
    user's input script's constants and dt when ``setup`` is given
    (:func:`bagnold.check.user_input.read_check_input`)."""
    chosen = planned_groups(suite, engine.name, setup)
    executable = getattr(engine, "executable_path", lambda: None)()
    result = SuiteResult(engine.name, engine.version(), executable, suite,
                         source=setup.to_dict() if setup is not None else None)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bagnold-check-") as scratch:
        root = Path(workdir) if workdir is not None else Path(scratch)
        for group in chosen:
            if progress:
                progress(f"[{engine.name}] {group.label} ...")
            result.results.extend(run_group(engine, group, root / group.label.replace(" ", "-")))
    result.seconds = time.perf_counter() - t0
    return result
