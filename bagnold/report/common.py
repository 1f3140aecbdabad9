"""What every study's report shares: engine colours, number formatting, sortable tables, PNG
figures. Reads nothing and imports nothing of bagnold."""

from __future__ import annotations

import html
import io
import math
from pathlib import Path
from typing import Any

ENGINE_COLOURS = {"reference": "#222222", "lammps": "#1f77b4", "liggghts": "#2ca02c",
                  "yade": "#d62728"}

# Click a column header to sort a table.sortable by it (again: reverse). Cells sort by their
# leading number when they have one ("0.56 ± 0.01" -> 0.56), else as text; "—" sorts last.
# Inline and dependency-free: the page stays self-contained and works offline.
SORTABLE_TABLE_SCRIPT = """<script>
document.querySelectorAll("table.sortable").forEach(function (table) {
  table.querySelectorAll("thead th").forEach(function (th, column) {
    th.style.cursor = "pointer";
    th.title = "click to sort";
    th.addEventListener("click", function () {
      var ascending = th.getAttribute("aria-sort") !== "ascending";
      table.querySelectorAll("thead th").forEach(function (other) {
        other.removeAttribute("aria-sort");
      });
      th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      function key(row) {
        var text = row.cells[column] ? row.cells[column].textContent.trim() : "";
        var number = parseFloat(text.replace("\u2212", "-"));
        return {empty: text === "" || text === "\u2014", number: number, text: text};
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x.empty !== y.empty) { return x.empty ? 1 : -1; }
        var order;
        if (!isNaN(x.number) && !isNaN(y.number)) { order = x.number - y.number; }
        else { order = x.text.localeCompare(y.text); }
        return ascending ? order : -order;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
</script>"""


def sortable_table(header: list[str], rows: list[list[Any]]) -> str:
    """An HTML table that :data:`SORTABLE_TABLE_SCRIPT` sorts by any column."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f'<table class="sortable"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def fmt(value: Any, err: Any = None, digits: int = 3) -> str:
    """``value ± err`` with ``digits`` significant digits; "—" for a missing value."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if err is None or (isinstance(err, float) and not math.isfinite(err)):
        return f"{value:.{digits}g}"
    return f"{value:.{digits}g} ± {err:.2g}"


def png_bytes(fig: Any, dpi: int = 110) -> bytes:
    """A matplotlib figure as PNG bytes (closed afterwards)."""
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buffer, format="png", dpi=dpi)
    plt.close(fig)
    return buffer.getvalue()


def markdown_table(header: list[str], rows: list[list[Any]]) -> list[str]:
    """The lines of a Markdown table."""
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def table_pair(header: list[str], rows: list[list[Any]]) -> tuple[list[str], str]:
    """The same table for report.md (its lines) and report.html (sortable)."""
    return markdown_table(header, rows), sortable_table(header, rows)


def write_report(study_dir: Path, title: str, md: list[str], parts: list[str], *,
                 width: int = 1150, table_font: int = 12, image_css: str = "max-width:100%",
                 extra_css: str = "") -> tuple[Path, Path]:
    """``report.md`` from the Markdown lines and a self-contained ``report.html`` from the
    HTML parts (one style for every study's page; its sortable tables' script)."""
    md_path = Path(study_dir) / "report.md"
    md_path.write_text("\n".join(md) + "\n")
    style = (f"<style>body{{font-family:sans-serif;max-width:{width}px;margin:2em auto;"
             f"color:#222}}table{{border-collapse:collapse;font-size:{table_font}px;"
             "margin:0.5em 0}td,th{border:1px solid #ccc;padding:3px 6px}"
             f"th{{background:#f4f4f4}}img{{{image_css};vertical-align:top}}{extra_css}</style>")
    page = Path(study_dir) / "report.html"
    page.write_text("<!doctype html><html><head><meta charset='utf-8'><title>"
                    f"{html.escape(title)}</title>{style}</head><body>" + "\n".join(parts)
                    + SORTABLE_TABLE_SCRIPT + "</body></html>\n")
    return md_path, page
