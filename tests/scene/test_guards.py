"""Physics guards at the Scene contract: mistakes a new user makes are refused, or accepted
with a warning that names the key, the value and why (docs/scene.md, "Refused" and
"Accepted but suspicious"). Each case is one that main 9fb74bd accepted without a word."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bagnold.scene import Scene, SceneError, SceneWarning, build_initial_state, stability
from bagnold.scene.model import SUSPICIOUS_CHECKS

ROOT = Path(__file__).resolve().parents[2]


def chute_2d(**changes: Any) -> dict[str, Any]:
    """A small valid 2D chute: the paper's linear law on a row of diameter-2 disks."""
    data: dict[str, Any] = {
        "name": "guard", "dimension": 2, "seed": 1, "box": {"lx": 20.0},
        "gravity": {"tilt_deg": 20.0}, "contact": {"law": "linear"},
        "bottom": {"kind": "regular-array", "diameter": 2.0}, "fill": {"count": 20},
        "run": {"steps": 10, "sample_every": 10},
    }
    for section, table in changes.items():
        if isinstance(table, dict) and isinstance(data.get(section), dict):
            data[section] = {**data[section], **table}
        else:
            data[section] = table
    return data


def with_particles(particles: list[dict[str, Any]], **changes: Any) -> dict[str, Any]:
    data = chute_2d(**changes)
    data.pop("fill")
    data["particles"] = particles
    return data


def caught(data: dict[str, Any]) -> list[SceneWarning]:
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        Scene.from_dict(data)
    return [w.message for w in seen if isinstance(w.message, SceneWarning)]


# ---- accepted but suspicious: one case per check of docs/scene.md's table -------------------
SUSPICIOUS = {
    "tilt-looks-like-radians": (chute_2d(gravity={"tilt_deg": 0.4}), "[gravity] tilt_deg",
                                "22.92 degrees"),
    "gravity-not-reduced": (chute_2d(gravity={"g": 9.81}), "[gravity] g", "SI units"),
    "unused-box-key": (chute_2d(box={"lx": 20.0, "ly": 5.0}), "[box] ly", "unused in 2D"),
    "tangential-damping-without-effect": (
        chute_2d(contact={"law": "linear", "mu": 0.0, "tau_t_over_tau_n": 0.5}),
        "[contact] tau_t_over_tau_n", "no friction"),
    "diameter-not-reduced": (chute_2d(fill={"count": 20, "diameter": 2.0}),
                             "[fill] diameter", "mean diameter is 2"),
}


