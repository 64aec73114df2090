#!/usr/bin/env bash
# Create (or reuse) .venv and install everything the stack and its tests need.
# torch first, pinned to the CPU wheel that is on disk; then the rest (requirements.txt ranges
# torch so 2.13.0 satisfies it); then this package, editable, for the console scripts.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
VPY=.venv/bin/python
stamp=.venv/.dextacwam_installed
want=$(cat requirements.txt setup.py | sha1sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  "$VPY" -m pip install -q --disable-pip-version-check --upgrade pip
  "$VPY" -m pip install -q --disable-pip-version-check torch==2.13.0
  "$VPY" -m pip install -q --disable-pip-version-check -r requirements.txt
  "$VPY" -m pip install -q --disable-pip-version-check --no-deps -e .
  echo "$want" > "$stamp"
fi
