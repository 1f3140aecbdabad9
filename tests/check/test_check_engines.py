"""bagnold check on the reference engine and on each installed engine with its deviations
switched on in the oracle; a deliberately broken engine must fail."""

from __future__ import annotations

import json
import shutil
import stat
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import pytest

from bagnold.check import cases, engine_under_test, run_suite
from bagnold.check.report import table, write_json, write_junit
from bagnold.cli import main
from bagnold.scene import laws

EXECUTABLES = {"lammps": "lmp", "liggghts": "liggghts", "yade": "yade"}


def require(engine: str) -> None:
    if engine != "reference" and shutil.which(EXECUTABLES[engine]) is None:
        pytest.skip(f"{engine} is not installed ({EXECUTABLES[engine]!r} not on PATH)")


@pytest.fixture(scope="module")
def reference_fast(tmp_path_factory):
    return run_suite(engine_under_test("reference"), "fast",
                     workdir=tmp_path_factory.mktemp("ref-fast"))


def test_reference_passes_the_fast_suite(reference_fast):
    failed = [r.message() for r in reference_fast.results if not r.passed]
    assert reference_fast.passed, failed
    names = {r.name for r in reference_fast.results}
    assert "hertz head-on v_n=0.1" in names and "determinism of a rerun (free cloud)" in names
    # the reference engine is the paper's law: its deviation from it is its time-step error
    for r in reference_fast.results:
        if r.deviation_from_paper is not None:
            assert r.deviation_from_paper <= r.tolerance


class MisconfiguredReference:
    """The reference engine run with a wrong normal damping (tau_n x 1.3) while the check
    believes it runs Table I: a build that departs from its documented law."""

    def __init__(self) -> None:
        self.inner = engine_under_test("reference")
        self.name = "reference"

    def version(self) -> str:
        return "misconfigured"

    def deviations(self, scene):
        return []

    def run_scene(self, scene, out_dir, **kwargs):
        contact = replace(scene.contact, tau_n=scene.contact.tau_n * 1.3)
        return self.inner.run_scene(replace(scene, contact=contact), out_dir, **kwargs)


def test_wrong_damping_fails_with_expected_measured_tolerance(tmp_path):
    results = cases.impact_cases(MisconfiguredReference(), tmp_path, laws.LINEAR.name,
                                 cases.IMPACTS[:2])
    assert results and not any(r.passed for r in results)
    message = results[0].message()
    assert "expected 0.92" in message and "tolerance" in message


def test_reports_table_junit_json(reference_fast, tmp_path):
    text = table(reference_fast)
    # 8 impacts for each of linear, Hertz and YADE's own law (hertz-mindlin-yade), 4 clouds
    assert "hertz head-on v_n=2" in text and "of 28 cases passed" in text
    assert "hertz-mindlin-yade oblique sticking, spin" in text
    write_junit(reference_fast, tmp_path / "j.xml")
    root = ET.parse(tmp_path / "j.xml").getroot()
    assert root.tag == "testsuite" and len(root.findall("testcase")) == 28
    assert root.get("failures") == "0"
    write_json(reference_fast, tmp_path / "r.json")
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["passed"] and len(data["cases"]) == 28


def test_junit_failure_carries_expected_measured_tolerance(tmp_path):
    from bagnold.check.suite import SuiteResult

    result = SuiteResult("reference", "x", None, "fast",
                         cases.impact_cases(MisconfiguredReference(), tmp_path, laws.LINEAR.name,
                                            cases.IMPACTS[:1]))
    write_junit(result, tmp_path / "j.xml")
    failure = ET.parse(tmp_path / "j.xml").getroot().find("testcase/failure")
    assert failure is not None and "expected" in failure.text and "tolerance" in failure.text


