"""Render a study directory into report.md and report.html (figures embedded)."""

from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from bagnold.analysis.fits import normal_stress_eq10
from bagnold.records import read_study_record
from bagnold.report.common import (  # noqa: E402
    ENGINE_COLOURS,
    SORTABLE_TABLE_SCRIPT,
)
from bagnold.report.common import fmt as _fmt
from bagnold.report.common import sortable_table as _sortable_table


def _verdict(ok: Any) -> str:
    if ok is True or ok == "True":
        return "pass"
    if ok is False or ok == "False":
        return "FAIL"
    return "—"


def _phi_verdict(a: float, ea: float, b: float, eb: float) -> str | None:
    """Bulk phi of an engine (``b +- eb``) against the reference engine's (``a +- ea``), as
    an equivalence test with a stated margin (two one-sided tests within +-``phi_margin`` of
    :data:`bagnold.analysis.statistics.DEFAULTS`, the tilt study's engine margin): the
    table's words, or None when a number is missing. Both are steady runs from one initial
    state, so each window mean's error covers its fluctuation about the steady flow, and
    their difference's error the spread between the two runs. A difference that is not
    significant is not agreement: it is inconclusive."""
    from bagnold.analysis.statistics import DEFAULTS, Equivalence, Estimate, compare_estimates

    numbers = (a, ea, b, eb)
    if any(v is None or not math.isfinite(float(v)) for v in numbers):
        return None
    verdict = compare_estimates(Estimate(float(a), float(ea)), Estimate(float(b), float(eb)),
                                DEFAULTS.phi_margin, quantity="engine - reference")
    d = verdict.difference
    shown = f"{d.value:+.4f} ± {d.error:.4f}"
    if verdict.outcome is Equivalence.EQUIVALENT:
        return f"equivalent within ±{DEFAULTS.phi_margin:g} ({shown})"
    if verdict.outcome is Equivalence.DIFFERS:
        return f"DIFFERS by {shown}"
    return f"inconclusive ({shown}: errors too wide for ±{DEFAULTS.phi_margin:g})"


