"""A streaming reader of LAMMPS / LIGGGHTS text dumps (``dump custom``, ``dump local``).

Contract: :func:`read_dump` yields one :class:`DumpFrame` at a time (``ITEM: TIMESTEP`` ...
``ITEM: ATOMS`` or ``ITEM: ENTRIES`` and its rows), so that memory stays bounded by one frame,
whatever the file's size. Files may be plain text or gzip, bz2 or xz compressed, recognised
by their magic bytes (or, for an empty file, their suffix ``.gz``, ``.bz2``, ``.xz``).

Rows are parsed by pandas' C parser (``read_csv``, whitespace separated) into float64, only
the columns the caller asks for (``wanted``); every row's field count is still checked. A
frame that is not what its header says is never parsed partly or dropped: it is a
:class:`DumpFrameError` naming the file, the frame (its number in the file and its step) and
the line, or, with ``on_bad``, it is reported there and skipped (the reader resumes at the
next ``ITEM: TIMESTEP``). Bad frames are: a TIMESTEP or count that is not an integer, a
missing or unknown ITEM, box bounds that are not numbers, a row with more or fewer values than
the header's columns, a value that is not a finite number, fewer rows than the count (the next
frame begins early, or the file ends: a truncated last frame), and a per-atom frame with 0
atoms. A file that is not text (a LAMMPS binary dump, an archive) is refused at once with
what it looks like.

Imports nothing from bagnold but the importer's error type (:class:`DumpImportError`).
"""

from __future__ import annotations

import bz2
import gzip
import io
import itertools
import lzma
import zlib
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd

MAGIC = ((b"\x1f\x8b", "gzip"), (b"BZh", "bz2"), (b"\xfd7zXZ\x00", "xz"))
SUFFIXES = {".gz": "gzip", ".bz2": "bz2", ".xz": "xz"}
_OPEN: dict[str, Callable[..., Any]] = {"gzip": gzip.GzipFile, "bz2": bz2.BZ2File,
                                        "xz": lzma.LZMAFile}
# Errors a decompressor raises on a damaged or cut stream.
_STREAM_ERRORS = (EOFError, OSError, zlib.error, lzma.LZMAError, ValueError)
# Items a frame may carry besides TIMESTEP, the count, the box and the rows (one value line).
_ONE_LINE_ITEMS = ("UNITS", "TIME")
_EXTRA = "__extra_value__"


class DumpImportError(ValueError):
    """A dump that cannot be imported: the message names the file, the key and the value."""


class DumpFrameError(DumpImportError):
    """One frame of a dump is malformed; ``file``, ``frame`` (1-based, in the file),
    ``step`` (None when its TIMESTEP could not be read), ``line`` (1-based, of the
    decompressed text) and ``reason``."""

    def __init__(self, file: Path, frame: int, step: int | None, line: int, reason: str
                 ) -> None:
        self.file, self.frame, self.step, self.line, self.reason = (Path(file), frame, step,
                                                                    line, reason)
        where = f"step {step}" if step is not None else "step unreadable"
        super().__init__(f"{file}: frame {frame} ({where}), line {line}: {reason}")

    def to_dict(self) -> dict[str, Any]:
        return {"file": str(self.file), "frame": self.frame, "step": self.step,
                "line": self.line, "reason": self.reason}


@dataclass
class DumpFrame:
    """One frame: ``columns`` as the header names them, ``data`` the ``used`` ones (float64,
    one row per atom or entry, in file order); ``bounds`` (3, 2) and ``flags`` from ``ITEM:
    BOX BOUNDS`` (None when the frame has none, as LIGGGHTS local dumps may)."""

    file: Path
    index: int
    line: int
    step: int
    kind: str  # "ATOMS" or "ENTRIES"
    count: int
    bounds: np.ndarray | None
    flags: tuple[str, ...]
    box_header: str
    columns: list[str]
    used: list[str]
    data: np.ndarray
    rows_line: int  # the line of ITEM: ATOMS / ENTRIES; row k (from 0) is on rows_line + 1 + k

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.used.index(name)]


