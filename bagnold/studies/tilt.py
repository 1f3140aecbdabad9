"""The tilt study: Fig 2 (bulk phi against theta, Eqs 8-9, theta_r), Fig 3 (Bagnold scaling and
its 2D stress offset), the normal-stress anomaly, sigma_yy's deficit, the 2D hysteresis, and 3D
linear against Hertz -- engine against engine.

Protocol (Ertas et al. 2000; Silbert et al. 2001): a random pile is poured and started flowing
above its maximum angle of stability (``start_tilt``); theta is then stepped *down* by
continuation, each angle starting from the previous angle's final state (positions,
velocities, spins; contact history starts again), and each angle runs until the steady-state
detector says steady or stopped, or until a step cap. Each angle is classified steady /
stopped (theta < theta_r) / accelerating (theta > theta_max) / transient (cap reached). Below
the first stopped angle nothing is run (a static pile stays static; reported ``not-run``). In
2D the sweep then goes back *up* from the stopped (crystallised) state, to show the
hysteresis: flow restarts only above the maximum angle of stability; where failure starts is
measured from the velocity profiles over time (:func:`failure_onset`).

Only steady angles enter the fits; transient points are shown, never fitted. Outputs, in
``OUT/tilt-PRESET/``: ``results.csv`` (one row per engine x system x angle), ``fits.json``
(per engine and system: Eq 8/9 parameters, theta_r bracketed and fitted, Bagnold offsets,
each ``{value, error}`` with chi2 and dof), ``claims.json`` (a verdict per claim of the paper
and per engine against the reference), ``study.json``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold.scene import Scene, laws
from bagnold.studies.runner import Job, JobResult, RunPolicy, run_jobs

STUDY = "tilt"
# The paper's stated values, drawn into the figures and used by the verdicts.
PAPER = {"phi_max_2d": (0.81, 0.01), "phi_max_3d": (0.60, 0.01), "offset_2d": 1.5,
         "linear_over_hertz_strain_rate": 1.35, "syy_deficit_3d": (0.10, 0.15)}


@dataclass(frozen=True)
class SystemPreset:
    """One system of a preset: size, angles (degrees) and how long each angle runs."""

    dimension: int
    law: str
    lx: float
    ly: float
    count: int
    start_tilt: float
    start_steps: int
    down: tuple[float, ...]
    up: tuple[float, ...]
    chunk_steps: int
    min_steps: int
    max_steps: int
    engines: tuple[str, ...]            # default engines of this system in this preset
    compare_linear_at: float | None = None  # 3D: one angle rerun with the linear law
    sample_every: int = 10000
    series_every: int = 2000


def _angles(high: float, low: float, step: float) -> tuple[float, ...]:
    n = round((high - low) / step)
    return tuple(round(high - k * step, 3) for k in range(n + 1))


# Sizes and caps chosen by measurement on the 2-core development machine (README, notes).
PRESETS: dict[str, dict[str, SystemPreset]] = {
    "smoke": {
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 6.2, 5.3, 300, 24.0, 20000, (22.0, 20.0), (),
                                 10000, 10000, 20000, ("reference", "lammps"),
                                 compare_linear_at=22.0, sample_every=2000, series_every=500),
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 20.0, 0.0, 200, 24.0, 20000, (20.0,),
                                  (22.0,), 10000, 10000, 20000, ("reference",),
                                  sample_every=2000, series_every=500),
    },
    "quick": {
        # ~17 layers (the notes' thin quick pile) on a smaller, non-commensurate cross-section;
        # the steady window of such a pile is ~20-22 degrees, so it is swept in half degrees.
        # Measured: steady from 22.5 to 20.5 degrees, stopped at 20, stop-and-go at 20.5;
        # quarter degrees put at least four steady angles in that window on each engine.
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 8.3, 4.7, 800, 23.0, 300000,
                                 _angles(22.5, 19.75, 0.25), (), 200000, 400000, 1000000,
                                 ("reference", "lammps"), compare_linear_at=21.5),
        # 25 layers: a fill poured at 20 degrees flows, at 16 it stops (measured); the steady
        # 2D window is narrow, so the down-sweep is in half degrees.
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 40.0, 0.0, 1000, 20.0, 300000,
                                  _angles(19.0, 15.5, 0.5), _angles(17.0, 23.0, -1.0),
                                  200000, 400000, 1200000, ("reference",)),
    },
    "paper": {
        "3d-hertz": SystemPreset(3, laws.HERTZ.name, 18.6, 9.3, 8000, 26.0, 5_000_000,
                                 _angles(25.0, 19.0, 0.5), (), 1_000_000, 5_000_000,
                                 20_000_000, ("reference", "lammps", "liggghts", "yade"),
                                 compare_linear_at=22.0),
        "2d-linear": SystemPreset(2, laws.LINEAR.name, 100.0, 0.0, 10000, 24.0, 5_000_000,
                                  _angles(22.0, 16.0, 0.5), _angles(17.0, 25.0, -1.0),
                                  1_000_000, 5_000_000, 20_000_000, ("reference", "lammps")),
    },
}


def _contact(law: str, dimension: int) -> dict[str, Any]:
    """Table I: the 2D linear row in 2D, the 3D Hertz row in 3D. The paper's 3D linear runs
    keep "all other parameters fixed", so a 3D scene with the linear law keeps the 3D row."""
    row = laws.TABLE_I_HERTZ if dimension == 3 else laws.TABLE_I_LINEAR
    return {"law": laws.get(law).name, **row.as_dict()}


def _scene(p: SystemPreset, tilt: float, law: str, name: str, state_file: Path | None
           ) -> Scene:
    box: dict[str, float] = {"lx": p.lx}
    if p.dimension == 3:
        box["ly"] = p.ly
    data: dict[str, Any] = {
        "name": name, "dimension": p.dimension, "seed": 1, "box": box,
        "gravity": {"tilt_deg": tilt}, "contact": _contact(law, p.dimension),
        "run": {"dt": 1e-4, "steps": p.max_steps, "sample_every": p.sample_every,
                "series_every": p.series_every},
    }
    if state_file is None:
        data["bottom"] = ({"kind": "rough-rcp", "diameter": 1.0} if p.dimension == 3
                          else {"kind": "regular-array", "diameter": 2.0})
        data["fill"] = {"count": p.count}
    else:
        data["init"] = {"state_file": str(state_file)}
    return Scene.from_dict(data)


def tilt_jobs(preset: str, study_dir: Path, engines: Sequence[str] | None = None,
              systems: Sequence[str] | None = None) -> list[Job]:
    """Every job of the tilt study: per system and engine, a start, the down-sweep, (2D) the
    up-sweep, (3D) the linear-law comparison."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    jobs: list[Job] = []
    for system, p in PRESETS[preset].items():
        if systems is not None and system not in systems:
            continue
        chosen = p.engines if engines is None else tuple(engines)
        for engine in chosen:
            root = study_dir / system / engine

            def job(kind: str, tilt: float, law: str, depends: Job | None,
                    policy: RunPolicy, skip: frozenset[str] = frozenset(),
                    root: Path = root, engine: str = engine, system: str = system,
                    p: SystemPreset = p) -> Job:
                name = f"{system}/{engine}/{kind}-{tilt:g}" + ("" if law == p.law else
                                                               f"-{law}")
                run_dir = root / f"{kind}-{tilt:g}{'' if law == p.law else '-' + law}"
                state = None if depends is None else Path(depends.run_dir) / "final_state.csv"
                scene = _scene(p, tilt, law, name.replace("/", "_"), state)
                labels = {"system": system, "dimension": p.dimension, "law": law,
                          "tilt_deg": tilt, "sweep": kind, "engine": engine}
                return Job(name, engine, scene, run_dir, policy,
                           depends.name if depends else None, skip, labels)

            until = RunPolicy(p.max_steps, p.chunk_steps, p.min_steps, True)
            start = job("start", p.start_tilt, p.law, None,
                        RunPolicy(p.start_steps, p.start_steps, 0, False))
            jobs.append(start)
            previous = start
            down_jobs: dict[float, Job] = {}
            for tilt in p.down:
                previous = job("down", tilt, p.law, previous, until, frozenset({"stopped"}))
                down_jobs[tilt] = previous
                jobs.append(previous)
            for tilt in p.up:
                # once the pile has failed, a higher tilt flows too: nothing more to learn
                previous = job("up", tilt, p.law, previous, until,
                               frozenset({"steady", "accelerating", "transient"})
                               if previous.labels["sweep"] == "up" else frozenset())
                jobs.append(previous)
            if p.compare_linear_at is not None and p.compare_linear_at in down_jobs \
                    and engine == "reference":
                jobs.append(job("down", p.compare_linear_at, laws.LINEAR.name,
                                down_jobs[p.compare_linear_at], until))
    return jobs


