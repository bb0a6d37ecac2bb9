"""PP-TIL losses (README "Fine-tuning", paper Algorithm 1).

- L_IL  = pretraining (MFMA) loss on the mixed batch + imitation of the final plan (SmoothL1 on x, y, θ
  over all steps + final step) + 1e-3 · plan cost / objective dim (0 for a network plan).
- L_IRL = (1/7) Σ_i |f̂_i − f_i| with f̂ the mean features of the final plans over the batch and f the
  user's class expectation; `kind="smooth_l1"` reproduces upstream's SmoothL1 (β = 1, mean).
- L_TIL = L_IL + α · L_IRL.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dipp_til.choices import IrlLoss, Method
from dipp_til.learning.losses import imitation_loss, mfma_loss, plan_cost_term
from dipp_til.planning.plan_head import PlanResult
from dipp_til.style.error import feature_distance, feature_expectation
from dipp_til.types import PredictorOutput, ScenarioBatch


def irl_loss(plan_features: torch.Tensor, expectation: torch.Tensor, kind: str = "l1") -> torch.Tensor:
    """L_IRL (scalar) between the batch-mean plan features (B, 7) and the user's expectation (7,)."""
    mean = feature_expectation(plan_features)
    target = expectation.to(mean)
    if kind == IrlLoss.L1:
        return feature_distance(mean, target)
    if kind == IrlLoss.SMOOTH_L1:
        return F.smooth_l1_loss(mean, target)
    raise ValueError(f"unknown irl loss {kind!r}; choose from {', '.join(IrlLoss)}")


def il_loss(
    out: PredictorOutput, batch: ScenarioBatch, plan: PlanResult, plan_cost_weight: float = 1e-3
) -> torch.Tensor:
    """L_IL (scalar) of the final plan (`PlanResult` of either plan head; a network plan's cost is 0)."""
    loss = mfma_loss(out, batch)[0] + imitation_loss(plan.trajectory, batch.ground_truth[:, 0])
    return loss + plan_cost_weight * plan_cost_term(plan.cost, plan.objective_dim)


def combine(method: str, l_il: torch.Tensor | None, l_irl: torch.Tensor, alpha: float) -> torch.Tensor:
    """The optimised loss for `method`: il → L_IL, irl → L_IRL, til → L_IL + α·L_IRL."""
    if method == Method.IL:
        if l_il is None:
            raise ValueError("method 'il' needs L_IL")
        return l_il
    if method == Method.IRL:
        return l_irl
    if method == Method.TIL:
        if l_il is None:
            raise ValueError("method 'til' needs L_IL")
        return l_il + alpha * l_irl
    raise ValueError(f"unknown method {method!r}; choose from {', '.join(Method)}")
