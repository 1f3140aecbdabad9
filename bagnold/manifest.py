"""The run directory's manifest: a sha256 per file and the run's provenance, in one file.

Contract: :func:`write_manifest` takes a finished (or failed) run directory -- any engine's,
written by :mod:`bagnold.rundir` -- and writes ``manifest.json``: the sha256 and size of
every file in it (``manifest.json`` itself excluded, and the files that later stages write
beside the run, which the manifest declares by name in ``written_later``: the analysis'
``profiles.csv`` and ``bulk.json`` and its coarse-grained field files (``fields.json``,
``fields_z``, ``fields_xz``, ``fields_time`` as ``.csv`` and ``.parquet``), the study
runner's ``job.json`` and ``job_error.txt``, the stability study's ``outcome.json`` and
``settled.json``), the provenance already in ``summary.json`` (scene hash, engine
and its version, bagnold version and commit, seed, threads, command) and the environment
(host CPU, platform, Python, numpy), plus the initial state's hash (``initial_state_hash``
of summary.json) and, when it comes from a state file, that file's sha256.
:func:`verify_manifest` reports every file that was edited, truncated, is missing or was
added, by name, and fails on each of them: a file the manifest neither records nor declares as
written later is an addition to the record (a forged snapshot is one). Paths are relative, so a
copied run directory verifies.

A run directory is untrusted input (see docs/security.md): a manifest entry must be a
normalised relative path inside the directory; a symbolic link, FIFO or device anywhere in the
directory fails verification, named, and is never followed or read; a malformed manifest is a
message, not a traceback.

Imports nothing from bagnold but the safe file access (:mod:`bagnold.safefs`), so that every
engine's writer can call it (:meth:`bagnold.rundir.RunDirectory.finish`, the last write of
every run).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bagnold.safefs import (
    UnsafePathError,
    check_regular_file,
    member_path,
    relative_member,
    write_member_text,
)

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 2  # 2: ``written_later`` declared; format 1 (no such key) still verifies
# Files written beside a run by later stages, after the engine's manifest: the analysis (and
# its field files, bagnold.analysis.coarse_grain.FIELD_FILES), the study runner's job record
# and the stability study's cached classification of the run.
# Declared in every manifest as ``written_later``; the runner checks them against job.json.
# What the analysis writes beside a run (bagnold.analysis: profiles, bulk and the
# coarse-grained field files); a fresh start or a resume removes them (rundir.RUN_FILES).
ANALYSIS_FILES = ("profiles.csv", "bulk.json", "fields.json", "fields_time.csv",
                  "fields_time.parquet", "fields_xz.csv", "fields_xz.parquet", "fields_z.csv",
                  "fields_z.parquet")
WRITTEN_LATER = tuple(sorted((*ANALYSIS_FILES, "job.json", "job_error.txt", "outcome.json",
                              "settled.json")))
# What a format-1 manifest (bagnold before WRITTEN_LATER) left out.
FORMAT1_NOT_RECORDED = ("bulk.json", "profiles.csv")
NOT_RECORDED = frozenset({MANIFEST, *WRITTEN_LATER})
# Files (and the snapshots folder) whose presence makes a folder a run directory: a fresh
# run, or an import, into a folder holding any of them replaces a run, so it is refused
# unless asked for (``overwrite``, ``--overwrite``).
RUN_MARKERS = ("summary.json", "series.csv", "checkpoint.npz", "final_state.csv", "snapshots",
               "manifest.json")


class ExistingRunError(FileExistsError):
    """A fresh run or an import into a folder that already holds a run, without overwrite."""


def held_run_files(folder: str | Path) -> list[str]:
    """The :data:`RUN_MARKERS` present in ``folder`` ([] when it holds no run, or is absent);
    a link in a marker's place counts as present (it is never followed)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return [name for name in RUN_MARKERS if os.path.lexists(folder / name)]


def refuse_existing_run(folder: str | Path, overwrite: bool, what: str = "run_scene") -> None:
    """Raise :class:`ExistingRunError` when ``folder`` holds a run and ``overwrite`` is
    false: a run is never replaced silently."""
    held = held_run_files(folder)
    if held and not overwrite:
        raise ExistingRunError(f"{what}: {folder} already holds a run ({', '.join(held)}); "
                               "pass overwrite=True (--overwrite) to replace it, or resume it")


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