def test_every_suspicious_check_has_a_case_and_a_row_in_the_docs() -> None:
    assert set(SUSPICIOUS) == set(SUSPICIOUS_CHECKS)
    text = (ROOT / "docs" / "scene.md").read_text()
    section = text.split("## Accepted but suspicious", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([a-z-]+)` \|", section, flags=re.M)
    assert sorted(rows) == sorted(SUSPICIOUS_CHECKS)


@pytest.mark.parametrize("check", sorted(SUSPICIOUS))
def test_suspicious_setting_is_accepted_with_a_warning_naming_it(check: str) -> None:
    data, key, why = SUSPICIOUS[check]
    found = caught(data)
    assert [w.check for w in found] == [check], [str(w) for w in found]
    assert found[0].key == key and why in str(found[0]), str(found[0])
    assert found[0].to_dict()["check"] == check


def test_the_reference_scene_is_not_suspicious() -> None:
    assert caught(chute_2d()) == []
    # a tilt of 0 (a pile at rest) and g = 0 (no gravity) are meant, not mistakes
    assert caught(chute_2d(gravity={"tilt_deg": 0.0, "g": 0.0})) == []
    assert caught(chute_2d(gravity={"tilt_deg": 1.6})) == []  # above pi/2: degrees


def test_a_tilt_just_below_pi_over_2_still_warns() -> None:
    assert [w.check for w in caught(chute_2d(gravity={"tilt_deg": -1.5}))] == [
        "tilt-looks-like-radians"]


def test_tau_t_without_tau_n_warns() -> None:
    found = caught(chute_2d(contact={"law": "linear", "tau_n": 0.0, "tau_t_over_tau_n": 1.0}))
    assert [w.check for w in found] == ["tangential-damping-without-effect"]
    assert "tau_n = 0" in str(found[0])


# ---- refused --------------------------------------------------------------------------------
def test_friction_switched_off_by_kt_is_refused() -> None:
    with pytest.raises(SceneError) as info:
        Scene.from_dict(chute_2d(contact={"law": "linear", "mu": 0.5, "kt_over_kn": 0.0}))
    message = str(info.value)
    assert "[contact] mu = 0.5" in message and "kt_over_kn = 0" in message
    assert "set mu = 0" in message
    # frictionless said as such is fine
    Scene.from_dict(chute_2d(contact={"law": "linear", "mu": 0.0, "kt_over_kn": 0.0}))


def test_a_grain_crossing_diameters_in_one_step_is_refused() -> None:
    data = with_particles([{"x": 5.0, "y": 0.0, "z": 5.0, "vz": -1e6}])
    with pytest.raises(SceneError) as info:
        Scene.from_dict(data)
    message = str(info.value)
    assert "[run] dt = 0.0001" in message and "[[particles]] 0" in message
    assert "moves |v| dt = 100 d" in message and "at most max_overlap d_min / 2 = 0.05 d" in message
    assert "allow_large_dt" in message
    # explicitly allowed (a stability study), it is accepted
    Scene.from_dict(with_particles([{"x": 5.0, "y": 0.0, "z": 5.0, "vz": -1e6}],
                                   run={"allow_large_dt": True}))


def test_the_step_displacement_bound_is_max_overlap_d_over_2() -> None:
    bound = stability.max_step_displacement(0.1, 1.0)
    assert bound == 0.05
    dt = 1e-4
    at = bound / dt  # 500: the fastest grain the bound allows at dt = 1e-4
    Scene.from_dict(with_particles([{"x": 5.0, "y": 0.0, "z": 5.0, "vx": at * (1 - 1e-9)}]))
    with pytest.raises(SceneError, match=r"\[run\] dt"):
        Scene.from_dict(with_particles([{"x": 5.0, "y": 0.0, "z": 5.0, "vx": at * (1 + 1e-9)}]))
    # halving max_overlap halves the allowed speed
    with pytest.raises(SceneError, match=r"max_overlap d_min / 2 = 0.025 d"):
        Scene.from_dict(with_particles([{"x": 5.0, "y": 0.0, "z": 5.0, "vx": 0.75 * at}],
                                       run={"max_overlap": 0.05}))


def test_a_state_file_with_a_grain_too_fast_is_refused(tmp_path: Path) -> None:
    state = tmp_path / "state.csv"
    state.write_text("id,x,y,z,vx,vy,vz,diameter,fixed\n"
                     "0,5.0,0.0,0.0,0,0,0,2.0,1\n"
                     "1,5.0,0.0,3.0,0,0,-1e6,1.0,0\n")
    data = chute_2d(bottom={"kind": "none"}, init={"state_file": str(state)})
    data.pop("fill")
    scene = Scene.from_dict(data)
    with pytest.raises(SceneError) as info:
        build_initial_state(scene)
    assert "[run] dt" in str(info.value) and "state_file" in str(info.value)
    assert "(id 1)" in str(info.value)


def test_a_grain_below_the_bottom_row_is_refused() -> None:
    scene = Scene.from_dict(with_particles([{"x": 5.0, "y": 0.0, "z": -5.0}]))
    with pytest.raises(SceneError) as info:
        build_initial_state(scene)
    message = str(info.value)
    assert message.startswith("initial configuration: flowing particle id")
    assert "z = -5 is below the bottom" in message


def test_a_grain_inside_the_bottom_is_refused() -> None:
    # overlapping a bottom disk: inside it
    scene = Scene.from_dict(with_particles([{"x": 1.0, "y": 0.0, "z": 0.5}]))
    with pytest.raises(SceneError, match=r"inside the bottom: it overlaps fixed particle"):
        build_initial_state(scene)
    # under a fixed particle without touching it: a base of two rows, the grain between them
    particles = [{"x": 1.0 + 2.0 * k, "y": 0.0, "z": z, "diameter": 2.0, "fixed": True}
                 for k in range(10) for z in (0.0, 4.0)]
    particles.append({"x": 1.0, "y": 0.0, "z": 2.0})
    scene = Scene.from_dict(with_particles(particles, bottom={"kind": "none"}))
    with pytest.raises(SceneError, match=r"is inside the bottom: fixed particle id \d+ lies "
                                         r"straight above its centre"):
        build_initial_state(scene)


def test_a_grain_resting_in_a_hollow_of_the_bottom_is_accepted() -> None:
    # on the row of diameter-2 disks, between two of them: below the tops of its neighbours
    # (z = 1 < 1 + ...), supported from below and beside, nothing over its centre
    gap_z = math.sqrt(1.5**2 - 1.0**2)  # touching both neighbours at x = 0 and x = 2
    state = build_initial_state(Scene.from_dict(with_particles(
        [{"x": 2.0, "y": 0.0, "z": gap_z + 1e-9}])))
    assert state.count == 11
    # without gravity "below" means nothing: a grain there is a collision test, not a mistake
    build_initial_state(Scene.from_dict(with_particles([{"x": 5.0, "y": 0.0, "z": -5.0}],
                                                       gravity={"g": 0.0})))


def test_a_settled_state_of_a_real_run_passes_the_bottom_check() -> None:
    state_file = ROOT / "tests" / "interop" / "data" / "chute2d-flowing-20deg.csv"
    data = chute_2d(bottom={"kind": "none"}, init={"state_file": str(state_file)},
                    box={"lx": 20.3})
    data.pop("fill")
    state = build_initial_state(Scene.from_dict(data))
    assert int(np.sum(~state.fixed)) == 250


# ---- the command line: stderr and summary.json ---------------------------------------------
def test_bagnold_run_prints_the_warning_and_records_it_in_summary_json(tmp_path: Path) -> None:
    scene = tmp_path / "scene.toml"
    scene.write_text('name = "radians"\ndimension = 2\n[box]\nlx = 20.0\n[gravity]\n'
                     'tilt_deg = 0.4\n[bottom]\nkind = "regular-array"\ndiameter = 2.0\n'
                     '[fill]\ncount = 10\n[run]\nsteps = 20\nsample_every = 10\n')
    done = subprocess.run([sys.executable, "-m", "bagnold.cli", "run", str(scene), "--out",
                           str(tmp_path / "run"), "--quiet"], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert ("bagnold: warning: scene key [gravity] tilt_deg = 0.4: looks like radians"
            in done.stderr)
    assert "Warning" not in done.stderr  # not Python's warnings formatter
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [w["check"] for w in summary["scene_warnings"]] == ["tilt-looks-like-radians"]
    audit = subprocess.run([sys.executable, "-m", "bagnold.cli", "audit", str(tmp_path / "run"),
                            "--verify-only"], capture_output=True, text=True, timeout=300)
    assert audit.returncode == 0, audit.stdout + audit.stderr  # the manifest covers it


def test_run_scene_from_python_records_the_warning_in_summary_json(tmp_path: Path) -> None:
    import warnings

    from bagnold.reference_engine import run_scene
    from bagnold.scene import SceneWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        scene = Scene.from_dict({
            "name": "radians", "dimension": 2, "box": {"lx": 20.0},
            "gravity": {"tilt_deg": 0.4}, "bottom": {"kind": "regular-array", "diameter": 2.0},
            "fill": {"count": 10}, "run": {"steps": 20, "sample_every": 10}})
    run_scene(scene, tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [w["check"] for w in summary["scene_warnings"]] == ["tilt-looks-like-radians"]
    clean = scene.with_tilt(22.0)
    run_scene(clean, tmp_path / "clean")
    assert json.loads((tmp_path / "clean" / "summary.json").read_text())["scene_warnings"] == []


def test_bagnold_import_prints_the_warning_and_records_it(tmp_path: Path) -> None:
    from tests.interop.test_importer import STANDARD, dump_text, pile

    (tmp_path / "a.dump").write_text(dump_text(0, pile(), STANDARD + ["mass"]))
    done = subprocess.run([sys.executable, "-m", "bagnold.cli", "import", "a.dump",
                           "--fixed-types", "2", "--tilt", "0.35", "--dt", "1e-4", "--law",
                           "hertz", "--out", "run"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert ("bagnold: warning: scene key [gravity] tilt_deg = 0.35: looks like radians: 0.35 "
            "rad would be 20.05 degrees") in done.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [w["check"] for w in summary["scene_warnings"]] == ["tilt-looks-like-radians"]
    assert math.isclose(summary["scene_warnings"][0]["value"], 0.35)
