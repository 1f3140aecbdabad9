"""The run directory's manifest: a sha256 per file and the run's provenance, in one file.

Contract: :func:`write_manifest` takes a finished (or failed) run directory -- any engine's,
written by :mod:`bagnold.rundir` -- and writes ``manifest.json``: the sha256 and size of
every file in it (``manifest.json`` itself and files the analysis adds later, ``profiles.csv``
and ``bulk.json``, excluded), the provenance already in ``summary.json`` (scene hash, engine
and its version, bagnold version and commit, seed, threads, command) and the environment
(host CPU, platform, Python, numpy), plus the initial state's hash (``initial_state_hash``
of summary.json) and, when it comes from a state file, that file's sha256.
:func:`verify_manifest` reports every file that was edited, truncated, is missing or was
added, by name. Paths are relative, so a copied run directory verifies.

Imports nothing from bagnold but the run-directory format, so that every engine's writer can
call it (one line at the end of each).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1
# Files written beside a run by later stages (analysis), not by the engine.
NOT_RECORDED = frozenset({MANIFEST, "profiles.csv", "bulk.json"})
PROVENANCE_KEYS = ("engine", "engine_version", "engine_variant", "engine_command",
                   "integrator", "dt", "steps", "particles", "threads", "mpi_ranks",
                   "completed", "scene", "initial_state_hash", "invocations")


def sha256_of(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def host_cpu() -> str:
    """The CPU model (Linux ``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment() -> dict[str, Any]:
    """Where this process runs: what a rerun elsewhere may differ in."""
    try:
        import numpy

        numpy_version: str | None = numpy.__version__
    except ImportError:  # pragma: no cover - numpy is a dependency
        numpy_version = None
    return {
        "host": platform.node(),
        "cpu": host_cpu(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy_version,
    }


def recorded_files(run_dir: Path) -> list[str]:
    """Relative POSIX paths of the files a manifest records, sorted."""
    run_dir = Path(run_dir)
    names = []
    for path in run_dir.rglob("*"):
        if path.is_file() and not path.is_symlink():
            rel = path.relative_to(run_dir).as_posix()
            if rel not in NOT_RECORDED:
                names.append(rel)
    return sorted(names)


def _initial_state(run_dir: Path) -> dict[str, Any]:
    """Where the initial state came from, with the state file's sha256 when there is one."""
    scene_file = run_dir / "scene.toml"
    if not scene_file.exists():
        return {"source": "unknown", "reason": "scene.toml missing"}
    import tomllib

    scene = tomllib.loads(scene_file.read_text())
    state_file = scene.get("init", {}).get("state_file")
    if state_file is None:
        source = "particles" if scene.get("particles") else "generated"
        return {"source": source, "seed": scene.get("seed")}
    path = Path(state_file)
    out: dict[str, Any] = {"source": "state_file", "path": str(path), "name": path.name}
    if path.exists():
        out["sha256"] = sha256_of(path)
        out["bytes"] = path.stat().st_size
    else:
        out["sha256"] = None
    return out


def write_manifest(run_dir: str | Path) -> Path:
    """Write ``RUN_DIR/manifest.json`` (see the module docstring); returns its path."""
    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    summary: dict[str, Any] = {}
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
    files = {name: {"sha256": sha256_of(run_dir / name), "bytes": (run_dir / name).stat().st_size}
             for name in recorded_files(run_dir)}
    manifest = {
        "format": MANIFEST_FORMAT,
        "run": {key: summary.get(key) for key in PROVENANCE_KEYS},
        "provenance": summary.get("provenance", {}),
        "environment": environment(),
        "initial_state": {**_initial_state(run_dir),
                          "state_hash": summary.get("initial_state_hash")},
        "files": files,
    }
    path = run_dir / MANIFEST
    path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return path


@dataclass
class Verification:
    """What :func:`verify_manifest` found; ``ok`` when every recorded file is intact."""

    run_dir: Path
    manifest_found: bool
    edited: list[str] = field(default_factory=list)
    truncated: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    added: list[str] = field(default_factory=list)
    checked: int = 0
    problem: str | None = None

    @property
    def ok(self) -> bool:
        return (self.manifest_found and self.problem is None and not self.edited
                and not self.truncated and not self.missing)

    def messages(self) -> list[str]:
        if not self.manifest_found:
            return [f"no {MANIFEST} in {self.run_dir}: the run was written without a manifest "
                    "(by a bagnold older than the audit) or it was deleted"]
        out = [self.problem] if self.problem else []
        out += [f"edited (sha256 differs, same size or longer): {n}" for n in self.edited]
        out += [f"truncated (shorter than recorded): {n}" for n in self.truncated]
        out += [f"missing: {n}" for n in self.missing]
        out += [f"not in the manifest (added after the run; not an error): {n}"
                for n in self.added]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "manifest_found": self.manifest_found, "checked": self.checked,
                "edited": self.edited, "truncated": self.truncated, "missing": self.missing,
                "added": self.added, "problem": self.problem}


def read_manifest(run_dir: str | Path) -> dict[str, Any]:
    return json.loads((Path(run_dir) / MANIFEST).read_text())


def verify_manifest(run_dir: str | Path) -> Verification:
    """Check every file the manifest records: present, same size, same sha256."""
    run_dir = Path(run_dir)
    result = Verification(run_dir, (run_dir / MANIFEST).exists())
    if not result.manifest_found:
        return result
    try:
        files = read_manifest(run_dir)["files"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        result.problem = f"{MANIFEST} is not a readable manifest: {exc}"
        return result
    for name, entry in sorted(files.items()):
        path = run_dir / name
        if not path.is_file():
            result.missing.append(name)
            continue
        result.checked += 1
        size = path.stat().st_size
        if size < entry["bytes"]:
            result.truncated.append(name)
        elif sha256_of(path) != entry["sha256"]:
            result.edited.append(name)
    result.added = [n for n in recorded_files(run_dir) if n not in files]
    return result
