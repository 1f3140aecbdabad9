"""Provenance carried by every result: who computed it, with what, how."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

from bagnold import __version__


def bagnold_commit() -> str | None:
    """Git commit of the bagnold checkout, with ``-dirty`` when it has local changes."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
            timeout=5, check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")


def provenance(threads: int, seed: int, scene_hash: str) -> dict[str, Any]:
    return {
        "bagnold_version": __version__,
        "bagnold_commit": bagnold_commit(),
        "scene_hash": scene_hash,
        "seed": seed,
        "threads": threads,
        "command": " ".join(sys.argv),
        "host": platform.node(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }
