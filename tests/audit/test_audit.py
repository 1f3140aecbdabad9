"""Manifests in every run directory, their verification, and the audit's rerun."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from bagnold.audit import verify_manifest, write_manifest
from bagnold.audit.rerun import (
    AuditReport,
    Comparison,
    _judge_observables,
    audit_run,
    first_bitwise_difference,
    judge_equivalence,
)
from bagnold.cli import main
from bagnold.reference_engine import run_scene
from bagnold.rundir import list_snapshots
from bagnold.scene import Scene, laws


def small_chute(steps: int = 600, tilt: float = 25.0) -> Scene:
    return Scene.from_dict({
        "name": "audit-chute", "dimension": 3, "seed": 3, "box": {"lx": 4.3, "ly": 3.7},
        "contact": {"law": laws.LINEAR.name}, "gravity": {"tilt_deg": tilt},
        "bottom": {"kind": "rough-rcp", "thickness": 1.5},
        "fill": {"count": 40, "packing_fraction": 0.35},
        "run": {"dt": 1e-4, "steps": steps, "sample_every": 100, "series_every": 50}})


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("audit") / "run"
    run_scene(small_chute(), out)
    return out


def copy_of(run: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copied-elsewhere"
    shutil.copytree(run, target)
    return target


def test_every_reference_run_has_a_manifest(reference_run):
    manifest = json.loads((reference_run / "manifest.json").read_text())
    assert {"summary.json", "series.csv", "final_state.csv", "scene.toml"} <= set(
        manifest["files"])
    assert manifest["run"]["engine"] == "reference"
    assert manifest["provenance"]["scene_hash"] == small_chute().hash()
    assert manifest["environment"]["cpu"] and manifest["initial_state"]["source"] == "generated"
    assert verify_manifest(reference_run).ok


def test_untouched_run_reproduces_bitwise(reference_run, tmp_path, capsys):
    copied = copy_of(reference_run, tmp_path)
    report = audit_run(copied)
    assert report.comparison == "bitwise" and report.bitwise_identical, report.lines()
    assert report.exit_code == 0
    assert main(["audit", str(copied)]) == 0
    out = capsys.readouterr().out
    assert "REPRODUCED" in out and "comparison: bitwise" in out


def test_edited_file_is_named(reference_run, tmp_path, capsys):
    copied = copy_of(reference_run, tmp_path)
    data = (copied / "final_state.csv").read_bytes()  # same length, one digit changed
    (copied / "final_state.csv").write_bytes(data.replace(b"0.", b"1.", 1))
    result = verify_manifest(copied)
    assert not result.ok and result.edited == ["final_state.csv"]
    assert main(["audit", str(copied), "--verify-only"]) == 2
    assert "edited" in capsys.readouterr().out


def test_truncated_snapshot_and_missing_file_are_named(reference_run, tmp_path):
    copied = copy_of(reference_run, tmp_path)
    snap = list_snapshots(copied)[0]
    snap.write_bytes(snap.read_bytes()[:100])
    (copied / "series.csv").unlink()
    result = verify_manifest(copied)
    rel = snap.relative_to(copied).as_posix()
    assert result.truncated == [rel] and result.missing == ["series.csv"]
    report = audit_run(copied)
    assert report.exit_code == 2 and report.comparison == "none"
    assert any(rel in m for m in report.verification.messages())


def test_a_run_that_does_not_reproduce_is_reported(reference_run, tmp_path):
    """A record whose final state was changed *and* re-manifested (the manifest is
    consistent, the physics is not): the rerun differs and the audit says where."""
    copied = copy_of(reference_run, tmp_path)
    lines = (copied / "final_state.csv").read_bytes().split(b"\r\n")
    fields = lines[1].split(b",")
    fields[1] = repr(float(fields[1]) + 1e-9).encode()
    lines[1] = b",".join(fields)
    (copied / "final_state.csv").write_bytes(b"\r\n".join(lines))
    write_manifest(copied)
    report = audit_run(copied)
    assert report.exit_code == 1 and report.first_difference == "final_state.csv differs"


def test_missing_manifest_and_missing_dir(tmp_path, capsys):
    (tmp_path / "r").mkdir()
    assert main(["audit", str(tmp_path / "r")]) == 2
    assert "no manifest.json" in capsys.readouterr().out
    assert main(["audit", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bitwise_comparison_can_fail(reference_run, tmp_path):
    other = tmp_path / "other"
    run_scene(small_chute(steps=500), other)
    assert first_bitwise_difference(reference_run, other) is not None
    assert first_bitwise_difference(reference_run, reference_run) is None


def test_a_rerun_is_judged_by_equivalence_within_the_margins_not_by_significance():
    """bulk phi within +-0.005, flow quantities within +-5 % of the record (DEFAULTS)."""
    # a significant but small difference is equivalent: 0.002 +- 0.0001 inside +-0.005
    small = judge_equivalence("bulk_phi", (0.580, 1e-4, 50), (0.582, 1e-4, 50))
    assert small.agree is True and small.outcome == "equivalent" and small.margin == 0.005
    # beyond the margin, resolved: differs
    far = judge_equivalence("bulk_phi", (0.580, 1e-4, 50), (0.590, 1e-4, 50))
    assert far.agree is False and far.outcome == "differs"
    # not significant only because the errors are large: neither reproduced nor differing
    noisy = judge_equivalence("bulk_phi", (0.580, 0.004, 50), (0.582, 0.004, 50))
    assert noisy.agree is None and noisy.outcome == "inconclusive"
    # relative margin: 3 % of mean v_x is inside 5 %, 8 % is not
    assert judge_equivalence("mean_vx", (2.0, 0.005, 40), (2.06, 0.005, 40)).agree is True
    assert judge_equivalence("mean_vx", (2.0, 0.005, 40), (2.16, 0.005, 40)).agree is False
    inside = judge_equivalence("mean_vx", (2.0, 0.005, 40), (2.06, 0.005, 40))
    assert "of the record's 2" in inside.note and "5%" in inside.note


def test_an_inconclusive_observable_makes_the_audit_inconclusive_not_reproduced():
    from bagnold.manifest import Verification

    intact = Verification(Path("run"), manifest_found=True, checked=3)
    report = AuditReport(Path("run"), intact, comparison="statistical")
    report.observables = [judge_equivalence("bulk_phi", (0.58, 1e-4, 50), (0.5801, 1e-4, 50)),
                          judge_equivalence("mean_vx", (2.0, 0.2, 40), (2.01, 0.2, 40)),
                          Comparison("stress_ratio", None, None, note="no bulk region")]
    _judge_observables(report)
    assert report.reproduced is None and report.exit_code == 3
    assert report.lines()[-1] == "  verdict: INCONCLUSIVE"
    assert any("mean_vx neither shown equivalent" in p for p in report.problems)
    # one that differs decides, whatever else is undecided
    report = AuditReport(Path("run"), intact, comparison="statistical")
    report.observables = [judge_equivalence("bulk_phi", (0.58, 1e-4, 50), (0.60, 1e-4, 50)),
                          judge_equivalence("mean_vx", (2.0, 0.2, 40), (2.01, 0.2, 40))]
    _judge_observables(report)
    assert report.reproduced is False and report.exit_code == 1


def test_state_file_run_is_self_contained_and_audits_anywhere(tmp_path):
    first = tmp_path / "first"
    run_scene(small_chute(steps=200), first)
    state = tmp_path / "pile_state.csv"
    shutil.copy(first / "final_state.csv", state)
    scene = Scene.from_dict({
        "name": "from-state", "dimension": 3, "box": {"lx": 4.3, "ly": 3.7},
        "contact": {"law": laws.LINEAR.name}, "gravity": {"tilt_deg": 25.0},
        "init": {"state_file": str(state)},
        "run": {"dt": 1e-4, "steps": 200, "sample_every": 100}})
    second = tmp_path / "second"
    run_scene(scene, second)
    # the state is stored beside the scene, byte for byte, and scene.toml names it so
    assert (second / "initial_state.csv").read_bytes() == state.read_bytes()
    assert 'state_file = "initial_state.csv"' in (second / "scene.toml").read_text()
    manifest = json.loads((second / "manifest.json").read_text())
    assert manifest["initial_state"]["source"] == "state_file"
    assert manifest["initial_state"]["sha256"]
    moved = tmp_path / "moved"
    shutil.copytree(second, moved)
    state.unlink()  # the original is gone: the copy needs nothing outside itself
    report = audit_run(moved)
    assert report.exit_code == 0 and report.bitwise_identical, report.lines()
    # an edited stored state is an edit of the record
    (moved / "initial_state.csv").write_text((moved / "initial_state.csv").read_text()
                                             .replace("id,", "id,", 1) + "\n")
    assert audit_run(moved, verify_only=True).exit_code == 2


def test_scene_hash_follows_the_state_files_content_not_its_path(tmp_path):
    first = tmp_path / "first"
    run_scene(small_chute(steps=100), first)

    def scene_at(path: Path) -> Scene:
        return Scene.from_dict({
            "name": "from-state", "dimension": 3, "box": {"lx": 4.3, "ly": 3.7},
            "contact": {"law": laws.LINEAR.name}, "init": {"state_file": str(path)},
            "run": {"dt": 1e-4, "steps": 100}})

    a, b = tmp_path / "a.csv", tmp_path / "elsewhere" / "b.csv"
    b.parent.mkdir()
    shutil.copy(first / "final_state.csv", a)
    shutil.copy(first / "final_state.csv", b)
    assert scene_at(a).hash() == scene_at(b).hash()
    b.write_text(b.read_text().replace("\n1,", "\n1,", 1).rstrip("\n") + "\n\n")
    assert scene_at(a).hash() != scene_at(b).hash()


@pytest.mark.engines
def test_run_from_another_engine_reproduces_statistically_or_bitwise(tmp_path):
    if shutil.which("lmp") is None:
        pytest.skip("lammps is not installed ('lmp' not on PATH)")
    from bagnold.adapters import get_adapter

    out = tmp_path / "lammps-run"
    get_adapter("lammps").run_scene(small_chute(steps=2000), out)
    assert verify_manifest(out).ok
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["run"]["engine"] == "lammps" and "in.lammps" in manifest["files"]
    report = audit_run(copy_of(out, tmp_path))
    assert report.comparison == "statistical" and report.exit_code == 0, report.lines()
    assert "does not promise a bitwise rerun" in report.why
    np.testing.assert_equal(report.bitwise_identical, True)  # one rank, same binary
    assert "the rerun is in fact bitwise identical" in report.why
    # a 2000-step pour is not steady: its observables are shown, not judged statistically
    (vx,) = [c for c in report.observables if c.name == "mean_vx"]
    assert vx.agree is None and "for information" in vx.note, report.lines()
