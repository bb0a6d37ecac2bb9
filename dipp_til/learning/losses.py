"""Training losses and training-time metrics of DIPP (DIPP utils/train_utils.py).

Shapes: B batch, M = 3 modes, N = 10 neighbours, A = N + 1 agents (ego first), T = 50 steps.
All trajectories are in the ego frame of the current step, metres / radians.

- `mfma_loss`: multi-future multi-agent loss: the GT-best mode (plan + prediction error at the key
  steps {9, 19, 29, 39, 49}), score cross-entropy, SmoothL1 over the 11 agents' trajectories and
  final points; total = 0.5·prediction + score.
- `imitation_loss`: SmoothL1 of a rolled-out plan (x, y, θ) against the ego's ground truth, all
  steps + final step (the planner's `plan_loss`).
- `plan_cost_term`: the planner's objective per residual dimension, averaged over the batch.

Deviation (documented): heading errors are wrapped to [-π, π) before SmoothL1 (upstream compares
raw angles, which can jump by 2π).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dipp_til.planning.kinematics import bicycle_rollout, wrap_angle
from dipp_til.types import PredictorOutput, ScenarioBatch

KEY_STEPS: tuple[int, ...] = (9, 19, 29, 39, 49)


def rollout_plans(plans: torch.Tensor, current_state: torch.Tensor) -> torch.Tensor:
    """Roll out every mode's controls from the ego's current state.

    plans: (B, M, T, 2) [a, δ]; current_state: (B, 11, 8). Returns (B, M, T, 4) [x, y, θ, v].
    """
    ego = current_state[:, None, 0, :].expand(-1, plans.shape[1], -1)
    return bicycle_rollout(plans, ego)


def neighbor_mask(ground_truth: torch.Tensor) -> torch.Tensor:
    """Element mask (B, N, T, 3) of the neighbours' ground truth: 1 where GT[:, 1:, :, :3] ≠ 0."""
    return (ground_truth[:, 1:, :, :3] != 0).to(ground_truth.dtype)


def select_best_mode(
    traj: torch.Tensor,
    predictions: torch.Tensor,
    ground_truth: torch.Tensor,
    key_steps: tuple[int, ...] = KEY_STEPS,
) -> torch.Tensor:
    """GT-best mode (B,) = argmin over modes of plan error + summed neighbour prediction error.

    traj: (B, M, T, ≥2) ego rollouts; predictions: (B, M, N, T, ≥2) (already masked);
    ground_truth: (B, A, T, ≥2). Errors are mean L2 (x, y) over `key_steps`.
    """
    k = list(key_steps)
    plan_err = torch.linalg.vector_norm(traj[:, :, k, :2] - ground_truth[:, None, 0, k, :2], dim=-1)
    pred_err = torch.linalg.vector_norm(
        predictions[:, :, :, k, :2] - ground_truth[:, None, 1:, k, :2], dim=-1
    )
    total = plan_err.mean(-1) + pred_err.mean(-1).sum(-1)
    return total.argmin(dim=-1)


def pick_mode(x: torch.Tensor, mode: torch.Tensor) -> torch.Tensor:
    """x: (B, M, ...) → (B, ...) taking mode[b] for each row."""
    return x[torch.arange(x.shape[0], device=x.device), mode.to(x.device)]


def select_mode(out: PredictorOutput, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Controls (B, T, 2) and neighbour predictions (B, N, T, 3) of mode `index` (B,)."""
    return pick_mode(out.plans, index), pick_mode(out.predictions, index)


def score_mode(out: PredictorOutput) -> torch.Tensor:
    """Mode chosen by the score head, (B,) = argmax of the logits (used in validation and test)."""
    return out.scores.argmax(dim=-1)


def trajectory_smooth_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """SmoothL1 (β = 1, mean) on (x, y, wrapped θ) over all steps plus the final step.

    pred, target: (B, T, ≥3). Returns a scalar.
    """

    def err(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return torch.cat([p[..., :2] - t[..., :2], wrap_angle(p[..., 2:3] - t[..., 2:3])], dim=-1)

    full = err(pred[..., :3], target[..., :3])
    zero = torch.zeros_like(full)
    return F.smooth_l1_loss(full, zero) + F.smooth_l1_loss(full[:, -1], zero[:, -1])


def imitation_loss(traj: torch.Tensor, gt_ego: torch.Tensor) -> torch.Tensor:
    """Plan imitation loss: traj (B, T, ≥3) [x, y, θ, ...] vs the ego's GT (B, T, ≥3). Scalar."""
    return trajectory_smooth_l1(traj, gt_ego)


def mfma_loss(
    out: PredictorOutput, batch: ScenarioBatch, traj: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Multi-future multi-agent loss. Returns (loss scalar, best_mode (B,) long).

    out: network outputs; batch: needs `current_state` and `ground_truth` (B, 11, 50, 5);
    traj: optional precomputed `rollout_plans(out.plans, batch.current_state)` (B, M, T, 4).
    """
    gt = batch.ground_truth
    if traj is None:
        traj = rollout_plans(out.plans, batch.current_state)
    predictions = out.predictions * neighbor_mask(gt)[:, None]
    with torch.no_grad():
        best = select_best_mode(traj, predictions, gt)
    score_loss = F.cross_entropy(out.scores, best)
    agents = torch.cat([pick_mode(traj, best)[:, None, :, :3], pick_mode(predictions, best)], dim=1)
    prediction_loss = sum(trajectory_smooth_l1(agents[:, i], gt[:, i]) for i in range(agents.shape[1]))
    return 0.5 * prediction_loss + score_loss, best


def plan_cost_term(cost: torch.Tensor, error_dim: int) -> torch.Tensor:
    """Planner objective Σ||w·r||² (B,) → batch mean divided by the residual dimension (383 by default)."""
    return cost.mean() / float(error_dim)


# --------------------------------------------------------------------------------------------
# Training-time metrics (DIPP's train/val planner and predictor ADE/FDE)
# --------------------------------------------------------------------------------------------
def planner_ade_fde(traj: torch.Tensor, gt_ego: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Planner ADE (mean L2 over all steps) and FDE (last step), batch means, metres.

    traj: (B, T, ≥2); gt_ego: (B, T, ≥2).
    """
    d = torch.linalg.vector_norm(traj[..., :2] - gt_ego[..., :2], dim=-1)
    return d.mean(), d[:, -1].mean()


def predictor_ade_fde(
    predictions: torch.Tensor, gt_neighbors: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Predictor ADE/FDE over neighbours valid at the first future step (GT x ≠ 0 there), metres.

    predictions: (B, N, T, ≥2); gt_neighbors: (B, N, T, ≥2). As upstream, predictions are masked
    where the GT is zero (missing), so such steps count as zero error. Zeros when none is valid.
    """
    gt = gt_neighbors[..., :2]
    pred = predictions[..., :2] * (gt != 0).to(predictions.dtype)
    d = torch.linalg.vector_norm(pred - gt, dim=-1)
    valid = (gt_neighbors[:, :, 0, 0] != 0).to(d.dtype)
    count = valid.sum().clamp(min=1.0)
    return (d.mean(-1) * valid).sum() / count, (d[..., -1] * valid).sum() / count
