"""torchrun / DistributedDataParallel plumbing: gloo on CPU, nccl on GPU, rank 0 writes files."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from kosnet.errors import field_error
from kosnet.train.config import TrainConfigError

__all__ = ["DistInfo", "init_distributed", "all_reduce_mean"]


@dataclass(frozen=True)
class DistInfo:
    """The process's place in the DDP world.

    Attributes:
        rank, world_size, local_rank: from torchrun's environment (0, 1, 0 without it).
        device: the device this process trains on.
        owns_group: True when :func:`init_distributed` created the process group (and so should
            destroy it).
    """

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    owns_group: bool

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str = "auto") -> DistInfo:
    """Join the torchrun process group when there is one.

    Uses an existing group if the caller made one; otherwise, when ``WORLD_SIZE`` > 1, initialises
    one from torchrun's environment (``env://``) with nccl for CUDA and gloo for CPU.

    Args:
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
    """
    if device == "cuda" and not torch.cuda.is_available():
        raise field_error(TrainConfigError, "device", "a machine with CUDA for 'cuda'", "no CUDA device")
    use_cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    owns = False
    if dist.is_available() and not dist.is_initialized() and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        dist.init_process_group(backend="nccl" if use_cuda else "gloo", init_method="env://")
        owns = True
    if dist.is_available() and dist.is_initialized():
        rank, world = dist.get_rank(), dist.get_world_size()
    else:
        rank, world = 0, 1
    if use_cuda:
        torch.cuda.set_device(local_rank)
        dev = torch.device("cuda", local_rank)
    else:
        dev = torch.device("cpu")
    return DistInfo(rank=rank, world_size=world, local_rank=local_rank, device=dev, owns_group=owns)


def all_reduce_mean(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of a small tensor over all ranks (identity in a single process)."""
    if not info.distributed:
        return values
    values = values.clone()
    dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values / info.world_size
