"""Command line: ``bagnold run | analyze | engines | study``."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from pathlib import Path
from typing import Any

from bagnold.manifest import RUN_MARKERS  # the files that make a folder a run directory
from bagnold.scene import Scene, SceneError, SceneWarning, load_scene


def _positive_option(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise SceneError(f"{name} {value}: must be >= 1")


def _check_threads(threads: int | None) -> None:
    from bagnold.scene.model import MAX_THREADS

    _positive_option("--threads", threads)
    if threads is not None and threads > MAX_THREADS:
        raise SceneError(f"--threads {threads}: must be in [1, {MAX_THREADS}]")
    cores = os.cpu_count() or 1
    if threads is not None and threads > cores:
        print(f"bagnold: warning: --threads {threads} is above the {cores} cores of this "
              "machine; the threads will share cores and run slower, not faster",
              file=sys.stderr)


def _check_out_dir(out: Path, scene_file: Path | None, overwrite: bool) -> None:
    """Refuse an --out that is a file, cannot be written, holds a run (without --overwrite)
    or whose scene.toml is the user's own scene file."""
    if out.exists() and not out.is_dir():
        raise SceneError(f"--out {out}: is a file, not a directory")
    held = [name for name in RUN_MARKERS if (out / name).exists()] if out.is_dir() else []
    own = scene_file is not None and (out / "scene.toml").resolve() == scene_file.resolve()
    if own and not (held and overwrite):  # a run's own scene.toml may be rerun in place
        raise SceneError(f"--out {out}: the run would write its scene.toml over your scene file "
                         f"{scene_file}; choose another --out")
    if out.is_dir():
        if held and not overwrite:
            raise SceneError(f"--out {out} already holds a run ({', '.join(held)}); continue it "
                             f"with --resume {out}, or replace it with --overwrite")
        if (out / "scene.toml").exists() and not held:
            raise SceneError(f"--out {out} holds a scene.toml that is not a run's; the run would "
                             "overwrite it; choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        from bagnold.rundir import open_new_file

        probe = out / ".bagnold-write-test"
        with open_new_file(probe):  # created afresh: a link planted under its name is removed
            pass
        probe.unlink()
    except OSError as exc:
        raise SceneError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None


def _cmd_run(args: argparse.Namespace) -> int:
    _check_threads(args.threads)
    _positive_option("--mpi", args.mpi)
    if args.steps is not None and args.steps < 0:
        raise SceneError(f"--steps {args.steps}: must be >= 0")
    out = Path(args.out) if args.out else None
    if args.resume:
        run_dir = Path(args.resume)
        if not run_dir.is_dir():
            raise SceneError(f"--resume {run_dir}: not a run directory")
        if args.scene:
            raise SceneError(f"--resume {run_dir} with the scene {args.scene}: a resumed run "
                             "continues with its own scene.toml; leave the scene out")
        if args.overwrite:
            raise SceneError("--overwrite with --resume: a resume continues the run; it "
                             "replaces nothing")
        from bagnold.rundir import member_path

        scene = load_scene(member_path(run_dir, "scene.toml"))
        if args.out and Path(args.out).resolve() != run_dir.resolve():
            raise SceneError(f"--out {args.out} with --resume {run_dir}: a resumed run "
                             "continues in its own directory; leave --out out")
        out = run_dir
        recorded = _recorded_engine(run_dir)
        if args.engine is not None and args.engine != recorded:
            raise SceneError(f"--engine {args.engine}: the run in {run_dir} was made with "
                             f"{recorded!r}; resume it with the same engine")
        args.engine = recorded
    else:
        if not args.scene:
            raise SceneError("bagnold run: give a SCENE.toml (or --resume RUN_DIR)")
        scene = load_scene(args.scene)
        if out is None:
            raise SceneError("bagnold run: --out DIR is required")
        _check_out_dir(out, Path(args.scene), args.overwrite)
    if args.threads is None:
        _check_threads(scene.run.threads)  # the scene's own count may be too many too
    from bagnold.adapters import get_adapter

    adapter = get_adapter(args.engine or "reference")
    warn_scene(scene)  # on stderr; every engine records them in summary.json itself
    summary = adapter.run_scene(scene, out, steps=args.steps, threads=args.threads,
                                progress=not args.quiet, mpi_ranks=args.mpi,
                                resume=bool(args.resume), overwrite=args.overwrite)
    keys = ("engine", "engine_version", "particles", "steps", "dt", "wall_seconds",
            "particle_steps_per_second", "kinetic_energy", "max_overlap")
    print(json.dumps({k: summary.get(k) for k in keys}, indent=2))
    print(f"run directory: {out}")
    return 0


def warn_scene(scene: Scene) -> list[SceneWarning]:
    """Print each accepted-but-suspicious setting of ``scene`` on stderr (docs/scene.md)."""
    found = scene.suspicious()
    for warning in found:
        print(f"bagnold: warning: {warning}", file=sys.stderr)
    return found


def _recorded_engine(run_dir: Path) -> str:
    from bagnold.rundir import read_summary

    try:
        return str(read_summary(run_dir)["engine"])
    except FileNotFoundError:
        # Killed before its first summary: only the reference engine checkpoints meanwhile.
        from bagnold.reference_engine.engine import CHECKPOINT, ENGINE_NAME

        if (run_dir / CHECKPOINT).exists():
            return ENGINE_NAME
        raise FileNotFoundError(f"cannot resume: {run_dir / 'summary.json'} does not "
                                "exist") from None
    except KeyError:
        raise ValueError(f"cannot resume: {run_dir / 'summary.json'} names no engine") from None


def _cmd_analyze(args: argparse.Namespace) -> int:
    from bagnold.analysis import analyze_run_dir

    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise SceneError(f"bagnold analyze {run_dir}: not a run directory")
    if not (math.isfinite(args.bin_width) and args.bin_width > 0):
        raise SceneError(f"--bin-width {args.bin_width}: must be a finite number > 0 (d)")
    _check_field_options(args)
    result = analyze_run_dir(run_dir, bin_width=args.bin_width, kernel=args.kernel,
                             width=args.width)
    fields = None
    if args.grid or args.window or args.last or args.stride:  # the field files
        from bagnold.analysis.coarse_grain import write_fields

        window = args.window if args.window or args.last else result.window
        fields = write_fields(run_dir, kernel=args.kernel, width=args.width,
                              bin_width=args.bin_width, grid=args.grid or "z", dx=args.dx,
                              window=None if window is None else tuple(window),
                              last=args.last, stride=args.stride)
    for warning in result.warnings:  # also in bulk.json
        if warning.startswith("series file"):  # a damaged file is not only a footnote
            print(f"bagnold: warning: {warning}", file=sys.stderr)
    if args.json:
        record = result.to_dict()
        if fields is not None:
            record["fields"] = dict(fields.metadata)
        print(json.dumps(record, indent=2, default=str))
    else:
        print("\n".join(analysis_summary(result)))
        if fields is not None:
            meta = fields.metadata
            kernel = meta["kernel"]
            print(f"fields ({meta['grid']}, {kernel['kind']} kernel, width {kernel['width']} d, "
                  f"t = {meta['window']['time_first']:.4g} to "
                  f"{meta['window']['time_last']:.4g}): "
                  + ", ".join(str(path) for path in fields.paths))
    return 0


def _check_field_options(args: argparse.Namespace) -> None:
    """The coarse-graining options of ``bagnold analyze``, refused with the flag named."""
    for flag, value in (("--width", args.width), ("--dx", args.dx)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise SceneError(f"{flag} {value}: must be a finite number > 0 (d)")
    _positive_option("--stride", args.stride)
    _positive_option("--last", args.last)
    if args.window is not None:
        t0, t1 = args.window
        if not (math.isfinite(t0) and math.isfinite(t1) and t1 >= t0):
            raise SceneError(f"--window {t0} {t1}: must be two finite times with T0 <= T1")
        if args.last is not None:
            raise SceneError("--window and --last: give the window one way, as times or as "
                             "the last N snapshots")
    if args.dx is not None and args.grid != "xz":
        raise SceneError("--dx: the x spacing of the x-z grid; give it with --grid xz")


def analysis_summary(result: Any) -> list[str]:
    """A run's analysis in a few lines a person reads: the steady-state verdict first (a
    warning when the run is not steady), then bulk phi, v_x and the Eq 10 / Eq 11 checks."""
    steady = result.steady_state
    lines = []
    if str(steady.regime) != "steady":
        lines.append(f"WARNING: not in steady state ({steady.regime}): {steady.reason}. The "
                     "time averages below describe a run that is still changing.")
    else:
        lines.append(f"steady state: yes, from t = {steady.start_time:.4g} "
                     f"(step {steady.start_step}); {steady.reason}")
    bulk = result.bulk

    def estimate(name: str, value: Any, unit: str = "") -> str:
        if value is None:
            return f"{name}: not computed"
        return f"{name}: {value.value:.5g} +- {value.error:.2g}{unit}"

    t0, t1 = result.window
    adequate = ("adequate" if result.profiles.errors_adequate
                else "NOT adequate: too few independent blocks")
    lines.append(f"averaged over t = {t0:.4g} to {t1:.4g} ({result.profiles.n_snapshots} "
                 f"snapshots, errors {adequate})")
    if bulk.region.found:
        lines.append(f"bulk: z = {bulk.region.z_low:.3g} to {bulk.region.z_high:.3g} d "
                     f"({bulk.region.n_slices} slices)")
    else:
        lines.append(f"bulk: not found ({bulk.region.reason})")
    lines.append(estimate("bulk phi", bulk.phi))
    vx = _mean_bulk_vx(result)
    lines.append(f"mean v_x (mobile grains): {vx:.5g} sqrt(g d)" if vx is not None
                 else "mean v_x: not computed")
    lines.append(estimate("-sigma_xz / sigma_zz (Eq 11: tan theta = "
                          f"{math.tan(math.radians(bulk.tilt_deg)):.4f})", bulk.stress_ratio))
    for check in (bulk.eq10, bulk.eq11):
        verdict = "holds" if check.holds else "does NOT hold"
        lines.append(f"{check.equation} slice by slice: {verdict} ({check.n_outside} of "
                     f"{check.n_slices} slices outside the {check.confidence:.0%} interval, "
                     f"{check.expected_outside:.1f} expected by chance)")
    for warning in result.warnings:
        if not warning.startswith("not in steady state"):  # said first, above
            lines.append(f"note: {warning}")
    lines.append(f"written: {result.profiles_path}, {result.bulk_path} (bagnold analyze "
                 "--json prints the whole record)")
    return lines


def _mean_bulk_vx(result: Any) -> float | None:
    table = result.profiles.table
    if "vx" not in table or "rho" not in table:
        return None
    mobile = table[table["rho"] > 0]
    if not len(mobile):
        return None
    return float((mobile["vx"] * mobile["rho"]).sum() / mobile["rho"].sum())


def _cmd_engines(_args: argparse.Namespace) -> int:
    from bagnold.adapters import capabilities, list_engines

    caps = capabilities(deviations=True)
    for info in list_engines():
        status = info["version"] if info["available"] else f"not installed ({info['reason']})"
        print(f"{info['name']:<10} {status}")
        engine = caps[info["name"]]
        systems = "; ".join(
            f"{key.upper()} runs {s['law']}" if "unsupported" not in s
            else f"{key.upper()} unsupported" for key, s in engine["systems"].items())
        print(f"    laws: {', '.join(engine['laws'])}; paper systems: {systems}; "
              f"integrators: {', '.join(engine['integrators']) or 'its own'}"
              f"{'; MPI' if engine['mpi'] else ''}")
        for dev in info.get("deviations", []):
            print(f"    - {dev['id']}: {dev['description']}")
    return 0


# presets only the tilt study has (the others have smoke, quick, deep, paper)
TILT_ONLY_PRESETS = ("spot",)


def _check_preset(args: argparse.Namespace) -> None:
    if args.preset in TILT_ONLY_PRESETS and args.name != "tilt":
        raise SceneError(f"--preset {args.preset}: only the tilt study has it; the "
                         f"{args.name} study's presets are smoke, quick, deep and paper")


def _cmd_study(args: argparse.Namespace) -> int:
    from bagnold.report import render_report
    from bagnold.studies import run_study
    from bagnold.studies.runner import check_workers

    _check_preset(args)
    if args.plan:  # a plan forks nothing: any worker count, e.g. a cluster's
        return _print_plan(args, Path(args.out))
    # 1 to a few processes per core: a huge count would fork that many processes
    check_workers(args.workers, args.dask, name="--workers")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise SceneError(f"--out {out}: is a file, not a directory")
    try:
        options: dict[str, Any] = {} if args.phi_margin is None else {
            "phi_margin": args.phi_margin}
        if options and args.name != "tilt":
            raise SceneError("--phi-margin: only the tilt study has engine verdicts on phi")
        if args.mixed_precision is not None:
            if args.name != "tilt":
                raise SceneError("--mixed-precision: only the tilt study reads an accuracy "
                                 "study's verdict on mixed precision")
            options["mixed_precision_from"] = args.mixed_precision
        study_dir = run_study(args.name, preset=args.preset, out_dir=out,
                              engines=args.engines, workers=args.workers,
                              dask_address=args.dask, **options)
    except KeyboardInterrupt:
        print(f"bagnold: study {args.name} interrupted; what finished is kept in {out}: run "
              "the same command again to resume (finished jobs are skipped, interrupted ones "
              "continue from their last checkpoint)", file=sys.stderr)
        return 130
    md, page = render_report(study_dir)
    print(md.read_text())
    print(f"report: {page}")
    return 0


def _print_plan(args: argparse.Namespace, out: Path) -> int:
    """``bagnold study tilt --plan``: jobs, core-hours and wall time, nothing run."""
    from bagnold.studies.tilt import measured_throughput, plan_study

    if args.name != "tilt":
        raise SceneError("--plan: only the tilt study has a plan")
    study_dir = out / f"tilt-{args.preset}"
    measured = measured_throughput(study_dir, args.preset)
    engines = None if args.engines is None else sorted({"reference", *args.engines})
    plan = plan_study(args.preset, args.workers or os.cpu_count() or 1, engines=engines,
                      throughput=measured,
                      source=(f"measured in {study_dir}" if measured else
                              "benchmarks/RESULTS.md: no study of this preset in --out yet"))
    print(plan.text())
    return 0


def build_parser() -> argparse.ArgumentParser:
    from bagnold.studies import STUDIES  # the registry: a new study is one module

    parser = argparse.ArgumentParser(prog="bagnold", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scene on an engine and write a run directory")
    run.add_argument("scene", nargs="?", help="scene TOML file")
    run.add_argument("--out", help="run directory to write")
    from bagnold.adapters import engine_names  # the engine registry

    run.add_argument("--engine", default=None, choices=list(engine_names()),
                     help="default: reference (on --resume: the engine that made the run)")
    run.add_argument("--steps", type=int, help="total steps (overrides [run] steps)")
    run.add_argument("--threads", type=int, help="threads (overrides [run] threads)")
    run.add_argument("--mpi", type=int, default=None, help="MPI ranks (lammps, liggghts)")
    run.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    run.add_argument("--overwrite", action="store_true",
                     help="replace the run already in --out (default: refuse)")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    run.set_defaults(func=_cmd_run)

    analyze = sub.add_parser("analyze", help="profiles.csv and bulk.json of a run directory")
    analyze.add_argument("run_dir")
    analyze.add_argument("--bin-width", type=float, default=1.0)
    analyze.add_argument("--kernel", choices=["slab", "gaussian", "lucy"], default="slab",
                         help="coarse-graining kernel (default slab; lucy: MercuryCG's)")
    analyze.add_argument("--width", type=float, default=None, metavar="W",
                         help="kernel width in d: slab width, Gaussian standard deviation, "
                         "Lucy cutoff (default from --bin-width: 1, 1/2, 2 times it)")
    analyze.add_argument("--window", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                         help="average the field files over T0 <= t <= T1 (default: the "
                         "analysis' steady window)")
    analyze.add_argument("--last", type=int, default=None, metavar="N",
                         help="average the field files over the last N snapshots")
    analyze.add_argument("--grid", choices=["z", "xz"], default=None,
                         help="field files: depth profiles (z, fields_z) or an x-z grid "
                         "(xz, fields_xz)")
    analyze.add_argument("--dx", type=float, default=None, metavar="DX",
                         help="x spacing of the x-z grid in d (default: the z spacing)")
    analyze.add_argument("--stride", type=int, default=None, metavar="N",
                         help="time-resolved fields (fields_time): a frame every N snapshots, "
                         "each the average of N")
    analyze.add_argument("--json", action="store_true",
                         help="print the whole analysis record (bulk.json) instead of the "
                              "short summary")
    analyze.set_defaults(func=_cmd_analyze)

    engines = sub.add_parser("engines", help="installed engines, versions and deviations")
    engines.set_defaults(func=_cmd_engines)

    study = sub.add_parser("study", help="run a study and write its report")
    study.add_argument("name", nargs="?", default="chute", choices=sorted(STUDIES))
    study.add_argument("--preset", default="smoke",
                       choices=["smoke", "quick", "deep", "paper", *TILT_ONLY_PRESETS],
                       help="the study's size; 'spot' (tilt only): YADE's spot check on the "
                       "quick pile, its angles started from the reference engine's states")
    study.add_argument("--out", default="out")
    study.add_argument("--engines", nargs="*", default=None,
                       help="engines besides the reference (default: the preset's, if "
                       "installed)")
    study.add_argument("--workers", type=int, default=None,
                       help="parallel jobs (default: the number of cores; at most "
                       "4 per core)")
    study.add_argument("--plan", action="store_true",
                       help="tilt: print the jobs, core-hours and wall time for --workers "
                       "(from throughput measured in --out, else the benchmarks); run nothing")
    study.add_argument("--phi-margin", type=float, default=None, metavar="DELTA",
                       help="tilt: the equivalence margin of bulk phi between engines "
                       "(default 0.005, bagnold.analysis.statistics.DEFAULTS)")
    study.add_argument("--mixed-precision", metavar="ACCURACY_DIR", default=None,
                       help="tilt: let the reference engine run precision = 'mixed' in each "
                       "system where the accuracy study in ACCURACY_DIR found mixed within "
                       "the chaotic spread of double at the preset's dt (double elsewhere; "
                       "the report says which)")
    study.add_argument("--dask", metavar="ADDRESS", default=None,
                       help="run the jobs on a Dask cluster (scheduler address, or 'local' "
                       "for a LocalCluster of --workers processes)")
    study.set_defaults(func=_cmd_study)
    from bagnold.interop.commands import register as register_interop  # import, export
    register_interop(sub)
    __import__("bagnold.check.cli", fromlist=["_"]).register(sub)
    __import__("bagnold.audit.cli", fromlist=["_"]).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # the commands print a scene's warnings themselves, as "bagnold: warning: ..."
    warnings.simplefilter("ignore", SceneWarning)
    from bagnold.reference_engine.engine import RunInterrupted

    try:
        return int(args.func(args) or 0)
    except SceneError as exc:
        print(f"bagnold: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError) as exc:
        print(f"bagnold: error: {exc}", file=sys.stderr)
        return 2
    except RunInterrupted as exc:  # Ctrl-C during a run: where it stopped, how to resume
        print(f"bagnold: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("bagnold: interrupted", file=sys.stderr)
        return 130
    except RuntimeError as exc:  # blow-ups and engine failures carry their diagnostic
        print(f"bagnold: run failed: {exc}", file=sys.stderr)
        return 3
    except MemoryError:
        print("bagnold: error: out of memory: the scene or analysis needs more memory than "
              "this machine has (check the box size, particle counts and bin width)",
              file=sys.stderr)
        return 2
    except OSError as exc:  # a path that is a directory, unreadable, a full disk
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"bagnold: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
