"""The accuracy study's report: per system, the Pareto plot (each setting's error against
its cost, per quantity, the chaotic spread drawn as a band, the budget as a line), the
error-vs-dt convergence plot with each integrator's nominal order (Richardson's observed order
in the table), mixed precision against double at the same dt (where the study ran mixed), the
recommendation as a verdict, and the results table.

Reads ``results.csv``, ``recommendation.json`` and ``study.json``; imports neither engines
nor studies.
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

from bagnold.records import read_study_record
from bagnold.report.common import (  # noqa: E402
    ENGINE_COLOURS,
    fmt,
    markdown_table,
    png_bytes,
    sortable_table,
    write_report,
)

INTEGRATOR_MARKERS = {"velocity-verlet": "o", "gear3": "s"}
CHUTE_LABELS = {"phi": "bulk φ (dimensionless)", "mean_vx": "mean v_x (√(gd))",
                "stress_ratio": "−σ_xz/σ_zz (dimensionless)",
                "dissipation_rate": "dissipated power per grain (mg√(gd))"}
VERDICT_STYLE = {"inside the budget": "#1a7f37", "none inside the budget": "#b42318",
                 "unresolved by the spread": "#9a6700", "equivalent": "#1a7f37",
                 "inside the budget by the trend": "#1a7f37",
                 "differs": "#b42318", "inconclusive": "#9a6700"}
# mixed against double (bagnold.studies.accuracy.precision_verdict's words)
PRECISION_STYLE = {"within the chaotic spread": "#1a7f37", "beyond the spread": "#b42318",
                   "unresolved": "#9a6700"}


def _log_axes(ax: Any) -> bool:
    """Log-log axes when something positive is drawn; otherwise say there is nothing."""
    drawn = any(np.any(np.asarray(line.get_ydata(), dtype=float) > 0) for line in ax.lines)
    if drawn:
        ax.set_xscale("log")
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no measured value", transform=ax.transAxes, ha="center",
                color="0.4")
    return drawn


def _band(ax: Any, spread: float, colour: str | None, label: str | None = None) -> None:
    """The chaotic spread: a band from the bottom of the (log) axis up to ``spread``."""
    low = min(ax.get_ylim()[0], spread / 10)
    ax.axhspan(low, spread, color=colour, alpha=0.12, label=label)
    ax.set_ylim(bottom=low)


def _restitution_worst(table: pd.DataFrame) -> pd.DataFrame:
    """One row per setting: the largest |relative error| of restitution over the speeds."""
    rest = table[table["quantity"].str.startswith("restitution") & (table["status"] == "done")]
    if rest.empty:
        return rest
    rest = rest.assign(abs_error=rest["relative_error"].abs())
    index = rest.groupby(["engine", "integrator", "dt", "kn"])["abs_error"].idxmax()
    return rest.loc[index]


def _pareto(table: pd.DataFrame, system: str, budget: dict[str, Any]) -> bytes | None:
    """|error| against the cost of each setting: its chute run's steps times the median
    measured wall time per step of its engine and integrator."""
    # mixed runs share integrator, dt and k_n with double ones: they are priced in their own
    # table (_precision_section), not drawn over the double settings
    rows = table[(table["system"] == system) & (table["sweep"] != "replica")
                 & (table["sweep"] != "precision")]
    if rows.empty:
        return None
    panels = [("restitution", "max |Δe|/e over impact speeds")] + [
        (q, f"|Δ {CHUTE_LABELS[q]}|") for q in CHUTE_LABELS]
    fig, grid = plt.subplots(2, 3, figsize=(12.0, 7.2))
    axes = list(grid.ravel()[:len(panels)])
    legend_axis = grid.ravel()[-1]
    for ax, (quantity, label) in zip(axes, panels):
        if quantity == "restitution":
            data = _restitution_worst(rows)
            y = data["abs_error"] if len(data) else pd.Series(dtype=float)
        else:
            data = rows[(rows["quantity"] == quantity) & (rows["status"] == "done")]
            y = data["error"].abs()
        for (engine, integrator, sweep), group in data.assign(y=y).groupby(
                ["engine", "integrator", "sweep"]):
            group = group[(group["y"] > 0) & group["cost_seconds"].notna()]
            if group.empty:
                continue
            colour = ENGINE_COLOURS.get(str(engine))
            filled = sweep == "dt"
            ax.plot(group["cost_seconds"], group["y"], ls="none",
                    marker=INTEGRATOR_MARKERS.get(str(integrator), "x"), color=colour,
                    mfc=colour if filled else "white",
                    label=f"{engine}, {integrator}, {sweep} sweep")
        drawn = _log_axes(ax)
        if drawn and quantity != "restitution" and len(data):
            for engine, group in data.groupby("engine"):
                spread = group["spread"].dropna()
                if len(spread) and float(spread.iloc[0]) > 0:
                    _band(ax, float(spread.iloc[0]), ENGINE_COLOURS.get(str(engine)),
                          f"{engine}: chaotic spread")
        rule = budget.get(quantity)
        if rule and drawn:
            ax.axhline(rule["limit"], color="#b42318", ls="--", lw=1,
                       label=f"budget: {rule['text']}")
        ax.set_xlabel("cost: chute steps × median wall s per step")
        ax.set_ylabel(label)
        ax.set_title(quantity, fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[1:]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    legend_axis.axis("off")
    legend_axis.legend(handles, labels, fontsize=8, frameon=False, loc="center")
    fig.suptitle(f"{system}: error against cost (open: k_n sweep)", fontsize=10)
    return png_bytes(fig)


def _convergence(table: pd.DataFrame, system: str, paper_dt: float,
                 nominal: dict[str, int]) -> bytes | None:
    """|error| against dt along the dt sweep: restitution per impact speed (left) and the
    chute quantities with their spread (right); dashed lines: each integrator's nominal
    order, through its point at the paper's dt."""
    rows = table[(table["system"] == system) & (table["sweep"] == "dt")
                 & (table["status"] == "done")]
    if rows.empty:
        return None
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.0, 4.0))
    rest = rows[rows["quantity"].str.startswith("restitution")]
    for (engine, integrator, quantity), group in rest.groupby(["engine", "integrator",
                                                               "quantity"]):
        group = group.sort_values("dt")
        y = group["relative_error"].abs()
        keep = y > 0
        left.plot(group["dt"][keep], y[keep], marker=INTEGRATOR_MARKERS.get(str(integrator)),
                  color=ENGINE_COLOURS.get(str(engine)), lw=0.8, ms=3,
                  label=f"{engine}, {integrator}, {quantity.replace('restitution_', '')}")
    for integrator, order in nominal.items():
        anchor = rest[(rest["integrator"] == integrator) & (rest["engine"] == "reference")
                      & np.isclose(rest["dt"], paper_dt)]["relative_error"].abs()
        if len(anchor) and float(anchor.max()) > 0:
            dts = np.array(sorted(rest["dt"].unique()))
            left.plot(dts, float(anchor.max()) * (dts / paper_dt) ** order, "--",
                      color="0.5", lw=0.8, label=f"dt^{order} ({integrator}, nominal)")
    _log_axes(left)
    left.set_xlabel("time step dt (√(d/g))")
    left.set_ylabel("|Δe|/e, head-on restitution (dimensionless)")
    left.legend(fontsize=5.5, frameon=False)
    left.set_title("restitution vs closed form / ODE oracle", fontsize=9)
    chute = rows[rows["quantity"] == "phi"]
    for (engine, integrator), group in chute.groupby(["engine", "integrator"]):
        group = group.sort_values("dt")
        y = group["error"].abs()
        keep = y > 0
        right.plot(group["dt"][keep], y[keep], marker=INTEGRATOR_MARKERS.get(str(integrator)),
                   color=ENGINE_COLOURS.get(str(engine)), lw=0.8,
                   label=f"{engine}, {integrator}")
    if _log_axes(right):
        for engine, group in chute.groupby("engine"):
            spread = group["spread"].dropna()
            if len(spread) and float(spread.iloc[0]) > 0:
                _band(right, float(spread.iloc[0]), ENGINE_COLOURS.get(str(engine)),
                      f"{engine}: chaotic spread")
    right.set_xlabel("time step dt (√(d/g))")
    right.set_ylabel("|Δφ| against the finest run (dimensionless)")
    right.set_title("bulk φ (band: chaotic spread of two realisations)", fontsize=9)
    right.legend(fontsize=6, frameon=False)
    fig.suptitle(f"{system}: convergence with dt", fontsize=10)
    return png_bytes(fig)


