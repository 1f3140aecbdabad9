"""A suite's results as a terminal table, JUnit XML (one testcase per case) and JSON."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from bagnold.check.suite import SuiteResult
from bagnold.check.user_input import PAPER_REFERENCE


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"


CONFORMANCE_GROUP_NOTE = (
    "paper conformance: your constants and dt against the paper's Table I and the accuracy "
    "study (a claim of your script, no engine run); the other cases: the engine against the "
    "oracle at your constants (passes when the engine does what your script says)")


def input_lines(source: dict[str, Any]) -> list[str]:
    """Where each constant and dt came from in the user's input (``SuiteResult.source``):
    each line of their script once, with what the check took from it."""
    lines = [f"your input: {source['file']} ({source['engine']}, {source['dimension']}D); "
             "the check runs these values:"]
    by_line: dict[tuple[str, str], list[str]] = {}
    for o in source["origins"]:
        value = o["value"]
        shown = f"{value:.10g}" if isinstance(value, float) else str(value)
        by_line.setdefault((o["source"], o["line"]), []).append(
            f"{o['key']} = {shown} ({o['engine_value']})")
    for (where, text), values in by_line.items():
        lines.append(f"  {where}: {text!r}")
        lines.append(f"      -> {'; '.join(values)}")
    lines += [f"  note: {n}" for n in source["notes"]]
    return lines


def table(result: SuiteResult) -> str:
    option = f" --input {result.source['file']}" if result.source else ""
    head = (f"bagnold check --engine {result.engine}{option} --suite {result.suite}: "
            f"{result.engine_version or 'version unknown'}"
            + (f" ({result.executable})" if result.executable else ""))
    rows = [("case", "measured", "expected", "|diff|", "tolerance", "from paper", "")]
    for r in result.results:
        rows.append((r.name, _num(r.measured), _num(r.expected), _num(r.difference),
                     _num(r.tolerance), _num(r.deviation_from_paper),
                     "ok" if r.passed else "FAIL"))
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    lines = [head, *(input_lines(result.source) if result.source else []), ""]
    for n, row in enumerate(rows):
        lines.append("  ".join(cell.ljust(widths[k]) if k == 0 else cell.rjust(widths[k])
                               for k, cell in enumerate(row)))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    failed = [r for r in result.results if not r.passed]
    lines.append("")
    if result.source:
        lines.append("'from paper': |measured - Eqs 1-7 as the paper writes them, at your "
                     "constants| (the engine's documented deviations; shown, not a failure)")
    else:
        lines.append("'from paper': |measured - the paper's law| (the engine's documented "
                     "deviations; shown, not a failure)")
    if result.source:
        lines.append(CONFORMANCE_GROUP_NOTE)
    for r in failed:
        lines.append("FAIL " + r.message())
    if result.source:
        paper = [r for r in result.results if r.reference == PAPER_REFERENCE]
        engine = [r for r in result.results if r.reference != PAPER_REFERENCE]
        conformance = (f"{sum(r.passed for r in paper)} of {len(paper)} passed" if paper
                       else "not checked (--no-paper-conformance)")
        lines.append(f"engine at your constants: {sum(r.passed for r in engine)} of "
                     f"{len(engine)} passed; paper conformance of your input: {conformance}")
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
    if result.source:
        ET.SubElement(props, "property", name="input", value=str(result.source["file"]))
        for o in result.source["origins"]:
            ET.SubElement(props, "property", name=f"input.{o['key']}",
                          value=f"{o['value']} <- {o['engine_value']} [{o['source']}: "
                                f"{o['line']!r}]")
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
