"""pytest plugin: ``pytest --bagnold-engine lammps [--bagnold-suite full]
[--bagnold-executable PATH] [--bagnold-input in.chute [--bagnold-var NAME VALUE]]`` runs
bagnold's check suite as one test per case (with ``--bagnold-input``: at the contact model and
dt of that input script, with its ``paper conformance`` group,
:mod:`bagnold.check.user_input`; a script bagnold cannot map is a usage error naming the
line, before anything runs).

Registered through the ``pytest11`` entry point, so a project that installs bagnold gets the
options; without ``--bagnold-engine`` nothing is collected. Collection only lists the cases
(their names are known before anything runs: :func:`bagnold.check.suite.planned_groups`), so
``--collect-only`` and ``-k`` selection cost nothing; a group's engine runs happen in the test
phase, once, the first time one of its cases runs, and are timed there. Items are named
``bagnold_check/ENGINE::GROUP::CASE``, so JUnit XML reports classname
``bagnold_check.ENGINE.GROUP`` and the case name. A failure message gives expected, measured
and tolerance.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import pytest

_ENGINES: dict[tuple[str, str | None], Any] = {}
_SETUPS: dict[tuple[str, str | None, tuple[tuple[str, str], ...]], Any] = {}
_GROUP_RESULTS: dict[tuple[Any, ...], dict[str, Any]] = {}


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("bagnold", "bagnold check: physics invariants of a DEM engine")
    group.addoption("--bagnold-engine", default=None,
                    help="run bagnold's check suite on this engine (reference, lammps, "
                         "liggghts, yade)")
    group.addoption("--bagnold-suite", default="fast", choices=["fast", "full"])
    group.addoption("--bagnold-executable", default=None,
                    help="the engine's executable (default: found on PATH)")
    group.addoption("--bagnold-input", default=None, metavar="IN_FILE",
                    help="your LAMMPS / LIGGGHTS input script: the suite at its contact "
                         "model and dt, plus its conformance with the paper's Table I")
    group.addoption("--bagnold-var", nargs=2, action="append", default=None,
                    metavar=("NAME", "VALUE"),
                    help="a variable lmp runs the --bagnold-input script with")


def _engine(config: pytest.Config) -> Any:
    from bagnold.adapters import EngineUnavailableError, UnknownEngineError
    from bagnold.check.engines import engine_under_test

    key = (config.getoption("--bagnold-engine"), config.getoption("--bagnold-executable"))
    if key not in _ENGINES:
        try:
            _ENGINES[key] = engine_under_test(key[0], key[1])
        except (UnknownEngineError, EngineUnavailableError, ValueError) as exc:
            raise pytest.UsageError(f"--bagnold-engine {key[0]}: {exc}") from None
    return _ENGINES[key]


def _setup(config: pytest.Config) -> Any:
    """The user's input script read (``--bagnold-input``), or None; read once, at collection:
    reading is cheap (no engine runs) and a refusal is a usage error."""
    from bagnold.check.user_input import CheckInputError, read_check_input

    path = config.getoption("--bagnold-input")
    variables = tuple(tuple(v) for v in config.getoption("--bagnold-var") or [])
    if path is None:
        if variables:
            raise pytest.UsageError("--bagnold-var gives a variable of --bagnold-input's "
                                    "script; no --bagnold-input given")
        return None
    key = (config.getoption("--bagnold-engine"), path, variables)
    if key not in _SETUPS:
        try:
            _SETUPS[key] = read_check_input(path, _engine(config).name, dict(variables))
        except CheckInputError as exc:
            raise pytest.UsageError(f"--bagnold-input {path}: cannot check it: {exc}"
                                    ) from None
    return _SETUPS[key]


def _group_results(config: pytest.Config, group: Any) -> dict[str, Any]:
    """The results of one group of cases, run once (in the test phase) and kept by name."""
    from bagnold.check.suite import run_group

    key = (config.getoption("--bagnold-engine"), config.getoption("--bagnold-executable"),
           config.getoption("--bagnold-input"),
           tuple(tuple(v) for v in config.getoption("--bagnold-var") or []), group.label)
    if key not in _GROUP_RESULTS:
        with tempfile.TemporaryDirectory(prefix="bagnold-check-") as scratch:
            results = run_group(_engine(config), group, Path(scratch))
        _GROUP_RESULTS[key] = {r.name: r for r in results}
    return _GROUP_RESULTS[key]


class BagnoldCheckItem(pytest.Item):
    def __init__(self, *, group: Any, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.group = group

    def runtest(self) -> None:
        results = _group_results(self.config, self.group)
        result = results.get(self.name)
        if result is None:
            raise BagnoldCheckFailure(f"the group {self.group.label!r} reported no case "
                                      f"{self.name!r} (it reported {sorted(results)})")
        self.user_properties.append(("measured", result.measured))
        self.user_properties.append(("tolerance", result.tolerance))
        if not result.passed:
            raise BagnoldCheckFailure(result.message())

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None
                     ) -> str:
        if isinstance(excinfo.value, BagnoldCheckFailure):
            return str(excinfo.value)
        return str(super().repr_failure(excinfo))

    def reportinfo(self) -> tuple[Path, int, str]:
        return self.path, 0, f"bagnold check: {self.group.label}: {self.name}"


class BagnoldCheckFailure(AssertionError):
    pass


class BagnoldGroupCollector(pytest.Collector):
    def __init__(self, *, group: Any, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.group = group

    def collect(self) -> list[pytest.Item]:
        return [BagnoldCheckItem.from_parent(self, name=name, group=self.group)
                for name in self.group.case_names]


class BagnoldSuiteCollector(pytest.Collector):
    def collect(self) -> list[pytest.Collector]:
        from bagnold.check.suite import planned_groups

        suite = self.config.getoption("--bagnold-suite")
        engine = _engine(self.config).name
        return [BagnoldGroupCollector.from_parent(self, name=g.label, group=g)
                for g in planned_groups(suite, engine, _setup(self.config))]


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config,
                                  items: list[pytest.Item]) -> None:
    engine = config.getoption("--bagnold-engine", default=None)
    if not engine:
        return
    _engine(config)  # an unknown or missing engine is a usage error, before anything runs
    _setup(config)  # so is an input script bagnold cannot map
    name = f"bagnold_check/{engine}"  # no "[": JUnit would read the rest as parameters
    suite = BagnoldSuiteCollector.from_parent(session, name=name, nodeid=name)
    # through the session's own item generator: each collector's report is fired as for a
    # test file, so the terminal summary and --collect-only count these items too
    items.extend(session.genitems(suite))
