"""The tilt study's report: Fig 2 (phi and the normal-stress anomaly against theta, with the
fits of Eqs 8-9), Fig 3 (strain rate against shear stress in the bulk, Bagnold scaling), the
2D hysteresis, a table per engine and a verdict per claim of the paper and engine, each with
the law it was judged on (an engine against the reference engine running the same law: YADE's
own in 3D) and the deviations the engine's adapter lists; an engine that could not run a
system is shown there as ``unsupported``, without a verdict.

Reads ``results.csv``, ``ensemble.csv`` (when there), ``fits.json``, ``claims.json``,
``study.json`` and each steady run's ``profiles.csv`` and ``bulk.json``; imports neither
engines nor studies. The start runs are shown as preparations, never as data; points are the
ensembles over realisations (the spread between them as error), or single runs (their
time-average error) where a system has one realisation -- and the page says which.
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
    fmt,  # noqa: E402
    png_bytes,
    table_pair,
    write_report,
)

REGIME_MARKERS = {"steady": "o", "transient": "^", "accelerating": ">", "stopped": "s",
                  "layered": "D"}
VERDICT_STYLE = {"reproduced": "#1a7f37", "not reproduced": "#b42318",
                 "inconclusive": "#9a6700"}


def _fmt(value: Any, err: Any = None, digits: int = 4) -> str:
    return fmt(value, err, digits)  # bulk phi needs four digits


def _fit_engine_system(key: str, fit: dict[str, Any]) -> tuple[str, str]:
    """(engine, system) of a fits.json entry: its own fields, else its key ENGINE/SYSTEM."""
    parts = key.split("/")
    return (str(fit.get("engine", parts[0])),
            str(fit.get("system", parts[1] if len(parts) > 1 else "")))


def _sweeps(fits: dict[str, Any], system: str, *, unsupported: bool = False
            ) -> list[tuple[str, str, dict[str, Any]]]:
    """(engine, law, fit) of every sweep of ``system`` in fits.json: one per engine and law
    it ran (the system's law; YADE's own, and the reference engine running it). Sweeps an
    engine could not run are left out unless ``unsupported``."""
    out = []
    for key, fit in fits.items():
        engine, fit_system = _fit_engine_system(key, fit)
        if fit_system != system or (fit.get("unsupported") and not unsupported):
            continue
        out.append((engine, str(fit.get("law")), fit))
    return out


def _system_law(fits: dict[str, Any], table: pd.DataFrame, system: str) -> str | None:
    """The system's own law (the paper's): fits.json's ``system_law``, else the reference
    engine's fit's law, else the most common law of the system's start runs."""
    for _, _, fit in _sweeps(fits, system, unsupported=True):
        if fit.get("system_law"):
            return str(fit["system_law"])
    reference = fits.get(f"reference/{system}") or {}
    if reference.get("law"):
        return str(reference["law"])
    starts = table[(table["system"] == system) & (table["sweep"] == "start")]
    return str(starts["law"].mode().iloc[0]) if len(starts) else None


def _sweep_style(engine: str, law: str, main_law: str | None) -> tuple[str, str | None, str]:
    """Label, colour and fit line style of one engine's sweep: a law other than the
    system's is named, drawn dotted, and (on the reference engine) in grey."""
    own = main_law is not None and law != main_law
    colour = ENGINE_COLOURS.get(engine)
    if own and engine == "reference":
        colour = "#8c8c8c"
    return (f"{engine} [{law}]" if own else engine), colour, (":" if own else "--")


