"""``bagnold import`` on small dumps written here by hand: column orders, variants of the
position / spin / size columns, several files, contacts, and the refusals."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bagnold.analysis import analyze_run_dir
from bagnold.interop import DumpImportError, ImportSettings, import_dumps
from bagnold.interop.importer import parse_contact_columns, parse_fixed_types
from bagnold.rundir import read_series, read_snapshots, read_summary

BOX = ((0.0, 6.0), (0.0, 5.0), (-1.0, 9.0))
# the masses are not what these tests are about: m = d^3 is taken (the mass checks below)
SETTINGS = ImportSettings(fixed_types=(2,), tilt_deg=24.0, dt=1e-4, law="hertz",
                          assume_masses=True)


def pile(seed: int = 0, n_mobile: int = 12, n_fixed: int = 4) -> dict[str, np.ndarray]:
    """Particles in the paper's axes: a row of fixed ones at z = 0, flowing ones above."""
    rng = np.random.default_rng(seed)
    n = n_mobile + n_fixed
    pos = np.column_stack([rng.uniform(0, 6, n), rng.uniform(0, 5, n),
                           np.r_[np.zeros(n_fixed), rng.uniform(1, 7, n_mobile)]])
    vel = np.r_[np.zeros((n_fixed, 3)), rng.normal(0, 1, (n_mobile, 3))]
    spin = np.r_[np.zeros((n_fixed, 3)), rng.normal(0, 1, (n_mobile, 3))]
    # the same particles in every frame: sizes do not depend on the frame's seed
    diameter = np.r_[np.ones(n_fixed), np.random.default_rng(99).uniform(0.95, 1.05, n_mobile)]
    return {"id": np.arange(1, n + 1), "type": np.r_[np.full(n_fixed, 2), np.ones(n_mobile)],
            "pos": pos, "vel": vel, "spin": spin, "diameter": diameter}


def dump_text(step: int, p: dict[str, np.ndarray], columns: list[str],
              box: tuple = BOX, flags: str = "pp pp fm", order: np.ndarray | None = None
              ) -> str:
    """One frame of a LAMMPS ``dump custom`` text file, formatted here independently."""
    n = p["id"].size
    values = {
        "id": p["id"], "type": p["type"], "diameter": p["diameter"],
        "radius": p["diameter"] / 2, "mass": p["diameter"] ** 3,
        "ix": np.full(n, 2), "iy": np.zeros(n), "iz": np.zeros(n),
    }
    for k, axis in enumerate("xyz"):
        values[axis] = values[f"{axis}u"] = p["pos"][:, k]
        values[f"{axis}s"] = (p["pos"][:, k] - box[k][0]) / (box[k][1] - box[k][0])
        values[f"v{axis}"] = p["vel"][:, k]
        values[f"omega{axis}"] = p["spin"][:, k]
        values[f"angmom{axis}"] = p["spin"][:, k] * values["mass"] * p["diameter"] ** 2 / 10
    rows = order if order is not None else np.arange(n)
    lines = ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", str(n),
             f"ITEM: BOX BOUNDS {flags}"] + [f"{lo!r} {hi!r}" for lo, hi in box]
    lines.append("ITEM: ATOMS " + " ".join(columns))
    for r in rows:
        lines.append(" ".join(repr(float(values[c][r])) if c not in ("id", "type", "ix", "iy", "iz")
                              else str(int(values[c][r])) for c in columns))
    # (ids, types and image flags are integers in a dump)
    return "\n".join(lines) + "\n"


STANDARD = ["id", "type", "x", "y", "z", "vx", "vy", "vz", "omegax", "omegay", "omegaz",
            "diameter"]


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def by_id(snapshot) -> np.ndarray:
    return np.argsort(snapshot.ids)


def test_any_column_order_and_variants_give_the_same_state(tmp_path: Path) -> None:
    p = pile()
    variants = {
        "standard": STANDARD,
        "shuffled": ["vz", "radius", "omegaz", "id", "zu", "vx", "type", "yu", "omegax", "xu",
                     "omegay", "vy", "mass"],
        "scaled-angmom": ["id", "type", "xs", "ys", "zs", "vx", "vy", "vz", "angmomx",
                          "angmomy", "angmomz", "radius", "mass"],
    }
    order = np.random.default_rng(1).permutation(p["id"].size)
    states = {}
    for name, columns in variants.items():
        dump = write(tmp_path / f"{name}.dump", dump_text(100, p, columns, order=order))
        import_dumps([dump], tmp_path / name, SETTINGS)
        (snap,) = read_snapshots(tmp_path / name)
        states[name] = snap
    for name, snap in states.items():
        k = by_id(snap)
        assert np.allclose(snap.positions[k], p["pos"], rtol=0, atol=1e-12), name
        assert np.array_equal(snap.velocities[k], p["vel"]), name
        assert np.allclose(snap.angular_velocities[k], p["spin"], rtol=1e-12, atol=0), name
        assert np.allclose(snap.diameters[k], p["diameter"], rtol=1e-15), name
        assert np.array_equal(snap.fixed[k], p["type"] == 2), name
        assert snap.box == (6.0, 5.0) and snap.tilt_deg == 24.0 and snap.dimension == 3
        assert snap.step == 100 and math.isclose(snap.time, 100 * 1e-4)


