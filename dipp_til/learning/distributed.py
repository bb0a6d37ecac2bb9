"""PyTorch DDP helpers: setup from torchrun's environment, samplers, reductions.

`torchrun --nproc_per_node=K train_pretrain.py ...` sets RANK / LOCAL_RANK / WORLD_SIZE /
MASTER_ADDR / MASTER_PORT; `setup_distributed` reads them (gloo on CPU, nccl on CUDA). Without
them everything degrades to a single process (world size 1) and no process group is created.
Rank 0 alone logs to files and writes checkpoints (`DistInfo.is_main`).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import Dataset, DistributedSampler

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistInfo:
    """rank / local_rank / world_size of this process and the torch device it trains on."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def setup_distributed(device: str = "cpu") -> DistInfo:
    """Initialise the process group when launched by torchrun (WORLD_SIZE > 1), else single process.

    device: "cpu", "cuda" or "cuda:i"; under DDP on CUDA each rank uses cuda:LOCAL_RANK.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError(f"--device {device} requested but CUDA is not available")
        if world > 1:
            dev = torch.device("cuda", local_rank)
        torch.cuda.set_device(dev)
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, rank=rank, world_size=world)
        log.info("DDP initialised: rank %d/%d (%s, %s)", rank, world, backend, dev)
    return DistInfo(rank=rank, local_rank=local_rank, world_size=world, device=dev)


def teardown_distributed() -> None:
    """Destroy the process group if one was created."""
    if dist.is_available() and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def wrap_model(model: torch.nn.Module, info: DistInfo) -> torch.nn.Module:
    """DDP-wrap `model` under a process group; the model itself otherwise.

    Every parameter reaches the loss (the stage without planner adds `0 · cost_weights`), so DDP runs
    without the unused-parameter search (which costs an extra graph traversal and warns on every step)."""
    if not info.distributed:
        return model
    ids = [info.device.index] if info.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids, find_unused_parameters=False)


def make_sampler(dataset: Dataset, info: DistInfo, seed: int, shuffle: bool) -> DistributedSampler:
    """A DistributedSampler (also for one process): its order depends only on (seed, epoch) via
    `set_epoch`, so a resumed run sees the same batches as an uninterrupted one."""
    return DistributedSampler(
        dataset, num_replicas=info.world_size, rank=info.rank, shuffle=shuffle, seed=seed, drop_last=False
    )


def reduce_sums(sums: dict[str, float], counts: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Global means of per-rank weighted sums (`RunningMeans.sums/counts`); local means without DDP."""
    keys = sorted(sums)
    if info.distributed and keys:
        t = torch.tensor(
            [[sums[k], counts[k]] for k in keys],
            dtype=torch.float64,
            device=info.device if info.device.type == "cuda" else "cpu",
        )
        dist.all_reduce(t)
        sums = {k: float(t[i, 0]) for i, k in enumerate(keys)}
        counts = {k: float(t[i, 1]) for i, k in enumerate(keys)}
    return {k: sums[k] / counts[k] for k in keys if counts[k] > 0}