def _fig2(table: pd.DataFrame, fits: dict[str, Any], system: str, paper: dict[str, Any],
          ensembles: pd.DataFrame | None = None) -> bytes:
    """phi(theta) and (sigma_xx - sigma_zz)/sigma_zz against theta, every engine and law on
    one plot (a law other than the system's -- YADE's own, and the reference engine running
    it -- is named in the legend and its fit dotted): the ensemble per angle (mean, error
    bar: the spread between realisations, or one run's time-average error), single
    realisations as small dots beside it when there are several; open symbols are not steady
    in every realisation (shown, never fitted)."""
    done = table[(table["system"] == system) & (table["status"] == "done")
                 & (table["sweep"] == "down")]
    dimension = int(done["dimension"].iloc[0]) if len(done) else 3
    main_law = _system_law(fits, table, system)
    sweeps = [(e, law) for e, law, _ in _sweeps(fits, system)] or [
        (str(e), str(main_law)) for e in sorted(done["engine"].unique())]
    from_ensembles = ensembles is not None and len(ensembles) > 0
    several = "realisation" in done and done["realisation"].nunique() > 1
    fig, (ax_phi, ax_nsa) = plt.subplots(2, 1, figsize=(5.6, 6.4), sharex=True)
    for engine, law in sweeps:
        rows = done[(done["engine"] == engine) & (done["law"] == law)]
        points = rows
        if from_ensembles:
            assert ensembles is not None
            points = ensembles[(ensembles["system"] == system)
                               & (ensembles["sweep"] == "down") & (ensembles["law"] == law)
                               & (ensembles["engine"] == engine)]
        name, colour, line = _sweep_style(engine, law, main_law)
        if several:
            single = rows[rows["regime"] == "steady"]
            ax_phi.plot(single["tilt_deg"], single["phi"], ".", color=colour, alpha=0.35,
                        ms=4)
        for regime, sub in points.groupby("regime"):
            steady = regime == "steady"
            if not steady and from_ensembles:
                # the ensemble averages steady realisations only: show each run's own value
                sub = rows[rows["tilt_deg"].isin(sub["tilt_deg"])]
            style = {"color": colour, "marker": REGIME_MARKERS.get(str(regime), "x"),
                     "ls": "none", "capsize": 2, "mfc": colour if steady else "white"}
            ax_phi.errorbar(sub["tilt_deg"], sub["phi"], yerr=sub["phi_err"],
                            label=f"{name} ({regime})", **style)
            ax_nsa.errorbar(sub["tilt_deg"], sub["normal_stress_anomaly"],
                            yerr=sub["normal_stress_anomaly_err"], **style)
        fit = _fit_of(fits, engine, system, law).get("fit")
        if fit and fit["phi_max"]["value"] is not None:
            theta_r = fit["theta_r"]["value"]
            steady_angles = points[points["regime"] == "steady"]["tilt_deg"]
            high = float(steady_angles.max()) if len(steady_angles) else fit["theta_range"][1]
            t = np.linspace(theta_r, high + 0.5, 60)
            c, phi_max = fit["c"]["value"], fit["phi_max"]["value"]
            model = phi_max - c * ((t - theta_r) ** 2 if dimension == 2 else (t - theta_r))
            ax_phi.plot(t, model, line, color=colour, lw=1,
                        label=f"{name}: Eq {8 if dimension == 2 else 9} fit")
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


def _fit_of(fits: dict[str, Any], engine: str, system: str, law: str) -> dict[str, Any]:
    """The fits.json entry of one engine's sweep of one law ({} when there is none)."""
    for e, fit_law, fit in _sweeps(fits, system, unsupported=True):
        if e == engine and fit_law == law:
            return fit
    legacy = fits.get(f"{engine}/{system}") or {}
    return legacy if legacy.get("law", law) == law else {}


def _fig3_data(run_dir: str) -> dict[str, Any] | None:
    try:
        bulk = json.loads((Path(run_dir) / "bulk.json").read_text()).get("bulk") or {}
    except (FileNotFoundError, json.JSONDecodeError, TypeError):
        return None
    return bulk.get("fig3")


def _fig3_failure(fig3: dict[str, Any] | None, key: str) -> str:
    """Why the Fig 3 fit ``key`` of a run is missing, in words."""
    if fig3 is None:
        return "no Fig 3 analysis in bulk.json (analysed before it existed)"
    return (fig3.get("reasons") or {}).get(key, "no fit")


