"""Lane-keeping terms at the odd steps 1, 3, …, 49 against the nearest reference-line row.

lane_xy: r = [x_t − x_ref (25), y_t − y_ref (25)] (m); lane_theta: r = wrap(θ_t − yaw_ref) (rad).
Each term searches its nearest rows itself (argmin: no gradient through the index); the fast path may
pass one shared search of the same rollout as aux[NEAREST_INDEX] instead (identical index).
"""

from __future__ import annotations

import torch

from dipp_til.planning.caching import constant
from dipp_til.planning.costs.base import (
    EXT_THETA,
    EXT_X,
    EXT_Y,
    NEAREST_INDEX,
    Aux,
    RolloutTerm,
    channel_grad,
    step_index,
)
from dipp_til.planning.kinematics import wrap_angle
from dipp_til.planning.names import CURRENT_STATE, REF_LINE
from dipp_til.planning.reference import gather_rows, nearest_index
from dipp_til.types import FUTURE_LEN, RefCol, StateCol

ODD_STEPS = tuple(range(1, FUTURE_LEN, 2))


def _nearest_rows(points: torch.Tensor, aux: Aux) -> torch.Tensor:
    """Ref rows (B, S, 5) nearest to points (B, S, ≥2); the search itself is not differentiated.

    Uses the fast path's shared search aux[NEAREST_INDEX] when given (same index), else searches."""
    ref_line = aux[REF_LINE]
    index = aux.get(NEAREST_INDEX)
    if index is None:
        index = nearest_index(points[..., :2].detach(), ref_line)
    return gather_rows(ref_line, index)


class LaneXYTerm(RolloutTerm):
    name = "lane_xy"
    group = "style"
    head_scale = 10.0
    equal_weight = 0.5
    human_weight = 0.5
    aux_names = (REF_LINE, CURRENT_STATE)
    error_dim = 50
    nearest_steps = ODD_STEPS

    def traj_residual(self, traj: torch.Tensor, aux: Aux) -> torch.Tensor:
        odd = traj[..., 1::2, :]
        ref = _nearest_rows(odd, aux)
        # x and y are the first two columns of both: [dx_1, dx_3, …, dy_1, dy_3, …]
        diff = odd[..., : StateCol.Y + 1] - ref[..., : RefCol.Y + 1]
        return diff.transpose(-1, -2).flatten(-2)

    def traj_residual_grad(self, traj: torch.Tensor, aux: Aux):
        r = self.traj_residual(traj, aux)
        g = _xy_grad(r.shape[1] // 2, r.dtype, r.device).expand(r.shape[0], -1, -1)
        return r, step_index(traj, 1, 2, repeats=2), g


@constant
def _xy_grad(half: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(1, 2·half, 5) d residual / d ext channels of `LaneXYTerm`: 1 on x for the first half, on y after."""
    return torch.cat(
        [
            channel_grad(1, half, EXT_X, torch.empty(0, dtype=dtype, device=device)),
            channel_grad(1, half, EXT_Y, torch.empty(0, dtype=dtype, device=device)),
        ],
        1,
    )


class LaneThetaTerm(RolloutTerm):
    name = "lane_theta"
    group = "style"
    head_scale = 100.0
    equal_weight = 5.0
    human_weight = 5.0
    aux_names = (REF_LINE, CURRENT_STATE)
    error_dim = 25
    nearest_steps = ODD_STEPS

    def traj_residual(self, traj: torch.Tensor, aux: Aux) -> torch.Tensor:
        odd = traj[..., 1::2, :]
        ref = _nearest_rows(odd, aux)
        return wrap_angle(odd[..., StateCol.THETA] - ref[..., RefCol.YAW])

    def traj_residual_grad(self, traj: torch.Tensor, aux: Aux):
        r = self.traj_residual(traj, aux)
        return r, step_index(traj, 1, 2), channel_grad(r.shape[0], r.shape[1], EXT_THETA, r)