def compression_of(path: Path) -> str | None:
    """``"gzip"``, ``"bz2"``, ``"xz"`` or None (plain), from the magic bytes; the suffix
    decides only for a file too short to have them."""
    with Path(path).open("rb") as handle:
        head = handle.read(8)
    for magic, kind in MAGIC:
        if head.startswith(magic):
            return kind
    suffix = SUFFIXES.get(Path(path).suffix.lower())
    if suffix is not None and head:
        raise DumpImportError(f"{path}: the name says {suffix} ({Path(path).suffix}) but the "
                              f"file does not start with {suffix}'s magic bytes; it is "
                              "damaged or misnamed")
    return suffix if not head else None


def open_dump(path: Path) -> IO[bytes]:
    """The dump's text as a binary stream, decompressed; refuses a file that is not text."""
    kind = compression_of(path)
    if kind is None:
        handle: IO[bytes] = Path(path).open("rb")
        _refuse_binary(path, handle.peek(4096)[:4096], kind)  # type: ignore[attr-defined]
        return handle
    # a large buffer over the decompressor splits lines in C, not one Python call each; a
    # stream that ends early within the first buffer is read by the decompressor alone,
    # which returns what it could decompress before the damage
    for buffered in (True, False):
        raw = _OPEN[kind](path, "rb")
        handle = io.BufferedReader(raw, 1 << 20) if buffered else raw
        try:
            head = handle.peek(4096)[:4096]  # type: ignore[attr-defined]
        except _STREAM_ERRORS as exc:
            handle.close()
            if buffered:
                continue
            raise DumpFrameError(path, 1, None, 1, f"the {kind} data ends early or is "
                                 f"damaged ({exc}): a truncated file") from None
        _refuse_binary(path, head, kind)
        return handle
    raise AssertionError("unreachable")


def _refuse_binary(path: Path, head: bytes, kind: str | None) -> None:
    what = f" ({kind} compressed)" if kind else ""
    if b"\x00" in head or _undecodable(head):
        at = head.find(b"\x00") if b"\x00" in head else 0
        raise DumpImportError(
            f"{path}{what} is not a text dump: binary data (byte {at}: "
            f"{head[max(0, at - 4):at + 4]!r}); bagnold reads LAMMPS and LIGGGHTS text dumps "
            "(dump custom, dump local), plain or gzip, bz2, xz compressed. A LAMMPS binary "
            "dump (*.bin) is converted to text by LAMMPS's tools/binary2txt")
    first = next((line for line in head.splitlines() if line.strip()), b"")
    if head and not first.startswith(b"ITEM:") and len(first) < len(head):
        raise DumpImportError(f"{path}{what}: line 1 is {first[:60].decode(errors='replace')!r}"
                              "; a LAMMPS dump starts with 'ITEM: TIMESTEP'")


def _undecodable(head: bytes) -> bool:
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        return exc.start < len(head) - 4  # a character cut at the peek's end is not binary
    return False


class _Lines:
    """Lines of a binary stream with their numbers, and lines pushed back to read again."""

    def __init__(self, handle: IO[bytes], path: Path) -> None:
        self.handle, self.path = handle, path
        self.pending: deque[bytes] = deque()
        self.number = 0  # of the last line returned

    def readline(self) -> bytes:
        if self.pending:
            line = self.pending.popleft()
        else:
            line = self.handle.readline()
        if line:
            self.number += 1
        return line

    def take(self, count: int) -> list[bytes]:
        rows: list[bytes] = []
        while self.pending and len(rows) < count:
            rows.append(self.pending.popleft())
        if len(rows) < count:
            rows.extend(itertools.islice(self.handle, count - len(rows)))
        self.number += len(rows)
        return rows

    def push_back(self, rows: Sequence[bytes]) -> None:
        self.pending.extendleft(reversed(rows))
        self.number -= len(rows)


def read_dump(path: str | Path, wanted: Callable[[list[str]], Sequence[str]] | None = None,
              on_bad: Callable[[DumpFrameError], None] | None = None,
              kind: str | None = None) -> Iterator[DumpFrame]:
    """The frames of one dump file, in file order (see the module docstring).

    ``wanted(columns)`` names the columns to parse (default: all, which must then all be
    numbers); ``kind`` ``"ATOMS"`` or ``"ENTRIES"`` refuses frames of the other kind.
    ``on_bad``: called with each malformed frame instead of raising; the frame is skipped."""
    path = Path(path)
    with open_dump(path) as handle:
        lines = _Lines(handle, path)
        index = 0
        while True:
            try:
                start = _next_frame(lines)
            except _STREAM_ERRORS as exc:
                raise _stream_error(path, index + 1, None, lines.number, exc) from None
            if start is None:
                return
            index += 1
            try:
                frame = _read_frame(lines, path, index, wanted, kind)
            except DumpFrameError as bad:
                if on_bad is None:
                    raise
                on_bad(bad)
                continue
            except _STREAM_ERRORS as exc:
                bad = _stream_error(path, index, None, lines.number, exc)
                if on_bad is None:
                    raise bad from None
                on_bad(bad)
                return
            yield frame


