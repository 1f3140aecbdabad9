"""The chute study: Fig 1's profiles (2D linear, 3D Hertz) and the force balance Eqs 10-11,
on the reference engine and on every installed engine, from the same initial state."""

from __future__ import annotations

import json
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import pandas as pd

from bagnold.scene import Scene, SceneError, build_initial_state

# Sizes per preset: (2D: lx, count; 3D: lx, ly, count; steps; sample_every). The fill starts
# loose and lands within ~5-10 time units; steady flow needs far longer (10^6-10^7 steps), so
# smoke and quick runs are flagged transient or accelerating where they are.
PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {"2d": (20.0, 200), "3d": (6.2, 5.3, 300), "steps": 100000, "sample_every": 5000},
    "quick": {"2d": (40.0, 1500), "3d": (10.3, 5.7, 1200), "steps": 500000,
              "sample_every": 10000},
    "paper": {"2d": (100.0, 10000), "3d": (18.6, 9.3, 8000), "steps": 10_000_000,
              "sample_every": 10000},
}
STUDIES = ("chute",)


def chute_scenes(preset: str) -> list[Scene]:
    """The paper's two systems (Table I) at the preset's size."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    p = PRESETS[preset]
    run = {"dt": 1e-4, "steps": p["steps"], "sample_every": p["sample_every"]}
    lx2, n2 = p["2d"]
    lx3, ly3, n3 = p["3d"]
    two = Scene.from_dict({
        "name": f"chute2d-linear-{preset}", "dimension": 2, "seed": 1,
        "box": {"lx": lx2}, "gravity": {"tilt_deg": 21.0},
        "contact": {"law": "linear", "kn": 2e5, "kt_over_kn": 2 / 7, "tau_n": 8.375e-5,
                    "mu": 0.5},
        "bottom": {"kind": "regular-array", "diameter": 2.0}, "fill": {"count": n2},
        "run": run,
    })
    three = Scene.from_dict({
        "name": f"chute3d-hertz-{preset}", "dimension": 3, "seed": 1,
        "box": {"lx": lx3, "ly": ly3}, "gravity": {"tilt_deg": 24.0},
        "contact": {"law": "hertz", "kn": 2e5, "kt_over_kn": 2 / 7, "tau_n": 1.25e-4,
                    "mu": 0.5},
        "bottom": {"kind": "rough-rcp", "diameter": 1.0}, "fill": {"count": n3},
        "run": run,
    })
    return [two, three]


def _available_engines(requested: list[str] | None) -> list[str]:
    from bagnold.adapters import list_engines

    engines = ["reference"]
    infos = {info["name"]: info for info in list_engines()}
    for name in requested if requested is not None else [n for n in infos if n != "reference"]:
        if name == "reference":
            continue
        info = infos.get(name)
        if info is None:
            raise ValueError(f"engine {name!r} is not one of {sorted(infos)}")
        if info["available"]:
            engines.append(name)
        else:
            print(f"study: skipping {name}: {info['reason']}", file=sys.stderr)
    return engines


def _run_one(scene: Scene, engine: str, run_dir: Path, state: Any) -> dict[str, Any]:
    if engine == "reference":
        from bagnold.reference_engine import run_scene

        return run_scene(scene, run_dir, progress=True, state=state)
    from bagnold.adapters import get_adapter

    return get_adapter(engine).run_scene(scene, run_dir, progress=True)


def run_study(name: str = "chute", preset: str = "smoke", out_dir: str | Path = "out",
              engines: list[str] | None = None) -> Path:
    """Run a study; returns its directory (with table.csv and study.json)."""
    if name not in STUDIES:
        raise ValueError(f"study {name!r} is not one of {list(STUDIES)}")
    from bagnold.analysis import analyze_run_dir

    study_dir = Path(out_dir) / f"{name}-{preset}"
    study_dir.mkdir(parents=True, exist_ok=True)
    chosen = _available_engines(engines)
    rows = []
    for scene in chute_scenes(preset):
        state = build_initial_state(scene)  # one configuration for every engine
        for engine in chosen:
            run_dir = study_dir / scene.name / engine
            print(f"study: {scene.name} on {engine} -> {run_dir}", file=sys.stderr)
            row: dict[str, Any] = {"scene": scene.name, "dimension": scene.dimension,
                                   "law": scene.contact.law, "tilt_deg": scene.gravity.tilt_deg,
                                   "engine": engine, "run_dir": str(run_dir)}
            t0 = time.perf_counter()
            try:
                summary = _run_one(scene, engine, run_dir, state)
                analysis = analyze_run_dir(run_dir)
            except SceneError as exc:  # the engine cannot express this scene
                row.update(status="unsupported", error=str(exc))
                rows.append(row)
                continue
            except Exception as exc:  # a failing engine is a result, not a crash
                row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
                (run_dir / "study_error.txt").parent.mkdir(parents=True, exist_ok=True)
                (run_dir / "study_error.txt").write_text(traceback.format_exc())
                rows.append(row)
                continue
            bulk = json.loads((run_dir / "bulk.json").read_text())
            row.update(_row_from(summary, bulk, analysis))
            row["study_seconds"] = time.perf_counter() - t0
            rows.append(row)
    table = pd.DataFrame(rows)
    table.to_csv(study_dir / "table.csv", index=False)
    (study_dir / "study.json").write_text(json.dumps({
        "study": name, "preset": preset, "engines": chosen,
        "scenes": [s.name for s in chute_scenes(preset)],
        "command": " ".join(sys.argv), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }, indent=2) + "\n")
    return study_dir


def _value(d: dict[str, Any] | None, key: str = "value") -> float | None:
    return None if d is None else d.get(key)


def _row_from(summary: dict[str, Any], bulk: dict[str, Any], analysis: Any) -> dict[str, Any]:
    b = bulk.get("bulk") or {}
    ratios = b.get("stress_ratios") or {}
    steady = bulk.get("steady_state") or {}
    table = analysis.profiles.table
    mobile = table[table["phi"] > 0]
    return {
        "status": "ok" if summary.get("completed", True) else "incomplete",
        "engine_version": summary.get("engine_version"),
        "particles": summary.get("particles"),
        "steps": summary.get("steps"),
        "wall_seconds": summary.get("wall_seconds"),
        "particle_steps_per_second": summary.get("particle_steps_per_second"),
        "deviations": len(summary.get("deviations", [])),
        "steady_regime": steady.get("regime"),
        "bulk_found": (b.get("region") or {}).get("found"),
        "phi_bulk": _value(b.get("phi")), "phi_bulk_err": _value(b.get("phi"), "error"),
        "mean_vx": float((mobile["vx"] * mobile["rho"]).sum() / mobile["rho"].sum())
        if len(mobile) else None,
        "surface_velocity": _value(((b.get("bagnold") or {}).get("velocity_profile") or {})
                                   .get("surface_velocity")),
        "stress_ratio": _value(ratios.get("minus_sxz_over_szz")),
        "stress_ratio_err": _value(ratios.get("minus_sxz_over_szz"), "error"),
        "tan_theta": ratios.get("tan_theta"),
        "normal_stress_anomaly": _value(ratios.get("normal_stress_anomaly")),
        "normal_stress_anomaly_err": _value(ratios.get("normal_stress_anomaly"), "error"),
        "syy_deficit": _value(ratios.get("syy_deficit")),
        "eq10_holds": (b.get("eq10") or {}).get("holds"),
        "eq11_holds": (b.get("eq11") or {}).get("holds"),
        "z_top": _value((b.get("effective_surface") or {}).get("z_top")),
    }