def _setting_text(s: dict[str, Any] | None) -> str:
    if not s:
        return "—"
    return f"{s['integrator']}, dt = {s['dt']:.4g}, k_n = {s['kn']:.3g}"


def _verdicts(recommendation: dict[str, Any]) -> list[list[str]]:
    rows = []
    for entry in recommendation["systems"]:
        best, paper = entry.get("recommended"), entry.get("paper_setting")
        shown = best or entry.get("recommended_unresolved")
        if best:
            verdict = "inside the budget"
        elif shown:
            verdict = "unresolved by the spread"
        else:
            verdict = "none inside the budget"
        if shown:
            saving = entry.get("cheaper_than_paper")
            steps = entry.get("cheaper_than_paper_steps")
            detail = _setting_text(shown) + (
                f": {saving:.2f}x cheaper than the paper's setting ({steps:.2f}x fewer steps)"
                if saving and steps else "")
            errors = ", ".join(f"{q} {c['error']:.2g} (limit {c['limit']:g}, spread "
                               f"{c['spread']:.2g}: {c['verdict']})"
                               for q, c in shown["checks"].items())
            detail += f"; errors {errors}"
        else:
            detail = entry.get("reason", "")
        if entry.get("unresolved"):
            detail += f". {entry['unresolved']}"
        rows.append([entry["system"], entry["engine"], "; ".join(entry["budget"].values()),
                     verdict, detail, _setting_text(paper)])
        trend = entry.get("recommended_by_trend")
        if trend:
            bounds = ", ".join(f"{q} {c['trend_bound']:.2g}" for q, c in trend["checks"].items()
                               if c.get("trend_bound") is not None)
            steps = (paper["steps"] / trend["steps"]) if paper else math.nan
            rows.append([entry["system"], entry["engine"], "; ".join(entry["budget"].values())
                         + " (pooled first-order trend over the dt sweep)",
                         "inside the budget by the trend",
                         f"{_setting_text(trend)}: {steps:.2f}x fewer steps than the paper's "
                         f"setting; 99 % bound on the shift from dt → 0: {bounds}",
                         _setting_text(paper)])
    for agree in recommendation.get("engines_agree", []):
        if "outcome" not in agree:  # a study written before the equivalence test
            continue
        counts = agree.get("realisations") or ["?", "?"]
        rows.append([agree["system"], agree["engine"], f"{agree['quantity']} at the paper's "
                     f"setting against the reference engine's realisations, equivalent within "
                     f"{agree['margin_text']} (TOST, {counts[0]} and {counts[1]} realisations)",
                     agree["outcome"],
                     f"mean {agree['engine_mean']:.4g} vs {agree['reference_mean']:.4g}: "
                     f"{agree['text']}", "—"])
    return rows