def _figure(scene: str, runs: list[tuple[str, pd.DataFrame, dict[str, Any]]]) -> bytes:
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.8), sharey=True)
    for engine, prof, bulk in runs:
        colour = ENGINE_COLOURS.get(engine, None)
        prof = prof[prof["phi"] > 0]
        axes[0].errorbar(prof["phi"], prof["z"], xerr=prof["phi_err"], color=colour,
                         lw=1.2, label=engine, capsize=0)
        axes[1].errorbar(prof["vx"], prof["z"], xerr=prof["vx_err"], color=colour, lw=1.2)
        axes[2].errorbar(prof["szz"], prof["z"], xerr=prof["szz_err"], color=colour, lw=1.2)
        region = (bulk.get("bulk") or {}).get("region") or {}
        if engine == "reference" and region.get("found"):
            for ax in axes:
                ax.axhspan(region["z_low"], region["z_high"], color="0.92", zorder=0,
                           label="bulk region" if ax is axes[0] else None)
        surface = (bulk.get("bulk") or {}).get("effective_surface") or {}
        if engine == "reference" and surface.get("z_top"):
            z_top = surface["z_top"]["value"]
            rho_m = surface["mass_density"]["value"]
            zz = np.linspace(prof["z"].min(), z_top, 50)
            # the fit's own Eq 10 (g = 1), not a re-derivation
            axes[2].plot(normal_stress_eq10(zz, z_top, rho_m, bulk.get("tilt_deg", 0.0)), zz,
                         "k--", lw=0.8, label="Eq 10")
    axes[0].set_ylabel("height z / d")
    axes[1].set_xlabel("velocity v_x / √(gd)")
    dimension = next((bulk.get("dimension") for _, _, bulk in runs if bulk.get("dimension")), 3)
    axes[2].set_xlabel("σ_zz (compressive) / (mg/d²)" if dimension == 3 else
                       "σ_zz (compressive) / (mg/d)")
    axes[0].set_xlabel("packing fraction φ (dimensionless)")
    for ax in (axes[0], axes[2]):
        if ax.get_legend_handles_labels()[1]:
            ax.legend(frameon=False, fontsize=8)
    fig.suptitle(scene, fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def render_report(study_dir: str | Path) -> tuple[Path, Path]:
    """Writes ``report.md`` (figures as PNG files beside it) and ``report.html``."""
    study_dir = Path(study_dir)
    table = pd.read_csv(study_dir / "table.csv")
    meta = read_study_record(study_dir).to_dict()
    md = [f"# bagnold study `{meta['study']}` — preset `{meta['preset']}`", "",
          f"Engines: {', '.join(meta['engines'])}. Run {meta['date']} with "
          f"`{meta['command']}`. Units: d = m = g = 1.", ""]
    html_parts = [f"<h1>bagnold study <code>{html.escape(meta['study'])}</code> — preset "
                  f"<code>{html.escape(meta['preset'])}</code></h1>",
                  f"<p>Engines: {html.escape(', '.join(meta['engines']))}. Run "
                  f"{html.escape(meta['date'])}. Units: d = m = g = 1.</p>"]
    for scene, group in table.groupby("scene", sort=False):
        runs = []
        for _, row in group.iterrows():
            run_dir = Path(row["run_dir"])
            if row.get("status") != "ok" or not (run_dir / "profiles.csv").exists():
                continue
            runs.append((row["engine"], pd.read_csv(run_dir / "profiles.csv"),
                         json.loads((run_dir / "bulk.json").read_text())))
        md.append(f"## {scene}")
        html_parts.append(f"<h2>{html.escape(str(scene))}</h2>")
        if runs:
            png = _figure(str(scene), runs)
            (study_dir / f"{scene}.png").write_bytes(png)
            md += [f"![{scene}]({scene}.png)", ""]
            html_parts.append(f'<img alt="{html.escape(str(scene))}" src="data:image/png;base64,'
                              f'{base64.b64encode(png).decode()}">')
        kinetic_only = [engine for engine, _, bulk in runs
                        if (bulk.get("stress_contributions") or {}).get("contact") is False]
        if kinetic_only:  # bulk.json says the runs had no contact data (e.g. imported dumps)
            note = (f"Stress of {', '.join(kinetic_only)} is kinetic only (no contact data): "
                    "its σ and Eq 10 / Eq 11 verdicts do not describe the full stress.")
            md += [f"**{note}**", ""]
            html_parts.append(f"<p><strong>{html.escape(note)}</strong></p>")
        ref = group[group["engine"] == "reference"]
        ref_row = ref.iloc[0] if len(ref) else None
        header = ["engine", "status", "steady", "bulk φ", "−σxz/σzz (tan θ)",
                  "(σxx−σzz)/σzz", "Eq 10", "Eq 11", "φ vs reference", "M particle-steps/s",
                  "deviations"]
        rows_md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        rows_html: list[list[Any]] = []
        for _, row in group.iterrows():
            if row.get("status") in ("failed", "unsupported"):
                cells = [row["engine"], f"{row['status']}: " + str(row.get("error", ""))[:160]]
                cells += ["—"] * (len(header) - len(cells))
            else:
                phi_verdict = None
                both_steady = (ref_row is not None and row.get("steady_regime") == "steady"
                               and ref_row.get("steady_regime") == "steady")
                if both_steady and row["engine"] != "reference":
                    # steady averages only: transient runs of a chaotic flow need not agree
                    phi_verdict = _phi_verdict(ref_row["phi_bulk"], ref_row["phi_bulk_err"],
                                               row["phi_bulk"], row["phi_bulk_err"])
                pss = row.get("particle_steps_per_second")
                cells = [
                    row["engine"], row["status"], str(row.get("steady_regime")),
                    _fmt(row.get("phi_bulk"), row.get("phi_bulk_err")),
                    f"{_fmt(row.get('stress_ratio'), row.get('stress_ratio_err'))} "
                    f"({_fmt(row.get('tan_theta'))})",
                    _fmt(row.get("normal_stress_anomaly"), row.get("normal_stress_anomaly_err")),
                    _verdict(row.get("eq10_holds")), _verdict(row.get("eq11_holds")),
                    "—" if row["engine"] == "reference" else
                    (phi_verdict or ("— (not both steady)" if not both_steady else
                                     "— (no error)")),
                    _fmt(pss / 1e6 if isinstance(pss, float) and math.isfinite(pss) else None),
                    "—" if pd.isna(row.get("deviations")) else str(int(row["deviations"])),
                ]
            rows_md.append("| " + " | ".join(str(c) for c in cells) + " |")
            rows_html.append(cells)
        md += rows_md + [""]
        html_parts.append(_sortable_table(header, rows_html))
    md += ["Verdicts: Eq 10 (σ_zz = ρ g cos θ (z_top − z)) and Eq 11 (−σ_xz = σ_zz tan θ) are "
           "tested slice by slice within the analysis's own 95 % intervals. φ against the "
           "reference engine is an equivalence test (two one-sided tests at 99 %, margin "
           "±0.005, the tilt study's): equivalent when the 98 % interval of the difference "
           "lies inside the margin, differs when the difference is resolved from zero, "
           "otherwise inconclusive (a difference that is not significant is never read as "
           "agreement); compared only when both runs are steady. A run that is not steady is "
           "flagged, never averaged silently.", ""]
    md_path = study_dir / "report.md"
    md_path.write_text("\n".join(md))
    style = ("<style>body{font-family:sans-serif;max-width:1150px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;"
             "padding:3px 7px}th{background:#f4f4f4}img{max-width:100%}</style>")
    html_path = study_dir / "report.html"
    html_path.write_text("<!doctype html><html><head><meta charset='utf-8'><title>bagnold "
                         f"report</title>{style}</head><body>" + "\n".join(html_parts)
                         + f"<p>{html.escape(md[-2])}</p>{SORTABLE_TABLE_SCRIPT}</body></html>\n")
    return md_path, html_path
