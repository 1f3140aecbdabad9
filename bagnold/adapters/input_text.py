"""The one gate through which a value reaches an engine's input: a function per engine that
writes the value as the engine's parser will read it literally, or refuses it.

A scene, a run directory's ``scene.toml`` or ``bagnold import``'s options may come from
someone else, so nothing from them may become code. What each engine's parser would
interpret:

* LAMMPS and LIGGGHTS (the same parser, LIGGGHTS forked it from LAMMPS in 2013) read an input
  line by line. ``shell``, ``include`` and ``python`` run commands, other files or code;
  ``$x``, ``${x}`` and ``$(...)`` are expanded before a line is parsed; a line ending in ``&``
  swallows the next one (even a comment line: checked on LAMMPS 29 Sep 2021 and LIGGGHTS
  3.8.0); ``#`` starts a comment outside quotes and triple quotes span lines. A newline in a
  value starts a command of the attacker's choice.
* YADE runs Python, so the adapter hands it its scene as data: a JSON file that
  ``yade_driver.py`` reads with :func:`json.load`; no value is ever formatted into source.

So the LAMMPS family's words and numbers go through :func:`lammps_word`,
:func:`lammps_number`, :func:`lammps_integer` and :func:`lammps_comment`, and the whole
script through :func:`lammps_script`, which checks that every line is one the adapter
writes: printable ASCII, no ``$``, no trailing ``&``, no triple quote, and a first word
from the engine's allow-list of commands. Nothing is escaped or stripped: what the parser
would interpret is refused with an :class:`EngineInputError` naming the key, the value and
what is allowed.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bagnold.scene.model import SceneError

# LAMMPS reads most integer arguments (dump and thermo intervals, ``run N``) as a C int.
LAMMPS_INT_MAX = 2**31 - 1

# The commands the adapters write, per engine; any other first word is refused, so ``shell``,
# ``include``, ``python``, ``variable``, ``label``/``jump`` and the like can never appear.
LAMMPS_COMMANDS = frozenset({
    "units", "atom_style", "dimension", "boundary", "atom_modify", "comm_modify", "read_data",
    "group", "neighbor", "neigh_modify", "pair_style", "pair_coeff", "timestep", "fix",
    "compute", "thermo_style", "thermo", "thermo_modify", "dump", "dump_modify", "run",
    "undump",
})
LIGGGHTS_COMMANDS = frozenset({
    "units", "atom_style", "atom_modify", "boundary", "newton", "communicate", "read_data",
    "group", "neighbor", "neigh_modify", "fix", "pair_style", "pair_coeff", "timestep",
    "compute", "thermo_style", "thermo", "thermo_modify", "dump", "dump_modify", "run",
    "undump",
})

# A word the LAMMPS parser takes literally (style names, file names the adapter chooses).
_WORD = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_./+:\[\]-]*")
WORD_CHARACTERS = "A-Z a-z 0-9 _ . / + : [ ] - (not starting with . / + : [ ] -)"
# Free text inside a comment or a data file's title line: no quote, no $, &, #, backslash.
_COMMENT_TEXT = re.compile(r"[A-Za-z0-9 _.,:;+=()/-]*")
COMMENT_CHARACTERS = "A-Z a-z 0-9 space _ . , : ; + = ( ) / -"
# What any line the adapters write is made of: printable ASCII (no control character, no
# Unicode line separator, which some readers split lines at).
_PRINTABLE_LINE = re.compile(r"[\x20-\x7e]*")


class EngineInputError(SceneError):
    """A value cannot be written into an engine's input without the engine's parser
    interpreting it (or is out of the range the engine reads). A ``SceneError``: the scene,
    not the engine, is at fault."""


def _refuse(key: str, value: Any, allowed: str) -> EngineInputError:
    return EngineInputError(f"scene key {key} = {value!r}: {allowed}")


# ---- LAMMPS and LIGGGHTS ------------------------------------------------------------------
def lammps_number(value: Any, key: str) -> str:
    """A finite real as LAMMPS reads it back exactly (``repr``: shortest round trip)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _refuse(key, value, "must be a real number to be written into the engine input")
    number = float(value)
    if not math.isfinite(number):
        raise _refuse(key, value, "must be finite to be written into the engine input")
    return repr(number)


def lammps_numbers(values: Any, key: str) -> list[str]:
    """:func:`lammps_number` of every element of an array (checked at once, as the data
    file writes many)."""
    array = np.asarray(values, dtype=float).ravel()
    bad = ~np.isfinite(array)
    if bad.any():
        raise _refuse(key, float(array[bad][0]),
                      "must be finite to be written into the engine input")
    return [repr(float(x)) for x in array]


