#!/usr/bin/env bash
# The main job: the chute study (the paper's 2D linear and 3D Hertz systems, quick preset) on
# the reference engine and every installed engine, analysed, and its report:
# out/chute-quick/report.html and report.md. PRESET=smoke for a run of seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bagnold engines || true
bagnold study chute --preset "${PRESET:-quick}" --out out
