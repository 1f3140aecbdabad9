"""The job runner cannot be poisoned (issue 17, item 5; the --workers bound of item 4): one
study per directory, a job is done only when its files verify, a fault is never final, a
copied study is self-contained, keys hash the content of input files, and the runner's own
files refuse links. Tiny reference jobs: 150 particles, a few thousand steps."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bagnold.adapters import ReferenceAdapter
from bagnold.manifest import verify_manifest
from bagnold.rundir import UnsafePathError, list_snapshots
from bagnold.scene import Scene
from bagnold.studies import runner
from bagnold.studies.runner import (
    FAILED,
    NOT_RUN,
    WORKERS_PER_CORE,
    Job,
    JobResult,
    RunPolicy,
    StudyLockedError,
    available_cores,
    job_keys,
    run_jobs,
    study_lock,
)
from tests.studies.test_runner import _scene  # the runner tests' tiny 2D pile

STATE_COLUMNS = ("x", "z", "vx", "vz", "wy")


def chain(root: Path, steps: int = 8000, chunk: int = 4000) -> list[Job]:
    """start -> a -> b, each from the previous one's final state."""
    jobs: list[Job] = []
    previous: Job | None = None
    for name, tilt in (("start", 24.0), ("a", 22.0), ("b", 20.0)):
        state = None if previous is None else previous.run_dir / "final_state.csv"
        job = Job(name, "reference", _scene(tilt, state, name), root / name,
                  RunPolicy(steps, chunk, 0, until_steady=False),
                  None if previous is None else previous.name, labels={"tilt_deg": tilt})
        jobs.append(job)
        previous = job
    return jobs


def _states(root: Path, names: tuple[str, ...] = ("start", "a", "b")) -> dict[str, bytes]:
    return {n: (root / n / "final_state.csv").read_bytes() for n in names}


def _same_rows(got: JobResult, want: JobResult) -> None:
    """The analysis rows of two runs of one job: equal but for timings, where it ran and
    how many steps its last invocation ran (a resumed job's part)."""
    skip = ("wall", "per_second", "run_dir", "steps_run")
    keys = [k for k in want.row if not any(s in k for s in skip)]
    assert keys and set(keys) <= set(got.row)
    for key in keys:
        a, b = got.row[key], want.row[key]
        if isinstance(b, float) and np.isnan(b):
            assert isinstance(a, float) and np.isnan(a), key
        else:
            assert a == b, key


def _all_verify(root: Path, names: tuple[str, ...] = ("start", "a", "b")) -> None:
    for name in names:
        verification = verify_manifest(root / name)
        assert verification.ok, (name, verification.messages())


# ---- one study per directory ------------------------------------------------------------------
_HOLDER = """
import sys, time
from bagnold.studies.runner import study_lock
with study_lock(sys.argv[1]):
    print("held", flush=True)
    sys.stdin.read()
"""


def test_a_second_study_into_the_same_directory_refuses_naming_the_holder(
        tmp_path: Path) -> None:
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path), "holder-mark"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(StudyLockedError) as refused:
            run_jobs(chain(tmp_path), workers=1)
        message = str(refused.value)
        assert f"process {holder.pid} " in message and "holder-mark" in message, message
        assert str(tmp_path) in message
        assert not (tmp_path / "start").exists()  # refused before anything was written
    finally:
        holder.communicate("", timeout=30)
    # released when its holder ends: the same study now runs
    assert [r.status for r in run_jobs(chain(tmp_path), workers=1)] == ["done"] * 3