def walk_members(run_dir: Path) -> tuple[list[str], list[str]]:
    """(regular files, everything else) under ``run_dir`` as sorted relative POSIX paths;
    links are listed among the others, never followed; a FIFO is never opened."""
    run_dir = Path(run_dir)
    regular, other = [], []
    for folder, dirs, files in os.walk(run_dir, followlinks=False):
        base = Path(folder)
        for name in sorted(dirs):
            if os.path.islink(base / name):
                other.append((base / name).relative_to(run_dir).as_posix())
        for name in files:
            path = base / name
            rel = path.relative_to(run_dir).as_posix()
            mode = os.lstat(path).st_mode
            (regular if stat.S_ISREG(mode) else other).append(rel)
    return sorted(regular), sorted(other)


def recorded_files(run_dir: Path, not_recorded: frozenset[str] = NOT_RECORDED) -> list[str]:
    """Relative POSIX paths of the files a manifest records, sorted."""
    return [name for name in walk_members(run_dir)[0] if name not in not_recorded]


def _initial_state(run_dir: Path) -> dict[str, Any]:
    """Where the initial state came from, with the state file's sha256 when there is one."""
    scene_file = run_dir / "scene.toml"
    if not scene_file.exists():
        return {"source": "unknown", "reason": "scene.toml missing"}
    import tomllib

    scene = tomllib.loads(member_path(run_dir, "scene.toml").read_text())
    state_file = scene.get("init", {}).get("state_file")
    if not isinstance(state_file, str):
        source = "particles" if scene.get("particles") else "generated"
        return {"source": source, "seed": scene.get("seed")}
    path = Path(state_file)
    if not path.is_absolute():
        path = run_dir / path  # a scene's relative paths are relative to its own folder
    out: dict[str, Any] = {"source": "state_file", "path": str(path), "name": path.name}
    try:
        check_regular_file(path, "state file")
        out["sha256"] = sha256_of(path)
        out["bytes"] = path.stat().st_size
    except (OSError, UnsafePathError):
        out["sha256"] = None
    return out


def write_manifest(run_dir: str | Path) -> Path:
    """Write ``RUN_DIR/manifest.json`` (see the module docstring); returns its path."""
    run_dir = Path(run_dir)
    summary_path = member_path(run_dir, "summary.json")
    summary: dict[str, Any] = {}
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
    regular, unsafe = walk_members(run_dir)
    if unsafe:
        raise UnsafePathError(f"{run_dir} holds {unsafe[0]!r}, which is not a regular file "
                              "(a link, FIFO or device): a manifest records regular files only")
    files = {name: {"sha256": sha256_of(run_dir / name), "bytes": (run_dir / name).stat().st_size}
             for name in regular if name not in NOT_RECORDED}
    manifest = {
        "format": MANIFEST_FORMAT,
        "written_later": sorted(WRITTEN_LATER),
        "run": {key: summary.get(key) for key in PROVENANCE_KEYS},
        "provenance": summary.get("provenance", {}),
        "environment": environment(),
        "initial_state": {**_initial_state(run_dir),
                          "state_hash": summary.get("initial_state_hash")},
        "files": files,
    }
    return write_member_text(run_dir, MANIFEST, json.dumps(manifest, indent=2, sort_keys=True)
                             + "\n")


