"""A run directory from someone else is untrusted input (docs/security.md).

Each test is one case of the security issue: a link, FIFO or outside path in a received run
directory is refused and never followed; audit fails on tampering and passes honest chunked or
resumed runs; every engine invocation has a bound.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from bagnold.audit import verify_manifest
from bagnold.audit.rerun import audit_run
from bagnold.cli import main
from bagnold.reference_engine import run_scene
from bagnold.rundir import (
    Snapshot,
    UnsafePathError,
    list_snapshots,
    member_path,
    truncate_after,
)
from bagnold.scene import Scene, SceneError, laws


def small_chute(steps: int = 600, name: str = "secure-chute") -> Scene:
    return Scene.from_dict({
        "name": name, "dimension": 3, "seed": 5, "box": {"lx": 4.3, "ly": 3.7},
        "contact": {"law": laws.LINEAR.name}, "gravity": {"tilt_deg": 25.0},
        "bottom": {"kind": "rough-rcp", "thickness": 1.5},
        "fill": {"count": 40, "packing_fraction": 0.35},
        "run": {"dt": 1e-4, "steps": steps, "sample_every": 100, "series_every": 50,
                "checkpoint_every": 100}})


@pytest.fixture(scope="module")
def honest_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("secure") / "run"
    run_scene(small_chute(), out)
    return out


def received(run: Path, tmp_path: Path, name: str = "received") -> Path:
    target = tmp_path / name
    shutil.copytree(run, target)
    return target


# ---- links and FIFOs are refused, never followed ---------------------------------------------
def test_resume_refuses_a_series_link_and_leaves_its_target_alone(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    outside = tmp_path / "outside.txt"
    outside.write_text("precious\n")
    (run / "series.csv").unlink()
    (run / "series.csv").symlink_to(outside)
    with pytest.raises(UnsafePathError, match="series.csv is a symbolic link"):
        run_scene(small_chute(), run, steps=800, resume=True)
    assert outside.read_text() == "precious\n"
    assert main(["run", "--resume", str(run), "--steps", "800", "--quiet"]) == 2
    assert outside.read_text() == "precious\n"


def test_overwrite_refuses_a_snapshots_link_and_deletes_nothing_outside(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    outside = tmp_path / "elsewhere"
    shutil.move(str(run / "snapshots"), outside)
    (run / "snapshots").symlink_to(outside)
    before = sorted(p.name for p in outside.iterdir())
    assert before
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(small_chute().to_toml())
    assert main(["run", str(scene_file), "--out", str(run), "--overwrite", "--quiet"]) == 2
    assert sorted(p.name for p in outside.iterdir()) == before
    with pytest.raises(UnsafePathError, match="snapshots is a symbolic link"):
        list_snapshots(run)


def test_member_path_refuses_escapes_links_and_fifos(tmp_path):
    (tmp_path / "real.txt").write_text("x")
    assert member_path(tmp_path, "real.txt") == tmp_path / "real.txt"
    for bad in ("../outside.txt", "/etc/hostname", "a/../b", "", "a//b", "a\\b", "x\ny"):
        with pytest.raises(UnsafePathError):
            member_path(tmp_path, bad)
    (tmp_path / "link").symlink_to(tmp_path / "real.txt")
    with pytest.raises(UnsafePathError, match="symbolic link"):
        member_path(tmp_path, "link")
    os.mkfifo(tmp_path / "pipe")
    with pytest.raises(UnsafePathError, match="FIFO"):
        member_path(tmp_path, "pipe")


def test_a_fifo_as_state_file_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "state.csv"
    os.mkfifo(fifo)
    scene = Scene.from_dict({
        "name": "fifo-state", "dimension": 3, "box": {"lx": 4.3, "ly": 3.7},
        "init": {"state_file": str(fifo)}, "run": {"dt": 1e-4, "steps": 10}})
    t0 = time.perf_counter()
    with pytest.raises((ValueError, SceneError), match="not a regular file"):
        run_scene(scene, tmp_path / "run")
    assert time.perf_counter() - t0 < 30
    assert scene.hash()  # hashing the scene never opens the FIFO either


# ---- audit vouches for nothing outside, and nothing tampered ---------------------------------
def _edit_manifest(run: Path, edit) -> None:
    path = run / "manifest.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_manifest_entries_outside_the_run_are_never_vouched_for(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    (tmp_path / "outside.txt").write_text("outside\n")

    def add_outside(data):
        for name in ("../outside.txt", "/etc/hostname"):
            data["files"][name] = {"sha256": "0" * 64, "bytes": 1}

    _edit_manifest(run, add_outside)
    verification = verify_manifest(run)
    assert not verification.ok
    assert len([u for u in verification.unsafe if "outside the run" in u]) == 2
    assert verification.checked == len(json.loads((honest_run / "manifest.json")
                                                  .read_text())["files"])
    assert audit_run(run, verify_only=True).exit_code == 2


def test_an_edited_file_whose_entry_was_deleted_fails(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    (run / "final_state.csv").write_text((run / "final_state.csv").read_text() + "\n")
    _edit_manifest(run, lambda data: data["files"].pop("final_state.csv"))
    verification = verify_manifest(run)
    assert not verification.ok and verification.added == ["final_state.csv"]
    assert main(["audit", "--verify-only", str(run)]) == 2


def test_a_forged_extra_snapshot_fails(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    last = Snapshot.load(list_snapshots(run)[-1])
    forged = Snapshot(**{**last.__dict__, "step": last.step + 100,
                         "velocities": last.velocities * 2.0})
    forged.save(run / "snapshots" / f"snapshot_{forged.step:010d}.npz")
    verification = verify_manifest(run)
    assert not verification.ok
    assert verification.added == [f"snapshots/snapshot_{forged.step:010d}.npz"]


def test_a_file_replaced_by_a_link_fails(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    copy = tmp_path / "kept_final_state.csv"
    shutil.move(str(run / "final_state.csv"), copy)
    (run / "final_state.csv").symlink_to(copy)  # same bytes, through a link
    verification = verify_manifest(run)
    assert not verification.ok and any("final_state.csv" in u for u in verification.unsafe)
    assert verification.missing == []  # said as a link, not as missing


def test_a_recorded_setting_that_cannot_be_valid_fails(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    summary = json.loads((run / "summary.json").read_text())
    summary["threads"] = -1
    summary["provenance"]["threads"] = -1
    (run / "summary.json").write_text(json.dumps(summary))
    _edit_manifest(run, lambda data: data["provenance"].update(threads=-1))
    # re-record the summary's hash, as a careful forger would: the setting itself must fail
    from bagnold.manifest import sha256_of

    _edit_manifest(run, lambda data: data["files"].update({"summary.json": {
        "sha256": sha256_of(run / "summary.json"),
        "bytes": (run / "summary.json").stat().st_size}}))
    assert verify_manifest(run).ok
    report = audit_run(run)
    assert report.exit_code == 2 and report.comparison == "none"
    assert any("threads = -1" in line for line in report.invalid)
    assert "RECORDED SETTINGS INVALID" in "\n".join(report.lines())


@pytest.mark.parametrize("manifest", [
    {"files": ["series.csv"]},
    {"files": {"series.csv": {"sha256": "ab"}}},
    {"files": {"series.csv": {"sha256": "ab", "bytes": "12"}}},
    {"files": {}, "written_later": "job.json"},
    [1, 2, 3],
])
def test_a_malformed_manifest_is_a_message_not_a_traceback(honest_run, tmp_path, manifest,
                                                           capsys):
    run = received(honest_run, tmp_path)
    (run / "manifest.json").write_text(json.dumps(manifest))
    assert main(["audit", str(run)]) == 2
    out = capsys.readouterr().out
    assert "is not a readable manifest" in out and "Traceback" not in out


def test_not_json_manifest(honest_run, tmp_path, capsys):
    run = received(honest_run, tmp_path)
    (run / "manifest.json").write_text("{not json")
    assert main(["audit", "--verify-only", str(run)]) == 2
    assert "not valid JSON" in capsys.readouterr().out


# ---- audit is right on honest runs -----------------------------------------------------------
def test_files_written_after_the_run_as_declared_do_not_fail_it(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    (run / "job.json").write_text(json.dumps({"status": "done"}))
    (run / "job.json").write_text(json.dumps({"status": "done", "again": True}))
    (run / "bulk.json").write_text("{}")
    verification = verify_manifest(run)
    assert verification.ok, verification.messages()
    assert verification.written_later == ["bulk.json", "job.json"]


def test_a_chunked_run_reproduces_bitwise(tmp_path):
    run = tmp_path / "chunked"
    scene = small_chute(steps=650)
    for total in (250, 500, 650):  # as the study runner does: chunk after chunk
        run_scene(scene, run, steps=total, resume=total > 250)
    report = audit_run(run)
    assert report.exit_code == 0 and report.bitwise_identical, report.lines()


def test_a_run_resumed_after_a_crash_reproduces_bitwise(tmp_path):
    run = tmp_path / "crashed"
    scene = small_chute(steps=600)
    run_scene(scene, run, steps=600)
    whole = (run / "series.csv").read_bytes()
    # what a kill -9 at step 430 leaves: rows and snapshots beyond the checkpoint at 400
    truncate_after(run, 400)
    (run / "series.csv").write_bytes((run / "series.csv").read_bytes() + b"450,0.045,1")
    summary = json.loads((run / "summary.json").read_text())
    summary["invocations"] = [{"first_step": 0, "last_step": 400, "start": "fresh"}]
    (run / "summary.json").write_text(json.dumps(summary))
    from bagnold.reference_engine import ReferenceEngine

    engine = ReferenceEngine(scene)
    engine.step(400)
    engine.save_checkpoint(run / "checkpoint.npz")
    run_scene(scene, run, steps=600, resume=True)
    assert b"\r\n" in whole and (run / "series.csv").read_bytes() == whole  # one line ending
    report = audit_run(run)
    assert report.exit_code == 0 and report.bitwise_identical, report.lines()


# ---- limits ----------------------------------------------------------------------------------
def test_a_huge_recorded_step_count_needs_max_steps(honest_run, tmp_path):
    run = received(honest_run, tmp_path)
    from bagnold.manifest import sha256_of

    summary = json.loads((run / "summary.json").read_text())
    summary["steps"] = 2_000_000_000
    summary["invocations"][-1]["last_step"] = 2_000_000_000
    (run / "summary.json").write_text(json.dumps(summary))
    _edit_manifest(run, lambda data: (data["run"].update(steps=2_000_000_000), data["files"]
                                      .update({"summary.json": {
                                          "sha256": sha256_of(run / "summary.json"),
                                          "bytes": (run / "summary.json").stat().st_size}})))
    t0 = time.perf_counter()
    report = audit_run(run)
    assert time.perf_counter() - t0 < 30
    assert report.exit_code == 3
    assert any("--max-steps 2000000000" in p for p in report.problems), report.lines()


def test_the_reference_engine_stops_at_its_timeout_and_keeps_its_checkpoint(tmp_path):
    from bagnold.reference_engine import RunTimeout

    scene = small_chute(steps=10_000_000)
    with pytest.raises(RunTimeout, match="timeout of 0.5 s"):
        run_scene(scene, tmp_path / "slow", timeout=0.5)
    failure = json.loads((tmp_path / "slow" / "failure.json").read_text())
    assert failure["checkpoint_step"] and failure["checkpoint_step"] < 10_000_000


HANGING_ENGINE = textwrap.dedent("""\
    #!/bin/sh
    # answers the version probe, then hangs like a deadlocked engine
    case "$*" in *-h*|*help*) echo "LAMMPS (29 Sep 2021 - Update 2)"; exit 0;; esac
    echo $$ > "{pidfile}"
    exec sleep 600
    """)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    status = Path(f"/proc/{pid}/status")
    return not (status.exists() and "State:\tZ" in status.read_text())


def hanging_engine(tmp_path: Path) -> tuple[Path, Path]:
    """(executable, the file it writes its pid into)."""
    pidfile = tmp_path / "engine.pid"
    exe = tmp_path / "hang.sh"
    exe.write_text(HANGING_ENGINE.format(pidfile=pidfile))
    exe.chmod(0o755)
    return exe, pidfile


@pytest.mark.skipif(sys.platform != "linux", reason="process groups and /proc: Linux")
def test_check_stops_a_hanging_engine_and_leaves_no_orphan(tmp_path):
    exe, pidfile = hanging_engine(tmp_path)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "bagnold", "check", "--engine", "lammps",
                           "--executable", str(exe), "--timeout", "2", "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert time.perf_counter() - t0 < 240
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "timeout of 2" in proc.stdout + proc.stderr
    pid = int(pidfile.read_text())
    assert not _alive(pid)


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG: Linux")
def test_an_engine_does_not_outlive_a_killed_bagnold(tmp_path):
    exe, pidfile = hanging_engine(tmp_path)
    bagnold = subprocess.Popen([sys.executable, "-m", "bagnold", "check", "--engine", "lammps",
                                "--executable", str(exe), "--quiet"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not pidfile.exists() and time.time() < deadline:
        time.sleep(0.1)
    assert pidfile.exists(), "the engine never started"
    time.sleep(0.3)
    pid = int(pidfile.read_text())
    assert _alive(pid)
    bagnold.kill()  # SIGKILL: bagnold cannot clean up; the kernel's death signal does
    bagnold.wait()
    deadline = time.time() + 20
    while _alive(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not _alive(pid)


def test_default_timeout_grows_with_the_work():
    from bagnold.adapters.base import TIMEOUT_FLOOR, default_timeout

    assert default_timeout(1, 0) == TIMEOUT_FLOOR
    small, large = default_timeout(1000, 10_000), default_timeout(1000, 1_000_000)
    assert TIMEOUT_FLOOR < small < large
    # a tenth of the slowest engine measured here (YADE, 0.85 M particle-steps/s)
    assert large - TIMEOUT_FLOOR == pytest.approx(1e9 / 0.85e5)
    assert np.isfinite(large)


# ---- a whole study's run directories audit clean -----------------------------------------
@pytest.mark.slow
def test_every_job_directory_of_a_smoke_study_audits_clean_and_bitwise(tmp_path):
    from bagnold.studies import run_study

    study = run_study("tilt", "smoke", tmp_path, engines=[], workers=2)
    audited = 0
    for job_file in sorted(study.rglob("job.json")):
        record = json.loads(job_file.read_text())
        if record["status"] != "done":  # not-run jobs hold a passed-on state, not a run
            assert record["status"] in ("not-run", "unsupported"), record["status"]
            continue
        report = audit_run(job_file.parent)
        assert report.exit_code == 0, "\n".join(report.lines())
        assert report.comparison == "bitwise" and report.bitwise_identical
        audited += 1
    assert audited >= 3