def test_bagnold_study_refuses_a_locked_study_directory(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI holds the lock of OUT/<study>-<preset> for the whole study (all its rounds and
    tables): the issue's two identical ``bagnold study tilt --preset smoke`` at once."""
    import bagnold.studies
    from bagnold.cli import main

    def no_study(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the study ran")

    monkeypatch.setattr(bagnold.studies, "run_tilt_study", no_study)
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out / "tilt-smoke"),
                               "bagnold study tilt --preset smoke"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        code = main(["study", "tilt", "--preset", "smoke", "--out", str(out)])
    finally:
        holder.communicate("", timeout=30)
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"is in use by process {holder.pid} (" in err and "--preset smoke" in err, err


def test_the_lock_is_reentrant_in_one_process_and_released_after(tmp_path: Path) -> None:
    """A study of several rounds holds its directory across them (bagnold.studies.run_study)."""
    with study_lock(tmp_path):
        results = run_jobs(chain(tmp_path, steps=4000), workers=1)
        assert [r.status for r in results] == ["done"] * 3
    assert (tmp_path / ".lock").read_text() == ""  # no stale holder named
    with study_lock(tmp_path):
        pass


# ---- a job is done only when its files verify; a fault is never final -----------------------
def _failing_run_scene(fail_job: str, fail_at_target: int, exc: BaseException) -> Any:
    real = ReferenceAdapter.run_scene

    def run_scene(self: Any, scene: Scene, out_dir: Any, steps: int | None = None,
                  **kwargs: Any) -> Any:
        if Path(out_dir).name == fail_job and steps == fail_at_target:
            raise exc
        return real(self, scene, out_dir, steps=steps, **kwargs)

    return run_scene


def test_a_full_disk_then_a_rerun_ends_every_job_done_like_a_clean_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    faulted, clean = tmp_path / "faulted", tmp_path / "clean"
    # the pool's workers are forked from this process, so they inherit the patch
    monkeypatch.setattr(ReferenceAdapter, "run_scene", _failing_run_scene(
        "a", 8000, OSError(errno.ENOSPC, "No space left on device")))
    first = {r.name: r for r in run_jobs(chain(faulted), workers=1)}
    assert first["start"].status == "done"
    assert first["a"].status == FAILED and "No space left" in first["a"].reason
    assert first["b"].status == NOT_RUN
    monkeypatch.undo()

    again = {r.name: r for r in run_jobs(chain(faulted), workers=1)}
    assert {n: r.status for n, r in again.items()} == dict.fromkeys(again, "done")
    assert again["start"].skipped and not again["a"].skipped and not again["b"].skipped
    want = {r.name: r for r in run_jobs(chain(clean), workers=1)}
    assert _states(faulted) == _states(clean)  # bit for bit
    for name in want:
        _same_rows(again[name], want[name])
    _all_verify(faulted)
    assert not (faulted / "a" / "job_error.txt").exists()


def test_a_worker_killed_mid_job_is_not_final_and_the_study_goes_on(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = ReferenceAdapter.run_scene

    def run_scene(self: Any, scene: Scene, out_dir: Any, **kwargs: Any) -> Any:
        if Path(out_dir).name == "a" and kwargs.get("steps") == 8000:
            os.kill(os.getpid(), signal.SIGKILL)  # the OOM killer, say
        return real(self, scene, out_dir, **kwargs)

    monkeypatch.setattr(ReferenceAdapter, "run_scene", run_scene)
    first = {r.name: r for r in run_jobs(chain(tmp_path), workers=1)}
    assert first["a"].status == FAILED and "worker failed" in first["a"].reason
    assert first["b"].status == NOT_RUN  # run in a fresh pool, not refused by a broken one
    assert json.loads((tmp_path / "a" / "job.json").read_text())["status"] == "running"
    monkeypatch.undo()
    again = run_jobs(chain(tmp_path), workers=1)
    assert [(r.status, r.skipped) for r in again] == [("done", True), ("done", False),
                                                      ("done", False)]
    _all_verify(tmp_path)


_LIMITED = """
import resource, sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from studies.test_runner_trust import chain
from bagnold.studies.runner import run_jobs
resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))  # like `ulimit -f`
run_jobs(chain(Path({root!r})), workers=1)
"""


def test_ulimit_f_then_a_rerun_leaves_no_job_not_run(tmp_path: Path) -> None:
    """The issue's fault: files above a size limit cannot be written (EFBIG), so the first
    job fails and those after it are not run; a rerun without the limit runs them all."""
    faulted, clean = tmp_path / "faulted", tmp_path / "clean"
    script = _LIMITED.format(tests=str(Path(__file__).resolve().parents[1]),
                             root=str(faulted), limit=30_000)
    subprocess.run([sys.executable, "-c", script], timeout=300, capture_output=True)
    statuses = {n: json.loads((faulted / n / "job.json").read_text())["status"]
                for n in ("start", "a", "b")}
    assert statuses == {"start": FAILED, "a": NOT_RUN, "b": NOT_RUN}, statuses

    again = run_jobs(chain(faulted), workers=1)
    assert [(r.status, r.skipped) for r in again] == [("done", False)] * 3
    run_jobs(chain(clean), workers=1)
    assert _states(faulted) == _states(clean)
    _all_verify(faulted)


def _empty_series_and_delete_snapshots(run_dir: Path) -> None:
    (run_dir / "series.csv").write_text("")
    for snap in list_snapshots(run_dir):
        snap.unlink()


def _edit_bulk(run_dir: Path) -> None:
    bulk = json.loads((run_dir / "bulk.json").read_text())
    bulk["edited"] = True
    (run_dir / "bulk.json").write_text(json.dumps(bulk))


def _forge_snapshot(run_dir: Path) -> None:
    last = list_snapshots(run_dir)[-1]
    shutil.copyfile(last, last.with_name("snapshot_0000009000.npz"))


@pytest.mark.parametrize("damage", [_empty_series_and_delete_snapshots, _edit_bulk,
                                    _forge_snapshot])
def test_a_finished_job_whose_files_changed_runs_again_and_so_do_its_dependents(
        tmp_path: Path, damage: Any) -> None:
    first = run_jobs(chain(tmp_path), workers=1)
    before = _states(tmp_path)
    assert all(r.skipped for r in run_jobs(chain(tmp_path), workers=1))  # intact: skipped
    damage(tmp_path / "a")
    again = {r.name: r for r in run_jobs(chain(tmp_path), workers=1)}
    assert again["start"].skipped
    assert not again["a"].skipped and not again["b"].skipped  # b from a's verified state
    assert all(r.status == "done" for r in again.values())
    assert _states(tmp_path) == before
    for result in first:
        _same_rows(again[result.name], result)
    _all_verify(tmp_path)
    assert all(r.skipped for r in run_jobs(chain(tmp_path), workers=1))


def _skip_everything_after_start(jobs: list[Job]) -> list[Job]:
    regimes = frozenset({"transient", "accelerating", "steady", "stopped"})
    return [jobs[0], Job(**{**jobs[1].__dict__, "skip_after": regimes}), jobs[2]]


def test_a_not_run_job_checks_what_it_passes_on(tmp_path: Path) -> None:
    jobs = _skip_everything_after_start(chain(tmp_path, steps=4000))
    first = run_jobs(jobs, workers=1)
    assert [r.status for r in first] == ["done", NOT_RUN, "done"]
    record = json.loads((tmp_path / "a" / "job.json").read_text())
    assert set(record["passes_on"]) == {"final_state.csv"}
    again = run_jobs(jobs, workers=1)
    assert all(r.skipped for r in again)  # nothing changed: nothing runs

    start_state = (tmp_path / "start" / "final_state.csv").read_bytes()
    (tmp_path / "a" / "final_state.csv").write_bytes(start_state.replace(b"0", b"1", 40))
    third = {r.name: r for r in run_jobs(jobs, workers=1)}
    assert third["a"].status == NOT_RUN and not third["a"].skipped
    assert (tmp_path / "a" / "final_state.csv").read_bytes() == start_state
    assert third["b"].status == "done" and not third["b"].skipped
    assert (tmp_path / "b" / "final_state.csv").read_bytes() == _states(tmp_path)["b"]


# ---- a copied study is self-contained ---------------------------------------------------------
def test_a_copied_study_reads_only_its_own_files(tmp_path: Path) -> None:
    original, copy = tmp_path / "original", tmp_path / "copy"
    run_jobs(chain(original), workers=1)
    want = _states(original)
    record = json.loads((original / "a" / "job.json").read_text())
    assert record["result"]["run_dir"] == "a" and record["result"]["state_dir"] == "a"
    shutil.copytree(original, copy, symlinks=True)
    shutil.rmtree(original)

    again = run_jobs(chain(copy), workers=1)
    assert all(r.skipped and r.status == "done" for r in again)
    assert all(r.run_dir == str(copy / r.name) and r.state_dir == r.run_dir for r in again)
    (copy / "b" / "job.json").unlink()  # force b to run again: from the copy's a
    by_name = {r.name: r for r in run_jobs(chain(copy), workers=1)}
    assert by_name["b"].status == "done" and not by_name["b"].skipped, by_name["b"].reason
    assert _states(copy) == want
    assert not original.exists()


# ---- keys hash the content of input files -----------------------------------------------------
def _state_file_job(state_file: Path, run_dir: Path) -> Job:
    return Job("from-file", "reference", _scene(21.0, state_file, "from-file"), run_dir,
               RunPolicy(2000, 2000, 0, until_steady=False))


def test_the_key_hashes_the_state_files_content_not_its_path(tmp_path: Path) -> None:
    run_jobs(chain(tmp_path / "seed", steps=2000, chunk=2000)[:1], workers=1)
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    here = inputs / "state.csv"
    shutil.copyfile(tmp_path / "seed" / "start" / "final_state.csv", here)
    study = tmp_path / "study"
    first = run_jobs([_state_file_job(here, study / "job")], workers=1)
    assert first[0].status == "done" and not first[0].skipped
    key = first[0].key

    moved = inputs / "moved" / "renamed.csv"
    moved.parent.mkdir()
    here.rename(moved)  # the same content elsewhere: the same key, still done
    assert job_keys([_state_file_job(moved, study / "job")])["from-file"] == key
    assert run_jobs([_state_file_job(moved, study / "job")], workers=1)[0].skipped

    lines = moved.read_text().splitlines()
    header, row = lines[0].split(","), lines[1].split(",")
    column = header.index("vx")
    row[column] = repr(float(row[column]) + 0.25)
    moved.write_text("\n".join([lines[0], ",".join(row), *lines[2:]]) + "\n")
    changed = run_jobs([_state_file_job(moved, study / "job")], workers=1)
    assert changed[0].key != key and not changed[0].skipped and changed[0].status == "done"


def test_a_fifo_as_state_file_is_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "state.csv"
    os.mkfifo(fifo)
    with pytest.raises(UnsafePathError, match=r"state_file.*FIFO"):
        job_keys([_state_file_job(fifo, tmp_path / "job")])


# ---- --workers is bounded -------------------------------------------------------------------
def test_workers_are_bounded_by_the_cores(tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    def no_pool(*args: Any) -> Any:
        raise AssertionError("a pool was started")

    monkeypatch.setattr(runner, "_executor", no_pool)
    limit = WORKERS_PER_CORE * available_cores()
    for workers in (10_000, limit + 1, 0, -3):
        with pytest.raises(ValueError, match=rf"^workers = {workers}: must be in "
                                             rf"\[1, {limit}\]"):
            run_jobs(chain(tmp_path), workers=workers)
    assert not any(tmp_path.iterdir())


def test_the_cli_refuses_a_huge_workers_count(capsys: pytest.CaptureFixture[str],
                                              monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path) -> None:
    import bagnold.studies
    from bagnold.cli import main

    def no_study(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the study was started")

    monkeypatch.setattr(bagnold.studies, "run_study", no_study)
    limit = WORKERS_PER_CORE * available_cores()
    code = main(["study", "tilt", "--workers", "10000", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert f"--workers = 10000: must be in [1, {limit}]" in err, err
    assert not (tmp_path / "out").exists()


# ---- the runner's own files refuse links --------------------------------------------------------
def test_a_run_directory_that_is_a_link_is_refused(tmp_path: Path) -> None:
    study, outside = tmp_path / "study", tmp_path / "outside"
    study.mkdir()
    outside.mkdir()
    (study / "start").symlink_to(outside, target_is_directory=True)
    results = run_jobs(chain(study), workers=1)
    assert results[0].status == FAILED and str(study / "start") in results[0].reason
    assert "symbolic link" in results[0].reason
    assert [r.status for r in results[1:]] == [NOT_RUN, NOT_RUN]
    assert not any(outside.iterdir())  # nothing written through the link


def test_job_files_that_are_links_are_never_written_through(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study, outside = tmp_path / "study", tmp_path / "outside.txt"
    outside.write_text("precious\n")
    run_jobs(chain(study, steps=4000), workers=1)
    (study / "a" / "job.json").unlink()
    (study / "a" / "job.json").symlink_to(outside)
    results = {r.name: r for r in run_jobs(chain(study, steps=4000), workers=1)}
    assert results["a"].status == FAILED and "job.json" in results["a"].reason
    assert "symbolic link" in results["a"].reason
    assert outside.read_text() == "precious\n"

    (study / "a" / "job.json").unlink()
    (study / "a" / "job_error.txt").symlink_to(outside)
    monkeypatch.setattr(ReferenceAdapter, "run_scene", _failing_run_scene(
        "a", 4000, RuntimeError("the engine blew up")))
    results = {r.name: r for r in run_jobs(chain(study, steps=4000), workers=1)}
    assert results["a"].status == FAILED and "job_error.txt" in results["a"].reason
    assert outside.read_text() == "precious\n"


def test_done_records_name_paths_relative_to_the_study(tmp_path: Path) -> None:
    run_jobs(chain(tmp_path / "s", steps=2000, chunk=2000), workers=1)
    text = (tmp_path / "s" / "b" / "job.json").read_text()
    assert str(tmp_path) not in text
    record = json.loads(text)
    assert record["status"] == "done" and record["result"]["run_dir"] == "b"
    assert record["input_sha256"] == hashlib.sha256(
        (tmp_path / "s" / "a" / "final_state.csv").read_bytes()).hexdigest()
