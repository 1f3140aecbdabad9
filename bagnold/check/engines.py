"""The engine under test: an adapter, optionally pointed at a user's own executable.

Contract: :func:`engine_under_test` returns an object with ``name``, ``run_scene(scene,
out_dir)``, ``deviations(scene)``, ``version()`` and ``executable`` for the reference engine
or an installed engine -- found on PATH by the adapter's executable name, or at
``executable`` (a user's own build, or a wrapper script). The override is a subclass of the
engine's adapter with ``executable`` set, so the adapter interface is unchanged.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from bagnold.adapters import ENGINE_NAMES, UnknownEngineError, get_adapter
from bagnold.adapters.base import Adapter, EngineUnavailableError, run_version_command


def _resolve_executable(path: str) -> str:
    found = shutil.which(path)
    if found is None:
        p = Path(path)
        if not p.exists():
            raise EngineUnavailableError(f"--executable {path!r}: no such file")
        if not os.access(p, os.X_OK):
            raise EngineUnavailableError(f"--executable {path!r}: not executable (chmod +x)")
        found = str(p)
    return str(Path(found).resolve())


def adapter_with_executable(name: str, executable: str) -> Adapter:
    """The adapter of engine ``name`` running ``executable`` instead of the one on PATH."""
    base = get_adapter(name) if shutil.which(_default_executable(name)) else None
    cls = type(base) if base is not None else _adapter_class(name)
    path = _resolve_executable(executable)

    probed: dict[str, str | None] = {}

    class AtPath(cls):  # type: ignore[misc, valid-type]
        def version(self) -> str | None:  # probed for this executable, not the cached one
            if path not in probed:
                found = run_version_command([path, *self.version_arguments],
                                            self.version_pattern)
                probed[path] = f"{self.version_prefix}{found}" if found else None
            return probed[path]

    AtPath.__name__ = f"{cls.__name__}AtPath"
    AtPath.executable = path
    return AtPath()


def _adapter_class(name: str) -> type:
    from bagnold.adapters import _ADAPTERS

    return _ADAPTERS[name]


def _default_executable(name: str) -> str:
    return str(getattr(_adapter_class(name), "executable", ""))


def engine_under_test(name: str, executable: str | None = None) -> Any:
    """The adapter for ``name`` (``reference``, ``lammps``, ``liggghts``, ``yade``);
    raises :class:`UnknownEngineError` or :class:`EngineUnavailableError` saying why."""
    key = name.strip().lower()
    if key not in ENGINE_NAMES:
        raise UnknownEngineError(f"--engine {name!r} is unknown; allowed: {list(ENGINE_NAMES)}")
    if executable is None:
        return get_adapter(key)
    if key == "reference":
        raise ValueError("--executable does not apply to the reference engine (it is the "
                         "compiled module of this bagnold)")
    return adapter_with_executable(key, executable)