def test_several_files_several_frames_restart_overlap(tmp_path: Path) -> None:
    frames = [pile(seed) for seed in range(4)]
    first = write(tmp_path / "a.dump", "".join(dump_text(s * 1000, f, STANDARD)
                                               for s, f in enumerate(frames[:3])))
    # a restarted run repeats step 2000 and goes on
    second = write(tmp_path / "b.dump", dump_text(2000, frames[2], STANDARD)
                   + dump_text(3000, frames[3], STANDARD))
    summary = import_dumps([second, first], tmp_path / "run", SETTINGS)
    snaps = read_snapshots(tmp_path / "run")
    assert [s.step for s in snaps] == [0, 1000, 2000, 3000]
    assert summary["duplicate_frames_skipped"] == 1
    assert summary["contact_data"].startswith("absent")
    series = read_series(tmp_path / "run")
    assert list(series["step"]) == [0, 1000, 2000, 3000]
    mobile = frames[3]["type"] == 1
    expected_ke = 0.5 * np.sum(frames[3]["diameter"][mobile] ** 3
                               * np.sum(frames[3]["vel"][mobile] ** 2, axis=1))
    assert math.isclose(series["kinetic_energy"][-1], expected_ke, rel_tol=1e-12)
    final = (tmp_path / "run" / "final_state.csv").read_text().splitlines()
    assert final[0].startswith("id,x,y,z") and len(final) == frames[3]["id"].size + 1
    scene = (tmp_path / "run" / "scene.toml").read_text()
    assert "tilt_deg = 24.0" in scene and 'law = "hertz"' in scene


def test_image_flags_unwrap_positions(tmp_path: Path) -> None:
    p = pile()  # image flags ix = 2 for every atom: x + 2 lx
    dump = write(tmp_path / "img.dump", dump_text(0, p, STANDARD + ["ix", "iy", "iz"]))
    import_dumps([dump], tmp_path / "run", SETTINGS)
    (snap,) = read_snapshots(tmp_path / "run")
    assert np.allclose(snap.positions[by_id(snap)][:, 0], p["pos"][:, 0] + 12.0, atol=1e-12)


