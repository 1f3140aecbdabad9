"""A suite's results as a terminal table, JUnit XML (one testcase per case) and JSON."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

from bagnold.check.suite import SuiteResult


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def table(result: SuiteResult) -> str:
    head = (f"bagnold check --engine {result.engine} --suite {result.suite}: "
            f"{result.engine_version or 'version unknown'}"
            + (f" ({result.executable})" if result.executable else ""))
    rows = [("case", "measured", "expected", "|diff|", "tolerance", "from paper", "")]
    for r in result.results:
        rows.append((r.name, _num(r.measured), _num(r.expected), _num(r.difference),
                     _num(r.tolerance), _num(r.deviation_from_paper),
                     "ok" if r.passed else "FAIL"))
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    lines = [head, ""]
    for n, row in enumerate(rows):
        lines.append("  ".join(cell.ljust(widths[k]) if k == 0 else cell.rjust(widths[k])
                               for k, cell in enumerate(row)))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    failed = [r for r in result.results if not r.passed]
    lines.append("")
    lines.append("'from paper': |measured - the paper's law| (the engine's documented "
                 "deviations; shown, not a failure)")
    for r in failed:
        lines.append("FAIL " + r.message())
    lines.append(f"{len(result.results) - len(failed)} of {len(result.results)} cases passed "
                 f"in {result.seconds:.1f} s")
    return "\n".join(lines)


def write_junit(result: SuiteResult, path: str | Path) -> None:
    failures = sum(1 for r in result.results if not r.passed and r.error is None)
    errors = sum(1 for r in result.results if r.error is not None)
    suite = ET.Element("testsuite", name=f"bagnold-check-{result.engine}-{result.suite}",
                       tests=str(len(result.results)), failures=str(failures),
                       errors=str(errors), time=f"{result.seconds:.3f}")
    props = ET.SubElement(suite, "properties")
    for key, value in (("engine", result.engine), ("engine_version", result.engine_version),
                       ("executable", result.executable)):
        ET.SubElement(props, "property", name=key, value=str(value))
    for r in result.results:
        case = ET.SubElement(suite, "testcase", classname=f"bagnold.check.{result.engine}",
                             name=r.name)
        out = ET.SubElement(case, "system-out")
        out.text = (f"expected={r.expected!r} measured={r.measured!r} "
                    f"tolerance={r.tolerance!r} deviation_from_paper="
                    f"{r.deviation_from_paper!r} basis: {r.tolerance_basis}")
        if r.error is not None:
            ET.SubElement(case, "error", message=r.error).text = r.error
        elif not r.passed:
            ET.SubElement(case, "failure", message=r.message(),
                          type="ToleranceExceeded").text = (
                f"expected {r.expected!r}\nmeasured {r.measured!r}\n"
                f"tolerance {r.tolerance!r}\n{r.tolerance_basis}")
    ET.ElementTree(suite).write(path, encoding="utf-8", xml_declaration=True)


def write_json(result: SuiteResult, path: str | Path) -> None:
    Path(path).write_text(json.dumps(result.to_dict(), indent=2, default=float) + "\n")