# ---- results ------------------------------------------------------------------------------
RESULT_COLUMNS = (
    "engine", "system", "dimension", "law", "sweep", "tilt_deg", "status", "regime", "phi",
    "phi_err", "mean_vx", "surface_vx", "stress_ratio", "stress_ratio_err",
    "normal_stress_anomaly", "normal_stress_anomaly_err", "syy_deficit", "syy_deficit_err",
    "bagnold_coefficient", "bagnold_coefficient_err", "bagnold_offset", "bagnold_offset_err",
    "bagnold_coefficient_no_offset", "bagnold_coefficient_no_offset_err", "steps",
    "wall_seconds", "particle_steps_per_second", "engine_version", "deviations", "run_dir",
    "reason", "failure_onset_height", "failure_onset_fraction",
)


# A "steady" pile whose mean velocity stays below this (in sqrt(g d)) creeps; it is not a
# flow. Flowing states near theta_r in the quick preset move at 0.15 (2D) to 0.5 (3D) sqrt(gd)
# or faster, piles left below theta_r creep at ~0.005: the threshold lies between, a factor of
# three below the slowest flow. The steady-state detector's own rest criterion (0.01) is
# kept for the runner; the study adds this one, and says so in the row's reason.
CREEP_VELOCITY = 0.05


def results_table(results: Sequence[JobResult]) -> pd.DataFrame:
    rows = []
    for r in results:
        regime, reason = r.regime, r.reason
        mean_vx = r.row.get("mean_vx")
        if regime == "steady" and mean_vx is not None and abs(mean_vx) < CREEP_VELOCITY:
            regime = "stopped"
            reason = (f"creeping, counted as stopped: mean v_x {mean_vx:.3g} < "
                      f"{CREEP_VELOCITY} sqrt(g d) (the detector found a steady creep)")
        row = {**r.labels, "status": r.status, "regime": regime, "steps": r.steps,
               "wall_seconds": r.wall_seconds, "run_dir": r.run_dir, "reason": reason}
        for key, value in r.row.items():
            if key not in ("tilt_deg", "dimension", "run_dir", "regime", "steps"):
                row[key] = value
        if r.status == "done" and r.labels.get("sweep") == "up" and r.regime != "stopped":
            onset = failure_onset(Path(r.run_dir))
            if onset is not None:
                row["failure_onset_height"], row["failure_onset_fraction"] = onset
        rows.append(row)
    table = pd.DataFrame(rows)
    for column in RESULT_COLUMNS:
        if column not in table:
            table[column] = np.nan
    extra = [c for c in table.columns if c not in RESULT_COLUMNS]
    return table[list(RESULT_COLUMNS) + extra]


