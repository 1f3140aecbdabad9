"""``study.json``: the one typed record of a study directory, written by every study and read
by every report.

Every study (chute, tilt, accuracy, stability) writes the same core -- which study, preset
and engines, how many jobs, the wall and worker seconds, the command and the date -- and its
own ``details`` (the tilt study's policy and caveats, the accuracy study's budget, ...).
On disk the details sit beside the core keys at the top level, as before, so a report or
another tool reads one flat JSON object; the format number says which layout it is.

A study directory may come from someone else: :func:`read_study_record` checks every core key's
type and names the key, the value and what was expected, and reads only a regular file inside
the folder (:mod:`bagnold.safefs`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bagnold.safefs import check_regular_file, member_path, write_member_text

STUDY_FILE = "study.json"
FORMAT = 1
STUDIES = ("chute", "tilt", "accuracy", "stability")


class StudyRecordError(ValueError):
    """A study.json that is missing, malformed or not of this format."""


@dataclass(frozen=True)
class StudyRecord:
    """The core every study records, and its ``details``."""

    study: str
    preset: str
    engines: tuple[str, ...]
    jobs: int
    wall_seconds: float | None = None
    job_seconds: float | None = None
    jobs_skipped: int = 0
    workers: int | None = None
    dask: str | None = None
    command: str = field(default_factory=lambda: " ".join(sys.argv))
    date: str = field(default_factory=lambda: time.strftime("%Y-%m-%d %H:%M:%S"))
    details: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.study not in STUDIES:
            raise StudyRecordError(f"study = {self.study!r}: not one of {list(STUDIES)}")
        if not isinstance(self.preset, str) or not self.preset:
            raise StudyRecordError(f"preset = {self.preset!r}: must be a non-empty string")
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 0:
            raise StudyRecordError(f"jobs = {self.jobs!r}: must be an integer >= 0")
        for name in ("wall_seconds", "job_seconds"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float)
                                          and math.isfinite(value) and value >= 0):
                raise StudyRecordError(f"{name} = {value!r}: must be a finite number >= 0 "
                                       "or null")
        clash = sorted(set(self.details) & set(CORE_KEYS))
        if clash:
            raise StudyRecordError(f"details repeat core keys {clash}: rename them")

    def to_dict(self) -> dict[str, Any]:
        """The flat JSON object: the core keys, ``format``, then the details."""
        core = {"format": FORMAT, "study": self.study, "preset": self.preset,
                "engines": list(self.engines), "jobs": self.jobs,
                "wall_seconds": self.wall_seconds, "job_seconds": self.job_seconds,
                "jobs_skipped": self.jobs_skipped, "workers": self.workers,
                "dask": self.dask, "command": self.command, "date": self.date}
        return {**core, **dict(self.details)}


CORE_KEYS = ("format", "study", "preset", "engines", "jobs", "wall_seconds", "job_seconds",
             "jobs_skipped", "workers", "dask", "command", "date")


def write_study_record(study_dir: str | Path, record: StudyRecord,
                       default: Any = None) -> Path:
    """Write ``study_dir/study.json`` atomically (``default``: json's fallback encoder for
    the details, e.g. numpy scalars)."""
    # through the encoder once (numpy scalars become numbers), then NaN and inf become null:
    # study.json stays strict JSON that any reader parses
    plain = json.loads(json.dumps(record.to_dict(), default=default))
    text = json.dumps(_finite(plain), indent=2, allow_nan=False)
    return write_member_text(Path(study_dir), STUDY_FILE, text + "\n")


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def _expect(data: Mapping[str, Any], key: str, kinds: tuple[type, ...], what: str,
            optional: bool = False) -> Any:
    if key not in data:
        if optional:
            return None
        raise StudyRecordError(f"study.json has no {key!r}: expected {what}")
    value = data[key]
    if value is None and optional:
        return None
    if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
        raise StudyRecordError(f"study.json {key} = {value!r}: expected {what}")
    return value


def read_study_record(study_dir: str | Path) -> StudyRecord:
    """The record of a study directory, checked (:class:`StudyRecordError` names the key)."""
    path = member_path(Path(study_dir), STUDY_FILE)
    if not path.exists():
        raise StudyRecordError(f"{path} does not exist: not a study directory")
    check_regular_file(path)
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise StudyRecordError(f"{path} is not JSON: {error}") from None
    if not isinstance(data, dict):
        raise StudyRecordError(f"{path} holds a {type(data).__name__}, not a JSON object")
    version = data.get("format", FORMAT)  # study.json of earlier versions: the same core
    if version != FORMAT:
        raise StudyRecordError(f"study.json format = {version!r}: this bagnold reads {FORMAT}")
    engines = _expect(data, "engines", (list,), "a list of engine names")
    if not all(isinstance(e, str) for e in engines):
        raise StudyRecordError(f"study.json engines = {engines!r}: expected strings")
    details = {k: v for k, v in data.items() if k not in CORE_KEYS}
    return StudyRecord(
        study=_expect(data, "study", (str,), f"one of {list(STUDIES)}"),
        preset=_expect(data, "preset", (str,), "a preset name"),
        engines=tuple(engines),
        jobs=_expect(data, "jobs", (int,), "an integer", optional=True) or 0,
        wall_seconds=_expect(data, "wall_seconds", (int, float), "seconds", optional=True),
        job_seconds=_expect(data, "job_seconds", (int, float), "seconds", optional=True),
        jobs_skipped=_expect(data, "jobs_skipped", (int,), "an integer", optional=True) or 0,
        workers=_expect(data, "workers", (int,), "an integer", optional=True),
        dask=_expect(data, "dask", (str,), "an address", optional=True),
        command=_expect(data, "command", (str,), "the command line", optional=True) or "",
        date=_expect(data, "date", (str,), "a date", optional=True) or "",
        details=details)
