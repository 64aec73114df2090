"""Command line: `[torchrun --nproc_per_node=K] python -m dextacwam_ros.train --run-dir RUN [options]`.

A recipe builds the stage (StageSpec, model, batch source, norm stats) from the options; the engine
runs it. `--recipe` is "synthetic" (built in), "package.module:function" or "path/to/file.py:function";
the function is called as fn(opts: TrainOptions, dist: DistInfo) -> Recipe.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch

from dextacwam_ros.train.distributed import DistInfo, init_distributed, shutdown
from dextacwam_ros.train.engine import BatchSource, StageSpec, run_stage
from dextacwam_ros.train.errors import TrainConfigError

log = logging.getLogger(__name__)


@dataclass
class TrainOptions:
    """Options every recipe sees (the command line)."""

    run_dir: str
    recipe: str = "synthetic"
    config: str = "micro"
    stage: int = 2
    steps: int = 100
    batch_size: int = 2  # per rank
    checkpoint_every: int = 50
    log_every: int = 10
    seed: int = 0
    precision: str = "auto"
    resume: str = "auto"  # auto | true | false
    lr: float | None = None
    gradient_checkpointing: bool = False
    threads: int = 0  # torch.set_num_threads; 0 = leave as is
    no_progress_bar: bool = False


@dataclass
class Recipe:
    """What a recipe returns: everything run_stage needs."""

    spec: StageSpec
    model: torch.nn.Module
    batches: BatchSource
    stats: Any = None


def parse_args(argv: Sequence[str] | None = None) -> TrainOptions:
    ap = argparse.ArgumentParser(prog="python -m dextacwam_ros.train", description=__doc__.splitlines()[0])
    for f in fields(TrainOptions):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            ap.add_argument(flag, action="store_true")
        elif f.name == "run_dir":
            ap.add_argument(flag, required=True)
        else:
            kind = {"int": int, "float | None": float, "str": str}.get(str(f.type), str)
            ap.add_argument(flag, type=kind, default=f.default)
    ns = ap.parse_args(argv)
    opts = TrainOptions(**vars(ns))
    if opts.resume not in ("auto", "true", "false"):
        raise TrainConfigError(f"--resume {opts.resume!r}; expected auto, true or false")
    return opts


def load_recipe(name: str) -> Callable[[TrainOptions, DistInfo], Recipe]:
    """'synthetic', 'pkg.module:function' or 'file.py:function' -> the recipe function."""
    if name == "synthetic":
        name = "dextacwam_ros.train.synthetic:recipe"
    mod_name, sep, fn_name = name.rpartition(":")
    if not sep:
        raise TrainConfigError(f"--recipe {name!r}: expected 'module:function' or 'file.py:function'")
    if mod_name.endswith(".py"):
        path = Path(mod_name)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        if spec is None or spec.loader is None or not path.is_file():
            raise TrainConfigError(f"--recipe {name!r}: cannot load {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[path.stem] = module
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(mod_name)
    fn = getattr(module, fn_name, None)
    if not callable(fn):
        raise TrainConfigError(f"--recipe {name!r}: {mod_name} has no function {fn_name!r}")
    return fn  # type: ignore[no-any-return]


def main(argv: Sequence[str] | None = None) -> int:
    opts = parse_args(argv)
    dist = init_distributed()
    logging.basicConfig(
        level=logging.INFO if dist.is_main else logging.WARNING,
        format=f"%(asctime)s [rank {dist.rank}] %(name)s: %(message)s",
    )
    if opts.threads:
        torch.set_num_threads(opts.threads)
    if dist.device.type == "cpu":
        torch.set_flush_denormal(True)  # tiny late-training gradients go denormal: very slow on CPU
    try:
        rec = load_recipe(opts.recipe)(opts, dist)
        resume: bool | str = {"auto": "auto", "true": True, "false": False}[opts.resume]
        result = run_stage(
            rec.spec, rec.model, rec.batches, opts.run_dir, stats=rec.stats, resume=resume,  # type: ignore[arg-type]
            dist=dist, progress_bar=not opts.no_progress_bar,
        )
        if dist.is_main:
            out = asdict(result)
            out["checkpoint"] = str(result.checkpoint) if result.checkpoint else None
            out["trainable"] = len(result.trainable)
            print(json.dumps({"result": out, "options": asdict(opts)}, sort_keys=True))
    finally:
        shutdown(dist)
    return 0
