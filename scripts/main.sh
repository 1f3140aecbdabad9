#!/usr/bin/env bash
# The main job: the tilt study (the paper's Figs 2 and 3: 3D Hertz tilt sweep on the reference
# engine and LAMMPS, 2D linear sweep and hysteresis on the reference engine; quick preset),
# analysed, fitted, and its report: out/tilt-quick/report.html and report.md.
# PRESET=smoke for a run of seconds; a rerun skips what is done and resumes what is not.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bagnold engines || true
bagnold study tilt --preset "${PRESET:-quick}" --out out
