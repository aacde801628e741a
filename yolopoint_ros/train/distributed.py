"""The processes of a training run under torchrun: rank, device, process group, per-rank seeds, collectives.

Without torchrun (no WORLD_SIZE in the environment) there is one process and no process group: every
function here is then the identity, so a single-process run computes exactly what it did before.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

from yolopoint_ros.errors import ConfigError
from yolopoint_ros.model.device import resolve_device

DEFAULT_TIMEOUT_S = 300.0  # a collective that waits longer than this for a lost process fails the run
# What gloo and NCCL say when a peer is gone; gloo raises a plain RuntimeError, not a torch.distributed.DistError.
LOST_PEER_MARKERS = ("Connection closed by peer", "Connection reset by peer", "NCCL", "Timed out", "timed out")


@dataclass(frozen=True)
class Processes:
    """This process's place in the run: rank (0 = the one that writes), world_size, local_rank (GPU index)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


SINGLE_PROCESS = Processes()


def from_environment() -> Processes:
    """The torchrun variables RANK, WORLD_SIZE and LOCAL_RANK (one process when they are absent)."""
    try:
        processes = Processes(*(int(os.environ.get(k, d)) for k, d in (("RANK", 0), ("WORLD_SIZE", 1),
                                                                        ("LOCAL_RANK", 0))))
    except ValueError as exc:
        raise ConfigError(f"RANK/WORLD_SIZE/LOCAL_RANK are not integers ({exc}); start the run with torchrun") from exc
    if processes.world_size < 1 or not 0 <= processes.rank < processes.world_size:
        raise ConfigError(f"rank {processes.rank} of {processes.world_size} processes: start the run with torchrun")
    return processes


def process_device(device: str, processes: Processes) -> torch.device:
    """--device for this process: with several processes 'auto' and 'cuda' mean the GPU cuda:LOCAL_RANK."""
    resolved = resolve_device(device)
    if not processes.distributed or resolved.type != "cuda":
        return resolved
    if resolved.index is not None and resolved.index != processes.local_rank:
        raise ConfigError(f"--device {device}: under torchrun every process takes the GPU of its local rank; "
                          "pass --device auto or cuda")
    if processes.local_rank >= torch.cuda.device_count():
        raise ConfigError(f"local rank {processes.local_rank} has no GPU ({torch.cuda.device_count()} visible): "
                          "start at most one process per GPU (torchrun --nproc-per-node)")
    torch.cuda.set_device(processes.local_rank)
    return torch.device("cuda", processes.local_rank)


def start(processes: Processes, device: torch.device, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
    """Join the process group torchrun set up: NCCL on CUDA, gloo on CPU. Nothing with one process."""
    if processes.distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo",
                                timeout=datetime.timedelta(seconds=timeout_s),
                                device_id=device if device.type == "cuda" else None)


def stop() -> None:
    """Leave the process group once every process is done. The barrier also lets gloo's worker threads finish
    with the last collectives: destroying the group while one of them still releases a Python tensor deadlocks."""
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def lost_peer(exc: BaseException) -> bool:
    """Whether a collective failed because another process of the run is gone (died, or unreachable)."""
    return dist.is_initialized() and (isinstance(exc, dist.DistError) or
                                      any(marker in str(exc) for marker in LOST_PEER_MARKERS))


def error_line(exc: BaseException) -> str:
    """The first line of an error without gloo's source location (`[.../pair.cc:553] `)."""
    line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return line.split("] ", 1)[1] if line.startswith("[") and "] " in line else line


def rank_seed(seed: int, rank: int) -> int:
    """The torch seed of a rank: --seed itself on rank 0 (so one process runs as it always did), a seed derived
    from (seed, rank) on the others (their descriptor sampling must not repeat rank 0's)."""
    return seed if rank == 0 else int(np.random.SeedSequence([seed, rank]).generate_state(1)[0])


def all_sum(tensor: torch.Tensor) -> torch.Tensor:
    """The sum of `tensor` over every process (in place; the tensor itself with one process)."""
    if dist.is_initialized():
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def gather(obj: object) -> list[object]:
    """`obj` of every process, by rank (a one-item list with one process)."""
    if not dist.is_initialized():
        return [obj]
    gathered: list[object] = [None] * dist.get_world_size()
    dist.all_gather_object(gathered, obj)
    return gathered


def from_main(obj: object) -> object:
    """Rank 0's `obj` on every process (what the others pass is ignored)."""
    if not dist.is_initialized():
        return obj
    holder = [obj]
    dist.broadcast_object_list(holder, src=0)
    return holder[0]
