"""Formats benchmarks/results.json as the Markdown table in benchmarks/RESULTS.md."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def table(path: Path) -> str:
    data = json.loads(path.read_text())
    meta = data["meta"]
    lines = [
        f"Machine: {meta['machine']}, {meta['cpu_count']} cores, Python {meta['python']}; "
        f"{meta['date']}; command `{meta['command']}`.",
        "",
        "| case | particles | steps | contacts | reference (M particle-steps/s) | "
        "LAMMPS (M particle-steps/s) | ratio | reference engine memory (MB) | "
        "reference peak RSS (MB) | LAMMPS peak RSS (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["results"]:
        lammps = f"{r['lammps_pss'] / 1e6:.2f}" if "lammps_pss" in r else "—"
        ratio = f"{r['ratio']:.2f}" if "ratio" in r else "—"
        lrss = f"{r['lammps_max_rss_mb']:.0f}" if "lammps_max_rss_mb" in r else "—"
        lines.append(
            f"| {r['case']} | {r['particles']} | {r['steps']} | {r['reference_contacts']} | "
            f"{r['reference_pss'] / 1e6:.2f} | {lammps} | {ratio} | "
            f"{r.get('reference_engine_rss_mb', float('nan')):.1f} | "
            f"{r['reference_max_rss_mb']:.0f} | {lrss} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(table(Path(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results.json")))
