"""An import records what the user ran (main 9fb74bd recorded bagnold's defaults, k_n = 2e5,
for an input with k_n = 2000, no engine version, and assumed masses): the contact model,
constants, time step and gravity from the input script and log, the version from the log;
masses required; what is not known marked unknown, and the audit says so."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from bagnold.audit.rerun import audit_run
from bagnold.interop import DumpImportError, ImportSettings, import_dumps
from bagnold.interop.lammps_input import evaluate, read_source_model, scene_values
from bagnold.scene import load_scene
from tests.interop.test_importer import STANDARD, dump_text, pile

COLUMNS = STANDARD + ["mass"]
INPUT = """\
# a 3D chute, written by hand
units           lj
atom_style      sphere
dimension       3
boundary        p p f
variable        angle index 24.0
variable        gz equal -cos(v_angle*PI/180.0)
variable        gx equal sin(v_angle*PI/180.0)
pair_style      gran/hooke/history 2000.0 NULL 50.0 NULL 0.5 0
pair_coeff      * *
timestep        0.001   # kn = 2000 allows far more; kept small
fix             move flowing nve/sphere
fix             pull flowing gravity 1.0 vector ${gx} 0.0 ${gz}
run             2000
"""
LOG = """\
LAMMPS (29 Sep 2021 - Update 2)
units           lj
variable        angle index 24.0
pair_style      gran/hooke/history 2000.0 NULL 50.0 NULL 0.5 0
pair_coeff      * *
timestep        0.001
fix             pull flowing gravity 1.0 vector ${gx} 0.0 ${gz}
fix             pull flowing gravity 1.0 vector 0.42261826174069944 0.0 -0.90630778703665
  orthogonal box = (0 0 -1) to (6 5 9)
