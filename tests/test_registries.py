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


def test_engine_laws_own_laws_and_paper_systems_resolve() -> None:
    """Every law an engine claims is registered and mapped; an own law is one it can
    express, standing in for one of the paper's laws; each paper system names the law the
    engine runs there, with deviation ids its adapter really lists for that scene, or an
    engine's reason for refusing it."""
    from bagnold.adapters import get_adapter, mapping, own_law
    from bagnold.scene import laws, paper

    caps = capabilities(deviations=True)
    assert set(caps) == set(ENGINE_NAMES)
    for name, engine in caps.items():
        for law in engine["laws"]:
            assert laws.get(law).cpp_policy, (name, law)  # the reference engine can run it
            if name != "reference":
                assert law in mapping.ENGINE_MAPPINGS[name].laws, (name, law)
        for stands_for, runs in engine["own_laws"].items():
            assert stands_for in paper.PAPER_LAWS and runs in engine["laws"], (name, runs)
            assert own_law(name, stands_for) == runs
        for key, support in engine["systems"].items():
            system = paper.system(int(key[0]))
            assert support["law"] == own_law(name, system.law)
            assert ("deviations" in support) != ("unsupported" in support), (name, key)
    # the reference engine runs every law with a C++ policy, exactly
    assert set(caps["reference"]["laws"]) == {n for n in laws.names() if laws.get(n).cpp_policy}
    assert all(s["deviations"] == [] for s in caps["reference"]["systems"].values())
    # measured facts of the adapters, read back through the registry
    assert caps["yade"]["systems"]["3d"]["law"] == laws.HERTZ_MINDLIN_YADE.name
    assert "unsupported" in caps["liggghts"]["systems"]["2d"]  # disks: spheres only
    assert "half-step-velocities" in caps["lammps"]["systems"]["3d"]["deviations"]
    with pytest.raises(Exception, match="unknown"):
        get_adapter("no-such-engine")
    assert own_law("no-such-engine", laws.HERTZ.name) == laws.HERTZ.name


def test_engines_command_prints_each_engines_laws_and_paper_systems(
        capsys: pytest.CaptureFixture[str]) -> None:
    """``bagnold engines`` says, per engine, what the registry says: its laws and what it
    runs in each of the paper's systems (YADE its own law in 3D, LIGGGHTS no 2D disks)."""
    assert cli.main(["engines"]) == 0
    listing = capsys.readouterr().out
    caps = capabilities(deviations=True)
    lines = {line.split()[0]: line for line in listing.splitlines()
             if line and not line.startswith(" ")}
    assert set(lines) == set(caps)
    summary = {name: next(line for line in listing.splitlines()[
        listing.splitlines().index(lines[name]) + 1:] if line.strip().startswith("laws:"))
        for name in caps}
    for name, engine in caps.items():
        assert ", ".join(engine["laws"]) in summary[name]
        for key, support in engine["systems"].items():
            said = (f"{key.upper()} unsupported" if "unsupported" in support
                    else f"{key.upper()} runs {support['law']}")
            assert said in summary[name], (name, said)
    assert "3D runs hertz-mindlin-yade" in summary["yade"]
    assert "2D unsupported" in summary["liggghts"]