def local_dump(step: int, rows: list[list[float]], names: list[str]) -> str:
    lines = ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ENTRIES", str(len(rows)),
             "ITEM: BOX BOUNDS pp pp fm"] + [f"{lo} {hi}" for lo, hi in BOX]
    lines.append("ITEM: ENTRIES " + " ".join(names))
    lines += [" ".join(repr(float(v)) for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def test_contacts_with_default_and_named_columns(tmp_path: Path) -> None:
    p = pile()
    atoms = write(tmp_path / "atoms.dump", dump_text(0, p, STANDARD) + dump_text(500, p, STANDARD))
    # LAMMPS layout: ids, normal force, tangential force (force on the first by the second)
    rows = [[5, 6, 1.0, 2.0, 3.0, 0.5, 0.0, -0.5], [6, 5, -1.0, -2.0, -3.0, -0.5, 0.0, 0.5],
            [1, 7, 0.0, 0.0, 4.0, 0.0, 0.1, 0.0]]
    names = [f"c_{k}" for k in range(8)]
    contacts = write(tmp_path / "c.dump", local_dump(500, rows, names))
    summary = import_dumps([atoms], tmp_path / "run", SETTINGS, contact_dumps=[contacts])
    snaps = read_snapshots(tmp_path / "run")
    assert [s.step for s in snaps] == [500]  # snapshots only where contacts are known
    snap = snaps[0]
    assert summary["duplicate_contacts_dropped"] == 1 and snap.contact_count == 2
    ids_i, ids_j = snap.ids[snap.contact_i], snap.ids[snap.contact_j]
    assert list(zip(ids_i, ids_j)) == [(1, 7), (5, 6)] or list(zip(ids_i, ids_j)) == [(5, 6),
                                                                                       (1, 7)]
    k = int(np.nonzero(ids_i == 5)[0][0])
    assert np.allclose(snap.contact_force[k], [1.5, 2.0, 2.5])
    row = {int(i): r for r, i in enumerate(snap.ids)}
    assert np.allclose(snap.contact_branch[k][2], p["pos"][row[5], 2] - p["pos"][row[6], 2])

    # LIGGGHTS pair/gran/local id force: id1 id2 periodic-flag fx fy fz
    liggghts = write(tmp_path / "l.dump", local_dump(
        500, [[5, 6, 0, 1.0, 2.0, 3.0]], ["c_c[1]", "c_c[2]", "c_c[3]", "c_c[4]", "c_c[5]",
                                           "c_c[6]"]))
    with pytest.raises(DumpImportError, match="name each column's role"):
        import_dumps([atoms], tmp_path / "run2", SETTINGS, contact_dumps=[liggghts])
    named = ImportSettings(**{**SETTINGS.__dict__,
                              "contact_columns": parse_contact_columns("i j - fx fy fz"),
                              "writer": "liggghts"})
    import_dumps([atoms], tmp_path / "run2", named, contact_dumps=[liggghts])
    (snap,) = read_snapshots(tmp_path / "run2")
    assert np.allclose(snap.contact_force, [[1.0, 2.0, 3.0]])
    assert read_summary(tmp_path / "run2")["engine"] == "liggghts"


def test_2d_dump_in_the_lammps_xy_plane(tmp_path: Path) -> None:
    p = pile()
    # LAMMPS dimension 2: paper (x, z) in engine (x, y), engine z = 0; spins about engine z
    engine = dict(p)
    engine["pos"] = np.column_stack([p["pos"][:, 0], p["pos"][:, 2], np.zeros(p["id"].size)])
    engine["vel"] = np.column_stack([p["vel"][:, 0], p["vel"][:, 2], np.zeros(p["id"].size)])
    engine["spin"] = np.column_stack([np.zeros((p["id"].size, 2)), p["spin"][:, 1]])
    box = ((0.0, 6.0), (-1.0, 9.0), (-0.5, 0.5))
    dump = write(tmp_path / "2d.dump", dump_text(0, engine, STANDARD, box=box, flags="pp fm pp"))
    settings = ImportSettings(fixed_types=(2,), tilt_deg=20.0, dt=1e-4, law="linear",
                              assume_masses=True)
    summary = import_dumps([dump], tmp_path / "run", settings)
    assert summary["dimension"] == 2 and summary["dump_plane"] == "xy"
    (snap,) = read_snapshots(tmp_path / "run")
    k = by_id(snap)
    assert np.allclose(snap.positions[k][:, [0, 2]], p["pos"][:, [0, 2]], atol=1e-12)
    assert np.allclose(snap.positions[k][:, 1], 0.0)
    assert np.allclose(snap.velocities[k][:, [0, 2]], p["vel"][:, [0, 2]])
    # paper (x, y, z) -> engine (x, z, -y): an engine spin about +z is a paper spin about -y
    assert np.allclose(snap.angular_velocities[k][:, 1], -p["spin"][:, 1])
    assert snap.box == (6.0, 0.0)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda p: p.__setitem__("diameter", p["diameter"] * 0.002), "mean diameter is 0.002"),
        (lambda p: p.__setitem__("diameter", p["diameter"] * 1.5), "mean diameter is 1.5"),
    ],
)
def test_refuses_dumps_that_are_not_reduced_units(tmp_path: Path, change, match) -> None:
    p = pile()
    change(p)
    dump = write(tmp_path / "x.dump", dump_text(0, p, STANDARD))
    with pytest.raises(DumpImportError, match=match):
        import_dumps([dump], tmp_path / "run", SETTINGS)


def test_refuses_inconsistent_masses(tmp_path: Path) -> None:
    p = pile()
    text = dump_text(0, p, STANDARD + ["mass"])
    # the masses of a run with density 1 instead of 6/pi: pi/6 d^3
    lines = text.splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith("ITEM: ATOMS")) + 1
    for k in range(start, len(lines)):
        head, mass = lines[k].rsplit(" ", 1)
        lines[k] = f"{head} {float(mass) * math.pi / 6!r}"
    dump = write(tmp_path / "m.dump", "\n".join(lines) + "\n")
    with pytest.raises(DumpImportError, match=r"has mass 0\.5.*inconsistent"):
        import_dumps([dump], tmp_path / "run", SETTINGS)


