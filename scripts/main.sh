#!/usr/bin/env bash
# The main job: an example chute on the reference engine (and every installed engine), then
# its analysis. Writes out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bagnold engines || true
bagnold run examples/chute3d-quick.toml --out out/chute3d-quick
if python3 -c "import bagnold.analysis" 2>/dev/null; then
  bagnold analyze out/chute3d-quick
fi
