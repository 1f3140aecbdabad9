"""``bagnold check --input``: a user's own LAMMPS / LIGGGHTS input script, read with the
reader of ``bagnold import``, checked at its constants and dt; what bagnold cannot map is
refused naming the line; a script with the paper's law passes, the same script with its
damping changed fails (in its paper-conformance group: the engine still obeys the script)."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from bagnold.check import engine_under_test
from bagnold.check.report import table
from bagnold.check.suite import SuiteResult, planned_groups, run_group
from bagnold.check.user_input import (
    AS_RUN_CASE,
    CONFORMANCE,
    CONFORMANCE_CASE_NAMES,
    CheckInputError,
    conformance_cases,
    read_check_input,
    wall_coefficients,
)
from bagnold.cli import main

ROOT = Path(__file__).resolve().parents[2]
HANDWRITTEN = ROOT / "examples" / "lammps" / "in.chute-handwritten"
PAIR_LINE = "pair_style      gran/hooke/history 200000.0 57142.857142857145 33.5 0.0 0.5 0"
RUN_LINE = "run             ${steps}"
EXECUTABLES = {"lammps": "lmp", "liggghts": "liggghts"}

LIGGGHTS_INPUT = """\
# a 3D chute for LIGGGHTS, written by hand: Table I linear law, absolute damping
units           lj
atom_style      granular
boundary        p p m
newton          off
communicate     single vel yes
read_data       ${datafile}
group           flowing type 1
fix m1 all property/global kn peratomtypepair 2 200000 200000 200000 200000
fix m2 all property/global kt peratomtypepair 2 57142.857142857145 57142.857142857145 &
    57142.857142857145 57142.857142857145
fix m3 all property/global gamman_abs peratomtypepair 2 16.75 16.75 16.75 16.75
fix m4 all property/global gammat_abs peratomtypepair 2 0 0 0 0
fix m5 all property/global coefficientFriction peratomtypepair 2 0.5 0.5 0.5 0.5
pair_style gran model hooke/stiffness tangential history absolute_damping on &
    tangential_damping off limitForce off
