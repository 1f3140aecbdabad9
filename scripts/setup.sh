#!/usr/bin/env bash
# One-time set-up on a fresh Debian machine: the real DEM engines (Debian packages) and
# bagnold itself (editable, with its compiled reference engine). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ "${BAGNOLD_SKIP_ENGINES:-0}" != "1" ]; then
  missing=()
  command -v lmp >/dev/null 2>&1 || missing+=(lammps)
  command -v liggghts >/dev/null 2>&1 || missing+=(liggghts)
  command -v yade >/dev/null 2>&1 || missing+=(yade)
  command -v chromium >/dev/null 2>&1 || missing+=(chromium)  # the report's browser test
  if [ ${#missing[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "setup: installing engines: ${missing[*]}"
    installed=0
    for attempt in 1 2; do
      if $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y \
          -qq "${missing[@]}" openmpi-bin >/dev/null; then
        installed=1; break
      fi
      echo "setup: apt-get failed (attempt $attempt)" >&2; sleep 10
    done
    # Without them the cross-engine tests skip, each saying which engine is missing (CI sets
    # BAGNOLD_REQUIRE_ENGINES=1, so there they fail).
    [ "$installed" = 1 ] || echo "setup: WARNING: could not install ${missing[*]}" >&2
  fi
fi

PYTHON=${PYTHON:-python3}
"$PYTHON" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
"$PYTHON" -m pip install -q -e ".[test,docs]"
# OVITO's Python module (a large wheel) lets the export tests read the extxyz back as OVITO
# users do; without it those tests skip, saying so
"$PYTHON" -m pip install -q "ovito>=3.10" >/dev/null 2>&1 \
  || echo "setup: ovito not installable here: the OVITO read-back tests will skip" >&2
"$PYTHON" -c "import bagnold.reference_engine._core as c; print('setup: reference engine built, OpenMP:', c.openmp)"
