"""``run_scene`` into a folder that already holds a run refuses unless ``overwrite=True``
(main 9fb74bd silently deleted the old run there, which the command line refuses)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bagnold.adapters import get_adapter
from bagnold.manifest import ExistingRunError, held_run_files
from bagnold.reference_engine import run_scene
from bagnold.scene import Scene

SCENE = Scene.from_dict({
    "name": "keep", "dimension": 2, "seed": 2, "box": {"lx": 12.0},
    "gravity": {"tilt_deg": 20.0}, "bottom": {"kind": "regular-array", "diameter": 2.0},
    "fill": {"count": 8}, "run": {"steps": 40, "sample_every": 20, "checkpoint_every": 20},
})


def test_a_fresh_run_into_a_run_directory_is_refused_and_leaves_it_intact(tmp_path: Path
                                                                            ) -> None:
    run_scene(SCENE, tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(ExistingRunError) as info:
        run_scene(SCENE.with_run(steps=20), tmp_path)
    message = str(info.value)
    assert str(tmp_path) in message and "summary.json" in message
    assert "overwrite=True" in message
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert after == before


def test_overwrite_replaces_the_run(tmp_path: Path) -> None:
    run_scene(SCENE, tmp_path)
    summary = run_scene(SCENE.with_run(steps=20), tmp_path, overwrite=True)
    assert summary.steps == 20
    assert json.loads((tmp_path / "summary.json").read_text())["steps"] == 20


def test_resume_and_an_empty_folder_need_no_overwrite(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")  # not a run: no marker
    assert held_run_files(tmp_path) == []
    run_scene(SCENE.with_run(steps=20), tmp_path)
    summary = run_scene(SCENE, tmp_path, resume=True)
    assert summary.steps == 40


def test_the_adapter_interface_has_the_same_rule(tmp_path: Path) -> None:
    adapter = get_adapter("reference")
    adapter.run_scene(SCENE, tmp_path)
    with pytest.raises(ExistingRunError):
        adapter.run_scene(SCENE, tmp_path)
    adapter.run_scene(SCENE, tmp_path, overwrite=True)
