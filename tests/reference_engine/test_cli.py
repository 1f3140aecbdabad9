"""The command line: run, resume, tilt continuation from a state file, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from bagnold.rundir import read_state_csv

SCENE = """
name = "cli"
dimension = 2
seed = 3
[box]
lx = 20.0
[gravity]
tilt_deg = 22.0
[contact]
law = "linear"
[bottom]
kind = "regular-array"
diameter = 2.0
[fill]
count = 120
[run]
steps = 3000
sample_every = 1000
"""


def bagnold(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bagnold.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_run_resume_and_continue_from_state_file(tmp_path: Path) -> None:
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    done = bagnold("run", str(scene), "--out", "run1", "--steps", "2000", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "step" in done.stderr  # progress lines
    summary = json.loads((tmp_path / "run1" / "summary.json").read_text())
    assert summary["steps"] == 2000
    resumed = bagnold("run", "--resume", "run1", "--quiet", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((tmp_path / "run1" / "summary.json").read_text())["steps"] == 3000

    # tilt continuation: a new scene starts from the final state of the first run
    cont = tmp_path / "continue.toml"
    cont.write_text(SCENE.replace("tilt_deg = 22.0", "tilt_deg = 20.0")
                    .replace('kind = "regular-array"', 'kind = "none"')
                    .replace("count = 120", "count = 0")
                    + '[init]\nstate_file = "run1/final_state.csv"\n')
    again = bagnold("run", str(cont), "--out", "run2", "--steps", "1000", "--quiet",
                    cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    first = read_state_csv(tmp_path / "run1" / "final_state.csv")
    second = read_state_csv(tmp_path / "run2" / "final_state.csv")
    assert np.array_equal(first["id"], second["id"])
    assert np.array_equal(first["fixed"], second["fixed"])
    moved = ~first["fixed"]
    dx = second["x"][moved] - first["x"][moved]
    dx -= 20.0 * np.round(dx / 20.0)  # periodic in x (lx = 20)
    assert np.all(np.abs(dx) < 5.0)  # continued from where the first run ended, not reset
    assert np.all(np.abs(second["z"][moved] - first["z"][moved]) < 5.0)


def test_bad_scene_exits_with_message(tmp_path: Path) -> None:
    scene = tmp_path / "bad.toml"
    scene.write_text(SCENE.replace('law = "linear"', 'law = "linear"\nkn = -5.0'))
    done = bagnold("run", str(scene), "--out", "x", cwd=tmp_path)
    assert done.returncode == 2
    assert "[contact] kn = -5.0: must be > 0" in done.stderr
