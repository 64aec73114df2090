"""`python -m dextacwam_ros.train` (or under torchrun): see dextacwam_ros.train.cli."""

from __future__ import annotations

import sys

from dextacwam_ros.train.cli import main

if __name__ == "__main__":
    sys.exit(main())