def lammps_integer(value: Any, key: str, low: int = 0, high: int = LAMMPS_INT_MAX) -> str:
    """An integer in [low, high] (default: a non-negative C int, as LAMMPS reads intervals
    and step counts)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _refuse(key, value, "must be an integer to be written into the engine input")
    if not low <= int(value) <= high:
        raise _refuse(key, value, f"must be in [{low}, {high}]: the engine reads it as a "
                                  "32-bit integer")
    return str(int(value))


def lammps_word(value: Any, key: str) -> str:
    """A word the LAMMPS parser reads literally: from :data:`WORD_CHARACTERS`."""
    if not isinstance(value, str) or not _WORD.fullmatch(value):
        raise _refuse(key, value, f"must be a word of the characters {WORD_CHARACTERS} to be "
                                  "written into the engine input")
    return value


def lammps_comment(value: Any, key: str) -> str:
    """Free text for a comment or a data file's title, from :data:`COMMENT_CHARACTERS`: no
    newline, quote, ``$``, ``&`` or ``#`` that could end the comment or reach the parser."""
    if not isinstance(value, str) or not _COMMENT_TEXT.fullmatch(value):
        raise _refuse(key, value, f"must be text of the characters {COMMENT_CHARACTERS} to "
                                  "be written into the engine input")
    return value


def _check_line_text(line: Any, what: str, number: int) -> str:
    if not isinstance(line, str) or not _PRINTABLE_LINE.fullmatch(line):
        raise EngineInputError(f"{what} line {number} = {line!r}: an engine input line must "
                               "be printable ASCII (no newline or other control character)")
    return line


def lammps_script(lines: Sequence[str], commands: frozenset[str], engine: str) -> str:
    """The input script from the adapter's lines, each checked to be one the adapter writes:
    printable ASCII, no ``$`` (the adapters expand no variables), no trailing ``&`` or triple
    quote (either would join lines), and a comment or a command from ``commands``."""
    what = f"{engine} input"
    for number, line in enumerate(lines, 1):
        _check_line_text(line, what, number)
        words = line.split()
        if not words:
            continue
        if "$" in line or line.rstrip().endswith("&") or '"""' in line:
            raise EngineInputError(f"{what} line {number} = {line!r}: '$', a trailing '&' and "
                                   "'\"\"\"' are interpreted by the engine's parser")
        if not words[0].startswith("#") and words[0] not in commands:
            raise EngineInputError(f"{what} line {number} = {line!r}: {words[0]!r} is not "
                                   f"one of the commands the adapter writes {sorted(commands)}")
    return "".join(line + "\n" for line in lines)


def lammps_data_text(lines: Sequence[str]) -> str:
    """A LAMMPS-family data file from its lines, each printable ASCII on one line (a newline
    in the title line would add header keywords)."""
    for number, line in enumerate(lines, 1):
        _check_line_text(line, "data file", number)
    return "".join(line + "\n" for line in lines)


# ---- YADE ---------------------------------------------------------------------------------
# YADE counts iterations (O.run, PyRunner.iterPeriod) in a C++ long.
YADE_INT_MAX = 2**63 - 1


def yade_integer(value: Any, key: str, low: int = 0, high: int = YADE_INT_MAX) -> int:
    """An integer in [low, high] (default: what YADE's 64-bit iteration counts hold)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _refuse(key, value, "must be an integer to be written into the engine input")
    if not low <= int(value) <= high:
        raise _refuse(key, value, f"must be in [{low}, {high}]: the engine reads it as a "
                                  "64-bit integer")
    return int(value)


def _first_non_finite(value: Any, where: str) -> str | None:
    if isinstance(value, float) and not math.isfinite(value):
        return where
    if isinstance(value, dict):
        items: Iterable[tuple[str, Any]] = ((f"{where}.{k}", v) for k, v in value.items())
    elif isinstance(value, list | tuple):
        items = ((f"{where}[{n}]", v) for n, v in enumerate(value))
    else:
        return None
    for path, item in items:
        found = _first_non_finite(item, path)
        if found is not None:
            return found
    return None


def yade_spec_text(spec: dict[str, Any]) -> str:
    """The YADE driver's specification as strict JSON (data, never code): plain JSON types
    only, no NaN or infinity (``json.load`` would accept them; the driver refuses them)."""
    where = _first_non_finite(spec, "spec")
    if where is not None:
        raise EngineInputError(f"YADE specification {where} is not finite: a scene value "
                               "out of floating-point range")
    try:
        return json.dumps(spec, indent=1, allow_nan=False) + "\n"
    except TypeError as exc:  # a non-JSON object: an adapter bug, never written as repr()
        raise EngineInputError(f"YADE specification: {exc}") from None


# ---- writing the files --------------------------------------------------------------------
def write_input_file(path: Path, text: str) -> None:
    """Write an engine input file as a regular file, never through a symlink that a received
    run directory could plant there (it would write outside the run directory)."""
    path = Path(path)
    if path.is_symlink() or (path.exists() and not path.is_file()):
        raise EngineInputError(f"engine input {path}: exists and is not a regular file "
                               "(a symlink, folder or device); refusing to write through it")
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0)
    descriptor = os.open(path, flags, 0o644)
    with os.fdopen(descriptor, "w", encoding="utf-8") as handle:
        if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
            raise EngineInputError(f"engine input {path}: not a regular file")
        handle.write(text)
