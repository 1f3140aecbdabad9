"""pytest plugin: ``pytest --bagnold-engine lammps [--bagnold-suite full]
[--bagnold-executable PATH]`` runs bagnold's check suite as one test per case.

Registered through the ``pytest11`` entry point, so a project that installs bagnold gets the
options; without ``--bagnold-engine`` nothing is collected. Each case is a test item whose
failure message gives expected, measured and tolerance.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

_CACHE: dict[tuple[str, str, str | None], Any] = {}


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("bagnold", "bagnold check: physics invariants of a DEM engine")
    group.addoption("--bagnold-engine", default=None,
                    help="run bagnold's check suite on this engine (reference, lammps, "
                         "liggghts, yade)")
    group.addoption("--bagnold-suite", default="fast", choices=["fast", "full"])
    group.addoption("--bagnold-executable", default=None,
                    help="the engine's executable (default: found on PATH)")


def _suite_result(config: pytest.Config) -> Any:
    from bagnold.check.engines import engine_under_test
    from bagnold.check.suite import run_suite

    key = (config.getoption("--bagnold-engine"), config.getoption("--bagnold-suite"),
           config.getoption("--bagnold-executable"))
    if key not in _CACHE:
        from bagnold.adapters import EngineUnavailableError, UnknownEngineError

        try:
            engine = engine_under_test(key[0], key[2])
        except (UnknownEngineError, EngineUnavailableError, ValueError) as exc:
            raise pytest.UsageError(f"--bagnold-engine {key[0]}: {exc}") from None
        _CACHE[key] = run_suite(engine, key[1])
    return _CACHE[key]


class BagnoldCheckItem(pytest.Item):
    def __init__(self, *, index: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.index = index

    def runtest(self) -> None:
        result = _suite_result(self.config).results[self.index]
        if not result.passed:
            raise BagnoldCheckFailure(result.message())

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None
                     ) -> str:
        if isinstance(excinfo.value, BagnoldCheckFailure):
            return str(excinfo.value)
        return str(super().repr_failure(excinfo))

    def reportinfo(self) -> tuple[Path, int, str]:
        return self.path, 0, f"bagnold check: {self.name}"


class BagnoldCheckFailure(AssertionError):
    pass


class BagnoldCheckCollector(pytest.Collector):
    def collect(self) -> list[pytest.Item]:
        result = _suite_result(self.config)
        return [BagnoldCheckItem.from_parent(self, name=case.name, index=k)
                for k, case in enumerate(result.results)]


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config,
                                  items: list[pytest.Item]) -> None:
    if not config.getoption("--bagnold-engine", default=None):
        return
    engine = config.getoption("--bagnold-engine")
    collector = BagnoldCheckCollector.from_parent(session, name=f"bagnold-check[{engine}]")
    items.extend(collector.collect())
