"""``bagnold audit`` of an imported run (issue 18): a run whose source model is fully known is
rerun on the engine that wrote its dumps, through bagnold's adapter, from the record's first
frame for the record's steps, and compared statistically where that comparison holds (a
steady record); an unknown model is refused, naming what is unknown; a record whose scene
disagrees with its own source model does not verify.

The comparison logic is tested here without an engine: the adapter is replaced by one that
"reruns" by importing other dumps of the same (or of a shifted) synthetic steady flow, so the
verdict and the alignment of the rerun's steps with the record's can be checked exactly. The
real engines' reruns are in tests/interop/test_worked_example.py and ``test_*_rerun`` below
(marker ``engines``)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bagnold.audit import write_manifest
from bagnold.audit.rerun import audit_run, import_rerun_problem
from bagnold.interop import ImportSettings, import_dumps
from bagnold.rundir import read_summary
from bagnold.scene import Scene
from tests.engines import require_executable

FIRST, EVERY, FRAMES = 5000, 100, 120
KNOWN = ImportSettings(fixed_types=(2,), tilt_deg=20.0, gravity=1.0, dt=1e-4, law="linear",
                       kn=2e5, kt_over_kn=2 / 7, tau_n=8.375e-5, tau_t_over_tau_n=0.0, mu=0.5,
                       clamp_attractive=False, engine_version="LAMMPS 29 Sep 2021 - Update 2",
                       dimension=2)


def flow_dump(seed: int, first: int = FIRST, shift: float = 0.0, accelerate: float = 0.0
              ) -> str:
    """A synthetic steady 2D flow in LAMMPS ``dump custom`` text (x-z plane, y = 0): 190
    disks on a jittered square lattice above a row of 20 fixed ones, v_x = 0.2 z + ``shift``
    (+ ``accelerate`` per frame) plus noise, independent from frame to frame."""
    rng = np.random.default_rng(seed)
    base = np.arange(20) + 0.5
    grid_x, grid_z = np.meshgrid(0.51 + 1.02 * np.arange(19), 1.02 * (1 + np.arange(10)))
    mx, mz = grid_x.ravel(), grid_z.ravel()
    n_fixed, n_mobile = base.size, mx.size
    still = np.zeros(n_fixed)
    out = []
    for k in range(FRAMES):
        x = np.r_[base, mx + rng.uniform(-0.005, 0.005, n_mobile)]
        z = np.r_[still, mz + rng.uniform(-0.005, 0.005, n_mobile)]
        vx = np.r_[still, 0.2 * mz + shift + accelerate * k + rng.normal(0, 0.05, n_mobile)]
        vz = np.r_[still, rng.normal(0, 0.05, n_mobile)]
        wy = np.r_[still, rng.normal(0, 0.05, n_mobile)]
        x, z, vx, vz, wy = (a.tolist() for a in (x, z, vx, vz, wy))
        lines = ["ITEM: TIMESTEP", str(first + k * EVERY), "ITEM: NUMBER OF ATOMS",
                 str(n_fixed + n_mobile), "ITEM: BOX BOUNDS pp pp fm", "0.0 20.0",
                 "-0.5 0.5", "-1.0 15.0",
                 "ITEM: ATOMS id type x y z vx vy vz omegax omegay omegaz diameter mass"]
        lines += [f"{i + 1} {2 if i < n_fixed else 1} {x[i]!r} 0.0 {z[i]!r} {vx[i]!r} 0.0 "
                  f"{vz[i]!r} 0.0 {wy[i]!r} 0.0 1.0 1.0" for i in range(n_fixed + n_mobile)]
        out.append("\n".join(lines) + "\n")
    return "".join(out)


class ReplayAdapter:
    """Stands in for the LAMMPS adapter: its "rerun" imports a prepared dump (steps from 0)
    into the run directory, after checking that it was asked for what the record says."""

    name = "lammps"

    def __init__(self, dump: Path, record: Path) -> None:
        self.dump, self.record = dump, record
        self.calls: list[dict[str, Any]] = []

    def version(self) -> str:
        return "LAMMPS 29 Sep 2021 - Update 2"

    def run_scene(self, scene: Scene, out_dir: Path, steps: int | None = None,
                  **kwargs: Any) -> None:
        self.calls.append({"steps": steps, "run_steps": scene.run.steps,
                           "series_every": scene.run.series_every,
                           "state_file": scene.state_file, "contact": scene.contact,
                           "tilt": scene.gravity.tilt_deg, "dt": scene.run.dt})
        import_dumps([self.dump], out_dir, KNOWN)


def imported(tmp_path: Path, name: str, text: str, settings: ImportSettings = KNOWN) -> Path:
    dump = tmp_path / f"{name}.dump"
    dump.write_text(text)
    import_dumps([dump], tmp_path / name, settings)
    return tmp_path / name


def replaying(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, record: Path, text: str
              ) -> ReplayAdapter:
    dump = tmp_path / "rerun-frames.dump"
    dump.write_text(text)
    adapter = ReplayAdapter(dump, record)
    monkeypatch.setattr("bagnold.adapters.get_adapter", lambda name: adapter)
    return adapter


@pytest.fixture(scope="module")
def steady_record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return imported(tmp_path_factory.mktemp("import-audit"), "record", flow_dump(1))


def copy_of(run: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copied"
    shutil.copytree(run, target)
    return target


def test_a_known_import_is_rerun_from_its_first_frame_and_reproduces(
        steady_record: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    record = copy_of(steady_record, tmp_path)
    adapter = replaying(monkeypatch, tmp_path, record, flow_dump(2, first=0))
    report = audit_run(record)
    assert report.exit_code == 0, report.lines()
    (call,) = adapter.calls
    horizon = EVERY * (FRAMES - 1)
    # the recorded steps from the first frame, the record's model, the record's first frame
    assert call["steps"] == call["run_steps"] == horizon
    assert call["series_every"] == EVERY  # the rerun's rows at the record's frames
    assert call["state_file"] == str((record / "initial_state.csv").resolve())
    assert (call["contact"].kn, call["tilt"], call["dt"]) == (2e5, 20.0, 1e-4)
    assert report.comparison == "statistical" and report.reproduced
    rows = {c.name: c for c in report.observables}
    assert rows["bulk_phi"].agree and rows["mean_vx"].agree
    assert rows["trajectory"].agree is None  # another realisation: parts at once
    assert rows["stress_ratio"].agree is None  # no contact data in the record
    assert "no contact data" in rows["stress_ratio"].note
    text = "\n".join(report.lines())
    assert f"from the record's first frame (initial_state.csv, step {FIRST})" in text
    assert f"step {FIRST} of the user's run" in text  # no contact history in a dump
    assert "verdict: REPRODUCED" in text


def test_a_rerun_that_follows_the_record_frame_by_frame_reproduces_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Within the printed digits at every frame: reproduced, steady or not."""
    record = imported(tmp_path, "accelerating", flow_dump(1, accelerate=0.01))
    replaying(monkeypatch, tmp_path, record, flow_dump(1, first=0, accelerate=0.01))
    report = audit_run(record)
    assert report.exit_code == 0 and report.comparison == "trajectory", report.lines()
    (row,) = report.observables
    assert row.agree and f"at all {FRAMES - 1} frames after the first" in row.note
    assert "17 printed significant digits" in row.note  # repr: the full double