def _fig3(table: pd.DataFrame, system: str, paper: dict[str, Any],
          main_law: str | None = None) -> bytes | None:
    """Fig 3 as the paper draws it: per steady angle, (dv_x/dz)^2 against -sigma_xz in the
    bulk below the first six layers (the region named in the title), one marker set and one
    fitted line per angle (2D with the offset, 3D without); a failed fit draws no line and
    says so in the legend. One panel per engine; runs of a law other than the system's
    (``main_law``: the 3D linear rerun, YADE's own law) are open squares named by their law."""
    rows = table[(table["system"] == system) & (table["regime"] == "steady")
                 & (table["sweep"] == "down")]
    if rows.empty:
        return None
    two_d = system.startswith("2d")
    key = "with_offset" if two_d else "without_offset"
    engines = sorted(rows["engine"].unique())
    fig, axes = plt.subplots(1, len(engines), figsize=(5.6 * len(engines), 4.2), squeeze=False)
    plotted, regions = False, set()
    angles = sorted(rows["tilt_deg"].unique())
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(angles), 1)))
    if main_law is None:  # the sweep's own law (most of its runs)
        main_law = str(rows["law"].mode().iloc[0])
    for ax, engine in zip(axes[0], engines, strict=True):
        group = rows[rows["engine"] == engine]
        for (tilt, law), sub in group.groupby(["tilt_deg", "law"]):
            colour = colours[angles.index(tilt)]
            tau_all, label_done = [], False
            for _, row in sub.iterrows():
                fig3 = _fig3_data(row["run_dir"])
                points = (fig3 or {}).get("points") or []
                if not points:
                    continue
                regions.add((fig3.get("region") or {}).get("surface_layers_excluded"))
                tau = np.array([pt["shear_stress"] for pt in points], float)
                rate2 = np.array([pt["strain_rate"] for pt in points], float) ** 2
                compared = law != main_law
                marker = "s" if compared else "o"
                fit = fig3.get(key)
                label = None
                if not label_done:
                    label = f"{tilt:g}°" + (f" {law}" if compared else "")
                    if fit is None:
                        label += f": no fit ({_fig3_failure(fig3, key)[:60]})"
                    label_done = True
                ax.plot(tau, rate2, marker, color=colour, ms=4,
                        mfc="white" if compared else colour, label=label)
                if fit is not None:
                    a = fit["coefficient"]["value"]
                    t0 = (fit.get("offset") or {}).get("value") or 0.0
                    tau_all.extend(tau.tolist())
                    t = np.linspace(min(t0, float(tau.min())), float(tau.max()), 40)
                    ax.plot(t, (t - t0) / a, "-", color=colour, lw=1)
                plotted = True
        if two_d:
            ax.axvline(paper["offset_2d"], color="#f2c94c", lw=2,
                       label=f"paper offset {paper['offset_2d']} σ0")
        ax.set_xlabel("shear stress −σ_xz (mg/d², 2D: mg/d)")
        ax.set_ylabel("(∂v_x/∂z)² (g/d), ∂v_x/∂z from a fit over the bulk")
        ax.set_title(f"{engine}", fontsize=9)
        ax.legend(fontsize=6.5, frameon=False, ncol=2)
    if not plotted:
        plt.close(fig)
        return None
    layers = ", ".join(f"{r:g}" for r in sorted(x for x in regions if x is not None)) or "6"
    fig.suptitle(f"Fig 3 — {system}: Bagnold scaling in the bulk below the first {layers} "
                 f"layers (line: A γ̇² {'+ τ0' if two_d else ''} fit per angle)", fontsize=10)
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
    meta = read_study_record(study_dir).to_dict()
    ensemble_file = study_dir / "ensemble.csv"
    ensembles = pd.read_csv(ensemble_file) if ensemble_file.exists() else None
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
             "detector says steady or stopped, or to its cap. The start run of each chain is a "
             "preparation (it pours the pile and starts it flowing): it is shown, never "
             "fitted or judged. Only angles steady in every realisation are fitted.")
    caveats = meta.get("caveats") or {}
    md = [f"# {title}", ""]
    parts = [f"<h1>{html.escape(title)}</h1>"]
    for system, caveat in sorted(caveats.items()):
        banner = f"Outside the paper's regime — {system}: {caveat}. Every verdict below on " \
                 f"{system} is qualified so."
        md += [f"> **{banner}**", ""]
        parts.append(f"<p class='caveat'><b>{html.escape(banner)}</b></p>")
    policy_text = _policy_text(meta)
    pairing_text = " ".join(filter(None, [_pairing_text(verdicts), _handover_text(table)]))
    precision_text = _precision_text(meta)
    md += [intro, "", policy_text, "", pairing_text, "", precision_text, "", "## Verdicts", ""]
    parts += [f"<p>{html.escape(intro)}</p>", f"<p>{html.escape(policy_text)}</p>",
              f"<p>{html.escape(pairing_text)}</p>", f"<p>{html.escape(precision_text)}</p>",
              "<h2>Verdicts</h2>"]
    header = ["claim", "engine", "system", "law", "verdict", "deviations", "reason"]
    rows = [[v["claim"], v["engine"], v["system"], _law_cell(v), _verdict_cell(v),
             ", ".join(v.get("deviations") or []) or "—", v["reason"]] for v in verdicts]
    if caveats:
        header.append("qualification")
        for row, v in zip(rows, verdicts, strict=True):
            row.append(f"thin pile (about {meta.get('pile_layers', {}).get(v['system'], '?')} "
                       "layers < 20): a thin pile's value, not the paper's deep-pile regime"
                       if v.get("caveat") else "—")
    vmd, vhtml = table_pair(header, rows)
    for verdict, colour in VERDICT_STYLE.items():
        vhtml = vhtml.replace(f"<td>{verdict}</td>",
                              f"<td style='color:{colour};font-weight:bold'>{verdict}</td>")
    md += vmd + [""]
    parts.append(vhtml)
    listed = _deviation_notes(fits)
    if listed:
        title = ("Deviations from the law each engine ran, as its adapter lists them (the "
                 "deviations column above):")
        md += [title, ""] + [f"- {note}" for note in listed] + [""]
        parts += [f"<p>{html.escape(title)}</p>", "<ul>"] + [
            f"<li class='note'>{html.escape(note)}</li>" for note in listed] + ["</ul>"]
    for system in sorted(table["system"].unique()):
        md += [f"## {system}", ""]
        parts.append(f"<h2>{html.escape(system)}</h2>")
        figures = [("fig2", _fig2(table, fits, system, paper, ensembles)),
                   ("fig3", _fig3(table, system, paper, _system_law(fits, table, system))),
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
            engine_fits = [(law, f) for e, law, f in _sweeps(fits, system, unsupported=True)
                           if e == engine] or [("", fits.get(f"{engine}/{system}") or {})]
            md += [f"### {engine}", ""]
            parts.append(f"<h3>{html.escape(engine)}</h3>")
            header = ["sweep", "R", "law", "θ (°)", "status", "regime", "bulk φ", "mean v_x",
                      "−σxz/σzz", "tan θ", "(σxx−σzz)/σzz", "σyy deficit", "Bagnold A",
                      "offset τ0", "steps", "wall s", "M p-steps/s"]
            rows = []
            failures: list[str] = []
            for _, r in group.iterrows():
                pss = r.get("particle_steps_per_second")
                preparation = r.get("role") == "preparation" or r["sweep"] == "start"
                realisation = r.get("realisation")
                rows.append([
                    "start (preparation)" if preparation else str(r["sweep"]),
                    f"{int(realisation)}" if isinstance(realisation, int | float)
                    and math.isfinite(realisation) else "1",
                    str(r["law"]), f"{r['tilt_deg']:g}", str(r["status"]),
                    str(r["regime"]) if isinstance(r["regime"], str) else "—",
                    _fmt(r["phi"], r["phi_err"]), _fmt(r["mean_vx"], None, 3),
                    _fmt(r["stress_ratio"], r["stress_ratio_err"]),
                    f"{math.tan(math.radians(r['tilt_deg'])):.4f}",
                    _fmt(r["normal_stress_anomaly"], r["normal_stress_anomaly_err"], 3),
                    _fmt(r["syy_deficit"], r["syy_deficit_err"], 3),
                    # Bagnold fits mean something only for a steady flow; a failed fit
                    # is never a number
                    *_bagnold_cells(r, failures),
                    f"{int(r['steps'])}" if math.isfinite(r["steps"]) else "—",
                    f"{r['wall_seconds']:.0f}",
                    _fmt(pss / 1e6 if isinstance(pss, float) and math.isfinite(pss) else None,
                         None, 3),
                ])
            tmd, thtml = table_pair(header, rows)
            md += tmd + [""]
            parts.append(thtml)
            for note in failures:
                md.append(f"- {note}")
                parts.append(f"<p class='note'>{html.escape(note)}</p>")
            if failures:
                md.append("")
            if ensembles is not None:
                etitle, emd, ehtml = _ensemble_table(ensembles, system, engine)
                if emd:
                    md += [etitle, ""] + emd + [""]
                    parts += [f"<p>{html.escape(etitle)}</p>", ehtml]
            for law, fit in engine_fits:
                summary = _fit_summary(fit)
                if len(engine_fits) > 1 or (law and law != _system_law(fits, table, system)):
                    summary = f"Law {law}: {summary}"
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
                        extra_css=".note{color:#666;font-size:12px}"
                        ".caveat{background:#fff4d6;padding:6px;border-left:4px solid #9a6700}")


