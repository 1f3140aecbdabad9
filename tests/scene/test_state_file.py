"""The particle-state CSV (bagnold.scene.state_file): exact round trip, one format with the
run directory's final_state.csv, and the scene package importing no later stage."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bagnold import rundir
from bagnold.scene import state_file


def random_particles(count: int, seed: int = 3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"ids": rng.permutation(count) + 7,
            "positions": rng.normal(size=(count, 3)),
            "velocities": rng.normal(size=(count, 3)),
            "angular_velocities": rng.normal(size=(count, 3)),
            "diameters": rng.uniform(0.5, 2.0, size=count),
            "fixed": rng.random(count) < 0.3}


def test_round_trip_is_exact(tmp_path: Path) -> None:
    p = random_particles(50)
    path = state_file.write_state_csv(tmp_path / "state.csv", **p)
    cols = state_file.read_state_csv(path)
    order = np.argsort(p["ids"])
    assert np.array_equal(cols["id"], p["ids"][order])
    for k, name in enumerate(("x", "y", "z")):
        assert np.array_equal(cols[name], p["positions"][order, k])  # repr: bit for bit
        assert np.array_equal(cols["v" + name], p["velocities"][order, k])
        assert np.array_equal(cols["w" + name], p["angular_velocities"][order, k])
    assert np.array_equal(cols["diameter"], p["diameters"][order])
    assert np.array_equal(cols["fixed"], p["fixed"][order])


def test_same_bytes_as_the_run_directory_writer(tmp_path: Path) -> None:
    p = random_particles(20)
    snapshot = rundir.Snapshot(step=0, time=0.0, dimension=3, box=(1.0, 1.0), tilt_deg=0.0,
                               gravity=1.0, masses=np.ones(20), **p)
    rundir.write_final_state(tmp_path, snapshot)
    state_file.write_state_csv(tmp_path / "direct.csv", **p)
    assert (tmp_path / "final_state.csv").read_bytes() == (tmp_path / "direct.csv").read_bytes()
    assert rundir.read_state_csv is state_file.read_state_csv
    assert rundir.FINAL_STATE_COLUMNS is state_file.FINAL_STATE_COLUMNS


def test_writer_refuses_mismatched_shapes(tmp_path: Path) -> None:
    p = random_particles(5)
    p["velocities"] = p["velocities"][:4]
    with pytest.raises(ValueError, match=r"velocities has shape \(4, 3\), expected \(5, 3\)"):
        state_file.write_state_csv(tmp_path / "bad.csv", **p)


def test_missing_required_column_is_named(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    path.write_text("x,y,diameter\n0,0,1\n")
    with pytest.raises(ValueError, match=r"missing required columns \['z'\]"):
        state_file.read_state_csv(path)


def test_scene_package_imports_no_later_stage() -> None:
    code = ("import sys, bagnold.scene, bagnold.scene.laws, bagnold.scene.state_file; "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('bagnold'))))")
    loaded = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                            text=True).stdout.split()
    later = ("bagnold.rundir", "bagnold.reference_engine", "bagnold.adapters",
             "bagnold.analysis", "bagnold.studies", "bagnold.report", "bagnold.cli")
    assert "bagnold.scene.laws" in loaded
    assert not [m for m in loaded if m.startswith(later)], loaded
