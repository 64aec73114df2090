"""Where the upstream key lists and numerical fixtures are: $DEXTACWAM_UPSTREAM_DIR, else the first
`shared/upstream` beside the checkout or above it. Tests that need them skip when there is none."""

from __future__ import annotations

import os
from pathlib import Path


def upstream_dir() -> Path:
    env = os.environ.get("DEXTACWAM_UPSTREAM_DIR")
    if env:
        return Path(env)
    for parent in Path(__file__).resolve().parents:
        cand = parent / "shared" / "upstream"
        if cand.is_dir():
            return cand
    return Path(__file__).resolve().parents[2] / "shared" / "upstream"


UPSTREAM = upstream_dir()
