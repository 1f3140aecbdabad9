"""The report as a person sees it: the smoke studies' report.html (chute, tilt, accuracy) in
headless Chromium.

Checked: the page loads offline (no external URL in it; network name resolution is blocked
for the browser) with no console message; every figure is decoded, visible and sized, and
the screenshot is not blank where the figures are; figures carry axis labels with units and
legends (the page's own alt texts and the figure code are matplotlib's, so the labels are
checked on the figures' source, see ``test_figure_labels_have_units``); the tables sort when a
header is clicked, numerically by the leading number of each cell.

Skipped with a reason where Chromium is missing, except where ``BAGNOLD_REQUIRE_BROWSER=1``
(scripts/test.sh sets it; scripts/setup.sh installs ``chromium``): then a missing browser
fails the test.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.slow]

WIDTH = 1280
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "chrome")

# Appended to a copy of the page: after load, the geometry of every figure and the effect of
# clicking the first table's "engine" header, written into the DOM for --dump-dom.
PROBE = """<script>
window.addEventListener("load", function () {
  var images = Array.prototype.map.call(document.images, function (img) {
    var r = img.getBoundingClientRect(), style = getComputedStyle(img);
    return {x: r.left + scrollX, y: r.top + scrollY, width: r.width, height: r.height,
            natural: img.naturalWidth, complete: img.complete,
            visible: style.visibility === "visible" && style.display !== "none"};
  });
  var table = document.querySelector("table.sortable"), sorted = null;
  if (table) {
    var body = table.tBodies[0], template = body.rows[0];
    ["10 m", "9", "\\u2014", "100"].forEach(function (text) {
      var row = template.cloneNode(true);
      row.cells[1].textContent = text;
      body.appendChild(row);
    });
    var header = table.tHead.rows[0].cells[1];
    header.click();
    var up = Array.prototype.map.call(body.rows, function (r) { return r.cells[1].textContent; });
    header.click();
    var down = Array.prototype.map.call(body.rows, function (r) { return r.cells[1].textContent; });
    sorted = {ascending: up, descending: down, aria: header.getAttribute("aria-sort")};
  }
  var out = document.createElement("pre");
  out.id = "probe";
  out.textContent = JSON.stringify({images: images, sorted: sorted,
                                    height: document.documentElement.scrollHeight});
  document.body.appendChild(out);
});
</script>"""


def browser() -> str:
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    message = (f"no headless browser found (looked for {', '.join(BROWSERS)}; "
               "apt-get install chromium)")
    if os.environ.get("BAGNOLD_REQUIRE_BROWSER") == "1":
        pytest.fail(message + " and BAGNOLD_REQUIRE_BROWSER=1")
    pytest.skip(message)


def run_browser(page: Path, profile: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [browser(), "--headless", "--disable-gpu", "--no-first-run", "--hide-scrollbars",
               "--force-device-scale-factor=1", f"--user-data-dir={profile}",
               "--host-resolver-rules=MAP * ~NOTFOUND", "--enable-logging=stderr", "--v=0",
               "--virtual-time-budget=5000", *extra, page.resolve().as_uri()]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        command.insert(1, "--no-sandbox")  # Chromium refuses to sandbox as root
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


def console_messages(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if ":CONSOLE" in line]


def external_urls(page_text: str) -> list[str]:
    return re.findall(r"""(?:src|href)\s*=\s*["']?\s*((?:https?:)?//[^"' >]+)""", page_text,
                      flags=re.IGNORECASE) + re.findall(r"url\(\s*['\"]?(https?://[^)'\"]+)",
                                                        page_text)


def probe(page: Path, profile: Path) -> dict:
    copy = page.with_name("probe.html")
    copy.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    done = run_browser(copy, profile, "--dump-dom", f"--window-size={WIDTH},1000")
    assert done.returncode == 0, done.stderr[-2000:]
    match = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, flags=re.DOTALL)
    assert match, "the probe did not run: " + done.stdout[-500:]
    return json.loads(match.group(1).replace("&amp;", "&").replace("&lt;", "<")
                      .replace("&gt;", ">"))


def smoke_report(name: str, tmp_path_factory: Any, **options: Any) -> Path:
    """The report page of study ``name`` at smoke size on the reference engine."""
    browser()
    from bagnold.report import render_report
    from bagnold.studies import run_study

    study = run_study(name, preset="smoke", out_dir=tmp_path_factory.mktemp(name),
                      engines=[], **options)
    _, page = render_report(study)
    return page


@pytest.fixture(scope="module")
def report_page(tmp_path_factory) -> Path:
    return smoke_report("chute", tmp_path_factory)


def test_page_is_offline_and_quiet(report_page: Path, tmp_path: Path) -> None:
    assert external_urls(report_page.read_text()) == []
    done = run_browser(report_page, tmp_path / "profile", "--dump-dom",
                       f"--window-size={WIDTH},1000")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "<h1>" in done.stdout
    assert console_messages(done.stderr) == []


