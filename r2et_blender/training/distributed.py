"""Training on several workers: ``torchrun --nproc-per-node N -m r2et_blender train ...``.

torch.distributed with the gloo backend (the trainer runs on the CPU; ``R2ET_DIST_BACKEND``
overrides it, e.g. ``nccl`` once the trainer moves to a GPU). The networks are wrapped in
DistributedDataParallel (:meth:`Workers.wrap`), which averages the generator's gradients over
the workers; the discriminator is called through ``Discriminator.logits`` rather than its
forward, so its gradients and batch-norm statistics are averaged here (:meth:`Workers.average`).

Same global batch: every worker draws the same global batch from the epoch's seeded Generator
(cheap: indexing into the cached windows) and trains on its share, samples ``rank, rank + N,
...`` (:meth:`Workers.shard`; the batch size must divide by N). The mean of the shards' losses is
the loss of the global batch, so one process and N processes train on the same data and differ
only by the order of float sums and the dropout masks (each worker seeds its own); the logged
losses are averaged over the workers. Checkpoints, logs and plots are written by rank 0 only; a
checkpoint does not depend on the number of workers, so a run resumes on any number of them.
Without torchrun (no ``WORLD_SIZE`` > 1) :func:`from_environment` gives :class:`OneProcess`,
which changes nothing.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch

from ..core.errors import R2ETError

_SHARDED = ("q_A", "vel_A", "vel_B", "gamma_A", "gamma_B", "phi_A", "phi_B", "height_A", "height_B", "same",
            "char_A", "char_B", "window_index")
"""The per-sample fields of :class:`.data.Batch` (``samples``, per character, is shared)."""


class OneProcess:
    """A single process: every method leaves its argument as it is."""

    rank, world = 0, 1
    is_main = True
    seed_parts: tuple[int, ...] = ()

    def check_batch(self, batch_size: int) -> None:
        pass

    def wrap(self, module):
        """The module's DistributedDataParallel wrapper; None: one process needs none."""
        return None

    def shard(self, batch):
        return batch

    def average(self, params=(), buffers=()) -> None:
        pass

    def mean(self, values: dict) -> dict:
        return values

    def any(self, flag: bool) -> bool:
        return flag

    def barrier(self) -> None:
        pass

    def close(self) -> None:
        pass


class Workers(OneProcess):
    """One of ``world`` processes started by torchrun (see the module docstring)."""

    def __init__(self) -> None:
        import torch.distributed as dist

        self.dist = dist
        dist.init_process_group(os.environ.get("R2ET_DIST_BACKEND", "gloo"))
        self.rank, self.world = dist.get_rank(), dist.get_world_size()
        self.is_main = self.rank == 0
        self.seed_parts = (self.rank,)

    def check_batch(self, batch_size: int) -> None:
        if batch_size % self.world:
            raise R2ETError(f"a batch of {batch_size} does not split over {self.world} workers; "
                            "choose a batch size that is a multiple of the number of workers")

    def wrap(self, module):
        from torch.nn.parallel import DistributedDataParallel

        return DistributedDataParallel(module, forward_sync_buffers=False)

    def shard(self, batch):
        idx = np.arange(self.rank, batch.size, self.world)
        t = torch.as_tensor(idx)
        return dataclasses.replace(batch, **{k: getattr(batch, k)[idx if isinstance(getattr(batch, k), np.ndarray)
                                                                   else t] for k in _SHARDED})

    def average(self, params=(), buffers=()) -> None:
        """Average the gradients of ``params`` and the float ``buffers`` over the workers."""
        tensors = [p.grad for p in params if p.grad is not None]
        tensors += [b for b in buffers if b.is_floating_point()]
        if not tensors:
            return
        flat = torch.cat([x.reshape(-1) for x in tensors])
        self.dist.all_reduce(flat)
        flat /= self.world
        i = 0
        for x in tensors:
            x.copy_(flat[i:i + x.numel()].view_as(x))
            i += x.numel()

    def mean(self, values: dict) -> dict:
        keys = sorted(values)
        v = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
        self.dist.all_reduce(v)
        return dict(zip(keys, (v / self.world).tolist()))

    def any(self, flag: bool) -> bool:
        v = torch.tensor([1.0 if flag else 0.0])
        self.dist.all_reduce(v, op=self.dist.ReduceOp.MAX)
        return bool(v.item() > 0)

    def barrier(self) -> None:
        self.dist.barrier()

    def close(self) -> None:
        self.dist.destroy_process_group()


def from_environment() -> OneProcess:
    """:class:`Workers` under torchrun with more than one process, else :class:`OneProcess`."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        return Workers()
    return OneProcess()
