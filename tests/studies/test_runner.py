"""The job runner: content keys, dependency chains, skip of finished jobs, resume of an
interrupted one (bit for bit on the reference engine), and the Dask path equal to the pool."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bagnold.reference_engine import run_scene
from bagnold.rundir import read_state_csv, read_summary
from bagnold.scene import Scene
from bagnold.scene.generate import read_state_file
from bagnold.studies.runner import NOT_RUN, Job, RunPolicy, job_keys, run_jobs


def _scene(tilt: float, state_file: Path | None, name: str) -> Scene:
    data = {
        "name": name, "dimension": 2, "seed": 3, "box": {"lx": 20.0},
        "gravity": {"tilt_deg": tilt},
        "contact": {"law": "linear", "tau_n": 8.375e-5},
        "run": {"dt": 1e-4, "steps": 1, "sample_every": 2000, "series_every": 500,
                "checkpoint_every": 2000},
    }
    if state_file is None:
        data |= {"bottom": {"kind": "regular-array", "diameter": 2.0}, "fill": {"count": 150}}
    else:
        data["init"] = {"state_file": str(state_file)}
    return Scene.from_dict(data)


def chain(root: Path, steps: int = 12000, chunk: int = 4000) -> list[Job]:
    """start -> a -> b: three reference jobs, each from the previous one's final state."""
    jobs: list[Job] = []
    previous: Job | None = None
    for name, tilt in (("start", 24.0), ("a", 22.0), ("b", 20.0)):
        run_dir = root / name
        state = None if previous is None else previous.run_dir / "final_state.csv"
        policy = RunPolicy(steps, chunk, 0, until_steady=False)
        job = Job(name, "reference", _scene(tilt, state, name), run_dir, policy,
                  None if previous is None else previous.name, labels={"tilt_deg": tilt})
        jobs.append(job)
        previous = job
    return jobs


def test_keys_depend_on_content_and_on_the_dependency(tmp_path: Path) -> None:
    jobs = chain(tmp_path)
    keys = job_keys(jobs, versions={"reference": "v"})
    assert len(set(keys.values())) == 3
    longer = chain(tmp_path, steps=16000)
    keys_longer = job_keys(longer, versions={"reference": "v"})
    # a longer start changes every key downstream of it
    assert all(keys_longer[n] != keys[n] for n in keys)
    assert job_keys(chain(tmp_path), versions={"reference": "v"}) == keys
    assert job_keys(jobs, versions={"reference": "w"}) != keys  # engine version is content


def test_a_rerun_skips_finished_jobs(tmp_path: Path) -> None:
    first = run_jobs(chain(tmp_path), workers=1)
    assert [r.status for r in first] == ["done"] * 3 and not any(r.skipped for r in first)
    stamps = {r.name: (Path(r.run_dir) / "final_state.csv").stat().st_mtime_ns for r in first}
    again = run_jobs(chain(tmp_path), workers=1)
    assert all(r.skipped for r in again)
    assert stamps == {r.name: (Path(r.run_dir) / "final_state.csv").stat().st_mtime_ns
                      for r in again}
    # the continuation really started from its dependency's end state
    assert ((tmp_path / "b" / "initial_state.csv").read_bytes()
            == (tmp_path / "a" / "final_state.csv").read_bytes())
    assert 'state_file = "initial_state.csv"' in (tmp_path / "b" / "scene.toml").read_text()


_DRIVER = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from studies.test_runner import chain
from bagnold.studies.runner import run_jobs
run_jobs(chain(Path({root!r}), steps=24000, chunk=6000), workers=1)
"""


@pytest.mark.slow
def test_killed_study_resumes_without_recomputing_and_bit_for_bit(tmp_path: Path) -> None:
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    script = _DRIVER.format(tests=str(Path(__file__).resolve().parents[1]), root=str(killed))
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True,
                            stderr=subprocess.DEVNULL)
    # kill -9 once the first job is done and the second has written a checkpoint
    deadline = time.time() + 240
    while time.time() < deadline:
        first_done = (killed / "start" / "job.json").exists() and json.loads(
            (killed / "start" / "job.json").read_text())["status"] == "done"
        if first_done and (killed / "a" / "checkpoint.npz").exists():
            break
        time.sleep(0.05)
    else:
        pytest.fail("the study never reached its second job")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert json.loads((killed / "a" / "job.json").read_text())["status"] == "running"
    start_stamp = (killed / "start" / "final_state.csv").stat().st_mtime_ns

    resumed = run_jobs(chain(killed, steps=24000, chunk=6000), workers=1)
    by_name = {r.name: r for r in resumed}
    assert by_name["start"].skipped and not by_name["a"].skipped
    assert (killed / "start" / "final_state.csv").stat().st_mtime_ns == start_stamp
    starts = [inv["start"] for inv in read_summary(killed / "a")["invocations"]]
    assert "checkpoint" in starts  # resumed, not restarted
    run_jobs(chain(whole, steps=24000, chunk=6000), workers=1)
    for name in ("a", "b"):  # the reference engine resumes bit for bit
        got, want = (read_state_csv(d / name / "final_state.csv") for d in (killed, whole))
        for column in ("x", "z", "vx", "vz", "wy"):
            assert np.array_equal(got[column], want[column]), (name, column)


@pytest.mark.parametrize("killed_at", [2000, 4000])  # inside the first chunk; at its end
def test_a_job_killed_inside_its_first_chunk_resumes_from_its_checkpoint(
        tmp_path: Path, killed_at: int) -> None:
    """The state ``kill -9`` leaves, made deterministically: a checkpoint but no summary
    yet, a job.json saying running, and a snapshot's temporary file half written. At a
    chunk's end the resumed job takes the decision the uninterrupted one took there."""
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    jobs = chain(killed, steps=8000, chunk=4000)
    run_jobs(jobs[:1], workers=1)
    a = jobs[1]
    run_scene(a.scene, a.run_dir, steps=killed_at,
              state=read_state_file(killed / "start" / "final_state.csv"))
    (a.run_dir / "summary.json").unlink()
    (a.run_dir / "final_state.csv").unlink()
    (a.run_dir / "snapshots" / "snapshot_0000004000.tmp.npz").write_bytes(b"PK\x03 cut")
    key = job_keys(jobs)["a"]
    (a.run_dir / "job.json").write_text(json.dumps({"key": key, "status": "running"}))

    resumed = {r.name: r for r in run_jobs(jobs, workers=1)}
    assert resumed["a"].status == "done", resumed["a"].reason
    invocations = read_summary(a.run_dir)["invocations"]
    starts = [inv["start"] for inv in invocations]
    assert starts[0] == "checkpoint"  # continued from the checkpoint, not restarted
    # its wall time is this invocation's, so are the steps it counts towards throughput
    first = int(invocations[0]["first_step"])
    assert 0 < first < resumed["a"].steps
    assert resumed["a"].row["steps_run"] == resumed["a"].steps - first
    assert resumed["b"].row["steps_run"] == resumed["b"].steps  # ran whole here
    assert not list((a.run_dir / "snapshots").glob("*.tmp*"))
    run_jobs(chain(whole, steps=8000, chunk=4000), workers=1)
    for name in ("a", "b"):
        got, want = (read_state_csv(d / name / "final_state.csv") for d in (killed, whole))
        for column in ("x", "z", "vx", "vz", "wy"):
            assert np.array_equal(got[column], want[column]), (name, column)


