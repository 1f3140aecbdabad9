"""The package's data flow (ARCHITECTURE.md) as a test: no module imports a later stage.

Scene -> engine (reference engine, adapters) -> run directory -> analysis -> studies ->
report. Read statically from every ``import`` in the source, so a lazy import inside a
function counts as much as one at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

import bagnold

PACKAGE = Path(bagnold.__file__).parent

# Which parts each part may import (its own modules always). Formats and provenance first:
# ``safefs`` (regular files inside a folder, nothing followed) imports nothing of bagnold,
# ``manifest`` only ``safefs``, ``rundir`` those and the scene's state-file format, so that
# writers (engines) and readers (analysis) share them without knowing each other.
ALLOWED: dict[str, set[str]] = {
    "provenance": {"__init__"},
    # scipy's routines imported on first call (importing bagnold stays fast)
    "_lazy": set(),
    "safefs": set(),
    # the progress record and display every engine's run_scene reports through
    "progress": set(),
    "manifest": {"safefs"},
    # study.json, written by every study and read by every report
    "records": {"safefs"},
    "scene": {"__init__", "_lazy"},
    "rundir": {"scene", "safefs", "manifest"},
    "reference_engine": {"__init__", "scene", "rundir", "manifest", "provenance", "progress"},
    "adapters": {"__init__", "_lazy", "scene", "rundir", "manifest", "provenance",
                 "reference_engine", "progress"},
    # beside the adapters; the exporter also writes the analysis' profiles
    "interop": {"__init__", "scene", "rundir", "manifest", "provenance", "adapters",
                "analysis"},
    "analysis": {"__init__", "rundir", "scene"},
    "studies": {"__init__", "scene", "rundir", "manifest", "provenance", "reference_engine",
                "adapters", "analysis", "records"},
    # the report reads files: the analysis' table readers at most, never engines or studies
    "report": {"__init__", "analysis", "rundir", "records"},
    # beside the studies: they run engines and the analysis
    "audit": {"__init__", "scene", "rundir", "manifest", "provenance", "adapters",
              "reference_engine", "analysis"},
    # check --input reads the user's LAMMPS/LIGGGHTS input with interop's reader (as data)
    "check": {"__init__", "scene", "rundir", "manifest", "provenance", "adapters",
              "reference_engine", "analysis", "audit", "interop"},
}


def _part(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return parts[0]


def _imported_parts(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        names: list[str] = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        for name in names:
            if name == "bagnold":
                found.add("__init__")
            elif name.startswith("bagnold."):
                found.add(name.split(".")[1])
    return found


def test_no_part_imports_against_the_flow() -> None:
    violations = []
    for path in sorted(PACKAGE.rglob("*.py")):
        part = _part(path)
        if part in ("cli", "__init__", "__main__"):
            continue  # the command line and the package root compose everything
        assert part in ALLOWED, f"{path}: part {part!r} is not in the architecture map"
        for target in _imported_parts(path) - {part} - ALLOWED[part]:
            violations.append(f"{path.relative_to(PACKAGE)} imports bagnold.{target}")
    assert not violations, "imports against the data flow:\n" + "\n".join(violations)


def test_the_map_catches_a_backward_import(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from bagnold.studies import run_study\n    return run_study\n")
    assert "studies" in _imported_parts(module)
    assert "studies" not in ALLOWED["analysis"] | ALLOWED["report"]