def failure_onset(run_dir: Path, threshold: float = 0.05) -> tuple[float, float] | None:
    """Where a static pile starts to fail: the height (above the bottom, in d) of the layer
    whose mean |v_x| first exceeds ``threshold`` sqrt(g d), and that height as a fraction of
    the pile's height. None when no layer moves or there are no snapshots."""
    from bagnold.rundir import read_snapshots

    snaps = read_snapshots(run_dir)
    for snap in snaps:
        mobile = ~snap.fixed
        z = snap.positions[mobile, 2]
        vx = snap.velocities[mobile, 0]
        if not z.size:
            return None
        z0, z1 = float(snap.positions[snap.fixed, 2].max()) if snap.fixed.any() else z.min(), \
            float(z.max())
        edges = np.arange(z0, z1 + 1.0, 1.0)
        layer = np.clip(np.digitize(z, edges) - 1, 0, len(edges) - 2)
        speeds = np.array([np.abs(vx[layer == k].mean()) if np.any(layer == k) else 0.0
                           for k in range(len(edges) - 1)])
        moving = np.flatnonzero(speeds > threshold)
        if moving.size:
            height = float(edges[moving[0]] + 0.5 - z0)
            return height, height / max(z1 - z0, 1e-12)
    return None


# ---- fits and claims ------------------------------------------------------------------------
def _est(value: float, error: float) -> dict[str, float | None]:
    ok = math.isfinite(value)
    return {"value": value if ok else None,
            "error": error if ok and math.isfinite(error) else None}