def _stream_error(path: Path, frame: int, step: int | None, line: int, exc: BaseException
                  ) -> DumpFrameError:
    return DumpFrameError(path, frame, step, line,
                          f"the compressed data ends early or is damaged ({exc}): a truncated "
                          "file")


def _next_frame(lines: _Lines) -> int | None:
    """Skip to the next ``ITEM: TIMESTEP`` line (pushed back); None at the end."""
    while True:
        line = lines.readline()
        if not line:
            return None
        if line.startswith(b"ITEM: TIMESTEP"):
            lines.push_back([line])
            return lines.number + 1


def _text(line: bytes) -> str:
    return line.decode("utf-8", errors="replace").strip()


def _read_frame(lines: _Lines, path: Path, index: int,
                wanted: Callable[[list[str]], Sequence[str]] | None, kind: str | None
                ) -> DumpFrame:
    lines.readline()  # ITEM: TIMESTEP
    start = lines.number
    step: int | None = None

    def bad(reason: str, line: int | None = None) -> DumpFrameError:
        return DumpFrameError(path, index, step, lines.number if line is None else line,
                              reason)

    def value_line(item: str) -> str:
        line = lines.readline()
        if not line:
            raise bad(f"the file ends after 'ITEM: {item}' (a truncated last frame)")
        if line.startswith(b"ITEM:"):
            lines.push_back([line])
            raise bad(f"'ITEM: {item}' has no value line; found {_text(line)!r}")
        return _text(line)

    text = value_line("TIMESTEP")
    try:
        step = int(text.split()[0])
    except (ValueError, IndexError):
        raise bad(f"ITEM: TIMESTEP value {text!r} is not an integer step") from None
    count: int | None = None
    counted = ""
    bounds: np.ndarray | None = None
    flags: tuple[str, ...] = ()
    box_header = ""
    while True:
        line = lines.readline()
        if not line:
            raise bad("the file ends before this frame's ITEM: ATOMS / ENTRIES rows (a "
                      "truncated last frame)")
        header = _text(line)
        if not header.startswith("ITEM:"):
            raise bad(f"expected an ITEM: line, found {header[:60]!r}")
        item = header[5:].strip()
        if item.startswith("NUMBER OF"):
            counted = item[len("NUMBER OF"):].strip()
            text = value_line(item)
            try:
                count = int(text.split()[0])
            except (ValueError, IndexError):
                raise bad(f"ITEM: {item} value {text!r} is not an integer") from None
            if count < 0:
                raise bad(f"ITEM: {item} is {count}; a count is >= 0")
        elif item.startswith("BOX BOUNDS"):
            box_header = header
            flags = tuple(item.split()[2:])
            rows = []
            for _ in range(3):
                text = value_line(item)
                try:
                    rows.append([float(v) for v in text.split()[:2]])
                    if len(rows[-1]) != 2:
                        raise ValueError
                except ValueError:
                    raise bad(f"box bound line {text!r} is not two numbers (lo hi)") from None
            bounds = np.array(rows)
        elif item.split()[0] in ("ATOMS", "ENTRIES"):
            found = item.split()[0]
            columns = item.split()[1:]
            break
        elif item in _ONE_LINE_ITEMS:
            value_line(item)
        elif item.startswith("TIMESTEP"):
            lines.push_back([line])
            raise bad("a new ITEM: TIMESTEP begins before this frame's rows")
        else:
            raise bad(f"unknown item {header!r}")
    header_line = lines.number
    if count is None:
        raise bad(f"ITEM: {found} without an ITEM: NUMBER OF {found} before it")
    if kind is not None and found != kind:
        raise bad(f"a frame of ITEM: {found}; expected ITEM: {kind} (a per-atom dump custom "
                  "for the atoms, a dump local for the contacts)")
    if not columns:
        raise bad(f"ITEM: {found} names no columns")
    if len(set(columns)) != len(columns):
        raise bad(f"ITEM: {found} names a column twice: {columns}")
    if found == "ATOMS" and count == 0:
        raise bad("ITEM: NUMBER OF ATOMS is 0: a frame without particles (an empty group, "
                  "or every atom lost?)")
    used = list(columns if wanted is None else wanted(columns))
    rows = lines.take(count)
    block = b"".join(rows)
    cut = block.find(b"\nITEM:")
    if cut >= 0 or (rows and rows[0].startswith(b"ITEM:")):
        within = 0 if rows[0].startswith(b"ITEM:") else block[:cut + 1].count(b"\n")
        lines.push_back(rows[within:])
        raise bad(f"{within} rows where ITEM: NUMBER OF {counted or found} says {count}: "
                  f"line {header_line + within + 1} begins the next item", header_line + within)
    if len(rows) < count:
        raise bad(f"the file ends after {len(rows)} of the {count} rows that ITEM: NUMBER OF "
                  f"{counted or found} announces (a truncated last frame)")
    data = _parse_rows(block, rows, columns, used, header_line, bad)
    return DumpFrame(path, index, start, step, found, count, bounds, flags, box_header,
                     columns, used, data, header_line)


