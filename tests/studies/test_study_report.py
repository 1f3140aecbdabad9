"""The smoke study on the reference engine, and its report."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from bagnold.report import render_report
from bagnold.report.render import _phi_verdict
from bagnold.scene import laws
from bagnold.studies import chute_scenes, run_study


def test_presets_are_the_papers_two_systems() -> None:
    two, three = chute_scenes("paper")
    assert (two.dimension, two.contact.force_law) == (2, laws.LINEAR)
    assert (three.dimension, three.contact.force_law) == (3, laws.HERTZ)
    for scene in (two, three):  # Table I
        c = scene.contact
        assert {"kn": c.kn, "kt_over_kn": c.kt_over_kn, "tau_n": c.tau_n,
                "tau_t_over_tau_n": c.tau_t_over_tau_n, "mu": c.mu} == (
            c.force_law.defaults.as_dict())
    assert (three.box.lx, three.box.ly, three.fill.count) == (18.6, 9.3, 8000)
    assert two.fill.count == 10000 and two.bottom.diameter == 2.0
    with pytest.raises(ValueError, match="preset 'huge'"):
        chute_scenes("huge")


@pytest.mark.slow
def test_smoke_study_and_report(tmp_path: Path) -> None:
    study = run_study("chute", preset="smoke", out_dir=tmp_path, engines=[])
    table = pd.read_csv(study / "table.csv")
    assert list(table["engine"]) == ["reference", "reference"]
    assert set(table["status"]) == {"ok"}
    assert table["same_initial_state"].all() and table["initial_state_hash"].notna().all()
    for run_dir in table["run_dir"]:
        assert (Path(run_dir) / "profiles.csv").exists()
        assert (Path(run_dir) / "bulk.json").exists()
    md, page = render_report(study)
    text = md.read_text()
    assert "chute3d-hertz-smoke" in text and "| reference | ok |" in text
    assert page.read_text().count("data:image/png;base64,") == 2


def test_phi_against_the_reference_is_an_equivalence_verdict() -> None:
    """Margin 0.005: shown inside it, resolved from zero, or neither -- a difference that is
    merely not significant is not agreement."""
    assert _phi_verdict(0.600, 0.0005, 0.601, 0.0005).startswith("equivalent within ±0.005")
    assert _phi_verdict(0.60, 0.001, 0.61, 0.001).startswith("DIFFERS by +0.0100")
    # 0.01 +- 0.014: not significant, and not shown within the margin either
    assert _phi_verdict(0.60, 0.01, 0.61, 0.01).startswith("inconclusive")
    assert _phi_verdict(0.60, float("nan"), 0.61, 0.001) is None
