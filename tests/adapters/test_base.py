"""The adapters' common machinery, without any engine: subprocess runner (timeout, log,
errors), dump reading, contact search against brute force, discovery of engines."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bagnold.adapters import (
    EngineUnavailableError,
    UnknownEngineError,
    get_adapter,
    list_engines,
)
from bagnold.adapters.base import (
    AtomFrame,
    ParticleTable,
    ProcessOutcome,
    minimum_image,
    overlapping_pairs,
    run_engine_process,
    series_row,
)
from bagnold.adapters.lammps import (
    LammpsAdapter,
    ThermoProgress,
    from_engine_axes,
    read_dump_blocks,
    to_engine_axes,
)
from bagnold.rundir import FailureKind
from bagnold.scene import Scene, build_initial_state


def never(_line: str) -> None:
    return None


def test_runner_keeps_log_and_finds_error_lines(tmp_path: Path):
    script = "print('hello'); print('ERROR: bad thing'); print('Step'); print('  100 3 0.5')"
    progress = ThermoProgress()
    seen: list[int] = []

    def step_of_line(line: str) -> int | None:
        step = progress(line)
        if step is not None:
            seen.append(step)
        return step

    outcome = run_engine_process([sys.executable, "-c", script], tmp_path, tmp_path / "log",
                                 timeout=30, step_of_line=step_of_line,
                                 is_error_line=lambda s: s.startswith("ERROR"))
    text = (tmp_path / "log").read_text()
    assert "hello" in text and outcome.returncode == 0 and not outcome.timed_out
    assert outcome.error_lines == ["ERROR: bad thing"]


def test_runner_timeout_stops_the_process_group(tmp_path: Path):
    t0 = time.perf_counter()
    outcome = run_engine_process([sys.executable, "-c", "import time; time.sleep(60)"],
                                 tmp_path, tmp_path / "log", timeout=0.5,
                                 step_of_line=never, is_error_line=lambda s: False)
    assert outcome.timed_out and time.perf_counter() - t0 < 20
    assert outcome.returncode is not None  # reaped, not left running


def test_missing_executable_is_a_clear_error(tmp_path: Path):
    with pytest.raises(EngineUnavailableError, match="cannot start"):
        run_engine_process(["/nonexistent/engine"], tmp_path, tmp_path / "log", timeout=5,
                           step_of_line=never, is_error_line=lambda s: False)


def test_get_adapter_names_the_problem(monkeypatch):
    with pytest.raises(UnknownEngineError, match=r"'lamps' is unknown; allowed: \['reference'"):
        get_adapter("lamps")
    monkeypatch.setattr(LammpsAdapter, "executable", "lmp-not-installed-here")
    with pytest.raises(EngineUnavailableError, match="lammps.*lmp-not-installed-here"):
        get_adapter("lammps")
    rows = {row["name"]: row for row in list_engines()}
    assert rows["lammps"]["available"] is False and "not found" in rows["lammps"]["reason"]
    assert rows["lammps"]["version"] is None and rows["lammps"]["deviations"]


def test_list_engines_contract():
    rows = list_engines()
    assert [r["name"] for r in rows] == ["reference", "lammps", "liggghts", "yade"]
    for row in rows:
        assert set(row) >= {"name", "available", "version", "reason", "deviations"}
        for dev in row["deviations"]:
            assert set(dev) >= {"id", "description", "equation", "effect"}
            assert dev["equation"].startswith("Eq")
    reference = rows[0]
    assert reference["available"] and reference["deviations"] == []
    assert reference["version"].startswith("bagnold-reference")


def test_dump_reader_drops_an_incomplete_last_block(tmp_path: Path):
    block = ("ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp mm\n"
             "0 1\n0 1\n0 1\nITEM: ATOMS id x\n1 0.5\n2 0.25\n")
    text = block.format(step=0) + block.format(step=10)
    (tmp_path / "d").write_text(text + "ITEM: TIMESTEP\n20\nITEM: NUMBER OF ATOMS\n2\n")
    blocks = list(read_dump_blocks(tmp_path / "d"))
    assert [b[0] for b in blocks] == [0, 10]
    assert blocks[1][1] == ["id", "x"] and blocks[1][2][1, 1] == 0.25


def test_planar_axes_round_trip_is_a_rotation():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(5, 3))
    back = from_engine_axes(to_engine_axes(v, 2), 2)
    assert np.allclose(back, v)
    r = to_engine_axes(np.eye(3), 2)  # rows: images of x, y, z
    assert np.isclose(np.linalg.det(r), 1.0)  # proper: axial vectors (spins) map alike
    assert np.allclose(to_engine_axes(np.array([[0.0, 0.0, 1.0]]), 2), [[0.0, 1.0, 0.0]])


def _scene(count: int = 60) -> Scene:
    return Scene.from_dict({"dimension": 3, "seed": 3, "box": {"lx": 4.0, "ly": 3.5},
                            "bottom": {"kind": "rough-rcp"}, "fill": {"count": count}})


def test_overlapping_pairs_against_brute_force():
    scene = _scene()
    state = build_initial_state(scene)
    rng = np.random.default_rng(5)
    pos = state.positions + rng.normal(scale=0.15, size=state.positions.shape)
    i, j, overlap = overlapping_pairs(pos, state.diameters, state.fixed, scene)
    found = {(min(a, b), max(a, b)): o for a, b, o in zip(i, j, overlap)}
    brute = {}
    n = len(pos)
    for a in range(n):
        for b in range(a + 1, n):
            if state.fixed[a] and state.fixed[b]:
                continue
            delta = minimum_image((pos[a] - pos[b])[None, :], scene)[0]
            o = 0.5 * (state.diameters[a] + state.diameters[b]) - np.linalg.norm(delta)
            if o > 0:
                brute[(a, b)] = o
    assert found.keys() == brute.keys() and len(brute) > 10
    assert all(np.isclose(found[k], brute[k]) for k in brute)


def test_series_row_columns_and_values():
    scene = _scene(10)
    state = build_initial_state(scene)
    table = ParticleTable(scene, state)
    vel = np.zeros_like(state.positions)
    vel[~state.fixed, 0] = 2.0
    frame = AtomFrame(500, state.ids, state.positions, vel, np.zeros_like(vel))
    row = series_row(frame, table)
    assert row["step"] == 500 and row["time"] == pytest.approx(500 * scene.run.dt)
    assert row["kinetic_energy"] == pytest.approx(0.5 * 4.0 * 10)  # m = 1, v = 2, 10 mobile
    assert row["mean_vx"] == 2.0 and row["mean_vz"] == 0.0
    assert row["contacts"] == 0  # the generator leaves the fill clear of everything


def test_minimum_image_folds_x_and_y_not_z():
    scene = _scene()
    d = minimum_image(np.array([[3.9, -3.4, 10.0]]), scene)
    assert np.allclose(d, [[-0.1, 0.1, 10.0]])


# ---- typed failures from an engine's process and output -----------------------------------
def _outcome(tmp_path: Path, *, returncode: int | None = 0, timed_out: bool = False,
             errors: tuple[str, ...] = (), log: str = "") -> ProcessOutcome:
    (tmp_path / "engine.log").write_text(log)
    return ProcessOutcome(returncode, 12.5, timed_out, list(errors), tmp_path / "engine.log")


def test_each_way_an_engine_stops_is_a_kind_with_its_numbers(tmp_path: Path):
    adapter = LammpsAdapter()
    cases = [
        (dict(timed_out=True, returncode=None), 60.0, None,
         (FailureKind.TIMEOUT, "wall_seconds", 12.5, 60.0)),
        (dict(returncode=139), None, None, (FailureKind.ENGINE_EXIT_STATUS, "exit_status",
                                            139.0, 0.0)),
        (dict(errors=("ERROR: Unknown command: foo",), returncode=1), None, None,
         (FailureKind.ENGINE_ERROR, "", None, None)),
        (dict(errors=("ERROR: Lost atoms: original 121 current 103 (src/thermo.cpp:488)",),
              returncode=1), None, None, (FailureKind.PARTICLES_LOST, "particles", 18.0, 0.0)),
        (dict(), None, "engine output at step 40 has 3 particles, the scene 4",
         (FailureKind.UNREADABLE_OUTPUT, "", None, None)),
        (dict(), None, None, (FailureKind.STOPPED_EARLY, "steps", 40.0, 100.0)),
    ]
    for outcome_args, timeout, read_error, (kind, quantity, value, limit) in cases:
        failure = adapter._failure(_outcome(tmp_path, **outcome_args), timeout, 40, 100,
                                   read_error)
        assert failure is not None, kind
        assert (failure.kind, failure.quantity, failure.value, failure.limit,
                failure.step) == (kind, quantity, value, limit, 40), kind
        assert failure.message  # for people
    assert adapter._failure(_outcome(tmp_path), None, 100, 100, None) is None


def test_the_yade_drivers_record_line_is_read_as_its_fields(tmp_path: Path):
    from bagnold.adapters.yade import DRIVER_FAILURE_PREFIX, YadeAdapter

    record = ('{"kind": "non-finite-state", "quantity": "velocity", "value": "nan", '
              '"limit": "nan", "step": 77}')
    log = f"bagnold-progress 70\n{DRIVER_FAILURE_PREFIX}{record}\nbagnold-driver-error: x\n"
    failure = YadeAdapter()._failure(
        _outcome(tmp_path, returncode=3, errors=("bagnold-driver-error: x",), log=log),
        None, 70, 100, None)
    assert (failure.kind, failure.quantity, failure.step) == (FailureKind.NON_FINITE_STATE,
                                                              "velocity", 77)
    assert math.isnan(failure.value) and failure.diverged
    # a damaged record line is a plain engine error, not a crash
    broken = _outcome(tmp_path, returncode=3, errors=("bagnold-driver-error: x",),
                      log=f"{DRIVER_FAILURE_PREFIX}{{not json\n")
    assert YadeAdapter()._failure(broken, None, 70, 100, None).kind is FailureKind.ENGINE_ERROR
