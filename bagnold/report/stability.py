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

import pandas as pd

from bagnold.report.common import ENGINE_COLOURS, SORTABLE_TABLE_SCRIPT, fmt, png_bytes, \
    sortable_table

VERDICT_STYLE = {"holds": "#2a7d2a", "violated": "#b22222", "measured": "#555555",
                 "inconclusive": "#b8860b"}
SYSTEM_MARKERS = {"collision": "o", "pile": "s"}


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def map_figure(boundaries: pd.DataFrame) -> bytes | None:
    """dt_crit against k_n, one panel per law x integrator: measured brackets (points with
    the stable..blow-up interval as error bar), the pair prediction (lines) and the pile's
    network prediction (open markers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not len(boundaries):
        return None
    panels = sorted({(r.law, r.integrator) for r in boundaries.itertuples()})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.0), squeeze=False)
    for ax, (law, integrator) in zip(axes[0], panels):
        group = boundaries[(boundaries["law"] == law) & (boundaries["integrator"] == integrator)]
        for (system, engine, parameter), sub in group.groupby(
                ["system", "engine", group["impact_speed"].fillna(group["layers"])]):
            sub = sub.sort_values("kn")
            colour = ENGINE_COLOURS.get(engine, "#777777")
            what = f"v={parameter:g}" if system == "collision" else f"depth {parameter:g}"
            label = f"{engine} {system} {what}"
            ok = sub[sub["dt_crit_measured"].notna()]
            if len(ok):
                lower = ok["dt_crit_measured"] - ok["dt_stable"]
                upper = ok["dt_blow_up"] - ok["dt_crit_measured"]
                ax.errorbar(ok["kn"], ok["dt_crit_measured"], yerr=[lower, upper],
                            marker=SYSTEM_MARKERS.get(system, "^"), color=colour, ls="none",
                            ms=5, capsize=2, label=f"{label}: measured")
            if engine == "reference":
                ax.plot(sub["kn"], sub["dt_crit_predicted"], color=colour,
                        ls="-" if system == "collision" else "--", lw=1,
                        label=f"{system} {what}: pair theory")
                net = sub[sub["dt_crit_network"].notna()]
                if len(net):
                    ax.plot(net["kn"], net["dt_crit_network"], marker="x", color="#999999",
                            ls=":", lw=1, label=f"pile {what}: network theory")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("k_n / (mg/d)")
        ax.set_ylabel("dt_crit / √(d/g)")
        ax.set_title(f"{law}, {integrator}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    axes[0][-1].legend(handles, labels, fontsize=6, loc="lower left")
    return png_bytes(fig)


def probe_figure(results: pd.DataFrame) -> bytes | None:
    """Every probe's dt relative to its series' pair prediction, by outcome, with the
    scene's refusal (x marks: the scene without allow_large_dt refuses that dt)."""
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
    refused = results[results["refused_by_scene"].astype(bool)]
    if len(refused):
        ax.scatter(refused["series"].map(where), refused["dt"] / refused["dt_crit_predicted"],
                   color="black", marker="x", s=8, lw=0.6, label="refused by the scene")
    ax.axhline(1.0, color="#777777", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("series (system x engine x law x integrator x k_n x speed/depth), index")
    ax.set_ylabel("dt / dt_crit,pair (dimensionless)")
    ax.legend(fontsize=7, ncol=5, loc="upper left")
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


def _table(header: list[str], rows: list[list[str]]) -> tuple[list[str], str]:
    md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    return md, sortable_table(header, rows)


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
    meta = json.loads((study_dir / "study.json").read_text())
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
    vmd, vhtml = _table(header, rows)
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
    tmd, thtml = _table(header, rows)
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
        tmd, thtml = _table(header, rows)
        md += tmd + [""]
        parts.append(thtml)
    md_path = study_dir / "report.md"
    md_path.write_text("\n".join(md) + "\n")
    style = ("<style>body{font-family:sans-serif;max-width:1150px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;font-size:12px;margin:0.5em 0}td,th{border:1px "
             "solid #ccc;padding:3px 6px}th{background:#f4f4f4}"
             "img{max-width:100%;vertical-align:top}</style>")
    page = study_dir / "report.html"
    page.write_text("<!doctype html><html><head><meta charset='utf-8'><title>"
                    f"{html.escape(title)}</title>{style}</head><body>" + "\n".join(parts)
                    + SORTABLE_TABLE_SCRIPT + "</body></html>\n")
    return md_path, page
