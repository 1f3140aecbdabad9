"""Shared fixtures and test tiers (markers are declared in pyproject.toml).

Tiers: fast unit tests (default), ``slow`` integration runs, ``engines`` cross-engine tests
(skipped when an engine is absent, failed instead with ``BAGNOLD_REQUIRE_ENGINES=1``, see
tests/engines.py) and ``validate``: the paper's numbers at reduced size (tests/validation/),
run only with ``--validate``.
"""

from __future__ import annotations

import pytest

from tests.engines import REQUIRE_ENGINES_VARIABLE, engines_required


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--validate", action="store_true", default=False,
                     help="run the long opt-in validation tests (tests/validation/)")


def pytest_report_header(config: pytest.Config) -> str:
    mode = "fail" if engines_required() else "skip"
    return f"bagnold: missing engines {mode} their tests ({REQUIRE_ENGINES_VARIABLE})"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--validate"):
        return
    skip = pytest.mark.skip(reason="long validation run: enable with --validate")
    for item in items:
        if "validate" in item.keywords:
            item.add_marker(skip)