def _steady(table: pd.DataFrame) -> pd.DataFrame:
    return table[(table["status"] == "done") & (table["regime"] == "steady")
                 & table["phi"].notna()]


def fit_system(table: pd.DataFrame, dimension: int) -> dict[str, Any]:
    """Eq 8 (2D) / Eq 9 (3D), theta_r (bracket and fit) and the Bagnold offset for one
    engine and system (its down-sweep, main law)."""
    from bagnold.analysis import estimate_angle_of_repose, fit_phi_tilt_2d, fit_phi_tilt_3d

    out: dict[str, Any] = {"equation": "Eq 8" if dimension == 2 else "Eq 9"}
    ran = table[(table["status"] == "done") & table["regime"].notna()]
    steady = _steady(table)
    out["steady_angles"] = sorted(float(t) for t in steady["tilt_deg"])
    theta_r_bracket = None
    flowing = ran["regime"] != "stopped"
    if flowing.any() and (~flowing).any():
        bracket = estimate_angle_of_repose(ran["tilt_deg"].to_numpy(), flowing.to_numpy())
        theta_r_bracket = bracket.theta_r_deg
        out["theta_r_bracket"] = {**bracket.to_dict(), **_est(bracket.theta_r_deg.value,
                                                              bracket.theta_r_deg.error)}
    else:
        out["theta_r_bracket"] = None
        out["theta_r_bracket_reason"] = ("no stopped angle" if flowing.all() else
                                         "no flowing angle")
    theta = steady["tilt_deg"].to_numpy(float)
    phi = steady["phi"].to_numpy(float)
    phi_err = steady["phi_err"].to_numpy(float)
    errors = phi_err if np.all(np.isfinite(phi_err) & (phi_err > 0)) else None
    need = 3
    if len(theta) < need:
        out["fit"] = None
        out["fit_reason"] = f"{len(theta)} steady angle(s), need >= {need}"
        return out
    try:
        if dimension == 2:
            # theta_r from the bracket when there is one (the free vertex of a parabola
            # through a few noisy points is poorly determined); the free fit is kept beside
            if theta_r_bracket is not None:
                fit = fit_phi_tilt_2d(theta, phi, errors, theta_r_deg=theta_r_bracket.value,
                                      theta_r_err=theta_r_bracket.error)
                try:
                    free = fit_phi_tilt_2d(theta, phi, errors)
                    out["fit_theta_r_free"] = {
                        "phi_max": _est(free.phi_max.value, free.phi_max.error),
                        "c": _est(free.coefficient.value, free.coefficient.error),
                        "theta_r": _est(free.theta_r_deg.value, free.theta_r_deg.error)}
                except (ValueError, RuntimeError) as exc:
                    out["fit_theta_r_free"] = {"reason": str(exc)}
            else:
                fit = fit_phi_tilt_2d(theta, phi, errors)
        else:
            if theta_r_bracket is None:
                out["fit"] = None
                out["fit_reason"] = "Eq 9 needs theta_r, and no stopped angle brackets it"
                return out
            fit = fit_phi_tilt_3d(theta, phi, errors, theta_r_deg=theta_r_bracket.value,
                                  theta_r_err=theta_r_bracket.error)
    except (ValueError, RuntimeError) as exc:
        out["fit"] = None
        out["fit_reason"] = f"fit failed: {exc}"
        return out
    out["fit"] = {
        "phi_max": _est(fit.phi_max.value, fit.phi_max.error),
        "c": _est(fit.coefficient.value, fit.coefficient.error),
        "theta_r": _est(fit.theta_r_deg.value, fit.theta_r_deg.error),
        "theta_r_fitted": fit.theta_r_fitted,
        "chi2": fit.fit.chi2 if math.isfinite(fit.fit.chi2) else None, "dof": fit.fit.dof,
    }
    return out


# A fit is acceptable when its chi-square p-value is at least this (the errors are the
# jackknife errors of the profiles, so a worse fit means the form does not describe the data).
ACCEPTABLE_P = 1e-3
DELTA_CHI2_99 = 6.635  # chi-square with 1 dof at 99 %: the offset is one extra parameter