@pytest.mark.parametrize(
    ("columns", "flags", "settings", "match"),
    [
        (["id", "type", "x", "y", "z", "vx", "vy", "vz"], "pp pp fm", SETTINGS,
         "no particle size column"),
        (["id", "type", "x", "y", "vx", "vy", "vz", "diameter"], "pp pp fm", SETTINGS,
         "no z position column"),
        (STANDARD, "pp ff fm", SETTINGS, "box axis y is not periodic"),
        (STANDARD, "pp pp fm", ImportSettings(fixed_types=(3,), tilt_deg=24, dt=1e-4,
                                               law="hertz"), r"type\(s\) \[3\] do not occur"),
        (STANDARD, "pp pp fm", ImportSettings(fixed_types=(), tilt_deg=24, dt=1e-4,
                                               law="hertz"), "--fixed-types 2"),
        (STANDARD, "pp pp fm", ImportSettings(fixed_types=(2,)), "needs tilt_deg"),
        (STANDARD, "pp pp fm", ImportSettings(fixed_types=(2,), tilt_deg=95, dt=1e-4,
                                               law="hertz"), r"tilt_deg.*95"),
    ],
)
def test_refusals_name_the_problem(tmp_path: Path, columns, flags, settings, match) -> None:
    dump = write(tmp_path / "x.dump", dump_text(0, pile(), columns, flags=flags))
    with pytest.raises(DumpImportError, match=match):
        import_dumps([dump], tmp_path / "run", settings)


def test_refuses_triclinic_and_lost_atoms(tmp_path: Path) -> None:
    p = pile()
    tri = dump_text(0, p, STANDARD).replace("ITEM: BOX BOUNDS pp pp fm",
                                            "ITEM: BOX BOUNDS xy xz yz pp pp fm")
    with pytest.raises(DumpImportError, match="triclinic"):
        import_dumps([write(tmp_path / "t.dump", tri)], tmp_path / "run", SETTINGS)
    fewer = {k: v[:-1] for k, v in p.items()}
    text = dump_text(0, p, STANDARD) + dump_text(10, fewer, STANDARD)
    with pytest.raises(DumpImportError, match="atoms lost or added"):
        import_dumps([write(tmp_path / "l.dump", text)], tmp_path / "run", SETTINGS)


def test_flag_parsers() -> None:
    assert parse_fixed_types("2") == (2,) and parse_fixed_types("2,3") == (2, 3)
    assert parse_fixed_types("none") == ()
    with pytest.raises(DumpImportError, match="--fixed-types 'base'"):
        parse_fixed_types("base")
    with pytest.raises(DumpImportError, match=r"unknown role\(s\) \['fq'\]"):
        parse_contact_columns("i,j,fq")


def test_without_contacts_bulk_json_says_kinetic_only(tmp_path: Path) -> None:
    frames = "".join(dump_text(100 * s, pile(s, n_mobile=60), STANDARD) for s in range(12))
    dump = write(tmp_path / "a.dump", frames)
    import_dumps([dump], tmp_path / "run", SETTINGS)
    analyze_run_dir(tmp_path / "run")
    bulk = json.loads((tmp_path / "run" / "bulk.json").read_text())
    assert bulk["stress_contributions"]["contact"] is False
    assert "contact_data: absent" in bulk["stress_contributions"]["reason"]
    assert any(w.startswith("stress is kinetic only") for w in bulk["warnings"])


def test_cli_import_and_bad_input_without_traceback(tmp_path: Path) -> None:
    write(tmp_path / "a.dump", dump_text(0, pile(), STANDARD))

    def bagnold(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "bagnold.cli", *args], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)

    ok = bagnold("import", "a.dump", "--fixed-types", "2", "--tilt", "24", "--dt", "1e-4",
                 "--law", "hertz", "--assume-masses", "--out", "run")
    assert ok.returncode == 0, ok.stderr
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["source"] == "import"
    bad = bagnold("import", "a.dump", "--fixed-types", "2", "--out", "run2")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "needs tilt_deg (--tilt)" in bad.stderr
    missing = bagnold("import", "nope.dump", "--fixed-types", "2", "--out", "run3")
    assert missing.returncode == 2 and "'nope.dump' does not exist" in missing.stderr


def test_report_accepts_an_imported_run_and_says_kinetic_only(tmp_path: Path) -> None:
    import pandas as pd

    from bagnold.report import render_report

    frames = "".join(dump_text(100 * s, pile(s, n_mobile=60), STANDARD) for s in range(12))
    run = tmp_path / "study" / "imported"
    import_dumps([write(tmp_path / "a.dump", frames)], run, SETTINGS)
    analysis = analyze_run_dir(run)
    study = tmp_path / "study"
    row = {"scene": "imported", "engine": "lammps", "run_dir": str(run), "status": "ok",
           **analysis.to_row()}
    pd.DataFrame([row]).to_csv(study / "table.csv", index=False)
    (study / "study.json").write_text(json.dumps({
        "study": "chute", "preset": "none", "engines": ["lammps"], "date": "today",
        "command": "bagnold import"}))
    md, page = render_report(study)
    assert "Stress of lammps is kinetic only" in md.read_text()
    assert "Stress of lammps is kinetic only" in page.read_text()
    assert page.read_text().count("data:image/png;base64,") == 1
