"""Dumps that real users have (each failed or misled on main 9fb74bd): compressed dumps,
binary files, 0-atom frames, extra per-atom columns, and files larger than memory should
hold: the reader streams one frame at a time."""

from __future__ import annotations

import bz2
import gzip
import lzma
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from bagnold.interop import DumpImportError, ImportSettings, import_dumps
from bagnold.interop.dumps import DumpFrameError, compression_of, read_dump
from bagnold.rundir import read_snapshots, read_summary
from tests.interop.test_importer import STANDARD, dump_text, pile

SETTINGS = ImportSettings(fixed_types=(2,), tilt_deg=24.0, dt=1e-4, law="hertz")
COLUMNS = STANDARD + ["mass"]


def frames(count: int = 3, n_mobile: int = 12) -> str:
    return "".join(dump_text(100 * k, pile(k, n_mobile=n_mobile), COLUMNS)
                   for k in range(count))


@pytest.mark.parametrize(("suffix", "compress"), [(".gz", gzip.compress),
                                                  (".bz2", bz2.compress),
                                                  (".xz", lzma.compress)])
def test_compressed_dumps_by_suffix_and_by_magic_bytes(tmp_path: Path, suffix, compress
                                                       ) -> None:
    text = frames()
    (tmp_path / "plain.dump").write_text(text)
    import_dumps([tmp_path / "plain.dump"], tmp_path / "plain", SETTINGS)
    want = read_snapshots(tmp_path / "plain")
    for name in (f"run.dump{suffix}", "run.dump"):  # the suffix, or only the magic bytes
        path = tmp_path / "packed" / name
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(compress(text.encode()))
        assert compression_of(path) == {".gz": "gzip", ".bz2": "bz2", ".xz": "xz"}[suffix]
        out = tmp_path / f"from-{name}"
        import_dumps([path], out, SETTINGS)
        got = read_snapshots(out)
        assert [s.step for s in got] == [s.step for s in want]
        for a, b in zip(want, got):
            assert np.array_equal(a.positions, b.positions)
            assert np.array_equal(a.velocities, b.velocities)
        path.unlink()


def test_a_binary_file_is_named_and_called_binary(tmp_path: Path) -> None:
    path = tmp_path / "run.bin"
    path.write_bytes(b"\x08\x00\x00\x00" + np.arange(64, dtype=np.float64).tobytes())
    with pytest.raises(DumpImportError) as info:
        import_dumps([path], tmp_path / "run", SETTINGS)
    message = str(info.value)
    assert str(path) in message and "is not a text dump: binary data" in message
    assert "binary2txt" in message
    damaged = tmp_path / "cut.dump.gz"
    damaged.write_bytes(gzip.compress(frames().encode())[:-40])
    with pytest.raises(DumpFrameError, match=r"cut\.dump\.gz: frame \d+ .*ends early or is "
                                             r"damaged"):
        import_dumps([damaged], tmp_path / "cut", SETTINGS)
    misnamed = tmp_path / "text.dump.gz"
    misnamed.write_text(frames())
    with pytest.raises(DumpImportError, match=r"the name says gzip \(\.gz\) but"):
        import_dumps([misnamed], tmp_path / "misnamed", SETTINGS)


def test_a_0_atom_frame_is_a_clear_error_or_skipped(tmp_path: Path) -> None:
    empty = ("ITEM: TIMESTEP\n150\nITEM: NUMBER OF ATOMS\n0\nITEM: BOX BOUNDS pp pp fm\n"
             "0 6\n0 5\n-1 9\nITEM: ATOMS " + " ".join(COLUMNS) + "\n")
    text = frames(2) + empty + dump_text(200, pile(2), COLUMNS)
    path = tmp_path / "run.dump"
    path.write_text(text)
    with pytest.raises(DumpFrameError, match=r"frame 3 \(step 150\).*NUMBER OF ATOMS is 0"):
        import_dumps([path], tmp_path / "run", SETTINGS)
    summary = import_dumps([path], tmp_path / "run",
                           ImportSettings(**{**SETTINGS.__dict__, "skip_bad_frames": True}))
    assert summary["frames"] == 3 and summary["skipped_frames"][0]["step"] == 150


def test_extra_per_atom_columns_are_ignored_with_a_note(tmp_path: Path) -> None:
    text = frames()
    # an element column (text) in the middle and a compute column at the end
    lines = []
    for line in text.splitlines():
        if line.startswith("ITEM: ATOMS"):
            words = line.split()
            line = " ".join(words[:4] + ["element"] + words[4:] + ["c_ke"])
        elif len(line.split()) == len(COLUMNS):
            words = line.split()
            line = " ".join(words[:2] + ["C"] + words[2:] + ["0.125"])
        lines.append(line)
    path = tmp_path / "run.dump"
    path.write_text("\n".join(lines) + "\n")
    summary = import_dumps([path], tmp_path / "run", SETTINGS)
    assert summary["ignored_columns"] == {str(path): ["element", "c_ke"]}
    assert any("['element', 'c_ke'] are not read (ignored)" in n for n in summary["notes"])
    (tmp_path / "plain.dump").write_text(text)
    import_dumps([tmp_path / "plain.dump"], tmp_path / "plain", SETTINGS)
    for a, b in zip(read_snapshots(tmp_path / "run"), read_snapshots(tmp_path / "plain")):
        assert np.array_equal(a.positions, b.positions)
    assert read_summary(tmp_path / "run")["ignored_columns"] == summary["ignored_columns"]


def _peak_while_reading(path: Path) -> tuple[int, int]:
    tracemalloc.start()
    count = 0
    for frame in read_dump(path):
        count += frame.count
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak, count


def test_memory_is_bounded_by_one_frame_not_by_the_file(tmp_path: Path) -> None:
    frame = dump_text(0, pile(0, n_mobile=4000), COLUMNS)
    few, many = tmp_path / "few.dump", tmp_path / "many.dump"
    few.write_text(frame * 3)
    many.write_text(frame * 30)
    read_dump_once = _peak_while_reading(few)  # warm the parser (imports, caches)
    peak_few, rows_few = _peak_while_reading(few)
    peak_many, rows_many = _peak_while_reading(many)
    assert rows_many == 10 * rows_few and read_dump_once[1] == rows_few
    frame_bytes = len(frame.encode())
    # ten times the file, the same peak: a frame's text and its arrays, a few times over
    assert peak_many < 1.5 * peak_few + frame_bytes, (peak_few, peak_many)
    assert peak_many < many.stat().st_size / 5  # 30 frames: far below the whole file


def test_the_import_streams_contacts_too(tmp_path: Path) -> None:
    """Contacts were all read into memory first; now they are merged frame by frame."""
    from tests.interop.test_importer import local_dump

    p = pile()
    atoms = "".join(dump_text(500 * k, p, COLUMNS) for k in range(6))
    rows = [[5, 6, 1.0, 2.0, 3.0, 0.5, 0.0, -0.5]]
    contacts = "".join(local_dump(500 * k, rows, [f"c_{c}" for c in range(8)])
                       for k in (1, 3, 5, 7))
    (tmp_path / "a.dump").write_text(atoms)
    (tmp_path / "c.dump").write_text(contacts)
    summary = import_dumps([tmp_path / "a.dump"], tmp_path / "run", SETTINGS,
                           contact_dumps=[tmp_path / "c.dump"])
    assert [s.step for s in read_snapshots(tmp_path / "run")] == [500, 1500, 2500]
    assert summary["contact_steps_without_atom_frame"] == [3500]
    assert summary["frames"] == 6 and summary["snapshots"] == 3