def test_quiet_and_offline_checks_can_fail(tmp_path: Path) -> None:
    bad = tmp_path / "bad.html"
    bad.write_text('<!doctype html><html><body><img src="https://example.invalid/x.png">'
                   "<script>undefinedFunction();</script></body></html>")
    assert external_urls(bad.read_text()) == ["https://example.invalid/x.png"]
    done = run_browser(bad, tmp_path / "profile", "--dump-dom", f"--window-size={WIDTH},600")
    assert any("undefinedFunction" in m for m in console_messages(done.stderr))


def test_figures_are_visible_and_sized_and_tables_sort(report_page: Path,
                                                       tmp_path: Path) -> None:
    import matplotlib.image

    found = probe(report_page, tmp_path / "profile")
    images = found["images"]
    assert len(images) == 2  # one figure per scene of the smoke study
    for image in images:
        assert image["complete"] and image["natural"] > 0, image  # decoded
        assert image["visible"], image
        assert 600 <= image["width"] <= WIDTH and image["height"] >= 200, image

    # the screenshot, as tall as the page, is not blank where the figures are
    shot = tmp_path / "page.png"
    done = run_browser(report_page, tmp_path / "profile2", f"--screenshot={shot}",
                       f"--window-size={WIDTH},{int(found['height']) + 10}")
    assert done.returncode == 0 and shot.exists(), done.stderr[-2000:]
    pixels = matplotlib.image.imread(shot)[..., :3]
    assert pixels.shape[1] == WIDTH
    for image in images:
        x, y = int(image["x"]), int(image["y"])
        region = pixels[y:y + int(image["height"]), x:x + int(image["width"])]
        assert region.shape[0] >= 200 and region.shape[1] >= 600
        ink = np.mean(np.any(region < 0.9, axis=-1))  # fraction of non-white pixels
        assert 0.02 < ink < 0.6, (image, ink)
        # lines and text in several rows and columns, not one smudge
        assert np.count_nonzero(np.any(region < 0.5, axis=(1, 2))) > 50
        assert np.count_nonzero(np.any(region < 0.5, axis=(0, 2))) > 100
    below = pixels[int(found["height"]) - 5:]
    assert below.size == 0 or np.all(below > 0.9)  # nothing drawn past the page's end

    sorted_rows = found["sorted"]
    assert sorted_rows is not None, "no sortable table in the report"
    # the status column: the report's "ok" and four cells added by the probe
    assert sorted_rows["ascending"] == ["9", "10 m", "100", "ok", "\u2014"]
    assert sorted_rows["descending"] == ["ok", "100", "10 m", "9", "\u2014"]  # "—" last
    assert sorted_rows["aria"] == "descending"


def test_figure_labels_have_units() -> None:
    """Axis labels and legends of the report's figure, read back from matplotlib."""
    import matplotlib.pyplot as plt
    import pandas as pd

    from bagnold.report import render

    z = np.arange(0.5, 10.0)
    prof = pd.DataFrame({"z": z, "phi": np.full(z.size, 0.6), "phi_err": 0.01,
                         "vx": z, "vx_err": 0.1, "szz": 10 - z, "szz_err": 0.2})
    bulk = {"dimension": 3, "tilt_deg": 24.0,
            "bulk": {"region": {"found": True, "z_low": 3.0, "z_high": 6.0},
                     "effective_surface": {"z_top": {"value": 10.0},
                                           "mass_density": {"value": 1.1}}}}
    captured = {}
    original = plt.Figure.savefig

    def capture(self, *args, **kwargs):
        captured["figure"] = self
        return original(self, *args, **kwargs)

    plt.Figure.savefig = capture
    try:
        render._figure("scene", [("reference", prof, bulk)])
    finally:
        plt.Figure.savefig = original
    axes = captured["figure"].axes
    assert axes[0].get_ylabel() == "height z / d"
    assert "√(gd)" in axes[1].get_xlabel()
    assert "mg/d²" in axes[2].get_xlabel()
    assert "dimensionless" in axes[0].get_xlabel()
    legends = [ax.get_legend() for ax in axes if ax.get_legend() is not None]
    texts = {t.get_text() for legend in legends for t in legend.get_texts()}
    assert {"reference", "bulk region", "Eq 10"} <= texts


def offline_quiet_figures(page: Path, tmp_path: Path, min_width: int,
                          min_height: int = 250) -> dict:
    """Checks a study page as a person would see it: no external URL, no console message,
    every figure loaded, visible and at least ``min_width`` x ``min_height``; returns what
    the probe found (images, sorted columns, page height)."""
    assert external_urls(page.read_text()) == []
    found = probe(page, tmp_path / "profile")
    done = run_browser(page, tmp_path / "profile2", "--dump-dom", f"--window-size={WIDTH},1000")
    assert console_messages(done.stderr) == []
    for image in found["images"]:
        assert image["complete"] and image["natural"] > 0 and image["visible"], image
        assert image["width"] >= min_width and image["height"] >= min_height, image
    return found


