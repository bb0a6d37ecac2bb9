"""The one training-step runner shared by pretraining and fine-tuning, plus seeding utilities.

A run is a configuration of the same step (nanoGPT-style): its initialisation, what it trains
(`Trainables`: an Adam optimiser over some parameter groups, or nothing), its batch sampler and its loss
function differ; the step does not. `StepRunner(forward)` runs

    forward() → (loss, output)   (with autograd only when something is trained)
    → skip + count when the planner's solve failed (`torch.linalg.LinAlgError`) or the loss is NaN / inf
    → backward → grad-norm clip → skip + count on a non-finite gradient → optimiser step

Every skip counts toward one abort limit: `max_bad_steps` consecutive skips raise
`TrainingDivergedError`, also when nothing is trained (fine-tuning with `--update none`). Any other
exception (a shape or dtype bug, a bad value) propagates. Under DDP the ranks agree on skipping (one
all-reduce of a flag) so that no rank waits in a gradient all-reduce alone.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
import torch
import torch.distributed as dist

log = logging.getLogger(__name__)
T = TypeVar("T")

# The only exceptions a training step survives: the planner's linear solve failed (singular system).
SOLVER_ERRORS: tuple[type[BaseException], ...] = (torch.linalg.LinAlgError,)


class TrainingDivergedError(RuntimeError):
    """Raised after too many consecutive skipped steps (solver failures, non-finite losses or gradients)."""


def derive_seed(seed: int, *parts: int) -> int:
    """A deterministic 63-bit seed from a base seed and integer parts (e.g. epoch, rank)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, *[int(p) for p in parts]])
    return int(rng.integers(0, 2**63 - 1))


def seed_everything(seed: int) -> None:
    """Seed Python's `random`, NumPy's legacy global RNG and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def solve_or_none(forward: Callable[[], tuple[torch.Tensor, T]]) -> tuple[torch.Tensor | None, T | None]:
    """`forward()`, or (None, None) when the planner's solve failed (logged); other errors propagate."""
    try:
        return forward()
    except SOLVER_ERRORS as exc:
        log.warning("planner solve failed: %s", exc)
        return None, None


@dataclass
class StepResult(Generic[T]):
    """Outcome of one step. ok: the step counted as good (and the optimiser stepped, if any);
    loss: the scalar loss (nan when skipped); grad_norm: pre-clip norm (nan when nothing was trained
    or skipped); output: what the forward returned besides the loss (None when it failed)."""

    ok: bool
    loss: float
    grad_norm: float
    reason: str = ""
    output: T | None = None


