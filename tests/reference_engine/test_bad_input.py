"""Bad input is refused with one message naming the key, the value and the allowed range;
a run that blows up stops with a diagnostic and keeps its last good checkpoint."""

from __future__ import annotations

import json
from typing import Any

import pytest

from bagnold.reference_engine import BlowUpError, run_scene
from bagnold.scene import Scene, SceneError, build_initial_state, laws


def base_scene(**changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "bad", "dimension": 3, "seed": 1, "box": {"lx": 8.0, "ly": 8.0},
        "contact": {"law": laws.LINEAR.name, **laws.TABLE_I_LINEAR.as_dict()},
        "bottom": {"kind": "rough-rcp"}, "fill": {"count": 50},
        "run": {"dt": 1e-4, "steps": 100},
    }
    for section, table in changes.items():
        if isinstance(table, dict):
            data.setdefault(section, {}).update(table)
        else:
            data[section] = table
    return data


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [
        ({"contact": {"kn": -1.0}}, ["[contact] kn", "-1.0", "> 0"]),
        ({"contact": {"mu": -0.1}}, ["[contact] mu", "-0.1", ">= 0"]),
        ({"contact": {"law": "hooke"}}, ["[contact] law", "'hooke'", "linear", "hertz"]),
        ({"run": {"dt": 1e-3}}, ["[run] dt", "0.001", "stability limit"]),
        ({"dimension": 4}, ["dimension", "4", "2 or 3"]),
        ({"gravity": {"tilt_deg": 95.0}}, ["[gravity] tilt_deg", "95.0", "(-90, 90)"]),
        ({"run": {"integrator": "euler"}}, ["[run] integrator", "'euler'", "gear3"]),
        ({"box": {"lx": 1.0}}, ["[box] lx", "1.0", ">="]),
        ({"contact": {"stiffness": 1.0}}, ["[contact] stiffness", "unknown", "kn"]),
        ({"run": {"sample_every": 0}}, ["[run] sample_every", "0", ">= 1"]),
    ],
)
def test_bad_scene_is_refused_with_key_value_and_range(changes: dict, fragments: list[str]
                                                       ) -> None:
    with pytest.raises(SceneError) as info:
        Scene.from_dict(base_scene(**changes))
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_missing_required_key() -> None:
    data = base_scene()
    del data["dimension"]
    with pytest.raises(SceneError, match=r"dimension is missing"):
        Scene.from_dict(data)


def test_overlapping_mobile_particles_are_refused() -> None:
    data = base_scene(fill={"count": 0})
    data.pop("fill")
    data["bottom"] = {"kind": "none"}
    data["particles"] = [{"x": 2.0, "y": 2.0, "z": 2.0}, {"x": 2.5, "y": 2.0, "z": 2.0}]
    scene = Scene.from_dict(data)
    with pytest.raises(SceneError, match=r"id 0 and id 1 overlap by 0.5"):
        build_initial_state(scene)


def test_overlapping_fixed_particles_are_allowed() -> None:
    data = base_scene()
    data.pop("fill")
    data["bottom"] = {"kind": "none"}
    data["particles"] = [{"x": 2.0, "y": 2.0, "z": 2.0, "fixed": True},
                         {"x": 2.5, "y": 2.0, "z": 2.0, "fixed": True}]
    assert build_initial_state(Scene.from_dict(data)).count == 2


def test_blow_up_stops_with_diagnostic_and_keeps_checkpoint(tmp_path: Any) -> None:
    # A time step far beyond the contact time: particles pass through each other and the
    # overlap bound trips. Checkpoints every 50 steps; the run fails after the first one.
    data = base_scene(run={"dt": 5e-3, "allow_large_dt": True, "steps": 20000,
                           "checkpoint_every": 50, "sample_every": 50, "max_overlap": 0.05})
    data["fill"] = {"count": 300}
    data["gravity"] = {"g": 1.0, "tilt_deg": 0.0}
    scene = Scene.from_dict(data)
    # The energy guard (dK/dt <= gravity's power) or the overlap bound, whichever trips first.
    stopped = r"energy runaway|overlap .* exceeds the bound 0.05"
    with pytest.raises(BlowUpError, match=stopped) as info:
        run_scene(scene, tmp_path)
    assert "last good checkpoint" in str(info.value)
    failure = json.loads((tmp_path / "failure.json").read_text())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] is False and summary["failure"]
    assert (tmp_path / "checkpoint.npz").exists()
    assert failure["step"] > 50
