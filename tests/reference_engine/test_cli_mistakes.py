"""A user's mistake on the command line gets one message (exit 2) naming the file, key or
option and what is allowed, never a traceback; nothing wrong is silently accepted; nothing of
a run is lost or mixed (existing run directories, the user's scene file, relative state
files, Ctrl-C, a full disk)."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bagnold.cli import main
from bagnold.rundir import FINAL_STATE_COLUMNS, list_snapshots

SCENE = """
name = "mistakes"
dimension = 2
seed = 3
[box]
lx = 12.0
[gravity]
tilt_deg = 24.0
[bottom]
kind = "regular-array"
diameter = 2.0
[fill]
count = 30
[run]
steps = 400
sample_every = 200
"""


def run_cli(*args: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Exit status and stderr of ``bagnold ARGS`` in process (an uncaught exception — a
    traceback — fails the test)."""
    code = main(list(args))
    return code, capsys.readouterr().err


def _default_sigint() -> None:
    # A test run started in the background of a non-interactive shell inherits SIGINT
    # ignored, and Python then installs no KeyboardInterrupt handler: give the CLI under test
    # the disposition a user's terminal gives it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def subprocess_cli(*args: str, cwd: Path, preexec_fn: Any = None,
                   **kwargs: object) -> subprocess.Popen[str]:
    def prepare() -> None:
        _default_sigint()
        if preexec_fn is not None:
            preexec_fn()

    return subprocess.Popen([sys.executable, "-m", "bagnold.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=prepare, **kwargs)  # type: ignore[call-overload]


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(SCENE)
    return path


@pytest.fixture
def finished(tmp_path: Path, scene: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    out = tmp_path / "run"
    code, err = run_cli("run", str(scene), "--out", str(out), "--quiet", capsys=capsys)
    assert code == 0, err
    return out


def assert_refused(code: int, err: str, *fragments: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    assert err.startswith("bagnold: error:"), err
    for fragment in fragments:
        assert fragment in err, (fragment, err)


# ---- the scene argument ---------------------------------------------------------------------
def test_scene_that_is_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = run_cli("run", str(tmp_path), "--out", str(tmp_path / "o"), capsys=capsys)
    assert_refused(code, err, str(tmp_path), "is a directory")


def test_scene_that_is_binary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    binary = tmp_path / "scene.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    code, err = run_cli("run", str(binary), "--out", str(tmp_path / "o"), capsys=capsys)
    assert_refused(code, err, str(binary), "not a text")


# ---- --out ----------------------------------------------------------------------------------
def test_out_that_is_a_file(tmp_path: Path, scene: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "afile"
    target.write_text("mine")
    code, err = run_cli("run", str(scene), "--out", str(target), capsys=capsys)
    assert_refused(code, err, "--out", "is a file")
    assert target.read_text() == "mine"


def test_out_that_cannot_be_written(scene: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Under /dev/null nothing can be created, whoever runs the test (root included).
    code, err = run_cli("run", str(scene), "--out", "/dev/null/run", capsys=capsys)
    assert_refused(code, err, "--out /dev/null/run", "cannot write")


def test_out_holding_a_run_refuses_unless_overwrite(finished: Path, scene: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    before = (finished / "summary.json").read_text()
    code, err = run_cli("run", str(scene), "--out", str(finished), capsys=capsys)
    assert_refused(code, err, "already holds a run", "--overwrite", "--resume")
    assert (finished / "summary.json").read_text() == before
    # With --overwrite nothing of the previous run stays beside the new data.
    for stale in ("profiles.csv", "bulk.json", "failure.json"):
        (finished / stale).write_text("stale")
    old_snapshot = finished / "snapshots" / "snapshot_0000009999.npz"
    old_snapshot.write_bytes(b"stale")
    code, err = run_cli("run", str(scene), "--out", str(finished), "--overwrite",
                        "--steps", "200", "--quiet", capsys=capsys)
    assert code == 0, err
    for stale in ("profiles.csv", "bulk.json", "failure.json"):
        assert not (finished / stale).exists(), stale
    assert not old_snapshot.exists()
    assert json.loads((finished / "summary.json").read_text())["steps"] == 200


def test_users_scene_file_is_never_overwritten(tmp_path: Path, scene: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    text = scene.read_text()
    code, err = run_cli("run", str(scene), "--out", str(tmp_path), capsys=capsys)
    assert_refused(code, err, "scene.toml", "your scene file")
    assert scene.read_text() == text
    # A directory with someone's scene.toml (not a run's) is not written over either.
    other = tmp_path / "other"
    other.mkdir()
    (other / "scene.toml").write_text("# my notes\n")
    code, err = run_cli("run", str(scene), "--out", str(other), capsys=capsys)
    assert_refused(code, err, "not a run's")
    assert (other / "scene.toml").read_text() == "# my notes\n"


# ---- options out of range -------------------------------------------------------------------
@pytest.mark.parametrize(("option", "value"), [("--threads", "0"), ("--threads", "-2"),
                                               ("--mpi", "0"), ("--steps", "-5")])
def test_option_out_of_range(tmp_path: Path, scene: Path, option: str, value: str,
                             capsys: pytest.CaptureFixture[str]) -> None:
    code, err = run_cli("run", str(scene), "--out", str(tmp_path / "o"), option, value,
                        capsys=capsys)
    assert_refused(code, err, f"{option} {value}")
    assert not (tmp_path / "o").exists()


def test_threads_far_above_the_cores_warn(tmp_path: Path, scene: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    many = str(8 * (os.cpu_count() or 1))
    code, err = run_cli("run", str(scene), "--out", str(tmp_path / "o"), "--threads", many,
                        "--steps", "10", "--quiet", capsys=capsys)
    assert code == 0, err
    assert f"warning: --threads {many} is above the" in err


def test_steps_below_the_checkpoint_on_resume(finished: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    code, err = run_cli("run", "--resume", str(finished), "--steps", "100", capsys=capsys)
    assert_refused(code, err, "--steps 100", "step 400")


def test_rough_bottom_too_thin_to_hold_a_pile(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "thin.toml"
    path.write_text('dimension = 3\nseed = 1\n[box]\nlx = 6.0\nly = 6.0\n[bottom]\n'
                    'kind = "rough-rcp"\nthickness = 0.2\n[fill]\ncount = 20\n')
    code, err = run_cli("run", str(path), "--out", str(tmp_path / "o"), capsys=capsys)
    assert_refused(code, err, "[bottom] thickness = 0.2", "hole", "falls through")


# ---- damaged files of a run -----------------------------------------------------------------
def test_truncated_checkpoint(finished: Path, capsys: pytest.CaptureFixture[str]) -> None:
    checkpoint = finished / "checkpoint.npz"
    checkpoint.write_bytes(checkpoint.read_bytes()[:1000])
    code, err = run_cli("run", "--resume", str(finished), "--steps", "600", capsys=capsys)
    assert_refused(code, err, str(checkpoint), "truncated or foreign")


def test_foreign_checkpoint(finished: Path, capsys: pytest.CaptureFixture[str]) -> None:
    checkpoint = finished / "checkpoint.npz"
    with checkpoint.open("wb") as handle:
        np.savez(handle, something=np.arange(3))
    code, err = run_cli("run", "--resume", str(finished), "--steps", "600", capsys=capsys)
    assert_refused(code, err, str(checkpoint), "truncated or foreign")


def test_truncated_snapshot(finished: Path, capsys: pytest.CaptureFixture[str]) -> None:
    snapshot = list_snapshots(finished)[-1]
    snapshot.write_bytes(snapshot.read_bytes()[:500])
    code, err = run_cli("analyze", str(finished), capsys=capsys)
    assert_refused(code, err, str(snapshot), "truncated")


def test_truncated_series(finished: Path, capsys: pytest.CaptureFixture[str]) -> None:
    series = finished / "series.csv"
    series.write_text(series.read_text()[:-25])  # the last row cut short
    # The analysis goes on with the steady state tested on the snapshots, and says why.
    code, err = run_cli("analyze", str(finished), capsys=capsys)
    assert code == 0, err
    assert f"warning: series file {series}, row" in err and "truncated" in err
    bulk = json.loads((finished / "bulk.json").read_text())
    assert any(w.startswith(f"series file {series}, row") for w in bulk["warnings"])
    # A resume drops the cut row and continues.
    code, err = run_cli("run", "--resume", str(finished), "--steps", "600", "--quiet",
                        capsys=capsys)
    assert code == 0, err
    assert not any(len(line.split(",")) != 8 for line in series.read_text().splitlines())


def test_bin_width_that_would_allocate_gigabytes(finished: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    code, err = run_cli("analyze", str(finished), "--bin-width", "1e-9", capsys=capsys)
    assert_refused(code, err, "bin_width = 1e-09", "at most 1000000")
    assert not (finished / "profiles.csv").exists()


# ---- state files ----------------------------------------------------------------------------
HEADER = ",".join(FINAL_STATE_COLUMNS)
GOOD_ROW = "0,2.0,0.0,3.0,0,0,0,0,0,0,1.0,0"


@pytest.mark.parametrize(("body", "fragments"), [
    (f"{HEADER}\n{GOOD_ROW}\n1,4.0,0.0,3.0\n", ("row 3", "4 values")),
    (f"{HEADER}\n{GOOD_ROW}\n1,4.0,0.0,nan,0,0,0,0,0,0,1.0,0\n", ("row 3", "column z", "'nan'")),
    (f"{HEADER}\n{GOOD_ROW}\n1,4.0,0.0,3.0,0,0,0,0,0,0,1.0,2\n", ("row 3", "column fixed",
                                                                  "0 (mobile) or 1")),
    (f"{HEADER}\n", ("no particles",)),
    ("", ("empty file",)),
    ("x,y,z,diam\n1,0,1,1\n", ("unknown column 'diam'",)),
    # found by the fuzzer: an id beyond int64, a height whose square overflows
    (f"{HEADER}\n9.223372036854776e+18,2.0,0.0,3.0,0,0,0,0,0,0,1.0,0\n", ("row 2", "column id")),
    (f"{HEADER}\n0,0.0,0.0,1.3e154,0,0,0,0,0,0,1.0,0\n", ("row 2", "column z", "2^50")),
])
def test_bad_state_file(tmp_path: Path, body: str, fragments: tuple[str, ...],
                        capsys: pytest.CaptureFixture[str]) -> None:
    state = tmp_path / "state.csv"
    state.write_text(body)
    path = tmp_path / "from_state.toml"
    path.write_text('dimension = 2\n[box]\nlx = 12.0\n[init]\nstate_file = "state.csv"\n')
    code, err = run_cli("run", str(path), "--out", str(tmp_path / "o"), capsys=capsys)
    assert_refused(code, err, "[init] state_file", str(state), *fragments)


def test_relative_state_file_resumes_from_another_directory(
        tmp_path: Path, finished: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    project = tmp_path / "project"
    project.mkdir()
    (project / "start.csv").write_text((finished / "final_state.csv").read_text())
    (project / "cont.toml").write_text(
        SCENE.replace('kind = "regular-array"', 'kind = "none"').replace("count = 30",
                                                                         "count = 0")
        + '[init]\nstate_file = "start.csv"\n')
    monkeypatch.chdir(project)
    code, err = run_cli("run", "cont.toml", "--out", "cont", "--steps", "200", "--quiet",
                        capsys=capsys)
    assert code == 0, err
    monkeypatch.chdir(tmp_path)  # elsewhere: the stored path and the scene hash still match
    code, err = run_cli("run", "--resume", "project/cont", "--steps", "400", "--quiet",
                        capsys=capsys)
    assert code == 0, err
    assert json.loads((project / "cont" / "summary.json").read_text())["steps"] == 400


# ---- faults: Ctrl-C, a full disk ------------------------------------------------------------
def test_ctrl_c_prints_one_line_and_the_checkpoint_resumes(tmp_path: Path,
                                                           scene: Path) -> None:
    # Long enough to be interrupted; checkpoints every 200 steps.
    proc = subprocess_cli("run", str(scene), "--out", "run", "--steps", "10000000",
                          cwd=tmp_path)
    deadline = time.monotonic() + 120
    while not (tmp_path / "run" / "checkpoint.npz").exists():
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("bagnold: interrupted at step ")
    assert "resume with: bagnold run --resume run" in last
    failure = json.loads((tmp_path / "run" / "failure.json").read_text())
    assert failure["message"].startswith("interrupted at step")
    assert not list((tmp_path / "run").rglob("*.tmp*"))
    again = subprocess_cli("run", "--resume", "run", "--steps",
                           str(failure["checkpoint_step"] + 200), "--quiet", cwd=tmp_path)
    _, err = again.communicate(timeout=120)
    assert again.returncode == 0, err
    assert not (tmp_path / "run" / "failure.json").exists()


def test_full_disk_leaves_failure_json_and_no_tmp_file(tmp_path: Path, scene: Path) -> None:
    # ulimit -f: files may grow to 64 kB only; Python ignores SIGXFSZ, so a write past the
    # limit is an OSError (EFBIG), as on a full disk. A snapshot of 30 disks is ~10 kB, the
    # series grows by one row per 200 steps: a long run hits the limit in the series.
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))

    path = tmp_path / "often.toml"
    path.write_text(SCENE.replace("sample_every = 200", "sample_every = 200\nseries_every = 1"))
    proc = subprocess_cli("run", str(path), "--out", "run", "--steps", "100000", "--quiet",
                          cwd=tmp_path, preexec_fn=limit)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 3, err
    assert "Traceback" not in err and "cannot write the run directory" in err
    failure = json.loads((tmp_path / "run" / "failure.json").read_text())
    assert "cannot write" in failure["message"]
    assert not list((tmp_path / "run").rglob("*.tmp*"))


# ---- found by the fuzzer and its edge cases (tests/reference_engine/test_fuzz_inputs.py) ----
@pytest.mark.parametrize(("edit", "fragments"), [
    # silently accepted before
    (("[box]\nlx = 12.0", "[box]\nlx = 12.0\nly = -3.0"), ("[box] ly", "-3.0", ">= 0")),
    (("steps = 400", "steps = 400\nthreads = 1000000"), ("[run] threads", "[1, 4096]")),
    (("steps = 400", "steps = 400\nsort_every = 1000000000000000"), ("[run] sort_every",)),
    (("lx = 12.0", "lx = 1e12"), ("[box] lx", "2^31 - 1")),
    (('diameter = 2.0', 'diameter = 2.0\nspacing = 1e-6'), ("[bottom] spacing", "diameter/2")),
    (("count = 30", "count = 30\ndiameter = 1e-300"), ("[run] dt", "floating-point range")),
    (("count = 30", "count = 30\ndiameter = 1e300"), ("[run] dt", "floating-point range")),
    (("count = 30", "count = 30\npacking_fraction = 1e-300"), ("[fill] packing_fraction",
                                                              "2^50")),
])
def test_scene_values_once_accepted_or_crashing_are_refused(
        tmp_path: Path, edit: tuple[str, str], fragments: tuple[str, ...],
        capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(SCENE.replace(*edit))
    code, err = run_cli("run", str(path), "--out", str(tmp_path / "o"), capsys=capsys)
    assert_refused(code, err, *fragments)


def test_kill_9_then_resume_is_bit_identical(tmp_path: Path) -> None:
    path = tmp_path / "long.toml"
    path.write_text(SCENE.replace("steps = 400\nsample_every = 200",
                                  "steps = 60000\nsample_every = 20000\ncheckpoint_every = 500"))
    whole = subprocess_cli("run", str(path), "--out", "whole", "--quiet", cwd=tmp_path)
    assert whole.wait(timeout=300) == 0, whole.communicate()[1]
    killed = subprocess_cli("run", str(path), "--out", "killed", "--quiet", cwd=tmp_path)
    deadline = time.monotonic() + 120
    while not (tmp_path / "killed" / "checkpoint.npz").exists():
        assert time.monotonic() < deadline and killed.poll() is None
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)  # wherever it is: mid-step, mid-write
    killed.communicate(timeout=60)
    resumed = subprocess_cli("run", "--resume", "killed", "--quiet", cwd=tmp_path)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    for name in ("final_state.csv", "series.csv"):
        assert (tmp_path / "killed" / name).read_text() == (tmp_path / "whole" / name).read_text()
    summary = json.loads((tmp_path / "killed" / "summary.json").read_text())
    assert summary["invocations"][-1]["start"] == "checkpoint"


def test_tiny_negative_coordinate_wraps_into_the_box(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    # Found by the fuzzer: y = -1e-161 wraps to ly itself in floating point (mod rounds),
    # which the overlap check's tree refused with a scipy error. It is position 0.
    state = tmp_path / "state.csv"
    state.write_text(f"{HEADER}\n0,1.0,-1.1e-161,3.0,0,0,0,0,0,0,1.0,0\n"
                     "1,4.0,0.0,3.0,0,0,0,0,0,0,1.0,0\n")
    path = tmp_path / "tiny.toml"
    path.write_text('dimension = 3\n[box]\nlx = 12.0\nly = 12.0\n[init]\n'
                    'state_file = "state.csv"\n[run]\nsteps = 10\n')
    code, err = run_cli("run", str(path), "--out", str(tmp_path / "o"), "--quiet",
                        capsys=capsys)
    assert code == 0, err


def test_ctrl_c_inside_a_write_is_delivered_after_it() -> None:
    """A SIGINT that lands while a snapshot or checkpoint is being written waits for the
    write to finish, then stops the run as any Ctrl-C does."""
    import os

    from bagnold.reference_engine.engine import _whole_writes

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        finished = False
        with pytest.raises(KeyboardInterrupt):
            with _whole_writes():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # the handler has run by now; no KeyboardInterrupt here
                finished = True
        assert finished
        with _whole_writes():  # no signal: nothing raised, the handler is restored
            pass
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)


def test_analyze_prints_a_short_summary_with_the_warning_first(
        finished: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bagnold.cli import main

    assert main(["analyze", str(finished)]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert len(lines) < 25
    bulk = json.loads((finished / "bulk.json").read_text())
    if bulk["steady_state"]["regime"] != "steady":
        assert lines[0].startswith("WARNING: not in steady state")
    else:
        assert lines[0].startswith("steady state: yes")
    assert any(line.startswith("bulk phi") for line in lines)
    assert any(line.startswith("Eq 10 slice by slice") for line in lines)
    assert any(line.startswith("Eq 11 slice by slice") for line in lines)
    assert main(["analyze", str(finished), "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["steady_state"]["regime"] == bulk["steady_state"]["regime"]