class StepRunner:
    """The guarded training step (see the module docstring).

    optimizer: any torch optimizer, or None when nothing is trained (the forward then runs without
    autograd; failures are still counted); parameters: the parameters to clip (usually all trainable
    ones); grad_clip: max total grad norm (≤ 0 disables clipping); max_bad_steps: consecutive skips
    tolerated before `TrainingDivergedError`. Counters: `skipped` (total), `consecutive_bad`, `steps`
    (optimiser steps taken).
    """

    def __init__(
        self,
        optimizer: torch.optim.Optimizer | None,
        parameters: Iterable[torch.nn.Parameter] = (),
        grad_clip: float = 5.0,
        max_bad_steps: int = 10,
    ) -> None:
        if max_bad_steps < 1:
            raise ValueError(f"max_bad_steps must be >= 1, got {max_bad_steps}")
        self.optimizer = optimizer
        self.parameters = [p for p in parameters if p.requires_grad]
        self.grad_clip = grad_clip
        self.max_bad_steps = max_bad_steps
        self.skipped = 0
        self.consecutive_bad = 0
        self.steps = 0

    @property
    def trains(self) -> bool:
        return self.optimizer is not None

    def __call__(self, forward: Callable[[], tuple[torch.Tensor, T]]) -> StepResult[T]:
        """One step: `forward()` returns (scalar loss with a graph, anything to hand back)."""
        with torch.set_grad_enabled(self.trains):
            loss, output = solve_or_none(forward)
        finite = loss is not None and bool(torch.isfinite(loss.detach()).all())
        if not _all_ranks_agree(finite, loss):
            return self._skip("non-finite loss" if loss is not None else "forward failed", output)
        if self.optimizer is None:
            self.consecutive_bad = 0
            return StepResult(True, float(loss.detach()), float("nan"), output=output)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = self._clip()
        if not _all_ranks_agree(math.isfinite(grad_norm), loss):
            self.optimizer.zero_grad(set_to_none=True)
            return self._skip("non-finite gradient", output)
        self.optimizer.step()
        self.consecutive_bad = 0
        self.steps += 1
        return StepResult(True, float(loss.detach()), grad_norm, output=output)

    def _clip(self) -> float:
        if self.grad_clip > 0:
            return float(torch.nn.utils.clip_grad_norm_(self.parameters, self.grad_clip))
        grads = [p.grad.detach().norm() for p in self.parameters if p.grad is not None]
        return float(torch.stack(grads).norm()) if grads else 0.0

    def _skip(self, reason: str, output: T | None) -> StepResult[T]:
        self.skipped += 1
        self.consecutive_bad += 1
        log.warning(
            "skipping step (%s); %d consecutive, %d total", reason, self.consecutive_bad, self.skipped
        )
        if self.consecutive_bad >= self.max_bad_steps:
            raise TrainingDivergedError(
                f"training aborted: {self.consecutive_bad} consecutive bad steps (last: {reason}); "
                f"{self.skipped} skipped in total. Lower the learning rate or check the data."
            )
        return StepResult(False, float("nan"), float("nan"), reason, output)

    def state_dict(self) -> dict[str, int]:
        return {"skipped": self.skipped, "consecutive_bad": self.consecutive_bad, "steps": self.steps}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.skipped = int(state.get("skipped", 0))
        self.consecutive_bad = int(state.get("consecutive_bad", 0))
        self.steps = int(state.get("steps", 0))


@dataclass
class Trainables:
    """What a run trains: the optimiser and its LR schedule (both None when nothing is trained) and the
    step runner (always present, so that skips are counted whatever is trained)."""

    optimizer: torch.optim.Optimizer | None
    scheduler: torch.optim.lr_scheduler.StepLR | None
    runner: StepRunner


def make_trainables(
    params: Iterable[Any],
    lr: float,
    grad_clip: float,
    max_bad_steps: int,
    lr_step: int,
    lr_gamma: float,
) -> Trainables:
    """Adam over `params` (parameters or param-group dicts; empty: nothing trained) with learning rate
    `lr` (a group's own "lr" wins), ×`lr_gamma` every `lr_step` scheduler steps, and its `StepRunner`."""
    params = list(params)
    if not params:
        return Trainables(None, None, StepRunner(None, (), grad_clip, max_bad_steps))
    optimizer = torch.optim.Adam(params, lr=lr)
    trained = [p for g in optimizer.param_groups for p in g["params"]]
    return Trainables(
        optimizer,
        torch.optim.lr_scheduler.StepLR(optimizer, lr_step, lr_gamma),
        StepRunner(optimizer, trained, grad_clip, max_bad_steps),
    )


def _all_ranks_agree(ok: bool, ref: torch.Tensor | None) -> bool:
    """True iff `ok` holds on every rank (no-op without an initialised process group)."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return ok
    device = ref.device if ref is not None else torch.device("cpu")
    if dist.get_backend() == "nccl" and device.type != "cuda":
        device = torch.device("cuda", torch.cuda.current_device())
    flag = torch.tensor([0.0 if ok else 1.0], device=device)
    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
    return bool(flag.item() == 0.0)


class RunningMeans:
    """Running means of named scalars (e.g. losses and ADE/FDE over an epoch), weighted by batch size."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, float] = {}

    def add(self, values: dict[str, float], weight: float = 1.0) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + float(v) * weight
            self.counts[k] = self.counts.get(k, 0.0) + weight

    def means(self) -> dict[str, float]:
        return {k: self.sums[k] / self.counts[k] for k in self.sums if self.counts[k] > 0}
