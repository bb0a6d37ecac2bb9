"""Speed term: r_t = v_t − v_lim (m/s), v_t from the bicycle rollout, v_lim = max of the info column."""

from __future__ import annotations

import torch

from dipp_til.planning.costs.base import EXT_V, Aux, RolloutTerm, channel_grad, step_index
from dipp_til.planning.names import CURRENT_STATE, REF_LINE
from dipp_til.planning.reference import speed_limit
from dipp_til.types import StateCol

_LIMIT = "speed.limit"  # prepared (aux-only) key


class SpeedTerm(RolloutTerm):
    name = "speed"
    group = "style"
    head_scale = 1.0
    equal_weight = 0.5
    human_weight = 0.1
    aux_names = (REF_LINE, CURRENT_STATE)
    error_dim = 50

    def prepare(self, aux: Aux) -> dict[str, torch.Tensor]:
        return {_LIMIT: speed_limit(aux[REF_LINE])}

    def traj_residual(self, traj: torch.Tensor, aux: Aux) -> torch.Tensor:
        limit = aux[_LIMIT] if _LIMIT in aux else speed_limit(aux[REF_LINE])
        return traj[..., StateCol.V] - limit[..., None]

    def traj_residual_grad(self, traj: torch.Tensor, aux: Aux):
        r = self.traj_residual(traj, aux)
        steps = step_index(traj)
        return r, steps, channel_grad(r.shape[0], r.shape[1], EXT_V, r)