def _bagnold_cells(r: pd.Series, failures: list[str]) -> list[str]:
    """Bagnold A (and tau_0) of Fig 3 for one run's table row: numbers only for a steady
    run whose fit succeeded; otherwise a dash, and why goes into ``failures``."""
    if r["regime"] != "steady":
        return ["—", "—"]
    cells = []
    fig3 = None
    for value, err, key in (("fig3_coefficient", "fig3_coefficient_err", "with_offset"),
                            ("fig3_offset", "fig3_offset_err", "with_offset")):
        v, e = r.get(value), r.get(err)
        if isinstance(v, float) and math.isfinite(v) and isinstance(e, float) \
                and math.isfinite(e):
            cells.append(_fmt(v, e, 3))
            continue
        cells.append("— (no fit)")
        if key == "with_offset" and value == "fig3_coefficient":
            fig3 = _fig3_data(r["run_dir"])
            failures.append(f"{r['sweep']} {r['tilt_deg']:g}° (R {r.get('realisation', 1)}): "
                            f"Bagnold fit (with offset) not reported: "
                            f"{_fig3_failure(fig3, 'with_offset')}")
    return cells


def _law_cell(verdict: dict[str, Any]) -> str:
    """The law a claim was judged on: for an engine comparison the law both engines ran,
    for the linear-vs-Hertz claim the two laws."""
    law = verdict.get("law")
    if not law:
        return "—"
    if verdict.get("reference_law"):
        same = verdict["reference_law"] == law
        return (f"{law} (both engines)" if same
                else f"{law} vs reference {verdict['reference_law']}")
    if verdict.get("compared_with_law"):
        return f"{law} vs {verdict['compared_with_law']}"
    return str(law)


