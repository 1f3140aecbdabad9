"""Progress of a run (bagnold.progress): the callback's records, the display on a terminal
and in a log, silence, a callback that stops a run, and an adapter's engine subprocess."""

from __future__ import annotations

import io
import json
import math
import sys
from pathlib import Path

import pytest

from bagnold.adapters.base import ProgressReporter, run_engine_process
from bagnold.adapters.lammps import LammpsAdapter, ThermoProgress
from bagnold.progress import ProgressDisplay, ProgressMeter, RunProgress, format_line
from bagnold.reference_engine import run_scene
from bagnold.scene import Scene
from tests.engines import require_executable

TOTAL = 3000


def small_chute(steps: int = TOTAL) -> Scene:
    """120 disks falling onto a 2D chute's base: a fraction of a second per run."""
    return Scene.from_dict({
        "name": "progress", "dimension": 2, "seed": 3, "box": {"lx": 20.0},
        "gravity": {"tilt_deg": 22.0}, "contact": {"law": "linear"},
        "bottom": {"kind": "regular-array", "diameter": 2.0}, "fill": {"count": 120},
        "run": {"steps": steps, "sample_every": 1000, "series_every": 500,
                "checkpoint_every": 2000},
    })


def check_records(seen: list[RunProgress], total: int, dt: float, first: int = 0) -> None:
    assert seen, "the callback was never called"
    steps = [p.step for p in seen]
    assert steps == sorted(set(steps)), f"steps not strictly increasing: {steps}"
    assert steps[0] > first and steps[-1] == total
    for p in seen:
        assert p.total_steps == total and p.first_step == first
        assert p.time == pytest.approx(p.step * dt, rel=1e-9)
        assert p.kinetic_energy is not None and math.isfinite(p.kinetic_energy)
        assert p.kinetic_energy >= 0.0
        assert p.particle_steps_per_second is not None and p.particle_steps_per_second > 0
        assert p.eta_seconds is not None and p.eta_seconds >= 0.0
        assert 0.0 < p.fraction <= 1.0
    assert seen[-1].eta_seconds == 0.0 and seen[-1].fraction == 1.0