def _bagnold_fits(run_dir: Path) -> dict[str, Any] | None:
    try:
        bulk = json.loads((Path(run_dir) / "bulk.json").read_text())["bulk"]["bagnold"]
    except (FileNotFoundError, KeyError, TypeError, json.JSONDecodeError):
        return None
    return bulk


def _offset_needed(steady: pd.DataFrame) -> dict[str, Any]:
    """Which form of Bagnold scaling the bulk of each steady angle needs (Fig 3):
    ``tau = A gamma_dot^2`` or ``tau = A gamma_dot^2 + tau_0``, by their chi-square. A form is
    acceptable when A > 0 and its p-value is at least :data:`ACCEPTABLE_P`; the offset is
    needed when adding it lowers chi-square by more than :data:`DELTA_CHI2_99` and the
    offset form is acceptable. Reports the weighted mean offset over the angles that need it.
    """
    per_angle = []
    for _, row in steady.iterrows():
        fits = _bagnold_fits(Path(row["run_dir"]))
        if not fits or not fits.get("with_offset") or not fits.get("without_offset"):
            continue
        with_fit, without_fit = fits["with_offset"], fits["without_offset"]

        def acceptable(f: dict[str, Any]) -> bool:
            a = f["coefficient"]["value"]
            p_value = f["fit"].get("p_value")
            return bool(a is not None and a > 0 and p_value is not None
                        and p_value >= ACCEPTABLE_P)

        chi_with, chi_without = with_fit["fit"]["chi2"], without_fit["fit"]["chi2"]
        offset = (with_fit.get("offset") or {})
        needed = bool(acceptable(with_fit) and chi_with is not None and chi_without is not None
                      and chi_without - chi_with > DELTA_CHI2_99
                      and (offset.get("value") or 0) > 0)
        per_angle.append({
            "tilt_deg": float(row["tilt_deg"]),
            "acceptable_without_offset": acceptable(without_fit),
            "acceptable_with_offset": acceptable(with_fit), "offset_needed": needed,
            "offset": offset.get("value"), "offset_err": offset.get("error"),
            "reduced_chi2_without": (chi_without / without_fit["fit"]["dof"]
                                     if without_fit["fit"]["dof"] else None),
            "reduced_chi2_with": (chi_with / with_fit["fit"]["dof"]
                                  if with_fit["fit"]["dof"] else None),
        })
    if not per_angle:
        return {"offset": None, "needed": None, "reason": "no Bagnold fit in the steady runs",
                "angles": []}
    fitting = [a for a in per_angle if a["acceptable_with_offset"]
               or a["acceptable_without_offset"]]
    if not fitting:
        worst = sorted(x for a in per_angle for x in (a["reduced_chi2_without"],
                                                      a["reduced_chi2_with"]) if x)
        return {"offset": None, "needed": None, "angles": per_angle,
                "reason": f"the Bagnold form fits the bulk of none of the {len(per_angle)} "
                          f"steady angle(s) (chi2/dof {worst[0]:.1f} to {worst[-1]:.1f}, "
                          "or A < 0)"}
    needing = [a for a in fitting if a["offset_needed"]]
    result: dict[str, Any] = {"needed": len(needing) > len(fitting) / 2, "angles": per_angle,
                              "n_angles": len(fitting), "n_steady": len(per_angle),
                              "n_needing_offset": len(needing)}
    if len(fitting) < max(2, math.ceil(len(per_angle) / 2)):
        result["needed"] = None
        result["reason"] = (f"the Bagnold form fits only {len(fitting)} of the "
                            f"{len(per_angle)} steady angles' bulk (need at least half, and 2)")
    weighted = [(a["offset"], a["offset_err"]) for a in needing
                if a["offset_err"] and a["offset_err"] > 0]
    if weighted:
        w = np.array([1 / e**2 for _, e in weighted])
        v = np.array([o for o, _ in weighted])
        result["offset"] = _est(float((w * v).sum() / w.sum()), float(1 / math.sqrt(w.sum())))
    else:
        result["offset"] = None
    return result


def agreement(a: float, ea: float, b: float, eb: float, confidence: float = 0.99
              ) -> bool | None:
    """Whether two estimates agree within combined errors
    (:func:`bagnold.analysis.statistics.estimates_agree`, errors taken as exact)."""
    from bagnold.analysis.statistics import Estimate, estimates_agree

    return estimates_agree(Estimate(a, ea), Estimate(b, eb), confidence)