# Columns of a header (not asked for) that held text in an earlier frame: parsed as text
# from then on, so that a string column (``element``) costs one failed attempt per file.
_TEXT_COLUMNS: dict[tuple[str, ...], set[str]] = {}


def _parse_rows(block: bytes, rows: list[bytes], columns: list[str], used: list[str],
                first_line: int, bad: Callable[..., DumpFrameError]) -> np.ndarray:
    """The ``used`` columns of the rows, float64; any malformed row is found and named.

    Every column is read (plus one past the last: a row with a value too many fills it),
    so that a row with too many or too few values is never accepted; columns that are not
    ``used`` may hold text."""
    if not rows:
        return np.zeros((0, len(used)))
    names = [*columns, _EXTRA]
    text = _TEXT_COLUMNS.setdefault(tuple(columns), set())
    unused = [name for name in columns if name not in used]
    plans = [set(text), text | _text_fields(rows[0], columns, unused), set(unused)]
    tried: list[set[str]] = []
    for plan in plans:
        if plan in tried:
            continue
        tried.append(plan)
        types: dict[str, Any] = {name: (object if name in plan or name == _EXTRA else
                                        np.float64) for name in names}
        try:
            table = pd.read_csv(io.BytesIO(block), sep=r"\s+", header=None, names=names,
                                dtype=types, engine="c", na_filter=False,
                                skip_blank_lines=False)
        except (ValueError, pd.errors.ParserError):
            continue
        short = any((table[name] == "").any() for name in plan)
        if table.shape[0] == len(rows) and not (table[_EXTRA] != "").any() and not short:
            data = table[used].to_numpy(dtype=np.float64)
            if np.all(np.isfinite(data)):
                text |= plan  # the next frame of this header starts with this plan
                return data
        break  # parsed, but a row is short or long, or a value not finite: find it
    raise _first_bad_row(rows, columns, used, first_line, bad)


def _text_fields(row: bytes, columns: list[str], candidates: list[str]) -> set[str]:
    """Which of the ``candidates`` columns hold text (not a number) in ``row``."""
    fields = row.split()
    found = set()
    for name in candidates:
        k = columns.index(name)
        if k < len(fields):
            try:
                float(fields[k])
            except ValueError:
                found.add(name)
    return found


def _first_bad_row(rows: list[bytes], columns: list[str], used: list[str], first_line: int,
                   bad: Callable[..., DumpFrameError]) -> DumpFrameError:
    at = [columns.index(name) for name in used]
    for offset, row in enumerate(rows, start=1):
        fields = row.split()
        line = first_line + offset
        if len(fields) != len(columns):
            return bad(f"{len(fields)} values where the header names {len(columns)} columns "
                       f"({' '.join(columns)}): {_text(row)[:80]!r}", line)
        for k in at:
            try:
                value = float(fields[k])
            except ValueError:
                return bad(f"column {columns[k]} = {fields[k].decode(errors='replace')!r} is "
                           "not a number", line)
            if not np.isfinite(value):
                return bad(f"column {columns[k]} = {fields[k].decode(errors='replace')!r} is "
                           "not finite (nan or inf)", line)
    return bad("the rows could not be parsed", first_line + 1)
