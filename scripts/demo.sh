#!/usr/bin/env bash
# Set up .venv (scripts/setup.sh), then replay the bundled demo bag through the whole stack:
# five nodes as separate processes, a latency report printed at the end (and in out/report.json),
# the executed commands written to the rosbag2 out/demo_commands. Extra args go to dextacwam-stack.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
exec .venv/bin/python -m dextacwam_ros.bringup --bag bags/demo --report out/report.json \
  --record out/demo_commands --log-dir out/logs "$@"
