"""The stability study's report: the measured dt_crit against the theory, the guard verdicts,
the long elastic runs' energy. Reads ``results.csv``, ``boundaries.csv``, ``energy.csv``,
``verdicts.json`` and ``study.json`` of a study directory; imports no engine or study."""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bagnold.records import read_study_record
from bagnold.report.common import (
    ENGINE_COLOURS,
    fmt,
    png_bytes,
    table_pair,
    write_report,
)

VERDICT_STYLE = {"holds": "#2a7d2a", "violated": "#b22222", "measured": "#555555",
                 "inconclusive": "#b8860b"}
SYSTEM_MARKERS = {"collision": "o", "pile": "s"}


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


PALETTE = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d")


def map_figure(boundaries: pd.DataFrame) -> bytes | None:
    """dt_crit against k_n, one panel per law x integrator. Measured: the geometric midpoint
    of the last bracket, the bar spanning its stable and blowing-up dt (reference engine
    filled circles, other engines open diamonds); theory, in the same colour: the pair at the
    largest overlap reached (solid line) and, for the piles, the contact network's highest
    mode (dotted line)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    if not len(boundaries):
        return None
    boundaries = boundaries.assign(
        parameter=boundaries["impact_speed"].fillna(boundaries["layers"]))
    panels = sorted({(r.law, r.integrator) for r in boundaries.itertuples()})
    kinds = sorted({(r.system, r.parameter) for r in boundaries.itertuples()})
    colour_of = {k: PALETTE[n % len(PALETTE)] for n, k in enumerate(kinds)}
    columns = 2 if len(panels) > 1 else 1
    rows = math.ceil(len(panels) / columns)
    # a last row holds the legend (png_bytes lays the figure out tight, so it stays inside)
    fig = plt.figure(figsize=(5.6 * columns, 3.9 * rows + 1.0))
    layout = fig.add_gridspec(rows + 1, columns, height_ratios=[3.9] * rows + [1.0])
    axes = np.array([[fig.add_subplot(layout[r, c]) for c in range(columns)]
                     for r in range(rows)])
    legend_axis = fig.add_subplot(layout[rows, :])
    legend_axis.axis("off")
    engines = sorted(boundaries["engine"].unique(), key=lambda e: (e != "reference", e))
    for ax, (law, integrator) in zip(axes.flat, panels):
        group = boundaries[(boundaries["law"] == law) & (boundaries["integrator"] == integrator)]
        for (system, parameter), sub in group.groupby(["system", "parameter"]):
            colour = colour_of[(system, parameter)]
            theory = sub[sub["engine"] == "reference"].sort_values("kn")
            if not len(theory):
                theory = sub.drop_duplicates("kn").sort_values("kn")
            ax.plot(theory["kn"], theory["dt_crit_predicted"], color=colour, ls="-", lw=1)
            net = theory[theory["dt_crit_network"].notna()]
            if len(net):
                ax.plot(net["kn"], net["dt_crit_network"], color=colour, ls=":", lw=1.4)
            for k, engine in enumerate(engines):
                ok = sub[(sub["engine"] == engine) & sub["dt_crit_measured"].notna()]
                if not len(ok):
                    continue
                shift = 1.0 + 0.06 * k  # engines side by side at one k_n
                ax.errorbar(ok["kn"] * shift, ok["dt_crit_measured"],
                            yerr=[ok["dt_crit_measured"] - ok["dt_stable"],
                                  ok["dt_blow_up"] - ok["dt_crit_measured"]],
                            marker="o" if engine == "reference" else "D", ms=5, ls="none",
                            color=colour, mfc=colour if engine == "reference" else "white",
                            capsize=2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("k_n / (mg/d)")
        ax.set_ylabel("dt_crit / √(d/g)")
        ax.set_title(f"{law}, {integrator}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    handles = [Line2D([], [], color=colour_of[k], marker="s", ls="none",
                      label=(f"collision, v = {k[1]:g} √(gd)" if k[0] == "collision"
                             else f"pile, {k[1]:g} d deep")) for k in kinds]
    handles += [Line2D([], [], color="#444444", ls="-", label="theory: pair"),
                Line2D([], [], color="#444444", ls=":", lw=1.4,
                       label="theory: pile network")]
    handles += [Line2D([], [], color="#444444", marker="o" if e == "reference" else "D",
                       mfc="#444444" if e == "reference" else "white", ls="none",
                       label=f"measured: {e}") for e in engines]
    legend_axis.legend(handles=handles, loc="center", ncol=min(len(handles), 5), fontsize=8,
                       frameon=False)
    return png_bytes(fig)


def probe_figure(results: pd.DataFrame) -> bytes | None:
    """Every probe's dt relative to its series' pair prediction, by outcome, with the
    scene's own dt bound (dashes: the scene without allow_large_dt refuses any dt above)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not len(results):
        return None
    fig, ax = plt.subplots(figsize=(8.5, 3.6))
    series = sorted(results["series"].unique())
    where = {s: k for k, s in enumerate(series)}
    styles = {"stable": ("#2a7d2a", "o"), "blow-up": ("#b22222", "^"),
              "refused": ("#555555", "s"), "failed": ("#b8860b", "D")}
    for outcome, (colour, marker) in styles.items():
        sub = results[results["outcome"] == outcome]
        if len(sub):
            ax.scatter(sub["series"].map(where), sub["dt"] / sub["dt_crit_predicted"],
                       color=colour, marker=marker, s=14, label=outcome)
    # the scene's own bound: every dt above it is refused without allow_large_dt
    bounds = results.groupby("series")[["scene_dt_bound", "dt_crit_predicted"]].first()
    ax.scatter(bounds.index.map(where), bounds["scene_dt_bound"] / bounds["dt_crit_predicted"],
               color="black", marker="_", s=60, lw=1.2,
               label="scene's bound (above it: refused)")
    ax.axhline(1.0, color="#777777", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("series (system x engine x law x integrator x k_n x speed/depth), index")
    ax.set_ylabel("dt / dt_crit,pair (dimensionless)")
    ax.legend(fontsize=7, ncol=5, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    return png_bytes(fig)


def energy_figure(energies: pd.DataFrame, long_runs: list[dict[str, Any]]) -> bytes | None:
    """(E(t) - E(0)) / <E_kin> of each elastic-box run, with velocity Verlet's bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not len(energies):
        return None
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for (engine, integrator), sub in energies.groupby(["engine", "integrator"]):
        scale = sub["kinetic"].mean()
        rel = (sub["total"] - sub["total"].iloc[0]) / scale
        ax.plot(sub["time"], rel, color=ENGINE_COLOURS.get(engine, "#777777"),
                ls="-" if integrator == "velocity-verlet" else "--", lw=1,
                label=f"{engine} {integrator}")
    bounds = [r["bound"] for r in long_runs if r.get("integrator") == "velocity-verlet"]
    if bounds:
        for sign in (1, -1):
            ax.axhline(sign * bounds[0], color="#b22222", lw=0.8, ls=":",
                       label="velocity Verlet bound (ω dt)²" if sign > 0 else None)
    ax.set_xlabel("time t / √(d/g)")
    ax.set_ylabel("(E − E₀) / ⟨E_kin⟩ (dimensionless)")
    ax.legend(fontsize=7)
    return png_bytes(fig)


def render_stability_report(study_dir: str | Path) -> tuple[Path, Path]:
    """Writes ``report.md`` (figures as PNG files beside it) and ``report.html``."""
    study_dir = Path(study_dir)
    results = pd.read_csv(study_dir / "results.csv")
    boundaries = pd.read_csv(study_dir / "boundaries.csv")
    energy_file = study_dir / "energy.csv"
    try:
        energies = pd.read_csv(energy_file)
    except (FileNotFoundError, pd.errors.EmptyDataError):
        energies = pd.DataFrame()
    verdicts = json.loads((study_dir / "verdicts.json").read_text())
    meta = read_study_record(study_dir).to_dict()
    title = f"bagnold stability study — preset {meta['preset']}"
    intro = (f"Engines: {', '.join(meta['engines'])}; {meta['probes']} probes in "
             f"{meta['rounds']} rounds of bisection, {meta.get('job_seconds', 0) / 60:.1f} min "
             f"of worker time; this invocation {meta['wall_seconds'] / 60:.1f} min "
             f"({meta.get('jobs_skipped', 0)} jobs done by an earlier one). Run {meta['date']} "
             f"with `{meta['command']}`. Units: d = m = g = 1. Every probe runs with "
             "allow_large_dt; 'refused by the scene' says whether the same scene without it "
             f"is refused (its bound is the integrator limit / {meta['scene_margin']:.3g}). "
             "A collision blows up when the pair leaves with more kinetic energy than it "
             "brought; a pile when its energy passes what gravity can supply, its overlap "
             "passes max_overlap, its mechanical energy rises beyond the energy it stored, or "
             "a number written is not finite.")
    md = [f"# {title}", "", intro, "", "## Verdicts", ""]
    parts = [f"<h1>{html.escape(title)}</h1>", f"<p>{html.escape(intro)}</p>",
             "<h2>Verdicts</h2>"]
    header = ["claim", "engine", "verdict", "reason"]
    rows = [[v["claim"] + (f" ({v['integrator']})" if v.get("integrator") else ""),
             v["engine"], v["verdict"], v["reason"]] for v in verdicts]
    vmd, vhtml = table_pair(header, rows)
    for verdict, colour in VERDICT_STYLE.items():
        vhtml = vhtml.replace(f"<td>{verdict}</td>",
                              f"<td style='color:{colour};font-weight:bold'>{verdict}</td>")
    md += vmd + [""]
    parts.append(vhtml)
    figures = [("map", "Measured dt_crit against the theory", map_figure(boundaries)),
               ("probes", "Every probe", probe_figure(results)),
               ("energy", "Long elastic runs: energy", energy_figure(
                   energies, meta.get("long_runs") or []))]
    for label, heading, png in figures:
        if png is None:
            continue
        name = f"stability-{label}.png"
        (study_dir / name).write_bytes(png)
        md += [f"## {heading}", "", f"![{label}]({name})", ""]
        parts.append(f"<h2>{html.escape(heading)}</h2>")
        parts.append(f"<img alt='stability {label}' "
                     f"src='data:image/png;base64,{base64.b64encode(png).decode()}'>")
    md += ["## Boundaries", ""]
    parts.append("<h2>Boundaries</h2>")
    header = ["system", "engine", "law", "integrator", "k_n", "v or depth", "dt stable",
              "dt blow-up", "dt_crit measured", "pair theory", "network theory",
              "measured / pair", "overlap reached", "probes"]
    rows = []
    for r in boundaries.itertuples():
        parameter = r.impact_speed if _finite(r.impact_speed) else r.layers
        rows.append([r.system, r.engine, r.law, r.integrator, f"{r.kn:g}", f"{parameter:g}",
                     fmt(r.dt_stable, None, 4), fmt(r.dt_blow_up, None, 4),
                     fmt(r.dt_crit_measured, None, 4), fmt(r.dt_crit_predicted, None, 4),
                     fmt(r.dt_crit_network, None, 4), fmt(r.measured_over_predicted, None, 3),
                     fmt(r.overlap_reached, None, 3), str(r.probes)])
    tmd, thtml = table_pair(header, rows)
    md += tmd + [""]
    parts.append(thtml)
    long_runs = meta.get("long_runs") or []
    if long_runs:
        md += ["## Long elastic runs", ""]
        parts.append("<h2>Long elastic runs</h2>")
        header = ["engine", "integrator", "steps", "dt", "largest |E−E₀|/⟨E_kin⟩",
                  "drift / ⟨E_kin⟩", "bound (ω dt)²"]
        rows = [[r["engine"], r["integrator"], str(r["steps"]), f"{r['dt']:g}",
                 fmt(r.get("max_excursion"), None, 3), fmt(r.get("drift"), None, 3),
                 fmt(r["bound"], None, 3)] for r in long_runs]
        tmd, thtml = table_pair(header, rows)
        md += tmd + [""]
        parts.append(thtml)
    return write_report(study_dir, title, md, parts)