run             2000
Loop time of 0.5 on 1 procs for 2000 steps with 16 atoms
"""


def frames(count: int = 3, columns: list[str] = COLUMNS) -> str:
    return "".join(dump_text(1000 * k, pile(k), columns) for k in range(count))


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    out = {"dump": tmp_path / "grains.dump", "input": tmp_path / "in.chute",
           "log": tmp_path / "log.lammps"}
    out["dump"].write_text(frames())
    out["input"].write_text(INPUT)
    out["log"].write_text(LOG)
    return out


def test_the_users_constants_time_step_gravity_and_version_are_recorded(
        files, tmp_path, monkeypatch) -> None:
    settings = ImportSettings(fixed_types=(2,), input_file=files["input"],
                              log_file=files["log"])
    summary = import_dumps([files["dump"]], tmp_path / "run", settings)
    scene = load_scene(tmp_path / "run" / "scene.toml")
    c = scene.contact
    assert (c.law, c.kn, c.mu) == ("linear", 2000.0, 0.5)  # not Table I's 2e5
    assert math.isclose(c.kt_over_kn, 2 / 7)  # kt NULL: LAMMPS's 2/7 kn
    assert math.isclose(c.tau_n, 50.0 * 0.5 / 2000.0)  # gamma_n m_eff / kn, m_eff = 1/2
    assert c.tau_t_over_tau_n == 0.0  # dampflag 0
    assert scene.run.dt == 0.001 and scene.gravity.g == 1.0
    # lmp ran with -var angle 25.0: the input's index default says 24, the log's substituted
    # echo of the fix says what ran
    assert math.isclose(scene.gravity.tilt_deg, 25.0, rel_tol=1e-12)
    assert summary["engine_version"] == "LAMMPS 29 Sep 2021 - Update 2"
    model = summary["source_model"]
    assert model["unknown"] == {}
    assert "log.lammps:8" in model["known"]["tilt_deg"]["from"]  # the substituted echo
    assert "log.lammps:4" in model["known"]["kn"]["from"]
    assert model["assumptions"] == []  # the log shows what ran
    # fully known: the audit reruns it on LAMMPS (tests/audit/test_import_audit.py); here
    # without LAMMPS, so it says that, not that the model is unknown
    monkeypatch.setenv("PATH", str(tmp_path / "no-engines"))
    report = audit_run(tmp_path / "run")
    assert report.exit_code == 3
    (problem,) = report.problems
    assert problem.startswith("cannot rerun: engine 'lammps' is not available"), problem


def test_input_alone_notes_the_index_variable_it_assumed(files, tmp_path) -> None:
    summary = import_dumps([files["dump"]], tmp_path / "run",
                           ImportSettings(fixed_types=(2,), input_file=files["input"]))
    model = summary["source_model"]
    assert any("variable angle's index default" in a for a in model["assumptions"])
    assert set(model["unknown"]) == {"engine_version"}
    again = import_dumps([files["dump"]], tmp_path / "run2",
                         ImportSettings(fixed_types=(2,), input_file=files["input"],
                                        variables=(("angle", "21.5"),),
                                        engine_version="LAMMPS 29 Sep 2021"))
    assert math.isclose(again["source_model"]["known"]["tilt_deg"]["value"], 21.5)
    assert again["source_model"]["assumptions"] == []
    assert again["source_model"]["unknown"] == {}


def test_what_is_not_known_is_marked_unknown_and_the_audit_says_so(files, tmp_path) -> None:
    settings = ImportSettings(fixed_types=(2,), tilt_deg=24.0, dt=1e-4, law="hertz")
    summary = import_dumps([files["dump"]], tmp_path / "run", settings)
    unknown = summary["source_model"]["unknown"]
    assert {"kn", "kt_over_kn", "tau_n", "tau_t_over_tau_n", "mu", "g",
            "engine_version"} <= set(unknown)
    assert "tilt_deg" not in unknown and "law" not in unknown
    assert summary["source_model"]["known"]["tilt_deg"]["from"] == "--tilt"
    done = subprocess.run([sys.executable, "-m", "bagnold.cli", "audit", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 3
    assert "cannot rerun: the source model is unknown (" in done.stdout
    assert "kn: not in the dumps" in done.stdout
    assert "NOT REPRODUCED" not in done.stdout and "COULD NOT RERUN" in done.stdout
    # constants given as flags are known
    flags = ImportSettings(fixed_types=(2,), tilt_deg=24.0, dt=1e-4, law="linear", kn=2e5,
                           kt_over_kn=2 / 7, tau_n=8.375e-5, tau_t_over_tau_n=0.0, mu=0.5,
                           clamp_attractive=False, gravity=1.0,
                           engine_version="LAMMPS 2 Aug 2023")
    known = import_dumps([files["dump"]], tmp_path / "flags", flags)["source_model"]
    assert known["unknown"] == {} and known["known"]["kn"]["from"] == "--kn"


def test_a_flag_that_contradicts_the_input_is_refused(files, tmp_path) -> None:
    settings = ImportSettings(fixed_types=(2,), input_file=files["input"], dt=1e-4)
    with pytest.raises(DumpImportError, match=r"dt: --dt gives 0.0001, but 'timestep 0.001' "
                                              r"\(.*in.chute:11\) gives 0.001"):
        import_dumps([files["dump"]], tmp_path / "run", settings)


def test_masses_are_required_unless_assumed(files, tmp_path) -> None:
    bare = tmp_path / "bare.dump"
    bare.write_text(frames(columns=STANDARD))  # no mass column
    base = {"fixed_types": (2,), "tilt_deg": 24.0, "dt": 1e-4, "law": "linear"}
    with pytest.raises(DumpImportError, match="the masses are unknown.*--density.*"
                                              "--assume-masses"):
        import_dumps([bare], tmp_path / "a", ImportSettings(**base))
    summary = import_dumps([bare], tmp_path / "b",
                           ImportSettings(**base, density=6 / math.pi))  # LAMMPS 3D, m = d^3
    assert summary["units"]["masses"].startswith("checked: mobile masses from --density")
    with pytest.raises(DumpImportError, match=r"has mass 0\.6013.* \(--density 1\) .*6/pi"):
        import_dumps([bare], tmp_path / "c", ImportSettings(**base, density=1.0))
    assumed = import_dumps([bare], tmp_path / "d", ImportSettings(**base, assume_masses=True))
    assert assumed["units"]["masses"].startswith("assumed (--assume-masses)")
    assert "masses" in assumed["source_model"]["unknown"]


def test_a_granular_wall_or_an_unread_fix_is_unknown(files, tmp_path) -> None:
    files["input"].write_text(INPUT.replace("run ", "fix floor all wall/gran hooke/history "
                                            "2000 NULL 50 NULL 0.5 0 zplane 0.0 NULL\nfix "
                                            "drag flowing viscous 0.1\nrun "))
    summary = import_dumps([files["dump"]], tmp_path / "run",
                           ImportSettings(fixed_types=(2,), input_file=files["input"],
                                          log_file=None, engine_version="x"))
    unknown = summary["source_model"]["unknown"]
    assert "a granular wall" in unknown["fix floor wall/gran"]
    assert "may add forces" in unknown["fix drag viscous"]


def test_hertz_is_inverted_through_the_adapters_mapping(tmp_path) -> None:
    path = tmp_path / "in.hertz"
    path.write_text("dimension 3\npair_style gran/hertz/history 400000.0 NULL 100.0 NULL 0.5 1"
                    "\ntimestep 1e-4\nfix g all gravity 1.0 chute 20.0\n")
    values = scene_values(read_source_model(path), 3, 1.0)
    assert values.known["law"] == "hertz"
    assert values.known["kn"] == 2e5  # LAMMPS's sqrt(delta R_eff) carries 2/d_eff
    assert math.isclose(values.known["tau_n"], 100.0 * 0.5 / 4e5)
    # gamma_t NULL = gamma_n / 2 with dampflag 1, kt NULL = 2/7 kn: tau_t / tau_n =
    # (gamma_t / kt) / (gamma_n / kn) = (1/2) / (2/7)
    assert math.isclose(values.known["tau_t_over_tau_n"], 0.5 / (2 / 7))
    assert values.known["tilt_deg"] == 20.0
    path.write_text("pair_style gran/hooke 2000.0 NULL 50.0 NULL 0.5 0\n")
    values = scene_values(read_source_model(path), 3, 1.0)
    assert "not one bagnold maps" in values.unknown["kn"]


def test_the_expression_evaluator_reads_arithmetic_only() -> None:
    assert math.isclose(evaluate("sin(v_a*PI/180.0)^2", lambda name: 30.0), 0.25)
    for bad in ("__import__('os').system('true')", "().__class__", "open('x')", "1 if 1 else 2"):
        with pytest.raises(ValueError):
            evaluate(bad, lambda name: 1.0)


def test_the_cli_import_takes_the_input_and_log(files, tmp_path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "bagnold.cli", "import", str(files["dump"]), "--input",
         str(files["input"]), "--log", str(files["log"]), "--fixed-types", "2", "--out",
         str(tmp_path / "run")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["engine_version"] == "LAMMPS 29 Sep 2021 - Update 2"
    assert summary["source_model"]["known"]["kn"]["value"] == 2000.0


POUR_THEN_FLOW = """\
units           lj
dimension       3
pair_style      gran/hooke/history 2000.0 NULL 50.0 NULL 0.5 0
pair_coeff      * *
timestep        0.001
fix             pull flowing gravity 1.0 chute 0.0
run             1000
unfix           pull
fix             pull flowing gravity 1.0 chute 22.0
fix             watch all ave/time 100 1 100 c_thermo_temp
run             2000
unfix           pull
"""


def dumps_from(path: Path, first: int, count: int) -> Path:
    path.write_text("".join(dump_text(first + 1000 * k, pile(k), COLUMNS)
                            for k in range(count)))
    return path


def test_the_model_of_the_dumped_steps_is_recorded_and_a_change_inside_them_is_unknown(
        tmp_path: Path) -> None:
    """A pour at 0 degrees for 1000 steps, then the flow at 22: dumps of the flow alone get
    the flow's model (the trailing unfix notwithstanding); dumps across the change do not
    get one model (main recorded the last fix for every frame)."""
    script = tmp_path / "in.pour-flow"
    script.write_text(POUR_THEN_FLOW)

    def imported(name: str, first: int, count: int) -> dict:
        dump = dumps_from(tmp_path / f"{name}.dump", first, count)
        return import_dumps([dump], tmp_path / name,
                            ImportSettings(fixed_types=(2,), input_file=script,
                                           engine_version="LAMMPS 29 Sep 2021"))["source_model"]

    flow = imported("flow", 1000, 3)  # steps 1000, 2000, 3000: the second run
    assert flow["unknown"] == {}, flow["unknown"]
    assert flow["known"]["tilt_deg"]["value"] == 22.0
    assert "in.pour-flow:9" in flow["known"]["tilt_deg"]["from"]
    both = imported("both", 0, 4)  # steps 0 to 3000: the pour and the flow
    change = both["unknown"]["model change"]
    assert "'fix pull flowing gravity 1.0 chute 22.0' replaces it" in change
    assert "at step 1000, inside the dumped steps 0 to 3000" in change
    assert "ave/time" not in change  # a fix that only observes is no change of model
    assert both["known"]["tilt_deg"]["value"] == 0.0  # what the first frames ran
    pour = imported("pour", 0, 2)  # steps 0 and 1000: the pour alone
    assert pour["unknown"] == {} and pour["known"]["tilt_deg"]["value"] == 0.0


def test_dumps_beyond_the_inputs_runs_are_not_of_that_input(files, tmp_path: Path) -> None:
    files["input"].write_text(INPUT.replace("run             2000", "run             1000"))
    model = import_dumps([files["dump"]], tmp_path / "run",
                         ImportSettings(fixed_types=(2,), input_file=files["input"],
                                        engine_version="x"))["source_model"]
    assert "the dumps reach step 2000, but the runs of" in model["unknown"]["model change"]


def test_a_velocity_reset_between_runs_inside_the_dumps_is_unknown(tmp_path: Path) -> None:
    script = tmp_path / "in.kick"
    script.write_text(POUR_THEN_FLOW.replace("unfix           pull\nfix             pull "
                                             "flowing gravity 1.0 chute 22.0\n",
                                             "velocity        flowing set 0.0 0.0 0.0\n")
                      .replace("chute 0.0", "chute 22.0"))
    dump = dumps_from(tmp_path / "kick.dump", 0, 4)
    model = import_dumps([dump], tmp_path / "run",
                         ImportSettings(fixed_types=(2,), input_file=script,
                                        engine_version="x"))["source_model"]
    assert "'velocity flowing set 0.0 0.0 0.0' (" in model["unknown"]["model change"]
    assert "changes the particles before 'run 2000'" in model["unknown"]["model change"]
