"""DDP as a thin layer: torchrun's environment -> process group, device, DDP wrap, sharding, reductions.

`torchrun --nproc_per_node=K -m dextacwam_ros.train ...` sets RANK / WORLD_SIZE / LOCAL_RANK (and
MASTER_ADDR / MASTER_PORT); without them everything here is a no-op single process.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from dextacwam_ros.train.errors import DistributedError

_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the job; world_size 1 and backend None for a single process."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")  # noqa: RUF009 - torch.device is immutable
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.backend is not None


def init_distributed(device: str | torch.device | None = None) -> DistInfo:
    """Read the torchrun variables; init the process group (nccl with CUDA, else gloo) when present.

    device: None -> cuda:LOCAL_RANK when CUDA is available, else cpu.
    """
    present = [k for k in _ENV if k in os.environ]
    if not present:
        dev = torch.device(device) if device is not None else _default_device(0)
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        return DistInfo(device=dev)
    if len(present) != len(_ENV):
        missing = sorted(set(_ENV) - set(present))
        raise DistributedError(f"torchrun environment incomplete: {present} set, {missing} missing")
    try:
        rank, world, local = (int(os.environ[k]) for k in _ENV)
    except ValueError:
        raise DistributedError(f"torchrun environment not integers: {[os.environ[k] for k in _ENV]}") from None
    if not 0 <= rank < world or not 0 <= local < world:
        raise DistributedError(f"RANK={rank} LOCAL_RANK={local} outside WORLD_SIZE={world}")
    dev = torch.device(device) if device is not None else _default_device(local)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if not dist.is_initialized():
        device_id = dev if dev.type == "cuda" else None
        dist.init_process_group(backend=backend, rank=rank, world_size=world, device_id=device_id)
    return DistInfo(rank=rank, world_size=world, local_rank=local, device=dev, backend=backend)


def _default_device(local_rank: int) -> torch.device:
    return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")


def shutdown(info: DistInfo) -> None:
    """Destroy the process group (if this module's init created one)."""
    if info.distributed and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(module: nn.Module, info: DistInfo, find_unused_parameters: bool = False) -> nn.Module:
    """DDP-wrap for world_size > 1, else return the module unchanged.

    Frozen parameters (requires_grad False) are ignored by DDP by themselves; find_unused_parameters is
    only needed when a TRAINABLE parameter gets no gradient in some step (it costs a graph walk per step).
    """
    if not info.distributed:
        return module
    ids = [info.device.index] if info.device.type == "cuda" else None
    return DistributedDataParallel(module, device_ids=ids, find_unused_parameters=find_unused_parameters)


def barrier(info: DistInfo) -> None:
    if info.distributed:
        dist.barrier()


def all_reduce_mean(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Mean of each scalar over ranks (every rank must call this with the same keys)."""
    if not info.distributed or not values:
        return dict(values)
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=_comm_device(info))
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    t /= info.world_size
    return dict(zip(keys, t.tolist(), strict=True))


def all_gather_tensors(tensors: dict[str, torch.Tensor], info: DistInfo) -> list[dict[str, torch.Tensor]]:
    """Every rank's copy of `tensors` (same keys, shapes and dtypes on all ranks), as CPU tensors by rank."""
    if not info.distributed:
        return [{k: v.detach().cpu() for k, v in tensors.items()}]
    out: list[dict[str, torch.Tensor]] = [{} for _ in range(info.world_size)]
    dev = _comm_device(info)
    for k in sorted(tensors):
        src = tensors[k].detach().to(dev).contiguous()
        parts = [torch.empty_like(src) for _ in range(info.world_size)]
        dist.all_gather(parts, src)
        for r, t in enumerate(parts):
            out[r][k] = t.cpu()
    return out


def broadcast_flag(flag: bool, info: DistInfo) -> bool:
    """Rank 0's boolean on every rank (e.g. "the checkpoint write failed")."""
    if not info.distributed:
        return flag
    t = torch.tensor([1 if flag else 0], dtype=torch.int32, device=_comm_device(info))
    dist.broadcast(t, src=0)
    return bool(t.item())


def _comm_device(info: DistInfo) -> torch.device:
    return info.device if info.backend == "nccl" else torch.device("cpu")


def rank_sample_indices(step: int, per_rank_batch: int, rank: int, world_size: int) -> range:
    """Global sample indices rank `rank` takes at optimizer step `step` (0-based).

    Step s consumes the global indices [s*B*W, (s+1)*B*W); rank r takes the r-th block of B. So the
    ranks' batches of one step, concatenated in rank order, are the single-process batch of B*W at
    that step, and a resumed run continues at the same index.
    """
    start = (step * world_size + rank) * per_rank_batch
    return range(start, start + per_rank_batch)


def dataset_index(global_index: int, num_samples: int, seed: int = 0) -> int:
    """Map a global sample index to a dataset index: a fresh seeded permutation every epoch."""
    epoch, pos = divmod(global_index, num_samples)
    return int(_epoch_permutation(num_samples, seed, epoch)[pos])


@functools.lru_cache(maxsize=4)
def _epoch_permutation(num_samples: int, seed: int, epoch: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    return torch.randperm(num_samples, generator=g)