pair_coeff      * *
timestep        0.0001
fix integrate flowing nve/sphere
fix pull flowing gravity 1.0 vector 0.374606593415912 0.0 -0.9271838545667874
run             1000
"""


def require(engine: str) -> None:
    if shutil.which(EXECUTABLES[engine]) is None:
        pytest.skip(f"{engine} is not installed ({EXECUTABLES[engine]!r} not on PATH)")


def variant(tmp_path: Path, old: str, new: str, name: str = "in.chute") -> Path:
    """The hand-written chute input with one line changed (``old`` must be in it)."""
    text = HANDWRITTEN.read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def line_of(path: Path, text: str) -> int:
    return next(n for n, line in enumerate(path.read_text().splitlines(), 1) if text in line)


# ---- reading: no engine runs --------------------------------------------------------------
def test_handwritten_input_is_read_with_each_value_s_line():
    setup = read_check_input(HANDWRITTEN, "lammps")
    c = setup.contact
    assert (c.law, c.kn, c.mu, c.tau_t_over_tau_n, c.clamp_attractive) == (
        "linear", 2e5, 0.5, 0.0, False)
    assert abs(c.kt_over_kn - 2 / 7) < 1e-12 and abs(c.tau_n - 8.375e-5) < 1e-15
    assert setup.dt == 1e-4 and setup.dimension == 2 and setup.gravity == {
        "g": 1.0, "tilt_deg": pytest.approx(22.0)}
    pair = line_of(HANDWRITTEN, "pair_style")
    step = line_of(HANDWRITTEN, "timestep")
    by_key = {o.key: o for o in setup.origins}
    assert by_key["tau_n"].source == f"{HANDWRITTEN}:{pair}"
    assert by_key["tau_n"].engine_value == "gamma_n = 33.5"
    assert "gran/hooke/history" in by_key["kn"].line
    assert by_key["dt"].source == f"{HANDWRITTEN}:{step}" and by_key["dt"].line == (
        "timestep        0.0001")
    # the paper's law at the paper's dt: every conformance case passes
    results = conformance_cases(setup)
    assert [r.name for r in results] == list(CONFORMANCE_CASE_NAMES)
    assert all(r.passed for r in results), [r.message() for r in results if not r.passed]


def test_changed_damping_fails_the_paper_conformance_only(tmp_path):
    path = variant(tmp_path, PAIR_LINE, PAIR_LINE.replace(" 33.5 ", " 60.0 "))
    setup = read_check_input(path, "lammps")
    assert abs(setup.contact.tau_n - 60.0 * 0.5 / 2e5) < 1e-15
    failed = {r.name: r for r in conformance_cases(setup) if not r.passed}
    assert list(failed) == [CONFORMANCE["restitution"]]
    message = failed[CONFORMANCE["restitution"]].message()
    assert "your damping gives restitution e = 0.8614" in message
    assert "the paper's law gives 0.92014" in message and f"{path}:" in message


@pytest.mark.parametrize(("old", "new", "named", "why"), [
    (PAIR_LINE, "pair_style granular", "pair_style granular", "not one bagnold maps"),
    (PAIR_LINE, "pair_style gran/hooke 200000.0 57142.9 33.5 0.0 0.5 0",
     "pair_style gran/hooke ", "not one bagnold maps"),
    (PAIR_LINE, "pair_style gran model hooke/stiffness tangential history",
     "pair_style gran model", "LIGGGHTS's pair_style syntax"),
    (RUN_LINE, "fix floor flowing wall/gran hertz/history 2e5 NULL 16.75 NULL 0.5 0 "
               "yplane 0.0 NULL\n" + RUN_LINE, "wall/gran hertz/history",
     "is not your pair_style's gran/hooke/history"),
    (RUN_LINE, "fix floor flowing wall/gran hooke/history 200000.0 NULL 33.5 NULL 0.5 0 "
               "yplane 0.0 NULL\n" + RUN_LINE, "wall/gran hooke/history",
     "gamma_n = 33.5 where the law needs 16.75"),
    (RUN_LINE, "fix floor flowing wall/gran/region hooke/history 2e5 NULL 16.75 NULL 0.5 0 "
               "region box\n" + RUN_LINE, "wall/gran/region", "flat wall/gran planes"),
    (RUN_LINE, "run 1000\ntimestep 0.0002\nrun 1000", "timestep 0.0002",
     "changes between runs"),
    (RUN_LINE, "fix stuck base freeze\n" + RUN_LINE, "fix stuck base freeze", "m_eff = m"),
    (RUN_LINE, "fix drag flowing viscous 0.1\n" + RUN_LINE, "viscous 0.1",
     "not one bagnold maps"),
    (RUN_LINE, "include more.in\n" + RUN_LINE, "include more.in", "is not read"),
    ("units           lj", "units           si", "units           si", "reduced units"),
    (RUN_LINE, "set type 1 density 1.0\n" + RUN_LINE, "set type 1 density 1.0",
     "mass 0.523599"),
])
def test_what_cannot_be_mapped_is_refused_naming_the_line(tmp_path, old, new, named, why):
    path = variant(tmp_path, old, new)
    with pytest.raises(CheckInputError) as info:
        read_check_input(path, "lammps")
    message = str(info.value)
    assert f"{path}:{line_of(path, named)}: " in message, message
    assert named.strip() in message and why in message, message


def test_missing_timestep_is_refused_naming_the_file(tmp_path):
    path = variant(tmp_path, "timestep        0.0001", "")
    with pytest.raises(CheckInputError, match="no timestep command"):
        read_check_input(path, "lammps")


def test_a_wall_of_the_pair_law_is_accepted_and_noted(tmp_path):
    """LAMMPS damps a wall contact with m_eff = m: the pair law at a wall is gamma_n/2
    (kn tau_n / m); the old syntax (no model word) takes the pair style's model."""
    wall = wall_coefficients(read_check_input(HANDWRITTEN, "lammps").contact)
    assert wall["gamma_n"] == pytest.approx(16.75) and wall["kn"] == 2e5
    for words in ("hooke/history 200000.0 NULL 16.75 NULL 0.5 0", "200000.0 NULL 16.75 NULL "
                  "0.5 0"):
        path = variant(tmp_path, RUN_LINE, f"fix floor flowing wall/gran {words} yplane 0.0 "
                                           f"NULL\n{RUN_LINE}")
        setup = read_check_input(path, "lammps")
        assert any("a flat wall of your pair law" in n for n in setup.notes)


