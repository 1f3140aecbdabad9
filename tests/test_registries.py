"""Every registered name resolves everywhere: integrators, engines with their capabilities,
studies with their renderers and records."""

from __future__ import annotations

import argparse

import pytest

from bagnold import cli, records
from bagnold.adapters import _ADAPTERS, ENGINE_NAMES, capabilities
from bagnold.report import RENDERERS
from bagnold.scene import Scene, integrators
from bagnold.scene import stability as dt_guard
from bagnold.scene.model import INTEGRATORS
from bagnold.studies import STUDIES
from bagnold.studies.stability.presets import ENGINE_INTEGRATORS


def test_integrators_resolve_in_the_scene_the_dt_guard_and_the_engines() -> None:
    assert INTEGRATORS == integrators.NAMES
    assert set(dt_guard.STABILITY_LIMITS) == set(integrators.NAMES)
    for name in integrators.NAMES:
        scheme = integrators.get(name)
        assert scheme.order >= 2 and scheme.omega_dt_limit > 0 and scheme.damping_dt_limit > 0
        scene = Scene.from_dict({"name": "x", "dimension": 2, "box": {"lx": 10.0},
                                 "fill": {"count": 5}, "run": {"integrator": name}})
        assert scene.run.integrator == name
    with pytest.raises(ValueError, match="allowed values"):
        integrators.get("leapfrog")
    # the reference engine runs every registered scheme; others a subset of them
    assert capabilities()["reference"]["integrators"] == integrators.NAMES
    for name, caps in capabilities().items():
        assert set(caps["integrators"]) <= set(integrators.NAMES), name
    assert ENGINE_INTEGRATORS == {n: c["integrators"] for n, c in capabilities().items()}


def _subcommand_choices(parser: argparse.ArgumentParser, command: str, option: str
                        ) -> list[str]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    action = next(a for a in sub.choices[command]._actions if option in a.option_strings
                  or a.dest == option)
    return list(action.choices or [])


def test_engines_resolve_in_the_registry_and_the_command_line() -> None:
    assert tuple(_ADAPTERS) == ENGINE_NAMES
    for name, cls in _ADAPTERS.items():
        assert cls.name == name
    parser = cli.build_parser()
    assert sorted(_subcommand_choices(parser, "run", "--engine")) == sorted(ENGINE_NAMES)


def test_every_study_has_a_renderer_and_a_record_name() -> None:
    assert set(STUDIES) == set(RENDERERS) == set(records.STUDIES)