@pytest.fixture(scope="module")
def tilt_page(tmp_path_factory) -> Path:
    """The main job's report (the tilt study), at smoke size on the reference engine."""
    return smoke_report("tilt", tmp_path_factory, workers=2)


def test_tilt_report_is_offline_quiet_and_its_figures_visible(tilt_page: Path,
                                                              tmp_path: Path) -> None:
    found = offline_quiet_figures(tilt_page, tmp_path, min_width=400)
    images = found["images"]
    assert len(images) >= 3  # Fig 2 of each system and the 2D hysteresis
    # the first sortable table is the verdicts table: its engine column sorts as text, the
    # probe's numbers first, "—" last
    ascending = found["sorted"]["ascending"]
    assert ascending[:3] == ["9", "10 m", "100"] and ascending[-1] == "\u2014"
    assert ascending[3:-1] == sorted(ascending[3:-1])


@pytest.fixture(scope="module")
def accuracy_page(tmp_path_factory) -> Path:
    """The accuracy study's report, at smoke size on the reference engine."""
    return smoke_report("accuracy", tmp_path_factory, workers=2)


def test_accuracy_report_is_offline_quiet_and_its_figures_visible(accuracy_page: Path,
                                                                  tmp_path: Path) -> None:
    import matplotlib.image

    found = offline_quiet_figures(accuracy_page, tmp_path, min_width=600)
    images = found["images"]
    assert len(images) == 4  # the Pareto and the convergence figure of each system
    shot = tmp_path / "page.png"
    done = run_browser(accuracy_page, tmp_path / "profile3", f"--screenshot={shot}",
                       f"--window-size={WIDTH},{int(found['height']) + 10}")
    assert done.returncode == 0 and shot.exists(), done.stderr[-2000:]
    pixels = matplotlib.image.imread(shot)[..., :3]
    for image in images:
        x, y = int(image["x"]), int(image["y"])
        region = pixels[y:y + int(image["height"]), x:x + int(image["width"])]
        ink = np.mean(np.any(region < 0.9, axis=-1))  # fraction of non-white pixels
        assert 0.02 < ink < 0.6, (image, ink)
    # the first sortable table is the recommendation: its engine column sorts as text
    ascending = found["sorted"]["ascending"]
    assert ascending[:3] == ["9", "10 m", "100"] and ascending[-1] == "\u2014"


@pytest.fixture(scope="module")
def stability_page(tmp_path_factory) -> Path:
    """The stability study's report at smoke size on the reference engine."""
    return smoke_report("stability", tmp_path_factory, workers=2)


def test_stability_report_is_offline_quiet_and_its_figures_visible(stability_page: Path,
                                                                   tmp_path: Path) -> None:
    found = offline_quiet_figures(stability_page, tmp_path, min_width=400)
    images = found["images"]
    assert len(images) == 3  # the dt_crit map, the probes, the elastic box's energy
    # the first sortable table is the verdicts table: its engine column sorts as text, the
    # probe's numbers first, "—" last
    ascending = found["sorted"]["ascending"]
    assert ascending[:3] == ["9", "10 m", "100"] and ascending[-1] == "\u2014"
    assert ascending[3:-1] == sorted(ascending[3:-1])


def test_stability_figures_label_their_axes_with_units(stability_page: Path) -> None:
    import matplotlib.pyplot as plt
    import pandas as pd

    from bagnold.report import stability as renderer

    study_dir = stability_page.parent
    captured: list = []
    original = plt.Figure.savefig

    def keep(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        captured.append(self)
        return original(self, *args, **kwargs)

    plt.Figure.savefig = keep
    try:
        renderer.map_figure(pd.read_csv(study_dir / "boundaries.csv"))
        renderer.energy_figure(pd.read_csv(study_dir / "energy.csv"), [])
    finally:
        plt.Figure.savefig = original
    map_axes = [ax for ax in captured[0].axes if ax.get_visible() and ax.get_xlabel()]
    assert map_axes and all(ax.get_xlabel() == "k_n / (mg/d)" and "√(d/g)" in ax.get_ylabel()
                            for ax in map_axes)
    legend_texts = {t.get_text() for ax in captured[0].axes if ax.get_legend()
                    for t in ax.get_legend().get_texts()}
    assert {"theory: pair", "measured: reference"} <= legend_texts
    energy_axis = captured[1].axes[0]
    assert "√(d/g)" in energy_axis.get_xlabel() and "E_kin" in energy_axis.get_ylabel()
