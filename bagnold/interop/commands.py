"""``bagnold import`` and ``bagnold export``: registered into the main parser by
:func:`register` (see :func:`bagnold.cli.build_parser`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bagnold.scene import laws


def _cmd_import(args: argparse.Namespace) -> int:
    from bagnold.interop.importer import (
        ImportSettings,
        import_dumps,
        parse_contact_columns,
        parse_fixed_types,
    )

    settings = ImportSettings(
        fixed_types=parse_fixed_types(args.fixed_types),
        tilt_deg=args.tilt,
        gravity=args.g,
        dt=args.dt,
        law=args.law,
        dimension=args.dimension,
        scene_file=Path(args.scene) if args.scene else None,
        contact_columns=(parse_contact_columns(args.contact_columns)
                         if args.contact_columns else None),
        writer=args.engine,
        diameter_tolerance=args.diameter_tolerance,
        name=args.name,
    )
    summary = import_dumps(args.dumps, Path(args.out), settings, contact_dumps=args.contacts)
    keys = ("engine", "source", "particles", "mobile_particles", "frames", "snapshots",
            "first_step", "steps", "dt", "contact_data", "spins_from", "units")
    print(json.dumps({k: summary.get(k) for k in keys}, indent=2))
    print(f"run directory: {args.out}")
    if args.analyze:
        from bagnold.analysis import analyze_run_dir

        analyze_run_dir(Path(args.out))
        print((Path(args.out) / "bulk.json").read_text())
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from bagnold.interop.exporter import export_run

    result = export_run(Path(args.run_dir), args.format, args.out)
    for name in result["files"]:
        print(name)
    if not result["profiles"]:
        print(f"(no profiles.csv in {args.run_dir}: run `bagnold analyze {args.run_dir}` to "
              "export the depth profiles too)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``import`` and ``export`` to the ``bagnold`` command's subparsers."""
    from bagnold.interop.exporter import EXPORT_FORMATS
    from bagnold.interop.importer import CONTACT_ROLES, WRITERS

    imp = subparsers.add_parser(
        "import", help="turn LAMMPS / LIGGGHTS dumps into a run directory",
        description="Turn LAMMPS or LIGGGHTS text dumps (dump custom; optional per-contact "
                    "dump local files) into a run directory that `bagnold analyze` reads. "
                    "Reduced units (d = m = g = 1) are checked, not assumed.")
    imp.add_argument("dumps", nargs="+", metavar="DUMP", help="per-atom dump files")
    imp.add_argument("--out", required=True, help="run directory to write")
    imp.add_argument("--fixed-types", required=True, metavar="TYPES",
                     help="atom types of the fixed base, e.g. 2 or 2,3; 'none' if all flow")
    imp.add_argument("--scene", metavar="SCENE.toml",
                     help="scene file giving dimension, tilt, g, law, contact constants, dt")
    imp.add_argument("--tilt", type=float, help="tilt angle theta in degrees")
    imp.add_argument("--g", type=float, help="gravity g (default 1, reduced units)")
    imp.add_argument("--dt", type=float, help="time step of the run, in sqrt(d/g)")
    imp.add_argument("--law", choices=laws.names(), help="contact law of the run")
    imp.add_argument("--dimension", type=int, choices=[2, 3],
                     help="2 or 3 (default: 2 if a coordinate is constant)")
    imp.add_argument("--contacts", nargs="*", default=[], metavar="LOCAL_DUMP",
                     help="per-contact dump local files (compute pair/local, pair/gran/local)")
    imp.add_argument("--contact-columns", metavar="ROLES",
                     help=f"role of each local-dump column, from {' '.join(CONTACT_ROLES)} "
                          "(default i,j,fx,fy,fz,ftx,fty,ftz for 8 columns, i,j,fx,fy,fz "
                          "for 5)")
    imp.add_argument("--engine", default="lammps", choices=list(WRITERS),
                     help="which engine wrote the dumps (recorded in summary.json)")
    imp.add_argument("--diameter-tolerance", type=float, default=0.1,
                     help="accepted |mean flowing diameter - 1| (default 0.1)")
    imp.add_argument("--name", default="imported", help="scene name without a scene file")
    imp.add_argument("--analyze", action="store_true",
                     help="run `bagnold analyze` on the result")
    imp.set_defaults(func=_cmd_import)

    exp = subparsers.add_parser(
        "export", help="snapshots for OVITO / ParaView, profiles as CSV and Parquet",
        description="Export a run directory's snapshots as a LAMMPS dump or extended XYZ "
                    "(OVITO) or VTU files with a .pvd index (ParaView), and its depth "
                    "profiles (after `bagnold analyze`) as CSV and Parquet.")
    exp.add_argument("run_dir")
    exp.add_argument("--format", required=True, choices=list(EXPORT_FORMATS))
    exp.add_argument("--out", help="output folder (default RUN_DIR/export)")
    exp.set_defaults(func=_cmd_export)