def test_a_rerun_that_parts_from_the_record_is_judged_statistically(
        steady_record: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Followed for a while, then parted (as chaos parts two runs): the steady record's
    observables decide, and the report says how far the rerun followed."""
    record = copy_of(steady_record, tmp_path)
    same, other = flow_dump(1, first=0), flow_dump(2, first=0)
    frame_of = [k for k, line in enumerate(same.splitlines(keepends=True))
                if line.startswith("ITEM: TIMESTEP")]
    half = frame_of[FRAMES // 2]
    lines_same = same.splitlines(keepends=True)
    lines_other = other.splitlines(keepends=True)
    replaying(monkeypatch, tmp_path, record, "".join(lines_same[:half] + lines_other[half:]))
    report = audit_run(record)
    assert report.exit_code == 0 and report.comparison == "statistical", report.lines()
    trajectory = report.observables[0]
    assert trajectory.name == "trajectory" and trajectory.agree is None
    assert f"for {FRAMES // 2 - 1} of {FRAMES - 1} frames after the first" in trajectory.note
    assert "then parted: at step" in trajectory.note


# the synthetic flow's mean v_x: 0.2 times the mean height of the lattice's rows
MEAN_VX = 0.2 * 1.02 * 5.5


def test_a_rerun_that_differs_beyond_the_margin_is_not_reproduced(
        steady_record: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    record = copy_of(steady_record, tmp_path)
    replaying(monkeypatch, tmp_path, record, flow_dump(2, first=0, shift=0.1 * MEAN_VX))
    report = audit_run(record)
    assert report.exit_code == 1, report.lines()
    rows = {c.name: c for c in report.observables}
    assert rows["mean_vx"].agree is False and rows["mean_vx"].outcome == "differs"
    assert rows["bulk_phi"].agree
    assert "verdict: NOT REPRODUCED" in report.lines()[-1]


def test_a_resolved_difference_inside_the_margin_is_reproduced(
        steady_record: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """2 % in mean v_x, resolved from zero by the small errors of this long synthetic record,
    is within the 5 % margin: equivalent (the margin, not significance, decides)."""
    record = copy_of(steady_record, tmp_path)
    replaying(monkeypatch, tmp_path, record, flow_dump(2, first=0, shift=0.02 * MEAN_VX))
    report = audit_run(record)
    assert report.exit_code == 0, report.lines()
    vx = {c.name: c for c in report.observables}["mean_vx"]
    assert vx.agree is True and vx.outcome == "equivalent"
    difference = vx.rerun[0] - vx.recorded[0]
    assert difference > 5 * math.hypot(vx.recorded[1], vx.rerun[1])  # significant, yet inside
    assert "equivalent within +-5% of the record's" in vx.note


def test_a_transient_record_is_rerun_but_gives_no_verdict(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    record = imported(tmp_path, "accelerating", flow_dump(1, accelerate=0.01))
    replaying(monkeypatch, tmp_path, record, flow_dump(2, first=0, accelerate=0.01))
    report = audit_run(record)
    assert report.exit_code == 3 and report.comparison == "statistical", report.lines()
    assert all(c.agree is None and "for information" in c.note
               for c in report.observables if c.name != "trajectory")
    (problem,) = report.problems
    assert problem.startswith("the rerun is inconclusive: the record is not steady (")
    assert report.lines()[-1] == "  verdict: INCONCLUSIVE"


def test_each_unknown_part_of_the_model_is_named_and_nothing_is_rerun(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    unknown = dataclasses.replace(KNOWN, kn=None, mu=None, engine_version=None)
    record = imported(tmp_path, "unknown", flow_dump(1), unknown)
    adapter = replaying(monkeypatch, tmp_path, record, flow_dump(2, first=0))
    report = audit_run(record)
    assert report.exit_code == 3 and adapter.calls == []
    (problem,) = report.problems
    assert problem.startswith("cannot rerun: the source model is unknown (")
    for key in ("engine_version: no --log", "kn: not in the dumps", "mu: not in the dumps"):
        assert key in problem
    assert "kt_over_kn" not in problem  # known (--kt-over-kn)
    assert report.lines()[-1] == "  verdict: COULD NOT RERUN"


def test_a_model_key_missing_from_the_record_is_unknown() -> None:
    summary = {"engine": "lammps", "engine_version": "LAMMPS x",
               "source_model": {"known": {"dt": {"value": 1e-4, "from": "--dt"}},
                                "unknown": {}}}
    problem = import_rerun_problem(summary)
    assert problem is not None
    assert "kn: not recorded in summary.json source_model.known" in problem
    assert "dt:" not in problem


def test_a_scene_that_disagrees_with_the_recorded_model_does_not_verify(
        steady_record: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    record = copy_of(steady_record, tmp_path)
    adapter = replaying(monkeypatch, tmp_path, record, flow_dump(2, first=0))
    scene = record / "scene.toml"
    scene.write_text(scene.read_text().replace("kn = 200000.0", "kn = 20000.0"))
    write_manifest(record)  # consistent manifest, inconsistent record
    report = audit_run(record)
    assert report.exit_code == 2 and adapter.calls == [], report.lines()
    (entry,) = report.invalid
    assert "scene.toml [contact] kn = 20000.0" in entry and "--kn" in entry


def test_an_engine_that_is_not_installed_is_named(steady_record: Path, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    record = copy_of(steady_record, tmp_path)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    report = audit_run(record)
    assert report.exit_code == 3
    (problem,) = report.problems
    assert problem.startswith("cannot rerun: engine 'lammps' is not available")


def test_an_import_recording_several_invocations_is_invalid(steady_record: Path,
                                                            tmp_path: Path) -> None:
    record = copy_of(steady_record, tmp_path)
    summary = read_summary(record)
    summary["invocations"] = summary["invocations"] * 2
    (record / "summary.json").write_text(json.dumps(summary))
    write_manifest(record)
    report = audit_run(record)
    assert report.exit_code == 2
    assert any("an import records exactly one" in m for m in report.invalid), report.invalid


def test_a_rerun_beyond_max_steps_is_refused(steady_record: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    record = copy_of(steady_record, tmp_path)
    adapter = replaying(monkeypatch, tmp_path, record, flow_dump(2, first=0))
    report = audit_run(record, max_steps=100)
    assert report.exit_code == 3 and adapter.calls == []
    assert f"pass --max-steps {EVERY * (FRAMES - 1)}" in report.problems[0]


# ---- the real engines ------------------------------------------------------------------------
LIGGGHTS_PILE = """\
# A small 3D chute written by hand for LIGGGHTS: spheres of diameter 1 and mass 1 on a
# cubic lattice of spacing 1.25 (reduced density 0.512) above a layer of touching fixed
# spheres, tilted 20 degrees.
units           lj
atom_style      granular
atom_modify     map array
boundary        p p m
newton          off
communicate     single vel yes
region          box block 0 6 0 6 -1 20 units box
create_box      2 box
lattice         sc 1.0
region          base block 0 6 0 6 -0.25 0.25 units box
create_atoms    2 region base
lattice         sc 0.512
region          pour block 0 6 0 6 1.5 8 units box
create_atoms    1 region pour
set             type 1 diameter 1.0 density 1.909859317102744
set             type 2 diameter 1.0 density 1.909859317102744
group           flowing type 1
neighbor        0.3 bin
neigh_modify    delay 0 every 1 check yes exclude type 2 2
fix             kn all property/global kn peratomtypepair 2 2000 2000 2000 2000
fix             kt all property/global kt peratomtypepair 2 &
                571.4285714285714 571.4285714285714 571.4285714285714 571.4285714285714
fix             gn all property/global gamman_abs peratomtypepair 2 2.5 2.5 2.5 2.5
fix             gt all property/global gammat_abs peratomtypepair 2 0 0 0 0
fix             mu all property/global coefficientFriction peratomtypepair 2 0.5 0.5 0.5 0.5
pair_style      gran model hooke/stiffness tangential history absolute_damping on &
                tangential_damping off limitForce off
pair_coeff      * *
timestep        0.001
fix             move flowing nve/sphere
fix             pull flowing gravity 1.0 chute 20.0
dump            grains all custom 250 grains.dump id type radius mass x y z vx vy vz &
                omegax omegay omegaz
run             5000
"""


@pytest.mark.engines
def test_a_known_liggghts_import_is_rerun_on_liggghts(tmp_path: Path) -> None:
    require_executable("liggghts")
    (tmp_path / "in.pile").write_text(LIGGGHTS_PILE)
    done = subprocess.run(["liggghts", "-in", "in.pile", "-log", "log.liggghts"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:]
    settings = ImportSettings(fixed_types=(2,), writer="liggghts",
                              input_file=tmp_path / "in.pile",
                              log_file=tmp_path / "log.liggghts")
    summary = import_dumps([tmp_path / "grains.dump"], tmp_path / "run", settings)
    assert summary["source_model"]["unknown"] == {}, summary["source_model"]
    assert summary["engine_version"].startswith("LIGGGHTS-PUBLIC")  # as the adapter says it
    audit = subprocess.run([sys.executable, "-m", "bagnold.cli", "audit", "run"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert "Traceback" not in audit.stderr
    out = audit.stdout
    assert "rerun by bagnold's liggghts adapter from the record's first frame" in out, out
    assert "engine version:" not in out  # the same LIGGGHTS, said the same way
    # a pour from an exact lattice: the same model follows it to the dump's printed digits
    assert audit.returncode == 0 and "verdict: REPRODUCED" in out, out
    assert "comparison: trajectory" in out and "at all 20 frames after the first" in out


@pytest.mark.engines
def test_a_liggghts_import_with_another_model_is_not_followed(tmp_path: Path) -> None:
    """The same dumps imported with a tilt of 24 degrees instead of the 20 that ran: the
    rerun parts at the first frame, and the transient gives no statistical verdict."""
    require_executable("liggghts")
    (tmp_path / "in.pile").write_text(LIGGGHTS_PILE.replace("chute 20.0", "chute 24.0"))
    done = subprocess.run(["liggghts", "-in", "in.pile", "-log", "log.liggghts"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:]
    (tmp_path / "in.claimed").write_text(LIGGGHTS_PILE)  # says 20
    settings = ImportSettings(fixed_types=(2,), writer="liggghts",
                              input_file=tmp_path / "in.claimed",
                              engine_version="LIGGGHTS-PUBLIC 3.8.0")
    import_dumps([tmp_path / "grains.dump"], tmp_path / "run", settings)
    report = audit_run(tmp_path / "run")
    assert report.exit_code == 3, report.lines()
    trajectory = report.observables[0]
    assert "for 0 of 20 frames after the first, then parted: at step 250" in trajectory.note
