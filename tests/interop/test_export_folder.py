"""``bagnold export`` into a folder used before, and runs whose steps pass 10^10: no stale
frame stays beside the new ones, and frames are in step order (main 9fb74bd left old
``.vtu`` files and wrote step 10^10 before 9999999999)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from bagnold.interop import export_run
from bagnold.rundir import Snapshot, write_snapshot

STEPS = (9_999_999_998, 9_999_999_999, 10_000_000_000, 10_000_000_001)


def snapshot(step: int) -> Snapshot:
    n = 3
    rng = np.random.default_rng(step % 1000)
    return Snapshot(step=step, time=step * 1e-4, dimension=3, box=(6.0, 6.0), tilt_deg=20.0,
                    gravity=1.0, ids=np.arange(n), positions=rng.uniform(1, 5, (n, 3)),
                    velocities=rng.normal(0, 1, (n, 3)), angular_velocities=np.zeros((n, 3)),
                    diameters=np.ones(n), masses=np.ones(n), fixed=np.zeros(n, dtype=bool))


def fake_run(folder: Path, steps: tuple[int, ...]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for step in steps:
        write_snapshot(folder, snapshot(step))
    return folder


def test_frames_are_exported_in_numeric_step_order(tmp_path: Path) -> None:
    run = fake_run(tmp_path / "run", STEPS)
    export_run(run, "lammps-dump", tmp_path / "dump")
    text = (tmp_path / "dump" / "snapshots.dump").read_text()
    steps = [int(s) for s in re.findall(r"ITEM: TIMESTEP\n(\d+)", text)]
    assert steps == list(STEPS)
    export_run(run, "extxyz", tmp_path / "xyz")
    xyz = (tmp_path / "xyz" / "snapshots.extxyz").read_text()
    assert [int(s) for s in re.findall(r"Step=(\d+)", xyz)] == list(STEPS)


def test_vtu_names_sort_as_the_steps_and_the_pvd_lists_them_in_order(tmp_path: Path) -> None:
    pytest.importorskip("meshio")
    run = fake_run(tmp_path / "run", STEPS)
    export_run(run, "vtk", tmp_path / "vtk")
    names = sorted(p.name for p in (tmp_path / "vtk").glob("snapshot_*.vtu"))
    assert names == [f"snapshot_{s:011d}.vtu" for s in STEPS]
    pvd = (tmp_path / "vtk" / "snapshots.pvd").read_text()
    assert re.findall(r'file="([^"]+)"', pvd) == names


def test_export_into_a_used_folder_leaves_no_stale_frame(tmp_path: Path) -> None:
    pytest.importorskip("meshio")
    first = fake_run(tmp_path / "first", (0, 100, 200, 300))
    second = fake_run(tmp_path / "second", (0, 50))
    out = tmp_path / "export"
    export_run(first, "vtk", out)
    (out / "notes.txt").write_text("mine")  # not the exporter's: kept
    export_run(second, "vtk", out)
    assert sorted(p.name for p in out.glob("*.vtu")) == ["box.vtu",  # the box outline
                                                         "snapshot_0000000000.vtu",
                                                         "snapshot_0000000050.vtu"]
    assert (out / "snapshots.pvd").read_text().count("<DataSet") == 2
    assert (out / "notes.txt").read_text() == "mine"


def test_a_link_in_place_of_an_output_is_refused_not_written_through(tmp_path: Path) -> None:
    run = fake_run(tmp_path / "run", (0, 100))
    out = tmp_path / "export"
    out.mkdir()
    target = tmp_path / "elsewhere.txt"
    target.write_text("keep")
    (out / "snapshots.dump").symlink_to(target)
    with pytest.raises(ValueError, match="symbolic link"):
        export_run(run, "lammps-dump", out)
    assert target.read_text() == "keep"