@dataclass
class Verification:
    """What :func:`verify_manifest` found; ``ok`` when every recorded file is intact."""

    run_dir: Path
    manifest_found: bool
    edited: list[str] = field(default_factory=list)
    truncated: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    added: list[str] = field(default_factory=list)
    unsafe: list[str] = field(default_factory=list)   # links, FIFOs, devices; outside entries
    written_later: list[str] = field(default_factory=list)  # present, declared, not checked
    checked: int = 0
    problem: str | None = None

    @property
    def ok(self) -> bool:
        return (self.manifest_found and self.problem is None and not self.edited
                and not self.truncated and not self.missing and not self.added
                and not self.unsafe)

    def messages(self) -> list[str]:
        if not self.manifest_found:
            return [f"no {MANIFEST} in {self.run_dir}: the run was written without a manifest "
                    "(by a bagnold older than the audit) or it was deleted"]
        out = [self.problem] if self.problem else []
        out += [f"edited (sha256 differs, same size or longer): {n}" for n in self.edited]
        out += [f"truncated (shorter than recorded): {n}" for n in self.truncated]
        out += [f"missing: {n}" for n in self.missing]
        out += [f"not in the manifest and not declared as written later (added or replaced "
                f"after the run): {n}" for n in self.added]
        out += [f"unsafe: {n}" for n in self.unsafe]
        if self.written_later:
            out.append("written after the run, as the manifest declares (not verified): "
                       + ", ".join(self.written_later))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "manifest_found": self.manifest_found, "checked": self.checked,
                "edited": self.edited, "truncated": self.truncated, "missing": self.missing,
                "added": self.added, "unsafe": self.unsafe,
                "written_later": self.written_later, "problem": self.problem}


class ManifestError(ValueError):
    """``manifest.json`` is not a manifest bagnold can read; the message says what is wrong."""


def read_manifest(run_dir: str | Path) -> dict[str, Any]:
    """The manifest, checked for shape: ManifestError (naming the key) when malformed."""
    path = member_path(Path(run_dir), MANIFEST)
    try:
        check_regular_file(path, MANIFEST)
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ManifestError(f"{path}: a manifest is a JSON object, got {type(data).__name__}")
    files = data.get("files")
    if not isinstance(files, dict):
        raise ManifestError(f"{path}: key 'files' must be an object of path -> "
                            f"{{sha256, bytes}}, got {type(files).__name__}")
    for name, entry in files.items():
        if (not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str)
                or not isinstance(entry.get("bytes"), int) or isinstance(entry["bytes"], bool)
                or entry["bytes"] < 0):
            raise ManifestError(f"{path}: entry {name!r} must be {{\"sha256\": hex string, "
                                f"\"bytes\": integer >= 0}}, got {entry!r}")
    later = data.get("written_later", list(FORMAT1_NOT_RECORDED))
    if not isinstance(later, list) or not all(isinstance(n, str) for n in later):
        raise ManifestError(f"{path}: key 'written_later' must be a list of file names, got "
                            f"{later!r}")
    for section in ("run", "provenance", "environment", "initial_state"):
        if not isinstance(data.get(section, {}), dict):
            raise ManifestError(f"{path}: key {section!r} must be an object, got "
                                f"{type(data[section]).__name__}")
    return data


def verify_manifest(run_dir: str | Path) -> Verification:
    """Check every file the manifest records (present, a regular file, same size, same
    sha256) and that nothing else is there but what it declares as written later."""
    run_dir = Path(run_dir)
    manifest_path = run_dir / MANIFEST
    result = Verification(run_dir, os.path.lexists(manifest_path))
    if not result.manifest_found:
        return result
    try:
        manifest = read_manifest(run_dir)
    except (ManifestError, UnsafePathError) as exc:
        result.problem = f"{MANIFEST} is not a readable manifest: {exc}"
        return result
    files = manifest["files"]
    # Files a manifest cannot declare as written later: the record's own.
    later = set(manifest.get("written_later", FORMAT1_NOT_RECORDED)) & set(WRITTEN_LATER)
    regular, others = walk_members(run_dir)
    result.unsafe = [f"{n} (not a regular file: a link, FIFO or device)" for n in others]
    for name, entry in sorted(files.items()):
        try:
            relative_member(name)
        except UnsafePathError:
            result.unsafe.append(f"{name!r} (a manifest entry outside the run directory or "
                                 "not normalised)")
            continue
        path = run_dir / name
        if name not in regular:
            replaced = any(name == o or name.startswith(o + "/") for o in others)
            if not replaced:  # a link or FIFO in its place is already listed as unsafe
                result.missing.append(name)
            continue
        result.checked += 1
        size = path.stat().st_size
        if size < entry["bytes"]:
            result.truncated.append(name)
        elif size > entry["bytes"] or sha256_of(path) != entry["sha256"]:
            result.edited.append(name)
    present = [n for n in regular if n != MANIFEST and n not in files]
    result.written_later = [n for n in present if n in later]
    result.added = [n for n in present if n not in later]
    return result
