"""python -m dextacwam_ros.eval: the same as the dextacwam-eval console script."""

from __future__ import annotations

from dextacwam_ros.eval.cli import main

raise SystemExit(main())
