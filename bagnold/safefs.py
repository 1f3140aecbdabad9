"""Files of a folder that someone else wrote: regular files inside it, nothing followed.

Contract: every read, write and delete of a run directory's (or a study directory's) files goes
through :func:`member_path`, which takes a normalised relative path and checks, without
following anything, that each existing component is a real folder and the member itself a
regular file; a symbolic link, FIFO, device or socket is an :class:`UnsafePathError` naming
the path. Writes are atomic (:func:`replace_atomically`) and create their temporary file
exclusively with ``O_NOFOLLOW`` (:func:`open_new_file`). See docs/security.md.

Imports nothing from bagnold: the run-directory format (:mod:`bagnold.rundir`) and its
manifest (:mod:`bagnold.manifest`) both build on it.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any


class UnsafePathError(ValueError):
    """A run directory's member is not a regular file inside it (a symbolic link, a FIFO, a
    device, a path that leaves the directory): refused, never followed."""


_KINDS = ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory"))


def _kind(mode: int) -> str:
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def relative_member(name: str) -> str:
    """``name`` as a normalised relative POSIX path inside a run directory, or UnsafePathError
    (absolute, ``..``, empty, backslashes, control characters)."""
    if not isinstance(name, str) or not name:
        raise UnsafePathError(f"run-directory path {name!r}: must be a non-empty string")
    parts = name.split("/")
    if (name.startswith("/") or "\\" in name or any(p in ("", ".", "..") for p in parts)
            or any(ord(c) < 32 or ord(c) == 127 for c in name)):
        raise UnsafePathError(f"run-directory path {name!r}: must be relative, normalised "
                              "(no '', '.' or '..' parts, no backslash or control character) "
                              "and inside the run directory")
    return name


def member_path(run_dir: Path, name: str, *, directory: bool = False) -> Path:
    """``run_dir/name`` after checking that every existing component below ``run_dir`` is a
    real directory and the member itself (when it exists) a regular file (a directory with
    ``directory``); nothing is followed. UnsafePathError names the offending path."""
    parts = relative_member(name).split("/")
    path = Path(run_dir)
    for number, part in enumerate(parts, start=1):
        path = path / part
        try:
            mode = os.lstat(path).st_mode
        except FileNotFoundError:
            return Path(run_dir).joinpath(*parts)
        last = number == len(parts)
        wanted_dir = directory or not last
        if (stat.S_ISDIR(mode) if wanted_dir else stat.S_ISREG(mode)):
            continue
        raise UnsafePathError(f"{path} is {_kind(mode)}; a run directory holds only regular "
                              "files and folders of its own, and bagnold does not follow, read, "
                              "write or delete anything else")
    return path


def check_regular_file(path: Path, what: str = "file") -> Path:
    """``path`` if it is a regular file (not a link, FIFO or device): reading a FIFO would
    block forever, a link would read outside. FileNotFoundError when absent."""
    mode = os.lstat(path).st_mode
    if not stat.S_ISREG(mode):
        raise UnsafePathError(f"{what} {path} is {_kind(mode)}, not a regular file")
    return Path(path)


def remove_member(run_dir: Path, name: str) -> None:
    """Delete ``run_dir/name`` if it is there (a regular file; anything else is refused)."""
    member_path(run_dir, name).unlink(missing_ok=True)


def write_member_text(run_dir: Path, name: str, text: str) -> Path:
    """Write ``run_dir/name`` atomically (temporary file created exclusively, then renamed):
    a crash leaves the old file or the new one, and a link in its place is refused."""
    path = member_path(run_dir, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    member_path(run_dir, name)  # the folders just made are real ones

    def write(tmp: Path) -> None:
        with open_new_file(tmp) as handle:
            handle.write(text)

    replace_atomically(path, write)
    return path


def open_new_file(path: Path, binary: bool = False) -> Any:
    """Open a file that must not exist yet, so that no link or FIFO planted under its name is
    followed (a leftover temporary of a killed writer is removed first)."""
    if os.path.lexists(path):
        os.unlink(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    descriptor = os.open(path, flags, 0o644)
    return os.fdopen(descriptor, "wb") if binary else os.fdopen(descriptor, "w", newline="")


def replace_atomically(path: Path, write: Callable[[Path], Any]) -> None:
    """``write(tmp)`` then rename onto ``path``: a crash or a full disk leaves the old file (or
    none), never half of the new one, and no temporary file."""
    tmp = path.with_name(path.name + ".tmp")
    if os.path.lexists(tmp):
        os.unlink(tmp)  # a killed writer's leftover (or a planted link): never written through
    try:
        write(tmp)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
