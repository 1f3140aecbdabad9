"""The tilt study uses the reference engine's mixed precision only where an accuracy study's
verdict permits it, system by system, and says so."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bagnold.studies import tilt


def _recommendation(folder: Path, verdicts: dict[str, dict[float, dict[str, str]]]) -> Path:
    entries = [{"system": system, "rows": [
        {"dt": dt, "quantity": q, "verdict": v} for dt, by_q in by_dt.items()
        for q, v in by_q.items()]} for system, by_dt in verdicts.items()]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "recommendation.json").write_text(json.dumps({"precision": entries}))
    return folder


WITHIN = tilt.MIXED_PERMITTING_VERDICT
ALL_WITHIN = {q: WITHIN for q in tilt.MIXED_PERMIT_QUANTITIES}


def test_mixed_is_permitted_only_where_every_quantity_is_within_the_spread_at_the_dt(
        tmp_path: Path) -> None:
    p3, p2 = tilt.PRESETS["smoke"]["3d-hertz"], tilt.PRESETS["smoke"]["2d-linear"]
    folder = _recommendation(tmp_path / "acc", {
        "3d-hertz": {p3.dt: ALL_WITHIN},
        # 2D: the stress ratio beyond the spread at the preset's dt
        "2d-linear": {p2.dt: {**ALL_WITHIN, "stress_ratio": "beyond the spread"}},
    })
    permits = tilt.mixed_precision_permits(folder, "smoke")
    assert permits["3d-hertz"]["precision"] == "mixed"
    assert permits["2d-linear"]["precision"] == "double"
    assert "stress_ratio: beyond the spread" in permits["2d-linear"]["reason"]
    # measured at another dt only: not a permit for this one
    other = _recommendation(tmp_path / "acc2", {"3d-hertz": {p3.dt * 2: ALL_WITHIN}})
    assert tilt.mixed_precision_permits(other, "smoke")["3d-hertz"]["precision"] == "double"
    assert "did not measure" in tilt.mixed_precision_permits(other, "smoke")["3d-hertz"][
        "reason"]
    # the jobs: only the reference engine's scenes of the permitted system run mixed
    jobs = tilt.tilt_jobs("smoke", tmp_path / "study", installed={"reference", "lammps"},
                          precision={s: v["precision"] for s, v in permits.items()})
    for job in jobs:
        expected = ("mixed" if job.engine == "reference"
                    and job.labels["system"] == "3d-hertz"
                    and job.labels["law"] in ("hertz", "linear") else "double")
        assert job.scene.run.precision == expected, job.name
    # without permits, nothing changes: the scenes (and so the job keys) are the double ones
    plain = tilt.tilt_jobs("smoke", tmp_path / "study", installed={"reference", "lammps"})
    assert all(j.scene.run.precision == "double" for j in plain)
    assert all("precision" not in j.scene.to_dict()["run"] for j in plain)


def test_a_file_that_is_not_an_accuracy_recommendation_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no recommendation.json"):
        tilt.mixed_precision_permits(tmp_path, "smoke")
    (tmp_path / "recommendation.json").write_text(json.dumps({"systems": []}))
    with pytest.raises(ValueError, match="key 'precision'"):
        tilt.mixed_precision_permits(tmp_path, "smoke")
    (tmp_path / "recommendation.json").write_text("not json")
    with pytest.raises(ValueError, match="not an accuracy study's recommendation"):
        tilt.mixed_precision_permits(tmp_path, "smoke")


def test_the_report_says_which_arithmetic_each_system_used() -> None:
    from bagnold.report.tilt import _precision_text

    assert "every engine in double" in _precision_text({})
    text = _precision_text({"precision": {"3d-hertz": {"precision": "mixed", "reason": "ok"},
                                          "2d-linear": {"precision": "double",
                                                        "reason": "stays double: x"}}})
    assert "3d-hertz: reference engine in mixed (ok)" in text
    assert "2d-linear: reference engine in double (stays double: x)" in text
