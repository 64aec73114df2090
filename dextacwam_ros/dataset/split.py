"""Train / validation split by bag (every episode of one bag, split at gaps or not, lands on the same side)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dextacwam_ros.dataset.errors import BuildConfigError


def bag_matches(bag: str, name: str) -> bool:
    """A --val-bag entry names a bag by its path (as given or resolved) or by its file/directory name."""
    p = Path(bag)
    q = Path(name)
    return name in (bag, p.name, p.stem) or (q.exists() and q.resolve() == p.resolve())


def split_bags(
    bags: list[str], seed: int, val_fraction: float, val_bags: tuple[str, ...] | None = None, eval_only: bool = False
) -> dict[str, Any]:
    """Deterministic split of bag paths into train / val.

    Explicit: val_bags names the validation bags (each must match a bag). Else: the bags sorted by path are
    permuted with numpy's default_rng(seed); the first round(val_fraction * n) are validation (at least one when
    val_fraction > 0 and there are two or more bags; at least one bag always stays in train). eval_only: every
    bag is validation (a held-out evaluation set; its stats are then over its own episodes).
    """
    bags = sorted(bags)
    if eval_only:
        return {"rule": "eval_only", "seed": int(seed), "val_fraction": 1.0, "val_bags": None,
                "train_bags": [], "val_bags_resolved": list(bags)}
    if val_bags is not None:
        unknown = [v for v in val_bags if not any(bag_matches(b, v) for b in bags)]
        if unknown:
            raise BuildConfigError(f"val bags {unknown} match none of the input bags {[Path(b).name for b in bags]}")
        val = [b for b in bags if any(bag_matches(b, v) for v in val_bags)]
        if len(val) == len(bags):
            raise BuildConfigError("every bag is a validation bag; at least one must stay in train")
        rule = "explicit"
    else:
        n = len(bags)
        n_val = int(round(val_fraction * n))
        if val_fraction > 0 and n >= 2:
            n_val = max(n_val, 1)
        n_val = min(n_val, n - 1)
        perm = np.random.default_rng(seed).permutation(n)
        val = sorted(bags[i] for i in perm[:n_val])
        rule = "seeded"
    return {
        "rule": rule,
        "seed": int(seed),
        "val_fraction": float(val_fraction),
        "val_bags": list(val_bags) if val_bags is not None else None,
        "train_bags": [b for b in bags if b not in val],
        "val_bags_resolved": val,
    }