def claims(table: pd.DataFrame, fits: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """A verdict per claim of the paper and engine: reproduced / not reproduced /
    inconclusive, with the reason; and each engine against the reference engine."""
    out: list[dict[str, Any]] = []

    def add(claim: str, engine: str, system: str, verdict: str, reason: str) -> None:
        out.append({"claim": claim, "engine": engine, "system": system, "verdict": verdict,
                    "reason": reason})

    for key, fit in fits.items():
        engine, system = key.split("/")
        dimension = 2 if system.startswith("2d") else 3
        main = table[(table["engine"] == engine) & (table["system"] == system)
                     & (table["sweep"] == "down") & (table["law"] == fit["law"])]
        steady = _steady(main)
        n = len(steady)
        # phi falls with theta (Fig 2)
        if n >= 3:
            slope = np.polyfit(steady["tilt_deg"], steady["phi"], 1)[0]
            add("phi falls as theta rises (Fig 2)", engine, system,
                "reproduced" if slope < 0 else "not reproduced",
                f"slope {slope:.4f} per degree over {n} steady angles")
        else:
            add("phi falls as theta rises (Fig 2)", engine, system, "inconclusive",
                f"{n} steady angle(s), need >= 3")
        paper_phi, paper_err = PAPER["phi_max_2d" if dimension == 2 else "phi_max_3d"]
        f = fit.get("fit")
        informative = (f and f["phi_max"]["value"] is not None
                       and f["phi_max"]["error"] is not None
                       and f["phi_max"]["error"] <= 5 * paper_err)
        if f and not informative:
            add(f"phi_max = {paper_phi:.2f}({round(paper_err * 100)}) ({fit['equation']})",
                engine, system, "inconclusive",
                f"the fit does not constrain phi_max (error {f['phi_max']['error']:.2g}, "
                f"more than 5x the paper's {paper_err})")
        elif f:
            ok = agreement(f["phi_max"]["value"], f["phi_max"]["error"], paper_phi, paper_err)
            quality = (f"; chi2 = {f['chi2']:.1f} for {f['dof']} dof"
                       if f.get("chi2") is not None else "")
            add(f"phi_max = {paper_phi:.2f}({round(paper_err * 100)}) ({fit['equation']})",
                engine, system, "reproduced" if ok else "not reproduced",
                f"fitted {f['phi_max']['value']:.4f} ± {f['phi_max']['error']:.4f} at theta_r "
                f"= {f['theta_r']['value']:.2f}°{quality}")
        else:
            add(f"phi_max = {paper_phi:.2f}({round(paper_err * 100)}) ({fit['equation']})",
                engine, system, "inconclusive", fit.get("fit_reason", "no fit"))
        offset = fit.get("bagnold_offset_test") or {}
        wanted = dimension == 2
        claim = "Bagnold scaling in the bulk; 2D needs a ~1.5 sigma0 offset, 3D none (Fig 3)"
        if offset.get("needed") is None:
            add(claim, engine, system, "inconclusive",
                offset.get("reason", "no steady angle"))
        else:
            o = offset.get("offset")
            size = (f"; mean offset {o['value']:.3g} ± {o['error']:.2g} sigma0"
                    if o and o.get("value") is not None else "")
            verdict = "reproduced" if offset["needed"] == wanted else "not reproduced"
            if verdict == "reproduced" and wanted and o and o.get("value") is not None \
                    and not 0.5 * PAPER["offset_2d"] <= o["value"] <= 2 * PAPER["offset_2d"]:
                verdict = "not reproduced"  # needed, but not of the paper's size
            add(claim, engine, system, verdict,
                f"the offset is needed at {offset['n_needing_offset']} of the "
                f"{offset['n_angles']} steady angles the Bagnold form fits{size}")
        if dimension == 3:
            d = steady[["syy_deficit", "syy_deficit_err"]].dropna()
            if len(d):
                lo, hi = PAPER["syy_deficit_3d"]
                mean = float(d["syy_deficit"].mean())
                add("sigma_yy smaller than the other normal stresses by 10-15 %", engine,
                    system, "reproduced" if lo - 0.03 <= mean <= hi + 0.03 else
                    "not reproduced", f"mean deficit {mean:.3f} over {len(d)} steady angles")
            else:
                add("sigma_yy smaller than the other normal stresses by 10-15 %", engine,
                    system, "inconclusive", "no steady angle")
    # engines against the reference: phi at common steady angles
    for (system, engine), group in table.groupby(["system", "engine"]):
        if engine == "reference":
            continue
        ref = _steady(table[(table["system"] == system) & (table["engine"] == "reference")
                            & (table["sweep"] == "down")])
        mine = _steady(group[group["sweep"] == "down"])
        common = sorted(set(ref["tilt_deg"]) & set(mine["tilt_deg"]))
        if not common:
            add("agrees with the reference engine (bulk phi, common steady angles)", engine,
                system, "inconclusive", "no common steady angle")
            continue
        verdicts = []
        # one family of len(common) tests at 99 %: Bonferroni, each at 1 - 0.01/n
        confidence = 1.0 - 0.01 / len(common)
        for tilt in common:
            a = ref[ref["tilt_deg"] == tilt].iloc[0]
            b = mine[mine["tilt_deg"] == tilt].iloc[0]
            verdicts.append((tilt, agreement(a["phi"], a["phi_err"], b["phi"], b["phi_err"],
                                             confidence), b["phi"] - a["phi"]))
        bad = [v for v in verdicts if v[1] is False]
        detail = ", ".join(f"{t:g}°: Δφ = {d:+.4f}" for t, _, d in verdicts)
        add("agrees with the reference engine (bulk phi, common steady angles)", engine, system,
            "reproduced" if not bad else "not reproduced",
            f"{len(verdicts) - len(bad)}/{len(verdicts)} angles within combined errors "
            f"(99 % for the family, Bonferroni; each run's time-average error, not the spread "
            f"between realisations): {detail}")
    # 3D linear against Hertz (the paper: same phi, strain rates differ by ~1.35)
    lin = table[(table["law"] == laws.LINEAR.name) & (table["dimension"] == 3)]
    for _, row in lin.iterrows():
        hertz = table[(table["engine"] == row["engine"]) & (table["system"] == row["system"])
                      & (table["law"] == laws.HERTZ.name)
                      & (table["tilt_deg"] == row["tilt_deg"])
                      & (table["sweep"] == "down")]
        if hertz.empty or row["regime"] != "steady" or hertz.iloc[0]["regime"] != "steady":
            add("3D linear vs Hertz: same phi, strain rates differ by ~1.35", row["engine"],
                row["system"], "inconclusive", "both runs must be steady")
            continue
        h = hertz.iloc[0]
        same_phi = agreement(row["phi"], row["phi_err"], h["phi"], h["phi_err"])
        ratio = math.sqrt(h["bagnold_coefficient_no_offset"]
                          / row["bagnold_coefficient_no_offset"]) \
            if h["bagnold_coefficient_no_offset"] > 0 \
            and row["bagnold_coefficient_no_offset"] > 0 else math.nan
        factor = max(ratio, 1 / ratio) if ratio > 0 else math.nan  # the paper gives no sign
        add("3D linear vs Hertz: same phi, strain rates differ by ~1.35", row["engine"],
            row["system"], "reproduced" if same_phi and 1.1 < factor < 1.6
            else "not reproduced",
            f"at {row['tilt_deg']:g}°: phi {row['phi']:.4f} (linear) vs {h['phi']:.4f} "
            f"(Hertz); strain-rate ratio linear/Hertz at equal stress {ratio:.2f}")
    # 2D hysteresis
    up = table[(table["sweep"] == "up") & (table["status"] == "done")]
    for (system, engine), group in up.groupby(["system", "engine"]):
        down = table[(table["system"] == system) & (table["engine"] == engine)
                     & (table["sweep"] == "down") & (table["status"] == "done")]
        stopped_down = down[down["regime"] == "stopped"]
        if stopped_down.empty:
            add("2D hysteresis: a stopped pile restarts only above theta_r; failure starts at "
                "the bottom", engine, system, "inconclusive",
                "the down-sweep never stopped: no crystallised state to restart")
            continue
        flowing_down = down[down["regime"] != "stopped"]
        lowest_flowing = float(flowing_down["tilt_deg"].min()) if len(flowing_down) else math.nan
        restarted = group[group["regime"] != "stopped"]
        still = group[group["regime"] == "stopped"]
        if restarted.empty:
            add("2D hysteresis: a stopped pile restarts only above theta_r; failure starts at "
                "the bottom", engine, system,
                "reproduced" if len(still) and float(still["tilt_deg"].max()) >= lowest_flowing
                else "inconclusive",
                f"stayed static up to {float(still['tilt_deg'].max()):g}° although the "
                f"flowing pile kept flowing down to {lowest_flowing:g}°")
            continue
        restart = float(restarted["tilt_deg"].min())
        onset = restarted.sort_values("tilt_deg").iloc[0].get("failure_onset_fraction")
        onset_text = f"{onset:.2f}" if onset is not None and math.isfinite(onset) else "—"
        hysteretic = bool(len(still)) and float(still["tilt_deg"].max()) >= lowest_flowing
        bottom = onset is not None and math.isfinite(onset) and onset < 0.34
        add("2D hysteresis: a stopped pile restarts only above theta_r; failure starts at "
            "the bottom", engine, system,
            "reproduced" if hysteretic and bottom else "not reproduced",
            f"restarted at {restart:g}° (static up to "
            f"{float(still['tilt_deg'].max()) if len(still) else math.nan:g}°, flowing down "
            f"to {lowest_flowing:g}°); failure began at {onset_text} of the pile's height")
    return out


def analyse_table(table: pd.DataFrame) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    fits: dict[str, dict[str, Any]] = {}
    for (engine, system), group in table.groupby(["engine", "system"]):
        dimension = int(group["dimension"].iloc[0])
        law = laws.HERTZ.name if dimension == 3 else laws.LINEAR.name
        main = group[(group["sweep"] == "down") & (group["law"] == law)]
        fit = fit_system(main, dimension)
        fit["law"] = law
        fit["bagnold_offset_test"] = _offset_needed(_steady(main))
        fits[f"{engine}/{system}"] = fit
    return fits, claims(table, fits)


def run_tilt_study(preset: str = "smoke", out_dir: str | Path = "out",
                   engines: Sequence[str] | None = None, workers: int | None = None,
                   dask_address: str | None = None, systems: Sequence[str] | None = None
                   ) -> Path:
    """Run (or resume) the tilt study; returns its directory."""
    study_dir = Path(out_dir) / f"{STUDY}-{preset}"
    study_dir.mkdir(parents=True, exist_ok=True)
    chosen = _installed(engines, preset)
    jobs = [j for j in tilt_jobs(preset, study_dir.resolve(),
                                 None if engines is None else sorted(chosen), systems)
            if j.engine in chosen]
    t0 = time.perf_counter()
    results = run_jobs(jobs, workers=workers, dask_address=dask_address)
    table = results_table(results)
    table.to_csv(study_dir / "results.csv", index=False)
    fits, verdicts = analyse_table(table)
    (study_dir / "fits.json").write_text(json.dumps(fits, indent=2, default=_json) + "\n")
    (study_dir / "claims.json").write_text(json.dumps(verdicts, indent=2, default=_json) + "\n")
    (study_dir / "study.json").write_text(json.dumps({
        "study": STUDY, "preset": preset, "engines": sorted(chosen),
        "systems": sorted({j.labels["system"] for j in jobs}), "jobs": len(jobs),
        "wall_seconds": time.perf_counter() - t0,
        "job_seconds": float(sum(r.wall_seconds for r in results)),
        "jobs_skipped": sum(r.skipped for r in results), "workers": workers,
        "dask": dask_address, "command": " ".join(sys.argv),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"), "paper": PAPER,
    }, indent=2) + "\n")
    return study_dir


def _json(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _installed(engines: Sequence[str] | None, preset: str) -> set[str]:
    from bagnold.adapters import list_engines

    infos = {info["name"]: info for info in list_engines()}
    wanted = set(engines) if engines is not None else {
        e for p in PRESETS[preset].values() for e in p.engines}
    wanted.add("reference")
    chosen = set()
    for name in sorted(wanted):
        if name not in infos:
            raise ValueError(f"engine {name!r} is not one of {sorted(infos)}")
        if infos[name]["available"]:
            chosen.add(name)
        else:
            print(f"study: skipping {name}: {infos[name]['reason']}", file=sys.stderr)
    return chosen