def test_jobs_below_a_stopped_angle_are_not_run_but_pass_the_state_on(tmp_path: Path) -> None:
    jobs = chain(tmp_path, steps=4000, chunk=4000)
    # pretend the start "stopped": everything after it is skipped, the state passed along
    jobs[1] = Job(**{**jobs[1].__dict__, "skip_after": frozenset({"transient",
                                                                    "accelerating",
                                                                    "steady", "stopped"})})
    results = run_jobs(jobs, workers=2)
    assert results[0].status == "done"
    assert results[1].status == NOT_RUN and "start ended" in results[1].reason
    assert np.array_equal(read_state_csv(tmp_path / "a" / "final_state.csv")["x"],
                          read_state_csv(tmp_path / "start" / "final_state.csv")["x"])
    assert results[2].status == "done"  # b runs, from start's state (a passed it on)
    assert ((tmp_path / "b" / "initial_state.csv").read_bytes()
            == (tmp_path / "a" / "final_state.csv").read_bytes())


def test_unknown_dependency_and_bad_policy_are_refused(tmp_path: Path) -> None:
    job = chain(tmp_path)[1]
    with pytest.raises(ValueError, match="depends on 'start'"):
        run_jobs([job], workers=1)
    with pytest.raises(ValueError, match="chunk_steps = 0"):
        RunPolicy(100, 0)
    with pytest.raises(ValueError, match="min_steps = 200"):
        RunPolicy(100, 10, 200)


@pytest.mark.slow
def test_dask_local_cluster_runs_the_smoke_preset_like_the_process_pool(tmp_path: Path) -> None:
    """The tilt study's smoke preset on a Dask LocalCluster gives the local pool's results."""
    import distributed  # noqa: F401  (in the test extra: a missing one fails, not skips)
    import pandas as pd

    from bagnold.studies.tilt import run_tilt_study

    tables = {}
    for name, dask in (("pool", None), ("dask", "local")):
        study = run_tilt_study("smoke", tmp_path / name, engines=[], workers=2,
                               dask_address=dask)
        table = pd.read_csv(study / "results.csv")
        tables[name] = table.sort_values(["system", "law", "sweep", "tilt_deg"]).reset_index(
            drop=True)
    pool, dask = tables["pool"], tables["dask"]
    assert len(pool) == len(dask) > 0
    assert list(pool["regime"].fillna("")) == list(dask["regime"].fillna(""))
    for column in ("phi", "mean_vx", "stress_ratio", "steps"):
        assert np.array_equal(pool[column].to_numpy(float), dask[column].to_numpy(float),
                              equal_nan=True), column


@pytest.mark.slow
def test_ctrl_c_stops_a_study_in_one_line_and_the_same_command_resumes(tmp_path: Path) -> None:
    command = [sys.executable, "-m", "bagnold.cli", "study", "tilt", "--preset", "smoke",
               "--out", "out", "--workers", "2", "--engines", "reference"]
    # a terminal's Ctrl-C: SIGINT to the whole process group, workers included, with the
    # default disposition (a background test runner may have inherited it ignored)
    proc = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    study = tmp_path / "out" / "tilt-smoke"
    deadline = time.time() + 120
    while not any((f.parent / "checkpoint.npz").exists()
                  and '"running"' in f.read_text() for f in study.rglob("job.json")):
        assert time.time() < deadline and proc.poll() is None, "no job was ever in flight"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "run the same command again to resume" in err.strip().splitlines()[-1]
    statuses = [json.loads(f.read_text())["status"] for f in study.rglob("job.json")]
    assert "failed" not in statuses  # an interrupted job is not a result

    again = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    statuses = [json.loads(f.read_text())["status"] for f in study.rglob("job.json")]
    assert set(statuses) <= {"done", NOT_RUN}, statuses