def test_gravity_may_change_between_runs(tmp_path):
    path = variant(tmp_path, RUN_LINE, "run 1000\nunfix pull\nfix pull flowing gravity 1.0 "
                                       "vector 0.5 -0.8660254037844386 0.0\nrun 1000")
    setup = read_check_input(path, "lammps")
    assert setup.gravity is not None and setup.gravity["tilt_deg"] == pytest.approx(30.0)
    assert any("gravity changes between the runs" in n for n in setup.notes)


def test_liggghts_input_constants_come_from_its_property_global_lines(tmp_path):
    path = tmp_path / "in.liggghts"
    path.write_text(LIGGGHTS_INPUT)
    with pytest.raises(CheckInputError, match="LIGGGHTS's pair_style syntax"):
        read_check_input(path, "lammps")
    setup = read_check_input(path, "liggghts")
    assert setup.contact.tau_n == pytest.approx(8.375e-5) and setup.dimension == 3
    by_key = {o.key: o for o in setup.origins}
    assert by_key["tau_n"].source == f"{path}:{line_of(path, 'gamman_abs')}"
    assert by_key["tau_n"].engine_value == "gamman_abs = 16.75 (type pair 1 1)"
    assert all(r.passed for r in conformance_cases(setup))


def test_cli_refusal_names_the_line_and_exits_2(tmp_path, capsys):
    path = variant(tmp_path, PAIR_LINE, "pair_style granular")
    assert main(["check", "--engine", "lammps", "--input", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}:{line_of(path, 'pair_style')}: 'pair_style granular'" in err
    assert main(["check", "--engine", "reference", "--input", str(HANDWRITTEN)]) == 2
    assert "use --engine lammps or liggghts" in capsys.readouterr().err
    assert main(["check", "--engine", "reference", "--var", "a", "1"]) == 2
    assert "no --input" in capsys.readouterr().err


def test_groups_at_the_input_s_constants_are_planned_before_running():
    setup = read_check_input(HANDWRITTEN, "lammps")
    fast = planned_groups("fast", "lammps", setup)
    assert [g.label for g in fast] == ["paper conformance", "linear impacts at your constants",
                                       "free clouds at your constants"]
    assert AS_RUN_CASE in fast[1].case_names
    assert planned_groups("full", "lammps", setup)[-1].label == "dense piles at your constants"
    setup.paper_conformance = False  # --no-paper-conformance: the engine's cases only
    assert "paper conformance" not in [g.label for g in planned_groups("fast", "lammps", setup)]
    impacts = setup.setting()
    assert impacts.dt == 1e-4 and dict(impacts.contact_changes)["tau_n"] == setup.contact.tau_n


# ---- on the engine ------------------------------------------------------------------------
@pytest.mark.engines
def test_handwritten_input_passes_on_lammps(tmp_path, capsys):
    """Done-when: `check --input` passes on a hand-written chute input with the paper's law;
    the result says at its top where each constant and dt came from."""
    require("lammps")
    junit, report = tmp_path / "check.xml", tmp_path / "check.json"
    code = main(["check", "--engine", "lammps", "--input", str(HANDWRITTEN), "--quiet",
                 "--junit", str(junit), "--json", str(report)])
    out = capsys.readouterr().out
    assert code == 0, out
    top = out.splitlines()[:8]
    pair, step = line_of(HANDWRITTEN, "pair_style"), line_of(HANDWRITTEN, "timestep")
    assert f"--input {HANDWRITTEN}" in top[0]
    assert any(f"{HANDWRITTEN}:{pair}: 'pair_style" in line for line in top)
    assert any("tau_n = 8.375e-05 (gamma_n = 33.5)" in line for line in top)
    assert any(f"{HANDWRITTEN}:{step}: 'timestep" in line for line in top)
    root = ET.parse(junit).getroot()
    assert root.get("failures") == "0" and root.get("errors") == "0"
    props = {p.get("name"): p.get("value") for p in root.iter("property")}
    assert props["input"] == str(HANDWRITTEN) and "gamma_n = 33.5" in props["input.tau_n"]
    data = json.loads(report.read_text())
    assert data["passed"] and data["input"]["contact"]["tau_n"] == pytest.approx(8.375e-5)
    assert {c["name"] for c in data["cases"]} >= {AS_RUN_CASE, *CONFORMANCE_CASE_NAMES}


def run_groups(engine: str, path: Path, workdir: Path, labels: tuple[str, ...]
               ) -> SuiteResult:
    setup = read_check_input(path, engine)
    adapter = engine_under_test(engine)
    result = SuiteResult(engine, adapter.version(), None, "fast", source=setup.to_dict())
    for group in planned_groups("fast", engine, setup):
        if group.label in labels:
            result.results += run_group(adapter, group, workdir / group.label.replace(" ", "-"))
    return result


@pytest.mark.engines
def test_changed_damping_fails_while_the_engine_obeys_it(tmp_path):
    """Done-when: the same input with its damping changed fails. The engine, run at the
    changed constants, matches the oracle at them (it does what the script says); what fails
    is the script's claim to the paper's law: the restitution its damping gives."""
    require("lammps")
    path = variant(tmp_path, PAIR_LINE, PAIR_LINE.replace(" 33.5 ", " 60.0 "))
    result = run_groups("lammps", path, tmp_path / "run",
                        ("paper conformance", "linear impacts at your constants"))
    assert not result.passed
    failed = [r for r in result.results if not r.passed]
    assert [r.name for r in failed] == [CONFORMANCE["restitution"]], [
        r.message() for r in failed]
    engine_cases = [r for r in result.results if r.name.startswith("linear head-on")]
    assert engine_cases and all(r.passed for r in engine_cases)
    assert all(abs(r.expected - 0.8614) < 1e-3 for r in engine_cases[:3])  # at THEIR tau_n
    as_run = next(r for r in result.results if r.name == AS_RUN_CASE)
    assert as_run.passed  # the engine ran gamma_n = 60 (to rounding), as the script says
    assert float(as_run.details["check_pair_style"].split()[4]) == pytest.approx(60.0)
    text = table(result)
    assert "your damping gives restitution e = 0.86141 where the paper's law gives 0.92014" \
        in text
    assert "paper conformance of your input: 7 of 8 passed" in text


@pytest.mark.engines
def test_liggghts_input_runs_at_its_constants(tmp_path):
    require("liggghts")
    path = tmp_path / "in.liggghts"
    path.write_text(LIGGGHTS_INPUT)
    result = run_groups("liggghts", path, tmp_path / "run",
                        ("linear impacts at your constants",))
    assert result.passed, [r.message() for r in result.results if not r.passed]


def run_pytest(args: list[str], cwd: Path) -> tuple[int, str]:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    return proc.returncode, proc.stdout + proc.stderr


@pytest.mark.engines
def test_pytest_plugin_lists_the_input_s_cases_and_refuses_as_usage_error(tmp_path):
    require("lammps")
    code, out = run_pytest(["--bagnold-engine", "lammps", "--bagnold-input", str(HANDWRITTEN),
                            "--bagnold-var", "tilt", "24", "--collect-only"], tmp_path)
    listed = [line for line in out.splitlines() if line.startswith("bagnold_check/lammps::")]
    assert code == 0 and len(listed) == 21, out
    assert "bagnold_check/lammps::paper conformance::paper kn = Table I" in listed
    bad = variant(tmp_path, PAIR_LINE, "pair_style granular")
    code, out = run_pytest(["--bagnold-engine", "lammps", "--bagnold-input", str(bad),
                            "--collect-only"], tmp_path)
    assert code == 4 and f"{bad}:{line_of(bad, 'pair_style')}: 'pair_style granular'" in out