def _verdict_cell(verdict: dict[str, Any]) -> str:
    """The verdict, or (an engine that could not run the system) its status and no verdict."""
    if isinstance(verdict.get("verdict"), str):
        return str(verdict["verdict"])
    return f"{verdict.get('status') or 'not judged'} — no verdict"


def _precision_text(meta: dict[str, Any]) -> str:
    """Which arithmetic the reference engine's runs used, and on whose verdict."""
    chosen = meta.get("precision") or {}
    if not chosen:
        return ("Arithmetic: every engine in double (the reference engine's mixed-precision "
                "kernel was not asked for).")
    parts = [f"{system}: reference engine in {v.get('precision', 'double')} ({v.get('reason')})"
             for system, v in sorted(chosen.items()) if isinstance(v, dict)]
    return ("Arithmetic (the other engines compute in double): " + "; ".join(parts) + ".")


def _pairing_text(verdicts: list[dict[str, Any]]) -> str:
    """How engines were paired with the reference engine, from the engine claims."""
    text = ["Each engine is judged against the reference engine running the same law (the "
            "law column): the paper's law, with the deviations the engine's adapter lists "
            "beside the verdict; where an engine runs its own law instead, the reference "
            "engine ran that law too, on the same protocol (angles, realisations, seeds and "
            "run lengths), and the engine is compared with those runs only."]
    own = sorted({(v["engine"], v["system"], v["law"]) for v in verdicts
                  if v.get("reference_law") and v.get("system_law")
                  and v["law"] != v["system_law"]})
    for engine, system, law in own:
        text.append(f"{engine} on {system}: its own law {law}, against the reference "
                    f"engine's {law} runs.")
    refused = sorted({(v["engine"], v["system"]) for v in verdicts
                      if v.get("status") == "unsupported"})
    for engine, system in refused:
        text.append(f"{engine} cannot run {system} (unsupported): shown without a verdict.")
    return " ".join(text)


def _handover_text(table: pd.DataFrame) -> str:
    """Which engines' runs started from another engine's states (the results' ``prepared_by``
    column), or "" when none did."""
    if "prepared_by" not in table:
        return ""
    handed = table[table["prepared_by"].notna()]
    lines = []
    for (engine, system, source), _ in handed.groupby(["engine", "system", "prepared_by"]):
        lines.append(f"{engine} on {system} ran no chain of its own: each of its angles "
                     f"starts from the {source} engine's final state at that angle, law and "
                     f"realisation ({source} prepared the flowing states; {engine} ran only "
                     "the window that judges it, under the same steady-state rule).")
    return " ".join(lines)