def test_cli_bad_engine_and_executable_are_clear(capsys, tmp_path):
    assert main(["check", "--engine", "nope"]) == 2
    assert "unknown" in capsys.readouterr().err
    assert main(["check", "--engine", "lammps", "--executable", str(tmp_path / "none")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.engines
@pytest.mark.parametrize("engine", list(EXECUTABLES))
def test_installed_engine_passes_its_documented_law(engine, tmp_path):
    require(engine)
    result = run_suite(engine_under_test(engine), "fast", workdir=tmp_path)
    assert result.passed, [r.message() for r in result.results if not r.passed]


@pytest.mark.engines
def test_yade_hertz_deviation_is_shown_not_failed(tmp_path):
    """YADE's Hertz e is 0.97843 at every speed: 6e-3 from the paper's 0.98431 at v_n = 0.1
    (shown), and within its tolerance of its own law."""
    require("yade")
    results = cases.impact_cases(engine_under_test("yade"), tmp_path, laws.HERTZ.name,
                                 cases.IMPACTS[:1])
    r = results[0]
    assert r.passed, r.message()
    assert abs(r.expected - 0.97843) < 1e-5 and r.deviation_from_paper > 5e-3


def test_own_law_group_is_planned_for_the_engines_that_run_it():
    """YADE's own law is checked on the reference engine and on YADE (the only engine with a
    mapping table for it), not on LAMMPS or LIGGGHTS, which would refuse it."""
    from bagnold.check.suite import planned_groups, runs_law

    own = laws.HERTZ_MINDLIN_YADE.name
    label = f"{own} impacts"
    for engine, expected in (("reference", True), ("yade", True), ("lammps", False),
                             ("liggghts", False), (None, False)):
        assert runs_law(engine, own) is expected
        assert (label in [g.label for g in planned_groups("fast", engine)]) is expected
    assert all(runs_law(e, law) for e in ("reference", "yade", "lammps", "liggghts")
               for law in (laws.LINEAR.name, laws.HERTZ.name))


@pytest.mark.engines
def test_yade_is_judged_against_the_law_it_really_runs(tmp_path):
    """With its own law (hertz-mindlin-yade) YADE passes every impact case with no damping or
    shear switch: the oracle integrates the law as registered, clamped as YADE always is; the
    restitution it expects is the law's 0.97843 at every speed, the one YADE's Hertz mapping
    matches at v_n = 0.5 only."""
    require("yade")
    engine = engine_under_test("yade")
    law = laws.HERTZ_MINDLIN_YADE.name
    results = cases.impact_cases(engine, tmp_path, law)
    assert all(r.passed for r in results), [r.message() for r in results]
    for r in results:
        assert set(r.details["switches"]) <= {"clamp_normal", "history_projection",
                                              "history_twist"}, r.details["switches"]
    head_on = [r for r in results if "head-on" in r.name]
    assert len(head_on) == 4 and all(abs(r.expected - 0.97843) < 1e-5 for r in head_on)


def broken_lammps_wrapper(tmp_path: Path) -> Path:
    """A wrapper executable that doubles gamma_n in LAMMPS's input, then runs lmp."""
    lmp = shutil.which("lmp")
    script = tmp_path / "lmp-broken"
    script.write_text(f"""#!/usr/bin/env python3
import os, re, sys
args = sys.argv[1:]
if "-in" in args:
    path = args[args.index("-in") + 1]
    text = open(path).read()
    def double(m):
        words = m.group(0).split()
        words[4] = repr(2 * float(words[4]))
        return " ".join(words)
    text = re.sub(r"^pair_style gran/\\S+ .*$", double, text, flags=re.M)
    open(path, "w").write(text)
os.execv({lmp!r}, [{lmp!r}] + args)
""")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


@pytest.mark.engines
def test_broken_lammps_build_fails_through_executable(tmp_path):
    require("lammps")
    wrapper = broken_lammps_wrapper(tmp_path)
    engine = engine_under_test("lammps", str(wrapper))
    assert engine.executable_path() == str(wrapper.resolve())
    results = cases.impact_cases(engine, tmp_path, laws.LINEAR.name, cases.IMPACTS[:2])
    assert not any(r.passed for r in results), [r.message() for r in results]
    # the unbroken executable passes the same cases
    good = cases.impact_cases(engine_under_test("lammps"), tmp_path / "good", laws.LINEAR.name,
                              cases.IMPACTS[:2])
    assert all(r.passed for r in good)


@pytest.mark.engines
def test_cli_check_exit_status_and_files(tmp_path, capsys):
    require("lammps")
    wrapper = broken_lammps_wrapper(tmp_path)
    code = main(["check", "--engine", "lammps", "--executable", str(wrapper), "--quiet",
                 "--junit", str(tmp_path / "j.xml"), "--json", str(tmp_path / "r.json")])
    assert code == 1
    out = capsys.readouterr().out
    assert "FAIL" in out
    assert json.loads((tmp_path / "r.json").read_text())["passed"] is False


@pytest.mark.slow
def test_reference_full_suite_dense_pile(tmp_path):
    results = cases.pile_cases(engine_under_test("reference"), tmp_path, laws.HERTZ.name)
    assert all(r.passed for r in results), [r.message() for r in results]
    coulomb = results[0]
    assert coulomb.details["contacts"] > 1000 and coulomb.details["sliding_contacts"] > 0


def run_pytest(args: list[str], cwd: Path) -> tuple[int, str]:
    import subprocess
    import sys

    (cwd / "test_own.py").write_text("def test_own_suite():\n    pass\n")
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    return proc.returncode, proc.stdout + proc.stderr


@pytest.mark.slow
def test_pytest_plugin_runs_the_suite_in_a_project(tmp_path):
    code, out = run_pytest(["--bagnold-engine", "reference"], tmp_path)
    assert code == 0 and "29 passed" in out, out
    code, out = run_pytest([], tmp_path)
    assert code == 0 and "1 passed" in out, out  # without the option nothing is added


@pytest.mark.engines
def test_pytest_plugin_reports_a_broken_build(tmp_path):
    require("lammps")
    wrapper = broken_lammps_wrapper(tmp_path)
    code, out = run_pytest(["--bagnold-engine", "lammps", "--bagnold-executable",
                            str(wrapper)], tmp_path)
    assert code == 1 and "failed" in out and "tolerance" in out, out


def test_pytest_plugin_collects_without_running(tmp_path):
    import time

    t0 = time.perf_counter()
    code, out = run_pytest(["--bagnold-engine", "reference", "--bagnold-suite", "full",
                            "--collect-only"], tmp_path)
    elapsed = time.perf_counter() - t0
    listed = [line for line in out.splitlines()
              if line.startswith("bagnold_check/reference::")]
    from bagnold.check.suite import planned_groups

    planned = sum(len(g.case_names) for g in planned_groups("full", "reference"))
    assert code == 0 and len(listed) == planned == 32, out
    assert f"{planned + 1} tests collected" in out, out  # and the project's own test
    # nothing ran: a run of one impact group alone takes longer than the whole collection
    assert elapsed < 30, elapsed


@pytest.mark.slow
def test_pytest_plugin_junit_names_times_and_classnames(tmp_path):
    import xml.etree.ElementTree as ET

    code, out = run_pytest(["--bagnold-engine", "reference", "-k", "linear and impacts",
                            "--junit-xml", str(tmp_path / "j.xml")], tmp_path)
    assert code == 0, out
    cases = ET.parse(tmp_path / "j.xml").getroot().iter("testcase")
    mine = [c for c in cases if c.get("classname", "").startswith("bagnold_check")]
    assert len(mine) == 8
    assert {c.get("classname") for c in mine} == {"bagnold_check.reference.linear impacts"}
    assert all(not c.get("name").endswith("]") for c in mine)
    assert "linear head-on v_n=0.5" in {c.get("name") for c in mine}
    assert sum(float(c.get("time")) for c in mine) > 0.05  # the engine ran in the test phase


@pytest.mark.slow
def test_planned_case_names_are_the_names_the_cases_report(tmp_path):
    from bagnold.check.suite import planned_groups, run_group

    engine = engine_under_test("reference")
    for group in planned_groups("fast", engine.name):
        results = run_group(engine, group, tmp_path / group.label.replace(" ", "-"))
        assert [r.name for r in results] == list(group.case_names)
        assert all(r.error is None for r in results), [r.error for r in results]
