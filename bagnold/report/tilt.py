"""The tilt study's report: Fig 2 (phi and the normal-stress anomaly against theta, with the
fits of Eqs 8-9), Fig 3 (strain rate against shear stress in the bulk, Bagnold scaling), the
2D hysteresis, a table per engine and a verdict per claim of the paper.

Reads ``results.csv``, ``fits.json``, ``claims.json``, ``study.json`` and each steady run's
``profiles.csv`` and ``bulk.json``; imports neither engines nor studies.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from bagnold.report.common import (  # noqa: E402
    ENGINE_COLOURS,
    fmt,  # noqa: E402
    png_bytes,
    table_pair,
    write_report,
)

REGIME_MARKERS = {"steady": "o", "transient": "^", "accelerating": ">", "stopped": "s"}
VERDICT_STYLE = {"reproduced": "#1a7f37", "not reproduced": "#b42318",
                 "inconclusive": "#9a6700"}


def _fmt(value: Any, err: Any = None, digits: int = 4) -> str:
    return fmt(value, err, digits)  # bulk phi needs four digits


def _fig2(table: pd.DataFrame, fits: dict[str, Any], system: str, paper: dict[str, Any]
          ) -> bytes:
    """phi(theta) and (sigma_xx - sigma_zz)/sigma_zz against theta, every engine on one plot;
    open symbols are not steady (shown, never fitted)."""
    rows = table[(table["system"] == system) & (table["status"] == "done")
                 & (table["sweep"] == "down")]
    dimension = int(rows["dimension"].iloc[0]) if len(rows) else 3
    starts = table[(table["system"] == system) & (table["sweep"] == "start")]
    main_law = starts["law"].iloc[0] if len(starts) else None  # the system's own law
    rows = rows[rows["law"] == main_law]
    fig, (ax_phi, ax_nsa) = plt.subplots(2, 1, figsize=(5.6, 6.4), sharex=True)
    for engine, group in rows.groupby("engine"):
        colour = ENGINE_COLOURS.get(str(engine))
        for regime, sub in group.groupby("regime"):
            steady = regime == "steady"
            style = {"color": colour, "marker": REGIME_MARKERS.get(str(regime), "x"),
                     "ls": "none", "capsize": 2, "mfc": colour if steady else "white"}
            ax_phi.errorbar(sub["tilt_deg"], sub["phi"], yerr=sub["phi_err"],
                            label=f"{engine} ({regime})", **style)
            ax_nsa.errorbar(sub["tilt_deg"], sub["normal_stress_anomaly"],
                            yerr=sub["normal_stress_anomaly_err"], **style)
        fit = (fits.get(f"{engine}/{system}") or {}).get("fit")
        if fit and fit["phi_max"]["value"] is not None:
            theta_r = fit["theta_r"]["value"]
            steady_angles = group[group["regime"] == "steady"]["tilt_deg"]
            t = np.linspace(theta_r, float(steady_angles.max()) + 0.5, 60)
            c, phi_max = fit["c"]["value"], fit["phi_max"]["value"]
            model = phi_max - c * ((t - theta_r) ** 2 if dimension == 2 else (t - theta_r))
            ax_phi.plot(t, model, "--", color=colour, lw=1,
                        label=f"{engine}: Eq {8 if dimension == 2 else 9} fit")
    paper_phi, paper_err = paper["phi_max_2d" if dimension == 2 else "phi_max_3d"]
    ax_phi.axhspan(paper_phi - paper_err, paper_phi + paper_err, color="#f2c94c", alpha=0.35,
                   label=f"paper φ_max = {paper_phi:.2f}({round(paper_err * 100)})")
    ax_phi.set_ylabel("bulk packing fraction φ")
    ax_nsa.set_ylabel("(σ_xx − σ_zz)/σ_zz")
    ax_nsa.axhline(0.0, color="0.6", lw=0.8)
    ax_nsa.set_xlabel("tilt θ (degrees)")
    ax_phi.legend(fontsize=7, frameon=False)
    ax_phi.set_title(f"Fig 2 — {system}", fontsize=10)
    return png_bytes(fig)


def _fig3(table: pd.DataFrame, system: str, paper: dict[str, Any]) -> bytes | None:
    """(dv_x/dz)^2 against -sigma_xz in the bulk of every steady run (Bagnold: a straight
    line, through the origin or offset), every engine on one plot."""
    rows = table[(table["system"] == system) & (table["regime"] == "steady")
                 & (table["sweep"] == "down")]
    if rows.empty:
        return None
    starts = table[(table["system"] == system) & (table["sweep"] == "start")]
    main_law = starts["law"].iloc[0] if len(starts) else None
    fig, ax = plt.subplots(figsize=(5.6, 4.0))
    plotted = False
    for engine, group in rows.groupby("engine"):
        colour = ENGINE_COLOURS.get(str(engine))
        for k, (_, row) in enumerate(group.iterrows()):
            profiles = Path(row["run_dir"]) / "profiles.csv"
            bulk_file = Path(row["run_dir"]) / "bulk.json"
            if not profiles.exists() or not bulk_file.exists():
                continue
            prof = pd.read_csv(profiles)
            region = (json.loads(bulk_file.read_text()).get("bulk") or {}).get("region") or {}
            if not region.get("found"):
                continue
            inside = prof[(prof["z"] >= region["z_low"]) & (prof["z"] <= region["z_high"])]
            if "shear_rate" not in inside or "sxz" not in inside:
                continue
            marker = ["o", "s", "^", "v", "D", "<", ">", "p"][k % 8]
            own_law = row["law"] == main_law
            ax.plot(-inside["sxz"], inside["shear_rate"] ** 2, marker, color=colour, ms=3.5,
                    mfc=colour if own_law else "white",
                    label=f"{engine} {row['tilt_deg']:g}°" + ("" if own_law
                                                              else f" {row['law']}"))
            plotted = True
    if not plotted:
        plt.close(fig)
        return None
    if system.startswith("2d"):
        ax.axvline(paper["offset_2d"], color="#f2c94c", lw=2,
                   label=f"paper offset {paper['offset_2d']} σ0")
    ax.set_xlabel("shear stress −σ_xz (mg/d², 2D: mg/d)")
    ax.set_ylabel("(∂v_x/∂z)² (g/d)")
    ax.set_title(f"Fig 3 — {system}: Bagnold scaling in the bulk", fontsize=10)
    ax.legend(fontsize=6.5, frameon=False, ncol=2)
    return png_bytes(fig)


def _fig_hysteresis(table: pd.DataFrame, system: str) -> bytes | None:
    rows = table[(table["system"] == system) & (table["status"] == "done")]
    if not (rows["sweep"] == "up").any():
        return None
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    for (engine, sweep), group in rows.groupby(["engine", "sweep"]):
        if sweep == "start":
            continue
        group = group.sort_values("tilt_deg", ascending=sweep == "up")
        ax.plot(group["tilt_deg"], group["mean_vx"], "-o" if sweep == "down" else "--s",
                color=ENGINE_COLOURS.get(str(engine)), ms=4,
                label=f"{engine}: θ {'down' if sweep == 'down' else 'up'}")
    ax.set_yscale("symlog", linthresh=0.05)
    ax.set_xlabel("tilt θ (degrees)")
    ax.set_ylabel("mean v_x (√(gd))")
    ax.set_title(f"{system}: hysteresis (down, then up from the stopped pile)", fontsize=10)
    ax.legend(fontsize=7, frameon=False)
    return png_bytes(fig)


def render_tilt_report(study_dir: str | Path) -> tuple[Path, Path]:
    """Writes ``report.md`` (figures as PNG files beside it) and ``report.html``."""
    study_dir = Path(study_dir)
    table = pd.read_csv(study_dir / "results.csv")
    fits = json.loads((study_dir / "fits.json").read_text())
    verdicts = json.loads((study_dir / "claims.json").read_text())
    meta = json.loads((study_dir / "study.json").read_text())
    paper = meta["paper"]
    title = f"bagnold tilt study — preset {meta['preset']}"
    skipped = meta.get("jobs_skipped", 0)
    intro = (f"Engines: {', '.join(meta['engines'])}; {meta['jobs']} runs taking "
             f"{meta.get('job_seconds', meta['wall_seconds']) / 60:.1f} min of worker time"
             + (f" ({skipped} done by an earlier invocation)" if skipped else "")
             + f"; this invocation {meta['wall_seconds'] / 60:.1f} min. Run {meta['date']} with "
             f"`{meta['command']}`."
             " Units: d = m = g = 1. Protocol: a poured pile started above its maximum angle "
             "of stability, θ lowered by continuation; each angle runs until the steady-state "
             "detector says steady or stopped, or to its cap. Only steady angles are fitted.")
    md = [f"# {title}", "", intro, "", "## Verdicts", ""]
    parts = [f"<h1>{html.escape(title)}</h1>", f"<p>{html.escape(intro)}</p>",
             "<h2>Verdicts</h2>"]
    header = ["claim", "engine", "system", "verdict", "reason"]
    rows = [[v["claim"], v["engine"], v["system"], v["verdict"], v["reason"]] for v in verdicts]
    vmd, vhtml = table_pair(header, rows)
    for verdict, colour in VERDICT_STYLE.items():
        vhtml = vhtml.replace(f"<td>{verdict}</td>",
                              f"<td style='color:{colour};font-weight:bold'>{verdict}</td>")
    md += vmd + [""]
    parts.append(vhtml)
    for system in sorted(table["system"].unique()):
        md += [f"## {system}", ""]
        parts.append(f"<h2>{html.escape(system)}</h2>")
        figures = [("fig2", _fig2(table, fits, system, paper)),
                   ("fig3", _fig3(table, system, paper)),
                   ("hysteresis", _fig_hysteresis(table, system))]
        for label, png in figures:
            if png is None:
                continue
            name = f"{system}-{label}.png"
            (study_dir / name).write_bytes(png)
            md += [f"![{system} {label}]({name})", ""]
            parts.append(f"<img alt='{html.escape(system)} {label}' "
                         f"src='data:image/png;base64,{base64.b64encode(png).decode()}'>")
        for engine in sorted(table[table["system"] == system]["engine"].unique()):
            group = table[(table["system"] == system) & (table["engine"] == engine)]
            fit = fits.get(f"{engine}/{system}") or {}
            md += [f"### {engine}", ""]
            parts.append(f"<h3>{html.escape(engine)}</h3>")
            header = ["sweep", "law", "θ (°)", "status", "regime", "bulk φ", "mean v_x",
                      "−σxz/σzz", "tan θ", "(σxx−σzz)/σzz", "σyy deficit", "Bagnold A",
                      "offset τ0", "steps", "wall s", "M p-steps/s"]
            rows = []
            for _, r in group.iterrows():
                pss = r.get("particle_steps_per_second")
                rows.append([
                    str(r["sweep"]), str(r["law"]), f"{r['tilt_deg']:g}", str(r["status"]),
                    str(r["regime"]) if isinstance(r["regime"], str) else "—",
                    _fmt(r["phi"], r["phi_err"]), _fmt(r["mean_vx"], None, 3),
                    _fmt(r["stress_ratio"], r["stress_ratio_err"]),
                    f"{math.tan(math.radians(r['tilt_deg'])):.4f}",
                    _fmt(r["normal_stress_anomaly"], r["normal_stress_anomaly_err"], 3),
                    _fmt(r["syy_deficit"], r["syy_deficit_err"], 3),
                    # Bagnold fits mean something only for a steady flow
                    _fmt(r["bagnold_coefficient"], r["bagnold_coefficient_err"], 3)
                    if r["regime"] == "steady" else "—",
                    _fmt(r["bagnold_offset"], r["bagnold_offset_err"], 3)
                    if r["regime"] == "steady" else "—",
                    f"{int(r['steps'])}" if math.isfinite(r["steps"]) else "—",
                    f"{r['wall_seconds']:.0f}",
                    _fmt(pss / 1e6 if isinstance(pss, float) and math.isfinite(pss) else None,
                         None, 3),
                ])
            tmd, thtml = table_pair(header, rows)
            md += tmd + [""]
            parts.append(thtml)
            summary = _fit_summary(fit)
            md += [summary, ""]
            parts.append(f"<p>{html.escape(summary)}</p>")
            not_run = group[group["status"] != "done"]
            for _, r in not_run.iterrows():
                note = f"{r['sweep']} {r['tilt_deg']:g}°: {r['status']} — {r['reason']}"
                md += [f"- {note}"]
                parts.append(f"<p class='note'>{html.escape(note)}</p>")
            if len(not_run):
                md.append("")
    return write_report(study_dir, title, md, parts, image_css="max-width:49%",
                        extra_css=".note{color:#666;font-size:12px}")


def _fit_summary(fit: dict[str, Any]) -> str:
    pieces = []
    f = fit.get("fit")
    eq = fit.get("equation", "fit")
    if f:
        def e(d: dict[str, Any]) -> str:
            return _fmt(d["value"], d["error"])

        pieces.append(f"{eq}: φ_max = {e(f['phi_max'])}, c = {e(f['c'])}, θ_r = "
                      f"{e(f['theta_r'])}° ({'fitted' if f['theta_r_fitted'] else 'bracket'})"
                      f", χ² = {_fmt(f['chi2'], None, 3)} for {f['dof']} dof")
    else:
        pieces.append(f"{eq}: not fitted ({fit.get('fit_reason', 'no data')})")
    bracket = fit.get("theta_r_bracket")
    if bracket:
        pieces.append(f"θ_r bracketed between {bracket['highest_stopped_deg']:g}° (stopped) "
                      f"and {bracket['lowest_flowing_deg']:g}° (flowing)")
    else:
        pieces.append(f"θ_r not bracketed ({fit.get('theta_r_bracket_reason', '')})")
    offset = fit.get("bagnold_offset_test") or {}
    if offset.get("offset"):
        o = offset["offset"]
        pieces.append(f"Bagnold offset {_fmt(o['value'], o['error'], 3)} σ0: "
                      f"{'needed' if offset['needed'] else 'not needed'} at 99 %")
    return "; ".join(pieces) + "."
