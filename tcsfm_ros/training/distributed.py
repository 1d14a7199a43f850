"""torch.distributed plumbing: one process per device, launched by ``torchrun``.

``torchrun`` sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``;
without them the run is a single process and nothing is initialised.
"""

from dataclasses import dataclass
import os
from typing import Optional

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands in the run.

    Attributes:
        rank: global rank (0 writes logs and checkpoints).
        world_size: number of processes.
        local_rank: rank on this machine (selects the GPU).
        device: this process's device.
        initialised: a process group was created here (and must be destroyed).

    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device('cpu')
    initialised: bool = False

    @property
    def is_main(self) -> bool:
        """Return True on rank 0."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """Return True when several processes take part."""
        return self.world_size > 1


def resolve_device(device: Optional[str], local_rank: int = 0) -> torch.device:
    """Return the device: ``device`` when given, else ``cuda:<local_rank>`` if CUDA, else CPU."""
    if device:
        resolved = torch.device(device)
        if resolved.type == 'cuda' and resolved.index is None:
            resolved = torch.device('cuda', local_rank)
        return resolved
    if torch.cuda.is_available():
        return torch.device('cuda', local_rank)
    return torch.device('cpu')


def init_distributed(device: Optional[str] = None, backend: str = 'auto') -> DistributedContext:
    """Create the process group when launched by torchrun; return this process's context."""
    world_size = int(os.environ.get('WORLD_SIZE', '1'))
    rank = int(os.environ.get('RANK', '0'))
    local_rank = int(os.environ.get('LOCAL_RANK', '0'))
    resolved = resolve_device(device, local_rank)
    if world_size <= 1:
        return DistributedContext(0, 1, 0, resolved, False)
    if backend == 'auto':
        backend = 'nccl' if resolved.type == 'cuda' else 'gloo'
    if resolved.type == 'cuda':
        torch.cuda.set_device(resolved)
    initialised = False
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, rank=rank, world_size=world_size)
        initialised = True
    return DistributedContext(rank, world_size, local_rank, resolved, initialised)


def all_reduce_sum(values: torch.Tensor, context: DistributedContext) -> torch.Tensor:
    """Return the element-wise sum of ``values`` over all processes (identity when alone)."""
    if not context.distributed:
        return values
    values = values.clone()
    dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values


def broadcast_object(value, context: DistributedContext):
    """Return rank 0's ``value`` on every process."""
    if not context.distributed:
        return value
    holder = [value]
    dist.broadcast_object_list(holder, src=0)
    return holder[0]


def broadcast_buffers(module: torch.nn.Module, context: DistributedContext) -> None:
    """Give every process rank 0's buffers (BatchNorm running statistics) in place.

    DDP broadcasts them at the start of each forward, so after a step every rank holds the
    statistics of its own batch; call this before validating or finishing.
    """
    if not context.distributed:
        return
    for buffer in module.buffers():
        dist.broadcast(buffer.data, src=0)


def barrier(context: DistributedContext) -> None:
    """Wait for every process (no-op when alone)."""
    if context.distributed:
        dist.barrier()


def shutdown(context: DistributedContext) -> None:
    """Destroy the process group this module created."""
    if context.initialised and dist.is_initialized():
        dist.destroy_process_group()
