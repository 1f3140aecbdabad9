"""tests/engines.py: a missing engine skips its tests, or fails them with
BAGNOLD_REQUIRE_ENGINES=1 (as CI runs)."""

from __future__ import annotations

import pytest

from tests import engines


def test_missing_engine_skips_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(engines.REQUIRE_ENGINES_VARIABLE, raising=False)
    monkeypatch.setattr(engines.shutil, "which", lambda name: None)
    with pytest.raises(pytest.skip.Exception, match="lammps is not installed"):
        engines.require_executable("lammps")


def test_missing_engine_fails_when_required(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(engines.REQUIRE_ENGINES_VARIABLE, "1")
    monkeypatch.setattr(engines.shutil, "which", lambda name: None)
    with pytest.raises(pytest.fail.Exception, match="BAGNOLD_REQUIRE_ENGINES=1 requires it"):
        engines.require_executable("yade")


def test_present_engine_and_reference_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(engines.REQUIRE_ENGINES_VARIABLE, "1")
    monkeypatch.setattr(engines.shutil, "which", lambda name: f"/usr/bin/{name}")
    engines.require_executable("liggghts")
    monkeypatch.setattr(engines.shutil, "which", lambda name: None)
    engines.require_executable("reference")  # built in: never looked up


def test_bad_values_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(engines.REQUIRE_ENGINES_VARIABLE, "yes")
    with pytest.raises(ValueError, match=r"BAGNOLD_REQUIRE_ENGINES = 'yes': must be 0 or 1"):
        engines.engines_required()
    with pytest.raises(ValueError, match="engine 'gromacs' is not one of"):
        engines.require_executable("gromacs")
