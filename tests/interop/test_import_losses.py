"""An import never loses data silently (each case was accepted by main 9fb74bd with exit 0):
a malformed frame names its file, frame and line, or is skipped and listed with
``--skip-bad-frames``; a truncated last frame the same; ``--out`` onto a run refuses without
``--overwrite`` and replaces it whole with it; the scene names its files relative to the run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bagnold.interop import DumpImportError, ImportSettings, import_dumps
from bagnold.interop.dumps import DumpFrameError
from bagnold.manifest import ExistingRunError, verify_manifest
from bagnold.reference_engine import run_scene
from bagnold.rundir import read_snapshots
from bagnold.scene import Scene, load_scene
from tests.interop.test_importer import STANDARD, dump_text, pile

SETTINGS = ImportSettings(fixed_types=(2,), tilt_deg=24.0, dt=1e-4, law="hertz",
                          assume_masses=True)
COLUMNS = STANDARD + ["mass"]


def four_frames() -> list[str]:
    return [dump_text(1000 * k, pile(k), COLUMNS) for k in range(4)]


def line_of(text: str, needle: str, occurrence: int = 1) -> int:
    """1-based line number of the ``occurrence``-th line starting with ``needle``."""
    hits = [k for k, line in enumerate(text.splitlines(), start=1) if line.startswith(needle)]
    return hits[occurrence - 1]


def bagnold(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bagnold.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_a_timestep_that_is_not_an_integer_names_file_frame_and_line(tmp_path: Path) -> None:
    frames = four_frames()
    frames[1] = frames[1].replace("ITEM: TIMESTEP\n1000\n", "ITEM: TIMESTEP\n1e3\n")
    text = "".join(frames)
    dump = tmp_path / "run.dump"
    dump.write_text(text)
    with pytest.raises(DumpFrameError) as info:
        import_dumps([dump], tmp_path / "run", SETTINGS)
    error = info.value
    assert (error.file, error.frame, error.step) == (dump, 2, None)
    assert error.line == line_of(text, "1e3")
    assert f"{dump}: frame 2 (step unreadable), line {error.line}:" in str(error)
    assert "'1e3' is not an integer" in str(error)
    assert not (tmp_path / "run").exists()  # nothing half-written

    skipping = ImportSettings(**{**SETTINGS.__dict__, "skip_bad_frames": True})
    summary = import_dumps([dump], tmp_path / "run", skipping)
    assert summary["frames"] == 3
    assert [s.step for s in read_snapshots(tmp_path / "run")] == [0, 2000, 3000]
    (skipped,) = summary["skipped_frames"]
    assert skipped["frame"] == 2 and skipped["line"] == error.line
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["skipped_frames"] == [
        skipped]


def test_a_row_with_an_extra_value_names_its_line(tmp_path: Path) -> None:
    frames = four_frames()
    lines = frames[2].splitlines()
    lines[9 + 4] += " 7.5"  # the fifth atom of frame 3
    frames[2] = "\n".join(lines) + "\n"
    text = "".join(frames)
    dump = tmp_path / "run.dump"
    dump.write_text(text)
    with pytest.raises(DumpFrameError) as info:
        import_dumps([dump], tmp_path / "run", SETTINGS)
    error = info.value
    assert (error.frame, error.step) == (3, 2000)
    assert error.line == line_of(text, "ITEM: ATOMS", 3) + 5
    assert "14 values where the header names 13 columns" in str(error)


@pytest.mark.parametrize(("damage", "why"), [
    (lambda row: row.rsplit(" ", 1)[0], "12 values where the header names 13"),
    (lambda row: row.replace(row.split()[2], "abc", 1), "column x = 'abc' is not a number"),
    (lambda row: row.replace(row.split()[5], "nan", 1), "is not finite"),
])
def test_short_rows_and_bad_values_name_their_line(tmp_path: Path, damage, why) -> None:
    frames = four_frames()
    lines = frames[1].splitlines()
    lines[9 + 2] = damage(lines[9 + 2])
    frames[1] = "\n".join(lines) + "\n"
    text = "".join(frames)
    dump = tmp_path / "run.dump"
    dump.write_text(text)
    with pytest.raises(DumpFrameError, match=why) as info:
        import_dumps([dump], tmp_path / "run", SETTINGS)
    assert info.value.line == line_of(text, "ITEM: ATOMS", 2) + 3


def test_fewer_rows_than_announced_is_a_bad_frame_not_a_shifted_one(tmp_path: Path) -> None:
    frames = four_frames()
    lines = frames[1].splitlines()
    del lines[9 + 3]  # one atom row missing: the next frame's TIMESTEP falls inside the rows
    frames[1] = "\n".join(lines) + "\n"
    text = "".join(frames)
    dump = tmp_path / "run.dump"
    dump.write_text(text)
    with pytest.raises(DumpFrameError, match="15 rows where ITEM: NUMBER OF ATOMS says 16"):
        import_dumps([dump], tmp_path / "run", SETTINGS)
    skipping = ImportSettings(**{**SETTINGS.__dict__, "skip_bad_frames": True})
    summary = import_dumps([dump], tmp_path / "run", skipping)
    assert [s.step for s in read_snapshots(tmp_path / "run")] == [0, 2000, 3000]
    assert [s["frame"] for s in summary["skipped_frames"]] == [2]


def test_a_truncated_last_frame_is_reported(tmp_path: Path) -> None:
    text = "".join(four_frames())
    cut = text[:text.rindex("\n", 0, len(text) - 200)]  # half of the last frame's rows
    dump = tmp_path / "run.dump"
    dump.write_text(cut + "\n")
    with pytest.raises(DumpFrameError, match=r"frame 4 \(step 3000\).*the file ends after "
                                             r"\d+ of the 16 rows .*truncated last frame"):
        import_dumps([dump], tmp_path / "run", SETTINGS)
    done = bagnold("import", str(dump), "--fixed-types", "2", "--tilt", "24", "--dt", "1e-4",
                   "--law", "hertz", "--assume-masses", "--skip-bad-frames", "--out", "run",
                   cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert f"bagnold: skipped frame: {dump}: frame 4 (step 3000)" in done.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["frames"] == 3 and summary["skipped_frames"][0]["step"] == 3000


def test_import_onto_a_run_refuses_and_overwrite_replaces_it_whole(tmp_path: Path) -> None:
    out = tmp_path / "run"
    scene = Scene.from_dict({"name": "old", "dimension": 3, "box": {"lx": 6.0, "ly": 5.0},
                             "gravity": {"tilt_deg": 24.0}, "bottom": {"kind": "rough-rcp"},
                             "fill": {"count": 10},
                             "run": {"steps": 20, "sample_every": 10}})
    run_scene(scene, out)
    (out / "engine_output").mkdir()
    (out / "engine_output" / "raw.dump").write_text("old")
    (out / "profiles.csv").write_text("z,phi\n")
    before = (out / "summary.json").read_bytes()
    assert (out / "checkpoint.npz").exists()
    dump = tmp_path / "a.dump"
    dump.write_text("".join(four_frames()))
    with pytest.raises(ExistingRunError, match="already holds a run"):
        import_dumps([dump], out, SETTINGS)
    assert (out / "summary.json").read_bytes() == before
    refused = bagnold("import", str(dump), "--fixed-types", "2", "--tilt", "24", "--dt",
                      "1e-4", "--law", "hertz", "--assume-masses", "--out", str(out),
                      cwd=tmp_path)
    assert refused.returncode == 2 and "--overwrite" in refused.stderr
    assert "Traceback" not in refused.stderr

    # a failed import with --overwrite leaves the old run as it was
    bad = tmp_path / "bad.dump"
    bad.write_text(dump_text(0, pile(), ["id", "type", "x", "y", "z"]))
    with pytest.raises(DumpImportError):
        import_dumps([bad], out, ImportSettings(**{**SETTINGS.__dict__, "overwrite": True}))
    assert (out / "summary.json").read_bytes() == before

    import_dumps([dump], out, ImportSettings(**{**SETTINGS.__dict__, "overwrite": True}))
    names = sorted(p.name for p in out.iterdir())
    assert names == ["final_state.csv", "initial_state.csv", "manifest.json", "scene.toml",
                     "series.csv", "snapshots", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["source"] == "import"
    assert verify_manifest(out).ok
    assert not [p for p in tmp_path.iterdir() if ".import-" in p.name]  # no leftovers


def test_the_imported_scene_resolves_its_state_wherever_the_run_goes(tmp_path: Path) -> None:
    dump = tmp_path / "a.dump"
    dump.write_text("".join(four_frames()))
    import_dumps([dump], tmp_path / "run", SETTINGS)
    text = (tmp_path / "run" / "scene.toml").read_text()
    assert 'state_file = "initial_state.csv"' in text
    moved = tmp_path / "elsewhere" / "copy"
    shutil.copytree(tmp_path / "run", moved)
    (tmp_path / "initial_state.csv").write_text("id,x,y,z,diameter,fixed\n")  # a decoy here
    here = os.getcwd()
    try:
        os.chdir(tmp_path)
        scene = load_scene(moved / "scene.toml")
        assert scene.resolve_path(scene.state_file or "") == moved / "initial_state.csv"
    finally:
        os.chdir(here)
    from bagnold.scene.generate import read_state_file

    state = read_state_file(scene.resolve_path(scene.state_file or ""))
    assert state.count == pile()["id"].size
    assert np.array_equal(np.sort(state.ids), np.sort(pile()["id"]))
