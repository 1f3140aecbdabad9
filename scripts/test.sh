#!/usr/bin/env bash
# The test suite: set-up (engines + package), lint, then pytest. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
python3 -m ruff check bagnold tests benchmarks
[ "${BAGNOLD_SKIP_ENGINES:-0}" = 1 ] || export BAGNOLD_REQUIRE_BROWSER=1  # chromium came with the engines
# --validate: the paper's numbers at reduced size (tests/validation, about a minute) run too
python3 -m pytest -q -ra --validate "$@"
python3 -m mkdocs build --strict --site-dir build/site  # API docs: warnings are errors
