"""Run directories written by the adapters: the reference engine's files and keys, the same
initial configuration, failures reported with the output kept, MPI ranks, the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from bagnold import cli
from bagnold.adapters import EngineRunError, get_adapter
from bagnold.adapters.lammps import LammpsAdapter
from bagnold.adapters.liggghts import LiggghtsAdapter
from bagnold.adapters.yade import YadeAdapter
from bagnold.rundir import (
    FailureKind,
    Snapshot,
    list_snapshots,
    read_failure,
    read_series,
    read_state_csv,
    read_summary,
)
from bagnold.scene import Scene, laws
from tests.engines import require_executable

pytestmark = pytest.mark.engines

ENGINES = ("lammps", "liggghts", "yade")
INPUT_FILES = {"lammps": "in.lammps", "liggghts": "in.liggghts", "yade": "yade_spec.json"}




def small_pile(dimension: int = 3, steps: int = 30000) -> Scene:
    """A loose fill falling onto a fixed base: in free fall until about step 9000, the pile
    forms contacts from then on."""
    data = {"name": "small-pile", "dimension": dimension, "seed": 11,
            "gravity": {"tilt_deg": 20.0},
            "run": {"dt": 1e-4, "steps": steps, "sample_every": 6000, "series_every": 2000}}
    if dimension == 3:
        data.update(box={"lx": 4.3, "ly": 3.7}, bottom={"kind": "rough-rcp"},
                    fill={"count": 30}, contact={"law": laws.HERTZ.name})
    else:
        data.update(box={"lx": 8.0}, bottom={"kind": "regular-array"},
                    fill={"count": 30, "packing_fraction": 0.5},
                    inertia="sphere")
    return Scene.from_dict(data)


@pytest.fixture(scope="module")
def reference_runs(tmp_path_factory) -> dict[int, Path]:
    runs = {}
    for dim in (3, 2):
        out = tmp_path_factory.mktemp(f"reference{dim}d")
        get_adapter("reference").run_scene(small_pile(dim), out)
        runs[dim] = out
    return runs


@pytest.mark.parametrize("dimension", [3, 2])
@pytest.mark.parametrize("engine", ENGINES)
def test_run_directory_like_the_reference(engine, dimension, reference_runs, tmp_path):
    require_executable(engine)
    scene = small_pile(dimension)
    ref_dir = reference_runs[dimension]
    summary = get_adapter(engine).run_scene(scene, tmp_path).to_dict()
    for name in ("summary.json", "final_state.csv", "series.csv", "scene.toml", "engine.log",
                 INPUT_FILES[engine]):
        assert (tmp_path / name).is_file(), name
    assert [p.name for p in list_snapshots(tmp_path)] == [p.name for p in
                                                          list_snapshots(ref_dir)]
    ref_summary = read_summary(ref_dir)
    assert set(ref_summary) - set(summary) <= {"checkpoint"}
    assert summary == read_summary(tmp_path) | {}  # what was returned is what was written
    assert summary["engine"] == engine and summary["completed"] and summary["steps"] == 30000
    assert summary["engine_version"] and summary["deviations"] == get_adapter(
        engine).deviations(scene)
    assert "derivation" in summary["engine_parameters"]
    ref_series, series = read_series(ref_dir), read_series(tmp_path)
    assert list(series) == list(ref_series)
    assert np.array_equal(series["step"], ref_series["step"])
    # the same initial configuration: step 0 has the reference's energies, overlaps, contacts
    for column in ("kinetic_energy", "rotational_energy", "mean_vx", "max_overlap",
                   "contacts"):
        assert series[column][0] == pytest.approx(ref_series[column][0], abs=1e-12)
    ref_snap = by_id(Snapshot.load(list_snapshots(ref_dir)[0]))
    snap = by_id(Snapshot.load(list_snapshots(tmp_path)[0]))
    assert np.array_equal(snap.ids, ref_snap.ids) and np.array_equal(snap.fixed, ref_snap.fixed)
    assert np.allclose(snap.masses, ref_snap.masses) and np.allclose(snap.diameters,
                                                                     ref_snap.diameters)
    fixed = snap.fixed
    assert np.allclose(wrapped(snap, scene)[fixed], wrapped(ref_snap, scene)[fixed], atol=1e-12)
    # free fall so far: the same trajectories (x, y wrapped into the box)
    assert np.allclose(wrapped(snap, scene), wrapped(ref_snap, scene), atol=1e-6)
    # once the pile forms, contacts are read back (force on i by j, branch r_i - r_j)
    snaps = [Snapshot.load(p) for p in list_snapshots(tmp_path)]
    ref_snaps = [Snapshot.load(p) for p in list_snapshots(ref_dir)]
    counts = sum(s.contact_count for s in snaps)
    ref_counts = sum(s.contact_count for s in ref_snaps)
    # the trajectories diverge at the first collisions: compare as counts (Poisson, 3 sigma)
    assert ref_counts > 0 and abs(counts - ref_counts) <= 3.0 * np.sqrt(counts + ref_counts)
    assert all(s.contact_branch.shape == (s.contact_count, 3) for s in snaps)
    if dimension == 2:
        assert np.all(snap.positions[:, 1] == 0.0) and np.all(snap.velocities[:, 1] == 0.0)
    final = read_state_csv(tmp_path / "final_state.csv")
    assert np.array_equal(final["id"], snap.ids)


def by_id(snap: Snapshot) -> Snapshot:
    """The snapshot's particle arrays in id order (the reference engine sorts spatially)."""
    order = np.argsort(snap.ids)
    return dataclasses.replace(
        snap, ids=snap.ids[order], positions=snap.positions[order],
        velocities=snap.velocities[order], angular_velocities=snap.angular_velocities[order],
        diameters=snap.diameters[order], masses=snap.masses[order], fixed=snap.fixed[order],
        contact_i=np.zeros(0, dtype=np.int64), contact_j=np.zeros(0, dtype=np.int64),
        contact_force=np.zeros((0, 3)), contact_branch=np.zeros((0, 3)))


