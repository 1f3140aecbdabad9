"""``bagnold export`` read back by the readers users open it with: ASE (``ase.io.read``) and
OVITO (``ovito.io.import_file``, skipped when not installed) for extended XYZ, meshio for
the VTU frames, their field data, the box outline and the ``.pvd`` times (issue 19, item 1:
ASE failed with ``KeyError: 'Grain'``; the VTU files carried no box; the .pvd times were
accumulated sums such as 0.1999999999999943)."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from bagnold.interop import export_run
from bagnold.interop.exporter import BOX_FIELDS, FRAME_FIELDS, exact_time, exact_times
from bagnold.reference_engine import run_scene
from bagnold.rundir import Snapshot, read_snapshots, read_summary, write_snapshot
from bagnold.scene import Scene
from tests.interop.test_exporter import SCENES

STEPS, EVERY = 6000, 2000  # three snapshots, at steps 2000, 4000 and 6000


@pytest.fixture(scope="module", params=[2, 3])
def run_dir(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    scene = {**SCENES[request.param], "run": {"steps": STEPS, "sample_every": EVERY}}
    out = tmp_path_factory.mktemp(f"readback{request.param}d")
    run_scene(Scene.from_dict(scene), out)
    return out


def expected_time(run: Path, step: int) -> float:
    """step × dt as the decimal it is (the scenes run at dt = 10⁻⁴)."""
    assert read_summary(run)["dt"] == 1e-4
    return float(f"{step}e-4")


def expected_box(snap: Snapshot, origin: np.ndarray, lengths: np.ndarray) -> None:
    """The exported box: L_x (and L_y in 3D, a unit slab around y = 0 in 2D), a z extent that
    holds every grain."""
    lx, ly = snap.box
    if snap.dimension == 3:
        assert lengths[0] == lx and lengths[1] == ly and origin[0] == origin[1] == 0.0
    else:
        assert np.all(snap.positions[:, 1] == 0.0)
        assert lengths[0] == lx and lengths[1] == 1.0 and list(origin[:2]) == [0.0, -0.5]
    z, r = snap.positions[:, 2], snap.diameters / 2
    assert origin[2] <= (z - r).min() and (z + r).max() <= origin[2] + lengths[2]


def test_the_recorded_times_are_accumulated_and_the_exported_ones_exact(run_dir: Path
                                                                       ) -> None:
    snaps = read_snapshots(run_dir)
    assert [s.step for s in snaps] == [2000, 4000, 6000]
    assert any(s.time != expected_time(run_dir, s.step) for s in snaps)  # t += dt drifts
    times = exact_times(snaps, read_summary(run_dir)["dt"])
    assert times == [expected_time(run_dir, s.step) for s in snaps] == [0.2, 0.4, 0.6]


def test_exact_time_rounds_once() -> None:
    assert repr(exact_time(5000, 1e-4)) == "0.5"
    assert exact_time(3, 0.1) == 0.3 != 3 * 0.1
    assert exact_time(10_000_000_001, 4e-4) == 4000000.0004
    assert exact_time(0, 1e-3) == 0.0


def test_exact_times_keep_the_recorded_time_without_a_matching_dt() -> None:
    snap = snapshot(2000, time=0.1999999999999943)
    assert exact_times([snap], 1e-4) == [0.2]
    assert exact_times([snap], None) == [0.1999999999999943]
    assert exact_times([snap], 2e-4) == [0.1999999999999943]  # not this run's dt


def test_ase_reads_ids_radii_velocities_spins_and_the_box(run_dir: Path, tmp_path: Path
                                                          ) -> None:
    ase_io = pytest.importorskip("ase.io")
    export_run(run_dir, "extxyz", tmp_path)
    frames = ase_io.read(tmp_path / "snapshots.extxyz", index=":")
    snaps = read_snapshots(run_dir)
    assert len(frames) == len(snaps) == 3
    for atoms, snap in zip(frames, snaps):
        order = np.argsort(snap.ids, kind="stable")
        fixed = snap.fixed[order]
        assert np.array_equal(atoms.arrays["id"], snap.ids[order])
        assert np.array_equal(atoms.positions, snap.positions[order])
        assert np.array_equal(atoms.arrays["velo"], snap.velocities[order])
        assert np.array_equal(atoms.arrays["omega"], snap.angular_velocities[order])
        assert np.array_equal(atoms.arrays["radius"], snap.diameters[order] / 2)
        assert np.array_equal(atoms.arrays["diameter"], snap.diameters[order])
        assert np.array_equal(atoms.arrays["mass"], snap.masses[order])
        assert np.array_equal(atoms.arrays["fixed"].astype(bool), fixed)
        assert np.array_equal(atoms.arrays["type"], np.where(fixed, 2, 1))
        assert atoms.get_chemical_symbols() == ["He" if f else "H" for f in fixed]
        assert 0 < fixed.sum() < len(fixed)
        assert list(atoms.pbc) == ([True, True, False] if snap.dimension == 3
                                   else [True, False, False])
        cell = np.asarray(atoms.cell)
        assert np.array_equal(cell, np.diag(np.diag(cell)))
        expected_box(snap, np.asarray(atoms.info["Origin"]), np.diag(cell))
        assert atoms.info["Step"] == snap.step
        assert atoms.info["Time"] == expected_time(run_dir, snap.step)
        assert atoms.info["dimension"] == snap.dimension
        assert atoms.info["tilt_deg"] == snap.tilt_deg
        assert atoms.info["gravity"] == snap.gravity


def test_ovito_reads_particles_cell_and_attributes(run_dir: Path, tmp_path: Path) -> None:
    ovito_io = pytest.importorskip("ovito.io")
    export_run(run_dir, "extxyz", tmp_path)
    pipeline = ovito_io.import_file(str(tmp_path / "snapshots.extxyz"))
    snaps = read_snapshots(run_dir)
    assert pipeline.source.num_frames == len(snaps)
    for frame, snap in enumerate(snaps):
        data = pipeline.compute(frame)
        particles = data.particles
        order = np.argsort(snap.ids, kind="stable")
        assert np.array_equal(np.asarray(particles["Particle Identifier"]), snap.ids[order])
        # OVITO's parser rounds some positions to a neighbouring double (one ulp)
        np.testing.assert_array_max_ulp(np.asarray(particles["Position"]),
                                        snap.positions[order], maxulp=1)
        np.testing.assert_array_max_ulp(np.asarray(particles["Velocity"]),
                                        snap.velocities[order], maxulp=1)
        np.testing.assert_array_max_ulp(np.asarray(particles["Angular Velocity"]),
                                        snap.angular_velocities[order], maxulp=1)
        radius = np.asarray(particles["Radius"])  # OVITO keeps radii in single precision
        assert np.array_equal(radius, (snap.diameters[order] / 2).astype(radius.dtype))
        assert np.array_equal(np.asarray(particles["Mass"]), snap.masses[order])
        assert np.array_equal(np.asarray(particles["fixed"]).astype(bool), snap.fixed[order])
        kinds = particles["Particle Type"]
        names = [kinds.type_by_id(int(t)).name for t in np.asarray(kinds)]
        assert names == ["He" if f else "H" for f in snap.fixed[order]]
        cell = np.asarray(data.cell[...])
        assert np.array_equal(cell[:, :3], np.diag(np.diag(cell[:, :3])))
        expected_box(snap, cell[:, 3], np.diag(cell[:, :3]))
        assert tuple(data.cell.pbc) == ((True, True, False) if snap.dimension == 3
                                        else (True, False, False))
        assert data.attributes["Step"] == snap.step
        assert data.attributes["Time"] == expected_time(run_dir, snap.step)


def test_meshio_reads_points_field_data_box_and_pvd_times(run_dir: Path, tmp_path: Path
                                                          ) -> None:
    meshio = pytest.importorskip("meshio")
    export_run(run_dir, "vtk", tmp_path)
    snaps = read_snapshots(run_dir)
    periodic = [1, 1, 0] if snaps[0].dimension == 3 else [1, 0, 0]
    boxes = []
    for snap in snaps:
        mesh = meshio.read(tmp_path / f"snapshot_{snap.step:010d}.vtu")
        assert np.array_equal(mesh.points, snap.positions)
        point = mesh.point_data
        assert np.array_equal(point["id"], snap.ids)
        assert np.array_equal(point["velocity"], snap.velocities)
        assert np.array_equal(point["omega"], snap.angular_velocities)
        assert np.array_equal(point["radius"], snap.diameters / 2)
        assert np.array_equal(point["mass"], snap.masses)
        assert np.array_equal(point["type"], np.where(snap.fixed, 2, 1))
        field = mesh.field_data
        assert sorted(field) == sorted(FRAME_FIELDS)
        expected_box(snap, field["box_origin"], field["box_lengths"])
        assert list(field["periodic"]) == periodic
        assert list(field["dimension"]) == [snap.dimension]
        assert list(field["step"]) == [snap.step]
        assert list(field["TimeValue"]) == [expected_time(run_dir, snap.step)]
        assert list(field["tilt_deg"]) == [snap.tilt_deg]
        boxes.append((tuple(field["box_origin"]), tuple(field["box_lengths"])))
    assert len(set(boxes)) == 1  # one box for the whole export
    origin, lengths = (np.asarray(v) for v in boxes[0])

    outline = meshio.read(tmp_path / "box.vtu")
    assert [block.type for block in outline.cells] == ["line"]
    edges = outline.cells[0].data
    assert edges.shape == (12, 2)
    corners = outline.points
    assert {tuple(c) for c in corners} == {
        tuple(origin + lengths * np.array([i, j, k])) for i in (0, 1) for j in (0, 1)
        for k in (0, 1)}
    steps = corners[edges[:, 1]] - corners[edges[:, 0]]
    assert sorted(np.count_nonzero(steps, axis=1)) == [1] * 12  # each edge along one axis
    assert sorted(outline.field_data) == sorted(BOX_FIELDS)
    assert np.array_equal(outline.field_data["box_origin"], origin)
    assert np.array_equal(outline.field_data["box_lengths"], lengths)
    assert list(outline.field_data["periodic"]) == periodic

    collection = ET.parse(tmp_path / "snapshots.pvd").getroot().find("Collection")
    assert collection is not None
    sets = collection.findall("DataSet")
    assert [d.get("file") for d in sets] == [f"snapshot_{s.step:010d}.vtu" for s in snaps]
    assert [d.get("timestep") for d in sets] == ["0.2", "0.4", "0.6"]
    assert [float(d.get("timestep", "")) for d in sets] == [expected_time(run_dir, s.step)
                                                           for s in snaps]


# ---- runs without a usable summary.json ---------------------------------------------------
def snapshot(step: int, time: float) -> Snapshot:
    n = 4
    rng = np.random.default_rng(step)
    return Snapshot(step=step, time=time, dimension=3, box=(6.0, 5.0), tilt_deg=20.0,
                    gravity=1.0, ids=np.arange(n)[::-1].copy(),
                    positions=rng.uniform(1, 4, (n, 3)), velocities=rng.normal(0, 1, (n, 3)),
                    angular_velocities=rng.normal(0, 1, (n, 3)), diameters=np.ones(n),
                    masses=np.full(n, np.pi / 6), fixed=np.array([True, False, False, True]))


def test_without_a_summary_the_recorded_times_are_written(tmp_path: Path) -> None:
    ase_io = pytest.importorskip("ase.io")
    run = tmp_path / "run"
    run.mkdir()
    for step in (100, 200):
        write_snapshot(run, snapshot(step, time=step * 1.1e-3))
    export_run(run, "extxyz", tmp_path / "xyz")
    frames = ase_io.read(tmp_path / "xyz" / "snapshots.extxyz", index=":")
    assert [a.info["Time"] for a in frames] == [100 * 1.1e-3, 200 * 1.1e-3]
    assert [list(a.arrays["id"]) for a in frames] == [[0, 1, 2, 3]] * 2


def test_a_link_in_place_of_the_summary_is_refused(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    write_snapshot(run, snapshot(100, time=0.1))
    elsewhere = tmp_path / "summary.json"
    elsewhere.write_text('{"dt": 0.001}')
    (run / "summary.json").symlink_to(elsewhere)
    with pytest.raises(ValueError, match="symbolic link"):
        export_run(run, "extxyz", tmp_path / "xyz")
    assert not (tmp_path / "xyz" / "snapshots.extxyz").exists()


def test_the_readback_checks_can_fail(run_dir: Path) -> None:
    snap = read_snapshots(run_dir)[0]
    lowered = dataclasses.replace(snap, positions=snap.positions - [0, 0, 100])
    with pytest.raises(AssertionError):
        expected_box(lowered, np.array([0.0, 0.0 if snap.dimension == 3 else -0.5, -1.0]),
                     np.array([snap.box[0], snap.box[1] if snap.dimension == 3 else 1.0,
                               10.0]))
