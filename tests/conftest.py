"""Shared fixtures and test tiers (markers are declared in pyproject.toml)."""

from __future__ import annotations

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--validate", action="store_true", default=False,
                     help="run the long opt-in validation tests")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--validate"):
        return
    skip = pytest.mark.skip(reason="long validation run: enable with --validate")
    for item in items:
        if "validate" in item.keywords:
            item.add_marker(skip)
