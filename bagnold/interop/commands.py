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
        parse_variables,
        print_report,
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
        kn=args.kn, kt_over_kn=args.kt_over_kn, tau_n=args.tau_n,
        tau_t_over_tau_n=args.tau_t_over_tau_n, mu=args.mu,
        clamp_attractive=(None if args.clamp_attractive is None
                          else args.clamp_attractive == "yes"),
        input_file=Path(args.input) if args.input else None,
        log_file=Path(args.log) if args.log else None,
        variables=parse_variables(args.var or []),
        engine_version=args.engine_version,
        density=args.density,
        assume_masses=args.assume_masses,
        skip_bad_frames=args.skip_bad_frames,
        overwrite=args.overwrite,
    )
    summary = import_dumps(args.dumps, Path(args.out), settings, contact_dumps=args.contacts)
    print_report(summary)
    keys = ("engine", "engine_version", "source", "particles", "mobile_particles", "frames",
            "snapshots", "first_step", "steps", "dt", "contact_data", "spins_from", "units")
    shown = {k: summary.get(k) for k in keys}
    shown["skipped_frames"] = len(summary["skipped_frames"])
    shown["source_model_unknown"] = sorted(summary["source_model"]["unknown"])
    print(json.dumps(shown, indent=2))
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
    imp.add_argument("--input", metavar="IN_FILE",
                     help="the run's LAMMPS / LIGGGHTS input script: contact model, "
                          "constants, timestep, gravity, walls are read from it")
    imp.add_argument("--log", metavar="LOG_FILE",
                     help="the run's log.lammps: the engine and its version, and the "
                          "commands as they ran (variables substituted)")
    imp.add_argument("--var", nargs=2, action="append", metavar=("NAME", "VALUE"),
                     help="a variable lmp ran with (-var NAME VALUE), for --input")
    imp.add_argument("--kn", type=float, help="k_n of the run (the scene's [contact] kn)")
    imp.add_argument("--kt-over-kn", type=float, help="k_t/k_n of the run")
    imp.add_argument("--tau-n", type=float, help="tau_n of the run")
    imp.add_argument("--tau-t-over-tau-n", type=float, help="tau_t/tau_n of the run")
    imp.add_argument("--mu", type=float, help="Coulomb coefficient of the run")
    imp.add_argument("--clamp-attractive", choices=["yes", "no"],
                     help="whether the run clamped attractive normal forces (LAMMPS "
                          "limit_damping)")
    imp.add_argument("--engine-version", metavar="TEXT",
                     help="the engine's version, when no --log gives it")
    imp.add_argument("--density", type=float,
                     help="the engine's particle density (per volume in 3D, per area in 2D), "
                          "when the dump has no mass column")
    imp.add_argument("--assume-masses", action="store_true",
                     help="take m = d^3 (d^2 for disks) unchecked when the masses are unknown")
    imp.add_argument("--skip-bad-frames", action="store_true",
                     help="skip malformed (and truncated) frames, listing each on stderr and in "
                          "summary.json (default: the first one stops the import)")
    imp.add_argument("--overwrite", action="store_true",
                     help="replace the run already in --out, whole (default: refuse)")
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