def test_callback_gets_increasing_steps_ending_at_the_total(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    scene = small_chute()
    seen: list[RunProgress] = []
    summary = run_scene(scene, tmp_path / "run", progress=seen.append)
    check_records(seen, TOTAL, scene.run.dt)
    # at every output event (here every 500 steps) and no more often
    assert [p.step for p in seen] == list(range(500, TOTAL + 1, 500))
    assert seen[-1].kinetic_energy == pytest.approx(summary["kinetic_energy"], rel=1e-12)
    assert capsys.readouterr().err == ""  # a callback replaces the display


@pytest.mark.parametrize("progress", [False, None])
def test_false_or_none_is_silent(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 progress: bool | None) -> None:
    run_scene(small_chute(1000), tmp_path / "run", progress=progress)
    assert capsys.readouterr().err == ""


def test_true_writes_plain_lines_when_stderr_is_not_a_terminal(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_scene(small_chute(), tmp_path / "run", progress=True)
    err = capsys.readouterr().err
    assert "\r" not in err  # a log gets lines, never a bar redrawn in place
    lines = err.splitlines()
    assert 1 <= len(lines) <= 3  # the first, and the last held back by the interval
    assert lines[-1].strip().startswith(f"step       {TOTAL}/{TOTAL} (100.0%)")
    for word in ("KE", "M particle-steps/s", "ETA"):
        assert word in lines[-1]


def test_the_bar_carries_the_lines_information() -> None:
    stream = io.StringIO()
    display = ProgressDisplay(mode="bar", stream=stream)
    for step in range(0, 10001, 2500):
        display(RunProgress(step, 10000, step * 1e-4, 1.25, 2.5e7, 1.0))
    display.close()
    text = stream.getvalue()
    assert "reference" in text and "10.0k/10.0k" in text and "100%" in text
    assert "KE 1.25" in text and "25.00 M particle-steps/s" in text


def test_lines_hold_back_within_the_interval_and_write_the_last() -> None:
    stream = io.StringIO()
    display = ProgressDisplay(mode="lines", stream=stream, line_interval=3600.0)
    for step in (100, 200, 300):
        display(RunProgress(step, 300, step * 1e-4, None, 1e6, 0.0, engine="lammps"))
    display.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and "[lammps] step        100/300" in lines[0]
    assert "300/300 (100.0%)" in lines[1] and "KE" not in lines[1]
    assert format_line(RunProgress(0, 0, 0.0, None, None, None)).endswith("ETA     inf s")


def test_a_callback_that_raises_stops_the_run_resumably(tmp_path: Path) -> None:
    scene = small_chute()
    out = tmp_path / "run"

    class Enough(Exception):
        pass

    def stop_at_1500(p: RunProgress) -> None:
        if p.step >= 1500:
            raise Enough("seen enough")

    with pytest.raises(Enough) as caught:
        run_scene(scene, out, progress=stop_at_1500)
    assert any("resume with: bagnold run --resume" in note for note in caught.value.__notes__)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 1500 and not summary["completed"]
    # a checkpoint at the step it stopped: the resume continues from there to the total
    seen: list[RunProgress] = []
    summary = run_scene(scene, out, resume=True, progress=seen.append)
    assert summary["completed"] and summary["steps"] == TOTAL
    check_records(seen, TOTAL, scene.run.dt, first=1500)


def test_a_callback_raising_on_the_last_chunk_leaves_a_completed_run(tmp_path: Path) -> None:
    def fail_at_end(p: RunProgress) -> None:
        if p.step == p.total_steps:
            raise RuntimeError("plot failed")

    with pytest.raises(RuntimeError, match="plot failed"):
        run_scene(small_chute(1000), tmp_path / "run", progress=fail_at_end)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["completed"]


def test_progress_of_another_type_is_refused() -> None:
    with pytest.raises(TypeError, match="progress = 3"):
        ProgressMeter(3, engine="reference", total=10, particles=1, dt=1.0)  # type: ignore


def test_an_engine_subprocess_reports_steps_of_the_whole_run(tmp_path: Path) -> None:
    """An adapter's hook: thermo lines of a resumed invocation (counted from 0 by the engine)
    become records counted from the run's start; a raising callback is kept, not lost on
    the log-reading thread, and the engine's output is still read to its end."""
    script = ("print('Step KinEng'); [print(f'  {s} 0.5') for s in range(0, 1001, 250)]; "
              "print('Loop time of 0.1')")
    seen: list[RunProgress] = []

    def callback(p: RunProgress) -> None:
        seen.append(p)
        if p.step >= 2750:
            raise ValueError("stop calling me")

    reporter = ProgressReporter("lammps", 3000, 40, callback, offset=2000, dt=1e-4)
    outcome = run_engine_process([sys.executable, "-c", script], tmp_path, tmp_path / "log",
                                 timeout=30, step_of_line=ThermoProgress(),
                                 is_error_line=lambda line: False, progress=reporter)
    reporter.finish(1000)
    assert outcome.returncode == 0 and "Loop time" in (tmp_path / "log").read_text()
    assert [p.step for p in seen] == [2000, 2250, 2500, 2750]  # none after it raised
    assert all(p.engine == "lammps" and p.kinetic_energy is None for p in seen)
    assert seen[1].time == pytest.approx(0.225) and seen[1].first_step == 2000
    assert isinstance(reporter.error, ValueError)
    with pytest.raises(ValueError, match="stop calling me") as caught:
        reporter.raise_error("engine lammps ran to step 3000")
    assert "progress callback" in caught.value.__notes__[0]


@pytest.mark.engines
def test_lammps_adapter_calls_the_callback(tmp_path: Path) -> None:
    require_executable("lammps")
    scene = Scene.from_dict({
        "name": "progress-lammps", "dimension": 3, "seed": 11, "box": {"lx": 4.3, "ly": 3.7},
        "bottom": {"kind": "rough-rcp"}, "fill": {"count": 30},
        "run": {"dt": 1e-4, "steps": 2000, "sample_every": 1000, "series_every": 500}})
    seen: list[RunProgress] = []
    LammpsAdapter().run_scene(scene, tmp_path / "run", progress=seen.append)
    steps = [p.step for p in seen]
    assert steps == sorted(set(steps)) and steps[-1] == 2000
    assert all(p.engine == "lammps" and p.total_steps == 2000 for p in seen)
