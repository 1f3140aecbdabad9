"""Whether the real DEM engines are present, for the cross-engine tests (marker ``engines``).

A missing engine skips its tests with a reason, except with ``BAGNOLD_REQUIRE_ENGINES=1``
(set by CI, which installs them): then the same test fails, so that an install that broke
cannot pass as a run where everything was skipped.
"""

from __future__ import annotations

import os
import shutil

import pytest

REQUIRE_ENGINES_VARIABLE = "BAGNOLD_REQUIRE_ENGINES"
EXECUTABLES = {"lammps": "lmp", "liggghts": "liggghts", "yade": "yade", "mpirun": "mpirun"}


def engines_required() -> bool:
    value = os.environ.get(REQUIRE_ENGINES_VARIABLE, "0")
    if value not in ("0", "1"):
        raise ValueError(f"{REQUIRE_ENGINES_VARIABLE} = {value!r}: must be 0 or 1")
    return value == "1"


def require_executable(name: str) -> None:
    """Skip (or, with BAGNOLD_REQUIRE_ENGINES=1, fail) when ``name``'s executable is absent."""
    if name == "reference":
        return
    if name not in EXECUTABLES:
        raise ValueError(f"engine {name!r} is not one of {sorted(EXECUTABLES)}")
    if shutil.which(EXECUTABLES[name]) is not None:
        return
    message = (f"{name} is not installed ({EXECUTABLES[name]!r} not on PATH; CI installs it "
               "with apt-get)")
    if engines_required():
        pytest.fail(f"{message}; {REQUIRE_ENGINES_VARIABLE}=1 requires it", pytrace=False)
    pytest.skip(message)
