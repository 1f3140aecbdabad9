"""The stability study's verdicts: the measured boundaries against the predictions, the
engine's guard judged against the map (issue 9), the long elastic runs' energy."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import pandas as pd

from bagnold.scene import integrators, laws, stability
from bagnold.studies.stability.bisection import Series
from bagnold.studies.stability.classifier import BLOW_UP, STABLE
from bagnold.studies.stability.theory import (
    PAIR_MASS,
    critical_dt,
    predicted_dt_crit,
    scaled_tau_n,
)

# A point "stable by a wide margin" lies this factor below the measured dt_crit; the guard
# must not refuse it (issue 9).
WIDE_MARGIN = 3.0


def boundary_table(all_series: Sequence[Series], table: pd.DataFrame,
                   settled: dict[str, dict[str, Any]]) -> pd.DataFrame:
    """Per series: the measured bracket [lo, hi], its geometric midpoint, and the predictions
    (pair at the largest overlap reached by a stable probe; the pile's network)."""
    rows = []
    for s in all_series:
        own = table[table["series"] == s.tag] if len(table) else table
        tau_n = scaled_tau_n(s.law, s.kn)
        stable = own[own["outcome"] == STABLE] if len(own) else own
        overlaps = stable["max_overlap"].dropna() if len(stable) else pd.Series(dtype=float)
        if s.system == "pile" and s.settle in settled:
            overlap = max(settled[s.settle]["max_overlap"],
                          float(overlaps.max()) if len(overlaps) else 0.0)
        else:
            overlap = float(overlaps.max()) if len(overlaps) else math.nan
        if not math.isfinite(overlap):
            overlap = laws.get(s.law).collision(s.kn, tau_n, PAIR_MASS, s.parameter
                                                ).max_overlap if s.system == "collision" \
                else 1e-3
        predicted = predicted_dt_crit(s.law, s.integrator, s.kn, tau_n, overlap)
        network = math.nan
        if s.system == "pile" and s.settle in settled:
            info = settled[s.settle]
            omega = info["omega_network"]
            if omega > 0:
                network = critical_dt(s.integrator, omega,
                                      info["damping_ratio_network"] * omega ** 2)
        measured = math.sqrt(s.lo * s.hi) if s.lo is not None and s.hi is not None \
            else math.nan
        rows.append({"series": s.tag, "system": s.system, "engine": s.engine, "law": s.law,
                     "integrator": s.integrator, "kn": s.kn, "tau_n": tau_n,
                     "impact_speed": s.parameter if s.system == "collision" else math.nan,
                     "layers": s.parameter if s.system == "pile" else math.nan,
                     "dt_stable": s.lo, "dt_blow_up": s.hi, "dt_crit_measured": measured,
                     "overlap_reached": overlap, "dt_crit_predicted": predicted,
                     "dt_crit_network": network,
                     "measured_over_predicted": measured / predicted,
                     "measured_over_network": measured / network if network else math.nan,
                     "probes": len(own)})
    return pd.DataFrame(rows)


def guard_verdicts(table: pd.DataFrame, boundaries: pd.DataFrame) -> list[dict[str, Any]]:
    """The engine's guard judged against the map (issue 9), one verdict per rule and engine:

    0. ``every dt the scene accepts is stable``: each series' first probe is the scene's own
       bound (the largest dt it accepts); it, and any other accepted point, must be stable;
    1. ``every blow-up refused or stopped``: each blow-up point is refused by the scene (dt
       above its bound) or, with ``allow_large_dt``, stopped by the run guard;
    2. ``no non-finite output``: no blow-up wrote a NaN or infinity into any file;
    3. ``run guard stops every divergence``: with ``allow_large_dt``, every pile blow-up the
       independent classifier found diverging (energy beyond gravity's supply, overlap beyond
       its bound, a non-finite number) was stopped by the engine itself; and ``run guard sees
       bounded energy creation``: the same for a rise of mechanical energy that stays bounded
       (a collision's energy gain is not judged here: the scene's refusal is its only guard);
    4. ``no refusal far inside the boundary``: no point WIDE_MARGIN x below the measured
       dt_crit is refused (reported with the ratio of measured dt_crit to the scene's bound).
    """
    out: list[dict[str, Any]] = []
    if not len(table):
        return out

    def add(rule: str, engine: str, ok: bool, violations: list[str], checked: int,
            note: str = "") -> None:
        out.append({"claim": rule, "engine": engine,
                    "verdict": "holds" if ok else "violated", "checked": checked,
                    "violations": violations[:20], "violation_count": len(violations),
                    "reason": note or (f"{checked} point(s) checked, none violate" if ok else
                                       f"{len(violations)} of {checked} violate: "
                                       + "; ".join(violations[:3]))})

    for engine, group in table.groupby("engine"):
        accepted = group[~group["refused_by_scene"].astype(bool)]
        unsafe = [f"{r.series} dt={r.dt:.4g}: {r.outcome} ({r.diverged_quantity})"
                  for r in accepted.itertuples() if r.outcome != STABLE]
        add("every dt the scene accepts is stable", engine, not unsafe, unsafe, len(accepted))
        blow = group[group["outcome"] == BLOW_UP]
        missed = [f"{r.series} dt={r.dt:.4g}" for r in blow.itertuples()
                  if not r.refused_by_scene and not r.stopped_by]
        add("every blow-up refused or stopped", engine, not missed, missed, len(blow))
        nan = [f"{r.series} dt={r.dt:.4g}: {r.diverged_quantity}" for r in
               group.itertuples() if r.nan_written]
        add("no non-finite output", engine, not nan, nan, len(group))
        if engine == "reference":
            pile = blow[blow["system"] == "pile"]
            bounded = pile["diverged_quantity"] == "mechanical_energy"
            silent = [f"{r.series} dt={r.dt:.4g}: {r.diverged_quantity} "
                      f"{r.diverged_value:.3g}" for r in pile[~bounded].itertuples()
                      if not r.stopped_by]
            add("run guard stops every divergence", engine, not silent, silent,
                int((~bounded).sum()))
            unseen = [f"{r.series} dt={r.dt:.4g} ({r.dt / r.scene_dt_bound:.2g} x the "
                      "scene's bound)" for r in pile[bounded].itertuples() if not r.stopped_by]
            add("run guard sees bounded energy creation", engine, not unseen, unseen,
                len(pile), "" if not unseen else (
                    f"{len(unseen)} pile probe(s) ran to the end having made energy that "
                    "stayed bounded (a mode saturating as its contacts open), below the "
                    "energy guard's threshold; all at dt the scene refuses; e.g. "
                    + "; ".join(unseen[:3])))
        merged = group.merge(boundaries[["series", "dt_crit_measured"]]
                             .rename(columns={"dt_crit_measured": "boundary"}), on="series")
        wide = merged[merged["dt"] * WIDE_MARGIN <= merged["boundary"]]
        over = [f"{r.series} dt={r.dt:.4g} (boundary {r.boundary:.4g}, scene bound "
                f"{r.scene_dt_bound:.4g})" for r in wide.itertuples() if r.refused_by_scene]
        ratio = (boundaries[boundaries["engine"] == engine]["dt_crit_measured"]
                 / _scene_bounds(group, boundaries, engine))
        note = ""
        if over:
            note = (f"{len(over)} of {len(wide)} points stable by {WIDE_MARGIN:g}x or more are "
                    f"refused: the scene's bound sits MARGIN = {stability.MARGIN:.3g} inside "
                    "the integrator limit (ω dt <= 0.5 for velocity Verlet) and, "
                    "for Hertz, at δ = max_overlap; measured dt_crit / scene bound ranges "
                    f"{ratio.min():.3g}-{ratio.max():.3g}; e.g. " + "; ".join(over[:2]))
        add(f"no refusal {WIDE_MARGIN:g}x inside the boundary", engine, not over, over,
            len(wide), note)
    return out


def _scene_bounds(group: pd.DataFrame, boundaries: pd.DataFrame, engine: str) -> pd.Series:
    bounds = group.groupby("series")["scene_dt_bound"].first()
    series = boundaries[boundaries["engine"] == engine]["series"]
    return pd.Series(bounds.reindex(series).to_numpy(), index=series.index)


def long_run_verdicts(summary: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Velocity Verlet: excursion and drift within :func:`energy_bound`. Gear (not symplectic,
    no such bound): its drift is reported, not judged."""
    out = []
    for entry in summary:
        claim = "elastic box keeps its energy"
        if "max_excursion" not in entry:
            out.append({"claim": claim, "engine": entry["engine"], "integrator":
                        entry["integrator"], "verdict": "inconclusive",
                        "reason": entry.get("failure", "no energy series")})
            continue
        worst = max(entry["max_excursion"], abs(entry["drift"]))
        text = (f"{entry['steps']} steps at dt = {entry['dt']:g}: largest |E - E0| = "
                f"{entry['max_excursion']:.3g}, drift {entry['drift']:.3g} (of mean E_kin); "
                f"bound (ω dt)² = {entry['bound']:.3g}")
        if entry["integrator"] == integrators.VELOCITY_VERLET.name:
            verdict = "holds" if worst <= entry["bound"] else "violated"
        else:
            verdict = "measured"
            text += " (Gear is not symplectic: reported, not judged)"
        out.append({"claim": claim, "engine": entry["engine"],
                    "integrator": entry["integrator"], "verdict": verdict, "reason": text})
    return out
