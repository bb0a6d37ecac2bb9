"""A user cost term: track 80 % of the speed limit instead of the limit (README "Swapping a planner
cost term").

`--cost_module examples.cautious_speed` (from the repository root) imports this module, which registers
`cautious_speed`; the README's commands use it in place of `speed` and drop `lane_theta`:

    --cost_terms cautious_speed,acceleration,jerk,steering,steering_change,lane_xy,red_light,safety
"""

from __future__ import annotations

import torch

from dipp_til.planning.costs import SpeedTerm, register_term
from dipp_til.planning.names import REF_LINE
from dipp_til.planning.reference import speed_limit

FRACTION = 0.8  # share of the speed limit the term tracks

SWAP_TERMS = (
    "cautious_speed",
    "acceleration",
    "jerk",
    "steering",
    "steering_change",
    "lane_xy",
    "red_light",
    "safety",
)


@register_term
class CautiousSpeed(SpeedTerm):
    """r_t = v_t − 0.8·v_lim (m/s), v_t from the bicycle rollout (error_dim 50, style group)."""

    name = "cautious_speed"
    group = "style"
    head_scale = 1.0  # learned weight in the pretrained network's cost head, scale 1 (as speed)
    equal_weight = 0.5  # --cost_weights equal
    human_weight = 0.1  # --cost_weights human

    def traj_residual(self, traj: torch.Tensor, aux) -> torch.Tensor:
        return traj[..., 3] - FRACTION * speed_limit(aux[REF_LINE])[..., None]

    def traj_residual_grad(self, traj: torch.Tensor, aux):
        # d r / d v = 1 as for `speed`: the parent's Jacobian, evaluated on this residual (fast path).
        return super().traj_residual_grad(traj, aux)