def wrapped(snap: Snapshot, scene: Scene) -> np.ndarray:
    pos = snap.positions.copy()
    pos[:, 0] = np.mod(pos[:, 0], scene.box.lx)
    if scene.dimension == 3:
        pos[:, 1] = np.mod(pos[:, 1], scene.box.ly)
    return pos


class BrokenLammps(LammpsAdapter):
    def _input_script(self, *args, **kwargs):
        return super()._input_script(*args, **kwargs).replace("pair_coeff * *",
                                                              "pair_coeff * * nonsense")


class BrokenLiggghts(LiggghtsAdapter):
    def _input_script(self, *args, **kwargs):
        return super()._input_script(*args, **kwargs).replace("pair_coeff * *",
                                                              "pair_coeff * * nonsense")


class BrokenYade(YadeAdapter):
    def mapping(self, scene):
        return super().mapping(scene) | {"law": "NoSuchLaw"}


@pytest.mark.parametrize("engine,broken", [("lammps", BrokenLammps),
                                           ("liggghts", BrokenLiggghts),
                                           ("yade", BrokenYade)])
def test_engine_error_is_reported_and_output_kept(engine, broken, tmp_path):
    require_executable(engine)
    with pytest.raises(EngineRunError, match=r"reported an error: .*(ERROR|NoSuchLaw)"):
        broken().run_scene(small_pile(), tmp_path)
    assert (tmp_path / "engine.log").stat().st_size > 0
    failure = json.loads((tmp_path / "failure.json").read_text())
    assert "log" in failure and failure["message"]
    assert failure["kind"] == "engine-error" and not read_failure(tmp_path).diverged
    summary = read_summary(tmp_path)
    assert summary["completed"] is False and summary["failure"]


def test_timeout_stops_the_engine_and_keeps_what_it_wrote(tmp_path):
    require_executable("lammps")
    scene = small_pile(steps=10_000_000).with_run(series_every=1000, sample_every=100000)
    with pytest.raises(EngineRunError, match="timeout") as info:
        get_adapter("lammps").run_scene(scene, tmp_path, timeout=3.0)
    failure = read_failure(tmp_path)
    assert failure == info.value.failure and failure.kind is FailureKind.TIMEOUT
    assert (failure.quantity, failure.limit) == ("wall_seconds", 3.0) and failure.value >= 3.0
    summary = read_summary(tmp_path)
    assert summary["completed"] is False and 0 <= summary["steps"] < 10_000_000
    assert (tmp_path / "engine.log").exists() and (tmp_path / "series.csv").exists()


def test_lost_atoms_are_a_typed_divergence(tmp_path):
    # two spheres head on at 200 times the scene's dt bound: LAMMPS loses both atoms
    # ("ERROR: Lost atoms: original 2 current 0"), which its adapter records as numbers
    require_executable("lammps")
    from bagnold.studies.stability import collision_scene

    scene = collision_scene(laws.LINEAR.name, "velocity-verlet", 2e5, 3.0, 0.02)
    with pytest.raises(EngineRunError, match="Lost atoms") as info:
        get_adapter("lammps").run_scene(scene, tmp_path)
    failure = read_failure(tmp_path)
    assert failure == info.value.failure and failure.diverged
    assert (failure.kind, failure.quantity, failure.value, failure.limit) == (
        FailureKind.PARTICLES_LOST, "particles", 2.0, 0.0)


