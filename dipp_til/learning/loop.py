"""The one optimisation step shared by pretraining and fine-tuning, plus seeding utilities.

The caller runs the forward pass and builds the loss; `OptimStep` does the rest:
NaN/inf guard (skip + count; abort after `max_bad_steps` consecutive failures with
`TrainingDivergedError`) → backward → grad-norm clip → optimizer step. Under DDP the ranks agree
on skipping (one all-reduce of a flag) so that no rank waits in a gradient all-reduce alone.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

log = logging.getLogger(__name__)


class TrainingDivergedError(RuntimeError):
    """Raised after too many consecutive non-finite (NaN/inf) losses, gradients or solver failures."""


def derive_seed(seed: int, *parts: int) -> int:
    """A deterministic 63-bit seed from a base seed and integer parts (e.g. epoch, rank)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, *[int(p) for p in parts]])
    return int(rng.integers(0, 2**63 - 1))


def seed_everything(seed: int) -> None:
    """Seed Python's `random`, NumPy's legacy global RNG and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@dataclass
class StepResult:
    """Outcome of one `OptimStep` call. loss: the scalar loss (nan when skipped); grad_norm: pre-clip norm."""

    ok: bool
    loss: float
    grad_norm: float
    reason: str = ""


class OptimStep:
    """Guarded optimisation step.

    optimizer: any torch optimizer; parameters: the parameters to clip (usually all trainable ones);
    grad_clip: max total grad norm (≤ 0 disables clipping); max_bad_steps: consecutive failures
    tolerated before `TrainingDivergedError`. Counters: `skipped` (total), `consecutive_bad`.
    """

    def __init__(
        self,
        optimizer: torch.optim.Optimizer,
        parameters: Iterable[torch.nn.Parameter],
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

    def __call__(self, loss: torch.Tensor | None) -> StepResult:
        """One step on `loss` (scalar with a graph); `None` means the forward failed (solver error)."""
        finite = loss is not None and bool(torch.isfinite(loss.detach()).all())
        if not _all_ranks_agree(finite, loss):
            return self._skip("non-finite loss" if loss is not None else "forward failed")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = self._clip()
        if not _all_ranks_agree(math.isfinite(grad_norm), loss):
            self.optimizer.zero_grad(set_to_none=True)
            return self._skip("non-finite gradient")
        self.optimizer.step()
        self.consecutive_bad = 0
        self.steps += 1
        return StepResult(True, float(loss.detach()), grad_norm)

    def _clip(self) -> float:
        if self.grad_clip > 0:
            return float(torch.nn.utils.clip_grad_norm_(self.parameters, self.grad_clip))
        grads = [p.grad.detach().norm() for p in self.parameters if p.grad is not None]
        return float(torch.stack(grads).norm()) if grads else 0.0

    def _skip(self, reason: str) -> StepResult:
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
        return StepResult(False, float("nan"), float("nan"), reason)

    def state_dict(self) -> dict[str, int]:
        return {"skipped": self.skipped, "consecutive_bad": self.consecutive_bad, "steps": self.steps}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.skipped = int(state.get("skipped", 0))
        self.consecutive_bad = int(state.get("consecutive_bad", 0))
        self.steps = int(state.get("steps", 0))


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
