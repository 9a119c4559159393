"""Data parallelism under torchrun: the same ``l2world train`` command on N processes.

Each rank builds the same model from the same seed (parameters are broadcast from rank 0 to be
sure), reads only its block of rows of every global batch (batches are a pure function of the
step, so no sampler state is exchanged: ``BatchLoader(rank=, world=)``), and after the
backward passes of all its segments the gradients are averaged over ranks in one flat
all-reduce. paper: DistributedDataParallel; here: the same
all-reduce by hand, because block recurrence runs several backward passes per step and the
model's ``loss`` is not its ``forward`` (DDP's hooks see only ``forward``). Only rank 0 writes
the run directory. Backend: gloo on CPU, nccl on CUDA.

A stop (SIGINT/SIGTERM) seen by any rank stops every rank after the same step: the flag is
all-reduced (MAX) before each step (``any_rank``), since a rank that left the loop alone
would leave the others waiting in their next all-reduce for ever.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as tdist


@dataclass
class Context:
    rank: int = 0
    world_size: int = 1
    device: torch.device | None = None  # None: the run config decides

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    def barrier(self) -> None:
        if self.active:
            tdist.barrier()

    def any_rank(self, flag: bool) -> bool:
        """True on every rank if ``flag`` is True on any (a collective: all ranks call it)."""
        if not self.active:
            return flag
        t = torch.tensor([int(flag)], device=self.device)
        tdist.all_reduce(t, op=tdist.ReduceOp.MAX)
        return bool(t.item())

    def broadcast_parameters(self, model: torch.nn.Module) -> None:
        if self.active:
            for t in list(model.parameters()) + list(model.buffers()):
                tdist.broadcast(t.data, 0)

    def average_gradients(self, params, loss: float) -> float:
        """Average the gradients of ``params`` and the scalar ``loss`` over ranks; returns the
        mean loss (the loss of the global batch, since every rank has the same share)."""
        if not self.active:
            return loss
        params = [p for p in params if p.grad is not None]
        dev = params[0].grad.device
        flat = torch.cat([p.grad.flatten() for p in params] + [torch.tensor([loss], device=dev)])
        tdist.all_reduce(flat)
        flat /= self.world_size
        i = 0
        for p in params:
            n = p.grad.numel()
            p.grad.copy_(flat[i:i + n].view_as(p.grad))
            i += n
        return float(flat[-1])

    def close(self, clean: bool = True) -> None:
        """Tear the process group down (idempotent). ``clean``: after a barrier, so that no
        rank shuts its connections while a peer still finishes the last collective (a rank
        that left early made gloo abort the other with "terminate called without an active
        exception"); on an error path no barrier, since the peers may never reach it."""
        if self.active and tdist.is_initialized():
            if clean:
                tdist.barrier()
            tdist.destroy_process_group()


def setup(device: str = "auto") -> Context:
    """A Context from torchrun's environment (WORLD_SIZE, RANK, LOCAL_RANK), or a single-process
    one when WORLD_SIZE is unset or 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Context()
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() and device != "cpu"
    if not tdist.is_initialized():
        tdist.init_process_group("nccl" if use_cuda else "gloo")
    dev = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    return Context(rank=rank, world_size=world, device=dev)
