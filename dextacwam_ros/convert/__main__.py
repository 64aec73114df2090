"""python -m dextacwam_ros.convert: the same as the dextacwam-convert-checkpoint console script."""

from __future__ import annotations

from dextacwam_ros.convert.cli import main

raise SystemExit(main())
