"""``bagnold export``: round trip export -> import, and each format read back by another
reader (meshio for VTU, a plain parser for extended XYZ, pandas/pyarrow for Parquet)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.analysis import analyze_run_dir
from bagnold.interop import ExportError, ImportSettings, export_run, import_dumps
from bagnold.reference_engine import run_scene
from bagnold.rundir import Snapshot, read_snapshots
from bagnold.scene import Scene

SCENES = {
    2: {"name": "rt2", "dimension": 2, "seed": 3, "box": {"lx": 20.0},
        "gravity": {"tilt_deg": 22.0}, "contact": {"law": "linear"},
        "bottom": {"kind": "regular-array", "diameter": 2.0}, "fill": {"count": 120},
        "run": {"steps": 60000, "sample_every": 15000}},
    3: {"name": "rt3", "dimension": 3, "seed": 3, "box": {"lx": 6.3, "ly": 5.7},
        "gravity": {"tilt_deg": 24.0}, "contact": {"law": "hertz", "tau_n": 1.25e-4},
        "bottom": {"kind": "rough-rcp"}, "fill": {"count": 100},
        "run": {"steps": 60000, "sample_every": 15000}},
}


@pytest.fixture(scope="module", params=[2, 3])
def run_dir(request, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp(f"run{request.param}d")
    run_scene(Scene.from_dict(SCENES[request.param]), out)
    return out


def same_particles(a: Snapshot, b: Snapshot) -> None:
    ka, kb = np.argsort(a.ids), np.argsort(b.ids)
    assert np.array_equal(a.ids[ka], b.ids[kb])
    for name in ("positions", "velocities", "angular_velocities", "diameters", "fixed"):
        assert np.array_equal(getattr(a, name)[ka], getattr(b, name)[kb]), name
    assert np.array_equal(a.masses[ka][~a.fixed[ka]], b.masses[kb][~b.fixed[kb]])
    assert a.step == b.step and a.box == b.box and a.dimension == b.dimension
    assert a.tilt_deg == b.tilt_deg


def test_lammps_dump_round_trip_gives_back_positions_and_velocities(run_dir: Path,
                                                                    tmp_path: Path) -> None:
    result = export_run(run_dir, "lammps-dump", tmp_path / "export")
    original = read_snapshots(run_dir)
    assert result["snapshots"] == len(original) == 4
    back = tmp_path / "back"
    import_dumps([tmp_path / "export" / "snapshots.dump"], back,
                 ImportSettings(fixed_types=(2,), scene_file=run_dir / "scene.toml"))
    again = read_snapshots(back)
    assert [s.step for s in again] == [s.step for s in original]
    for a, b in zip(original, again):
        same_particles(a, b)


def test_round_trip_check_can_fail(run_dir: Path) -> None:
    snap = read_snapshots(run_dir)[-1]
    moved = Snapshot(**{**snap.__dict__, "positions": snap.positions + 1e-12})
    with pytest.raises(AssertionError, match="positions"):
        same_particles(snap, moved)


def parse_extxyz(path: Path) -> list[tuple[dict[str, str], np.ndarray, list[str]]]:
    frames = []
    lines = path.read_text().splitlines()
    k = 0
    while k < len(lines):
        n = int(lines[k])
        header = dict(re.findall(r'(\w+)=("[^"]*"|\S+)', lines[k + 1]))
        rows = [line.split() for line in lines[k + 2:k + 2 + n]]
        frames.append((header, np.array([r[1:] for r in rows], dtype=float),
                       [r[0] for r in rows]))
        k += 2 + n
    return frames


def test_extxyz_frames_hold_the_snapshots(run_dir: Path, tmp_path: Path) -> None:
    export_run(run_dir, "extxyz", tmp_path)
    frames = parse_extxyz(tmp_path / "snapshots.extxyz")
    original = read_snapshots(run_dir)
    assert len(frames) == len(original)
    for (header, table, species), snap in zip(frames, original):
        assert header["Step"] == str(snap.step)
        assert header["Properties"] == ("species:S:1:pos:R:3:velo:R:3:omega:R:3:diameter:R:1:"
                                        "mass:R:1:fixed:I:1:id:I:1:radius:R:1:type:I:1")
        order = np.argsort(snap.ids)
        assert np.array_equal(table[:, 12].astype(int), snap.ids[order])
        assert np.array_equal(table[:, 0:3], snap.positions[order])
        assert np.array_equal(table[:, 3:6], snap.velocities[order])
        assert np.array_equal(table[:, 6:9], snap.angular_velocities[order])
        assert np.array_equal(table[:, 9], snap.diameters[order])
        assert species == ["He" if f else "H" for f in snap.fixed[order]]
        assert np.array_equal(table[:, 13], snap.diameters[order] / 2)  # radius
        assert np.array_equal(table[:, 14].astype(int), np.where(snap.fixed[order], 2, 1))


def test_vtu_files_read_back_with_meshio(run_dir: Path, tmp_path: Path) -> None:
    meshio = pytest.importorskip("meshio")
    export_run(run_dir, "vtk", tmp_path)
    original = read_snapshots(run_dir)
    pvd = (tmp_path / "snapshots.pvd").read_text()
    assert pvd.count("<DataSet") == len(original)
    for snap in original:
        mesh = meshio.read(tmp_path / f"snapshot_{snap.step:010d}.vtu")
        assert np.array_equal(mesh.points, snap.positions)
        assert np.array_equal(mesh.point_data["velocity"], snap.velocities)
        assert np.array_equal(mesh.point_data["omega"], snap.angular_velocities)
        assert np.array_equal(mesh.point_data["diameter"], snap.diameters)
        assert np.array_equal(mesh.point_data["fixed"].astype(bool), snap.fixed)


def test_profiles_as_csv_and_parquet(run_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("pyarrow")
    analyze_run_dir(run_dir)
    result = export_run(run_dir, "lammps-dump", tmp_path)
    assert result["profiles"]
    csv = pd.read_csv(run_dir / "profiles.csv")
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "profiles.parquet"), csv)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "profiles.csv"), csv)


def test_bad_export_requests(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="format = 'pdb'"):
        export_run(tmp_path, "pdb")
    with pytest.raises(ExportError, match="holds no snapshots"):
        export_run(tmp_path, "vtk")
    done = subprocess.run([sys.executable, "-m", "bagnold.cli", "export", str(tmp_path / "no"),
                           "--format", "vtk"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "does not exist" in done.stderr
    assert "Traceback" not in done.stderr
