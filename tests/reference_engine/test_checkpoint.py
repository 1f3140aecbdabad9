"""Checkpoint and resume: a resumed run continues bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bagnold.reference_engine import run_scene
from bagnold.rundir import read_series, read_state_csv
from tests.reference_engine.chutes import chute_scene


@pytest.mark.parametrize("integrator", ["velocity-verlet", "gear3"])
def test_resume_continues_bitwise(tmp_path: Path, integrator: str) -> None:
    scene = chute_scene(3, "hertz", 24.0, count=300, steps=6000, sample_every=1000,
                        checkpoint_every=3000, integrator=integrator)
    whole = tmp_path / "whole"
    run_scene(scene, whole)
    part = tmp_path / "part"
    run_scene(scene, part, steps=3000)
    summary = run_scene(scene, part, resume=True)
    assert summary["steps"] == 6000 and summary["steps_this_invocation"] == 3000
    a = read_state_csv(whole / "final_state.csv")
    b = read_state_csv(part / "final_state.csv")
    for column in ("x", "y", "z", "vx", "vy", "vz", "wx", "wy", "wz"):
        assert np.array_equal(a[column], b[column]), column
    assert np.array_equal(read_series(whole)["step"], read_series(part)["step"])
    assert np.array_equal(read_series(whole)["kinetic_energy"],
                          read_series(part)["kinetic_energy"])


def test_two_threads_resume_bitwise(tmp_path: Path) -> None:
    # the threads' row cuts follow the touching pairs at each list build; a resumed run
    # rebuilds its list from the checkpoint's build positions, so it must cut the same rows
    # (else particles near a cut sum their forces in another order and the bits part)
    scene = chute_scene(3, "hertz", 24.0, count=300, steps=6000, sample_every=1000,
                        checkpoint_every=3000, threads=2)
    run_scene(scene, tmp_path / "whole")
    run_scene(scene, tmp_path / "part", steps=3000)
    run_scene(scene, tmp_path / "part", resume=True)
    a = read_state_csv(tmp_path / "whole" / "final_state.csv")
    b = read_state_csv(tmp_path / "part" / "final_state.csv")
    for column in ("x", "y", "z", "vx", "vy", "vz", "wx", "wy", "wz"):
        assert np.array_equal(a[column], b[column]), column


def test_run_directory_contents(tmp_path: Path) -> None:
    scene = chute_scene(2, "linear", 22.0, count=100, steps=2000, sample_every=1000)
    summary = run_scene(scene, tmp_path)
    for key in ("engine", "engine_version", "particles", "steps", "dt", "wall_seconds",
                "particle_steps_per_second", "kinetic_energy", "max_overlap"):
        assert key in summary
    assert summary["steps"] == 2000 and summary["particles"] == 115
    assert sorted(p.name for p in (tmp_path / "snapshots").iterdir()) == [
        "snapshot_0000001000.npz", "snapshot_0000002000.npz"]
    state = read_state_csv(tmp_path / "final_state.csv")
    assert np.array_equal(state["id"], np.arange(115))
    assert (tmp_path / "scene.toml").exists() and (tmp_path / "checkpoint.npz").exists()


def test_output_cadence_does_not_change_the_trajectory(tmp_path: Path) -> None:
    """Snapshots and checkpoints are read-only: a run that writes them often ends bit for bit
    where one that writes them rarely does."""
    finals = []
    for every in (500, 6000):
        scene = chute_scene(3, "hertz", 24.0, count=300, steps=6000, sample_every=every,
                            checkpoint_every=every, series_every=every)
        run_scene(scene, tmp_path / str(every))
        finals.append(read_state_csv(tmp_path / str(every) / "final_state.csv"))
    for column in ("x", "z", "vx", "wy"):
        assert np.array_equal(finals[0][column], finals[1][column]), column
