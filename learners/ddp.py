"""Data-parallel training under ``torchrun`` (CPU, gloo).

``torchrun --nproc-per-node K .venv/bin/loco learn ...`` sets ``WORLD_SIZE``, ``RANK`` and
``LOCAL_RANK``; :func:`init` then joins the process group. Each rank samples from its own shard of
the training trajectories (``OfflineDataset.replay_buffer(rank=, world_size=)``), gradients are
averaged by :class:`torch.nn.parallel.DistributedDataParallel`, and only rank 0 writes files.

Models expose ``loss(...)`` rather than ``forward``; DDP only synchronises gradients of calls that go
through ``forward``, so training wraps ``model`` in :class:`LossModule`, whose ``forward`` *is* the
loss.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn


@dataclass(frozen=True)
class DistContext:
    """Where this process sits in the job."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the only one that writes checkpoints, CSVs and progress bars."""
        return self.rank == 0


def from_env() -> DistContext:
    """The context described by torchrun's environment variables (single process if absent)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", os.environ.get("LOCAL_RANK", "0")))
    return DistContext(rank=rank, world_size=world, local_rank=int(os.environ.get("LOCAL_RANK", "0")))


def init() -> DistContext:
    """Join the gloo process group if launched by torchrun; no-op otherwise."""
    ctx = from_env()
    if ctx.enabled and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("gloo")
    return ctx


def shutdown(ctx: DistContext) -> None:
    """Leave the process group (after a final barrier)."""
    if ctx.enabled and torch.distributed.is_initialized():
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()


def barrier(ctx: DistContext) -> None:
    if ctx.enabled and torch.distributed.is_initialized():
        torch.distributed.barrier()


def all_reduce_mean(ctx: DistContext, value: float) -> float:
    """Mean of a float over ranks (identity without DDP)."""
    if not ctx.enabled:
        return value
    t = torch.tensor([value], dtype=torch.float64)
    torch.distributed.all_reduce(t)
    return float(t.item()) / ctx.world_size


def broadcast_flag(ctx: DistContext, flag: bool) -> bool:
    """Rank 0's boolean, on every rank."""
    if not ctx.enabled:
        return flag
    t = torch.tensor([1 if flag else 0], dtype=torch.int64)
    torch.distributed.broadcast(t, 0)
    return bool(t.item())


class LossModule(nn.Module):
    """``forward(batch) = loss_fn(model, batch)``: makes a model's loss DDP-visible."""

    def __init__(self, model: nn.Module, loss_fn: Callable[[nn.Module, Any], Tensor]) -> None:
        super().__init__()
        self.model = model
        self.loss_fn = loss_fn

    def forward(self, batch: Any) -> Tensor:
        return self.loss_fn(self.model, batch)


def wrap(ctx: DistContext, module: LossModule) -> nn.Module:
    """DistributedDataParallel around ``module`` under torchrun, else the module itself."""
    if not ctx.enabled:
        return module
    # every model's loss touches all of its parameters, so no unused-parameter search is needed
    return nn.parallel.DistributedDataParallel(module, find_unused_parameters=False)


__all__ = ["DistContext", "LossModule", "all_reduce_mean", "barrier", "broadcast_flag", "from_env", "init",
           "shutdown", "wrap"]
