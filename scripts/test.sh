#!/usr/bin/env bash
# The test suite: set-up (engines + package), lint, then pytest. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
python3 -m ruff check bagnold tests benchmarks
python3 -m pytest -q -ra "$@"
