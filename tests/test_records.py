"""study.json: one typed record written by every study and read by every report; a record
from someone else is checked key by key."""

from __future__ import annotations

import ast
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

import bagnold
from bagnold.records import (
    STUDY_FILE,
    StudyRecord,
    StudyRecordError,
    read_study_record,
    write_study_record,
)
from bagnold.safefs import UnsafePathError


def _record(**details: object) -> StudyRecord:
    return StudyRecord(study="tilt", preset="smoke", engines=("lammps", "reference"), jobs=3,
                       wall_seconds=1.5, job_seconds=2.5, workers=2, details=details)


def test_round_trip_keeps_core_and_details_flat(tmp_path: Path) -> None:
    write_study_record(tmp_path, _record(policy={"confidence": 0.95}, layers=np.float64(17.5),
                                         missing=math.nan), default=lambda v: v.item())
    data = json.loads((tmp_path / STUDY_FILE).read_text())
    assert data["study"] == "tilt" and data["policy"] == {"confidence": 0.95}
    assert data["layers"] == 17.5 and data["missing"] is None  # strict JSON: NaN -> null
    back = read_study_record(tmp_path)
    assert back.engines == ("lammps", "reference") and back.jobs == 3
    assert back.details["policy"] == {"confidence": 0.95}


@pytest.mark.parametrize(("key", "value", "message"), [
    ("study", "rm -rf", "study = 'rm -rf'"),
    ("jobs", -1, "jobs = -1"),
    ("engines", "lammps", "engines = 'lammps'"),
    ("wall_seconds", "soon", "wall_seconds = 'soon'"),
    ("format", 99, "format = 99"),
])
def test_a_bad_record_names_its_key_and_value(tmp_path: Path, key: str, value: object,
                                               message: str) -> None:
    data = _record().to_dict()
    data[key] = value
    (tmp_path / STUDY_FILE).write_text(json.dumps(data))
    with pytest.raises(StudyRecordError, match=message.replace("(", r"\(")):
        read_study_record(tmp_path)


def test_details_cannot_shadow_the_core() -> None:
    with pytest.raises(StudyRecordError, match="core keys"):
        _record(jobs=5)


def test_missing_malformed_and_linked_records_are_refused(tmp_path: Path) -> None:
    with pytest.raises(StudyRecordError, match="not a study directory"):
        read_study_record(tmp_path)
    (tmp_path / STUDY_FILE).write_text("{not json")
    with pytest.raises(StudyRecordError, match="not JSON"):
        read_study_record(tmp_path)
    (tmp_path / STUDY_FILE).unlink()
    target = tmp_path / "elsewhere.json"
    target.write_text(json.dumps(_record().to_dict()))
    os.symlink(target, tmp_path / STUDY_FILE)
    with pytest.raises(UnsafePathError):
        read_study_record(tmp_path)


def test_every_study_writes_and_every_report_reads_through_the_record() -> None:
    """No module but bagnold.records opens study.json itself."""
    package = Path(bagnold.__file__).parent
    offenders = []
    for path in sorted(package.rglob("*.py")):
        if path.name == "records.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value == STUDY_FILE:
                offenders.append(str(path.relative_to(package)))
    assert not offenders, f"study.json handled outside bagnold.records: {offenders}"
