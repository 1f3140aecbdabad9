"""The typed failure record of a run directory (``bagnold.rundir.RunFailure`` in
``failure.json``): written as strict JSON with the keys older readers use, read back field for
field (non-finite numbers included), older files without the typed fields still read, and a
damaged record refused with its key, value and what is allowed."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from bagnold.rundir import (
    DIVERGENCES,
    FailureKind,
    RunDirectory,
    RunFailure,
    read_failure,
)


def test_a_failure_round_trips_with_the_keys_older_readers_use(tmp_path: Path) -> None:
    failure = RunFailure(FailureKind.NON_FINITE_STATE, "non-finite velocity of particle id 3",
                         120, "velocity", -math.inf, None)
    RunDirectory(tmp_path).write_failure(failure, checkpoint="checkpoint.npz",
                                         checkpoint_step=100, resume="resume with: ...")
    text = (tmp_path / "failure.json").read_text()
    data = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in strict JSON"))
    # what 9fb74bd's readers read, and the details, unchanged
    assert (data["message"], data["step"], data["checkpoint_step"]) == (
        failure.message, 120, 100)
    assert (data["kind"], data["quantity"], data["value"], data["limit"]) == (
        "non-finite-state", "velocity", "-inf", None)
    assert read_failure(tmp_path) == failure


def test_a_nan_value_survives_the_file(tmp_path: Path) -> None:
    failure = RunFailure(FailureKind.NON_FINITE_STATE, "m", 3, "max_overlap", math.nan, 0.1)
    RunDirectory(tmp_path).write_failure(failure)
    back = read_failure(tmp_path)
    assert back is not None and math.isnan(back.value) and back.limit == 0.1


def test_an_older_failure_json_is_read_as_unrecorded(tmp_path: Path) -> None:
    (tmp_path / "failure.json").write_text(json.dumps(
        {"message": "interrupted at step 40", "step": 40, "checkpoint": "checkpoint.npz",
         "checkpoint_step": 20, "resume": "resume with: bagnold run --resume x"}))
    back = read_failure(tmp_path)
    assert back == RunFailure(FailureKind.UNRECORDED, "interrupted at step 40", 40)
    assert not back.diverged
    assert read_failure(tmp_path / "absent") is None


@pytest.mark.parametrize(("record", "refusal"), [
    ({"kind": "blew-up", "step": 1}, r"key 'kind' = 'blew-up': must be one of \['non-finite"),
    ({"kind": "timeout", "step": "7"}, r"key 'step' = '7': must be an integer"),
    ({"kind": "timeout", "step": 1, "value": "big"},
     r"key 'value' = 'big': must be a number, null, or one of \['-inf', 'inf', 'nan'\]"),
])
def test_a_damaged_record_names_the_key_the_value_and_the_allowed(tmp_path: Path,
                                                                  record: dict,
                                                                  refusal: str) -> None:
    (tmp_path / "failure.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match=refusal):
        read_failure(tmp_path)


def test_only_a_failure_record_is_written() -> None:
    with pytest.raises(TypeError, match="must be a RunFailure"):
        RunDirectory(Path("unused")).write_failure("energy runaway")  # type: ignore[arg-type]


def test_the_divergences_are_the_blow_ups() -> None:
    assert {k for k in FailureKind if k.diverged} == DIVERGENCES
    assert FailureKind.ENERGY_RUNAWAY.diverged and not FailureKind.TIMEOUT.diverged
    assert not FailureKind.UNRECORDED.diverged and not FailureKind.BOX_TOO_SMALL.diverged