def _precision_section(entry: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Mixed against double at the same dt for one system: its one-sentence summary and a
    table (restitution: e and its relative error against the oracle, Δe/e mixed − double, no
    spread: it is deterministic; phi, v_x, stress ratio: mixed − double against the chaotic
    spread, with the verdict)."""
    header = ["dt", "quantity", "double", "mixed", "mixed − double", "chaotic spread",
              "verdict"]
    rows = []
    for r in entry.get("restitution", []):
        rows.append([f"{r['dt']:.4g}", f"{r['quantity']} (e; error vs oracle)",
                     f"{fmt(r['double'], None, 6)} ({fmt(r['double_error'], None, 2)})",
                     f"{fmt(r['mixed'], None, 6)} ({fmt(r['mixed_error'], None, 2)})",
                     f"Δe/e = {fmt(r['relative_difference'], None, 2)}", "—",
                     "— (deterministic)"])
    for r in entry.get("rows", []):
        rows.append([f"{r['dt']:.4g}", str(r["quantity"]), fmt(r["double"], None, 5),
                     fmt(r["mixed"], None, 5), fmt(r["difference"], None, 2),
                     fmt(r["spread"], None, 2), str(r["verdict"])])
    title = f"mixed against double ({entry['engine']})"
    summary = str(entry.get("summary", ""))
    md = [f"### {title}", "", summary, ""] + markdown_table(header, rows) + [""]
    table_html = sortable_table(header, rows)
    for verdict, colour in PRECISION_STYLE.items():
        table_html = table_html.replace(
            f"<td>{verdict}</td>", f"<td style='color:{colour};font-weight:bold'>{verdict}</td>")
    parts = [f"<h3>{html.escape(title)}</h3>", f"<p>{html.escape(summary)}</p>", table_html]
    return md, parts


def _results_rows(table: pd.DataFrame) -> list[list[str]]:
    rows = []
    for _, r in table.iterrows():
        within = r.get("within_spread")
        rows.append([
            str(r["system"]), str(r["engine"]), str(r["integrator"]), f"{r['dt']:.4g}",
            f"{r['kn']:.3g}", str(r["sweep"]) + (f" {int(r['replica'])}" if isinstance(
                r.get("replica"), float) and math.isfinite(r["replica"]) else ""),
            str(r["quantity"]), fmt(r["value"], None, 5), fmt(r["reference_value"], None, 5),
            fmt(r["error"], None, 3), fmt(r["spread"], None, 2),
            "—" if not isinstance(within, (bool, str)) else str(within),
            fmt(r["observed_order"], None, 3), str(r["status"]),
            fmt(r["wall_seconds"], None, 3),
            fmt(r["particle_steps_per_second"] / 1e6 if isinstance(
                r["particle_steps_per_second"], float) else None, None, 3),
            str(r["reason"]) if isinstance(r["reason"], str) else "",
        ])
    return rows


def render_accuracy_report(study_dir: str | Path) -> tuple[Path, Path]:
    """Writes ``report.md`` (figures as PNG files beside it) and ``report.html``."""
    study_dir = Path(study_dir)
    table = pd.read_csv(study_dir / "results.csv")
    recommendation = json.loads((study_dir / "recommendation.json").read_text())
    meta = read_study_record(study_dir).to_dict()
    title = f"bagnold accuracy study — preset {meta['preset']}"
    intro = (f"Engines: {', '.join(meta['engines'])}; {meta['jobs']} runs taking "
             f"{meta.get('job_seconds', 0) / 60:.1f} min of worker time; this invocation "
             f"{meta['wall_seconds'] / 60:.1f} min. Run {meta['date']} with "
             f"`{meta['command']}`. Units: d = m = g = 1. Errors: restitution against the "
             "closed form (linear) or the ODE oracle (Hertz), averaged over contact onsets "
             "spread over one step; chute quantities against the finest run of the same "
             "engine over the same physical time from one initial state (φ and the stress "
             "ratio over one band of slabs: the middle half of the grains in that state). "
             "Cost: a setting's chute steps times the median wall time per step of its "
             "engine and integrator. The chaotic spread "
             f"is the {meta['spread_confidence']:.0%} interval of the difference of two "
             f"realisations (replicas with velocities perturbed by "
             f"{meta['replica_perturbation']:g}, relative): an error inside it is not a "
             "trend. The dissipated power comes from the energy budget (work of gravity − "
             "change of kinetic energy), the engines' own dissipation is not read.")
    md = [f"# {title}", "", intro, "", "## Recommendation", ""]
    parts = [f"<h1>{html.escape(title)}</h1>", f"<p>{html.escape(intro)}</p>",
             "<h2>Recommendation</h2>"]
    header = ["system", "engine", "budget", "verdict", "cheapest setting inside it",
              "paper's setting"]
    vrows = _verdicts(recommendation)
    md += markdown_table(header, vrows) + [""]
    vhtml = sortable_table(header, vrows)
    for verdict, colour in VERDICT_STYLE.items():
        vhtml = vhtml.replace(f"<td>{verdict}</td>",
                              f"<td style='color:{colour};font-weight:bold'>{verdict}</td>")
    parts.append(vhtml)
    budget = recommendation.get("budget", {})
    for system in sorted(table["system"].unique()):
        md += [f"## {system}", ""]
        parts.append(f"<h2>{html.escape(system)}</h2>")
        for label, png in (("pareto", _pareto(table, system, budget)),
                           ("convergence", _convergence(table, system, meta["paper_dt"],
                                                        meta["nominal_order"]))):
            if png is None:
                continue
            name = f"{system}-{label}.png"
            (study_dir / name).write_bytes(png)
            md += [f"![{system} {label}]({name})", ""]
            parts.append(f"<img class='{label}' alt='{html.escape(system)} {label}' "
                         f"src='data:image/png;base64,{base64.b64encode(png).decode()}'>")
        for entry in recommendation.get("precision", []):  # absent in older studies
            if entry["system"] == system:
                pmd, pparts = _precision_section(entry)
                md += pmd
                parts += pparts
    header = ["system", "engine", "integrator", "dt", "k_n", "sweep", "quantity", "value",
              "reference", "error", "spread", "within spread", "observed order", "status",
              "wall s", "M p-steps/s", "reason"]
    rows = _results_rows(table)
    md += ["## Results", ""]
    md += markdown_table(header, [[c.replace("|", "/") for c in r] for r in rows]) + [""]
    parts += ["<h2>Results</h2>", sortable_table(header, rows)]
    return write_report(study_dir, title, md, parts, width=1400, table_font=11,
                        image_css="max-width:100%;display:block;margin:0.5em 0")