def test_yade_reports_a_particle_outside_its_cell_as_numbers(tmp_path):
    # a sphere thrown up at 30 sqrt(g d) leaves YADE's cell (periodic in z too, made about
    # 100 d tall here): the driver's record line gives kind, height, the cell's top, the step
    require_executable("yade")
    scene = Scene.from_dict({
        "dimension": 3, "box": {"lx": 10.0, "ly": 10.0}, "contact": {"mu": 0.0},
        "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "vz": 30.0},
                      {"x": 2.0, "y": 2.0, "z": 1.0, "fixed": True}],
        "run": {"dt": 5e-4, "steps": 40000, "series_every": 100, "sample_every": 40000}})
    with pytest.raises(EngineRunError, match="z range") as info:
        get_adapter("yade").run_scene(scene, tmp_path)
    failure = read_failure(tmp_path)
    assert failure == info.value.failure and not failure.diverged
    assert (failure.kind, failure.quantity) == (FailureKind.OUTSIDE_DOMAIN, "position_z")
    assert failure.value > failure.limit > 50.0 and 0 < failure.step < 40000


@pytest.mark.parametrize("engine", ["lammps", "liggghts"])
def test_mpi_ranks_give_the_same_run(engine, tmp_path):
    require_executable(engine)
    require_executable("mpirun")
    scene = small_pile(steps=12000).with_run(sample_every=12000, series_every=4000)
    one = get_adapter(engine).run_scene(scene, tmp_path / "one")
    two = get_adapter(engine).run_scene(scene, tmp_path / "two", mpi_ranks=2)
    assert two["mpi_ranks"] == 2 and "mpirun" in two["engine_command"]
    a = read_state_csv(tmp_path / "one" / "final_state.csv")
    b = read_state_csv(tmp_path / "two" / "final_state.csv")
    # domain decomposition only reorders force sums: round-off, amplified over the first
    # few hundred steps of contact
    for key in ("x", "z", "vx", "vz"):
        assert np.allclose(a[key], b[key], atol=1e-8)
    assert one["kinetic_energy"] == pytest.approx(two["kinetic_energy"], rel=1e-8)


def test_yade_refuses_mpi():
    from bagnold.scene import SceneError

    require_executable("yade")
    with pytest.raises(SceneError, match="mpi_ranks"):
        get_adapter("yade").run_scene(small_pile(), "/nonexistent/never", mpi_ranks=2)


def test_cli_run_and_engines(tmp_path, capsys):
    require_executable("lammps")
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(small_pile(steps=500).to_toml())
    out = tmp_path / "run"
    assert cli.main(["run", str(scene_file), "--engine", "lammps", "--out", str(out),
                     "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert '"engine": "lammps"' in printed and (out / "summary.json").exists()
    assert cli.main(["engines"]) == 0
    listing = capsys.readouterr().out
    for name in ("reference", "lammps", "liggghts", "yade"):
        assert name in listing


@pytest.mark.parametrize("engine", ENGINES)
def test_resume_continues_from_the_final_state_with_steps_counted_on(engine, tmp_path):
    """A resumed adapter run appends to the same run directory: series steps continue,
    snapshots keep their absolute step names, the summary lists both invocations."""
    require_executable(engine)
    scene = small_pile(3, steps=24000)
    first = get_adapter(engine).run_scene(scene, tmp_path, steps=12000)
    assert first.steps == 12000
    before = read_series(tmp_path)
    summary = get_adapter(engine).run_scene(scene, tmp_path, steps=24000, resume=True)
    series = read_series(tmp_path)
    assert summary.steps == 24000 and summary.steps_this_invocation == 12000
    assert [i["start"] for i in summary.invocations] == ["fresh", "final-state"]
    assert summary.initial_state_hash == first.initial_state_hash
    assert np.all(np.diff(series["step"]) > 0) and series["step"][-1] == 24000
    assert np.array_equal(series["step"][: before["step"].size], before["step"])
    assert [p.name for p in list_snapshots(tmp_path)] == [
        f"snapshot_{s:010d}.npz" for s in (6000, 12000, 18000, 24000)]
    # the row after the restart is one series interval (2000 steps) after the last one
    k = before["step"].size
    assert series["time"][k] == pytest.approx(series["time"][k - 1] + 0.2)
    with pytest.raises(ValueError, match="below the 24000 steps"):
        get_adapter(engine).run_scene(scene, tmp_path, steps=20000, resume=True)
