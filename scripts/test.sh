#!/usr/bin/env bash
# Set up .venv (scripts/setup.sh), lint (ruff, rules in ruff.toml), then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# lint first: any ruff error fails the run before the suite starts
.venv/bin/ruff check .
export AMENT_PREFIX_PATH="$PWD/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# timing benchmarks (-m bench) are not part of the suite: their thresholds depend on the machine's load
# -rfER: the short summary lists failures, errors and the DDS tests that passed only on a rerun (test/conftest.py)
exec .venv/bin/python -m pytest -q -p no:cacheprovider -rfER -m "not bench" "$@" test
