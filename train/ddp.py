"""Distributed data-parallel context: ``torchrun`` environment → process group, rank facts, reductions.

``vitac train ...`` works unchanged under ``torchrun --nproc_per_node N -m vitac.cli train ...``
(or ``python -m torch.distributed.run``): when ``WORLD_SIZE > 1`` the process group is
initialised from the environment (``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE``, ``MASTER_ADDR``,
``MASTER_PORT``), with NCCL on CUDA and gloo on CPU. Rank 0 alone writes checkpoints,
TensorBoard and the progress bar; every rank trains on its own shard of each epoch's
samples and gradients are averaged by :class:`torch.nn.parallel.DistributedDataParallel`.
"""
from __future__ import annotations

import dataclasses
import datetime
import os

import torch
import torch.distributed as dist

__all__ = ["DistributedContext"]


@dataclasses.dataclass
class DistributedContext:
    """Where this process stands in the job (a single process is rank 0 of 1)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @classmethod
    def from_environment(cls, device_type: str) -> "DistributedContext":
        """Initialise the process group if launched by torchrun with ``WORLD_SIZE > 1``."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        backend = "nccl" if device_type == "cuda" else "gloo"
        if not dist.is_initialized():
            dist.init_process_group(backend=backend, timeout=datetime.timedelta(minutes=10))
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
        ctx = cls(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), local_world,
                  backend)
        if device_type == "cuda":
            torch.cuda.set_device(ctx.local_rank)
        return ctx

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def sum(self, values: list[float]) -> list[float]:
        """Element-wise sum of ``values`` over all ranks (identity on one process)."""
        if not self.enabled:
            return list(values)
        t = torch.tensor(values, dtype=torch.float64)
        if self.backend == "nccl":
            t = t.cuda()
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t.cpu().tolist()

    def broadcast_flag(self, flag: bool) -> bool:
        """Rank 0's value of ``flag`` on every rank."""
        if not self.enabled:
            return flag
        t = torch.tensor([1 if flag else 0], dtype=torch.int64)
        if self.backend == "nccl":
            t = t.cuda()
        dist.broadcast(t, 0)
        return bool(t.item())

    def close(self) -> None:
        """Leave the process group together: a barrier first, so no rank destroys it while
        another still has a gloo collective in flight (that rank then aborts at exit with
        "terminate called without an active exception")."""
        if self.enabled and dist.is_initialized():
            try:
                dist.barrier()
            finally:
                dist.destroy_process_group()