def _deviation_notes(fits: dict[str, Any]) -> list[str]:
    """One line per deviation an engine's sweep lists: engine, system, law, id, what and
    its expected effect."""
    notes = []
    for key, fit in sorted(fits.items()):
        engine, system = _fit_engine_system(key, fit)
        for d in fit.get("deviations") or []:
            what = f": {d['description']}" if d.get("description") else ""
            effect = f" (effect: {d['effect']})" if d.get("effect") else ""
            where = f" [{d['equation']}]" if d.get("equation") else ""
            notes.append(f"{engine}, {system}, {fit.get('law', '?')} — {d['id']}{where}"
                         f"{what}{effect}")
    return notes


def _policy_text(meta: dict[str, Any]) -> str:
    """How the verdicts are made: the policy's numbers, and what the errors are."""
    policy = meta.get("policy") or {}
    realisations = meta.get("realisations") or {}
    conf = policy.get("confidence", 0.95)
    text = [f"Verdicts: agreement is an equivalence test (two one-sided tests at "
            f"{conf:.0%}), never non-significance; engines against the reference engine "
            f"within δφ = ±{policy.get('phi_margin', 0.005):g} in bulk φ per angle and for "
            "the fitted φ(θ) (`--phi-margin`). Steady means the drift over the averaging "
            f"window is shown below {policy.get('vx_drift', 0.05):.0%} of the mean in mean "
            f"v_x, {policy.get('kinetic_energy_drift', 0.1):.0%} in kinetic energy and "
            f"{policy.get('phi_drift', 0.002):g} in bulk φ (the {conf:.0%} upper bound), with "
            "adequate errors (at least 8 blocks of 8 statistical inefficiencies)."]
    for system, r in sorted(realisations.items()):
        if r >= 2:
            text.append(f"{system}: {r} realisations (fill seeds 1–{r}); errors are the "
                        "spread between them.")
        else:
            text.append(f"{system}: one realisation; every error is a single run's "
                        "time-average error, which omits the spread between realisations, "
                        "so engine-against-engine verdicts are inconclusive unless the "
                        "difference is large (beyond the margin).")
    return " ".join(text)


def _ensemble_table(ensembles: pd.DataFrame, system: str, engine: str
                    ) -> tuple[str, list[str], str]:
    """Per angle of the down-sweep: the realisations' regimes and the ensemble means."""
    rows_e = ensembles[(ensembles["system"] == system) & (ensembles["engine"] == engine)
                       & (ensembles["sweep"] != "start")]
    if rows_e.empty or int(rows_e["realisations"].max()) < 2:
        return "", [], ""
    header = ["sweep", "law", "θ (°)", "realisations", "regime", "bulk φ (ensemble)",
              "spread", "mean v_x", "−σxz/σzz", "σyy deficit"]
    rows = [[str(r["sweep"]), str(r["law"]), f"{r['tilt_deg']:g}", str(r["regimes"]),
             str(r["regime"]), _fmt(r["phi"], r["phi_err"]), _fmt(r["phi_spread"], None, 2),
             _fmt(r["mean_vx"], r["mean_vx_err"], 3),
             _fmt(r["stress_ratio"], r["stress_ratio_err"]),
             _fmt(r["syy_deficit"], r["syy_deficit_err"], 3)] for _, r in rows_e.iterrows()]
    emd, ehtml = table_pair(header, rows)
    return (f"Ensembles of {engine} ({int(rows_e['realisations'].max())} realisations; "
            "error: the spread between those steady, over √n):"), emd, ehtml


def _fit_summary(fit: dict[str, Any]) -> str:
    pieces = []
    f = fit.get("fit")
    eq = fit.get("equation", "fit")
    if f:
        def e(d: dict[str, Any]) -> str:
            return _fmt(d["value"], d["error"])

        reduced = f.get("reduced_chi2")
        pieces.append(f"{eq}: φ_max = {e(f['phi_max'])}, c = {e(f['c'])}, θ_r = "
                      f"{e(f['theta_r'])}° ({'fitted' if f['theta_r_fitted'] else 'bracket'})"
                      f", χ² = {_fmt(f['chi2'], None, 3)} for {f['dof']} dof"
                      + (f" (χ²/dof = {reduced:.2f})" if reduced is not None else "")
                      + (f"; errors: {fit['errors']}" if fit.get("errors") else ""))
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
