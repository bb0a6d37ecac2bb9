"""Red-light term: r_t = s_t − (stop − 3 m) where s_t > stop − 3 m and a red stop lies ahead, else 0.

s_t = dt·Σ_{k≤t} v_k is the travelled distance (m); `stop` is the arc length from the ego's own
nearest ref-line row to the first red-light row at or ahead of it (`reference.red_light_stop`;
upstream assumes the ego sits at row 200, README "Deviations from upstream").
"""

from __future__ import annotations

import torch

from dipp_til.planning.costs.base import EXT_S, Aux, RolloutTerm, channel_grad, step_index
from dipp_til.planning.names import CURRENT_STATE, REF_LINE
from dipp_til.planning.reference import red_light_stop
from dipp_til.types import DT, StateCol

STOP_MARGIN = 3.0  # m before the stop row
# prepared (aux-only) keys: the stop's arc length less the margin and whether there is one, each (B, 1)
_START, _HAS_STOP = "red_light.start", "red_light.has_stop"


class RedLightTerm(RolloutTerm):
    name = "red_light"
    group = "constraint"
    head_constant = 10.0
    equal_weight = 10.0
    human_weight = 10.0
    aux_names = (REF_LINE, CURRENT_STATE)
    error_dim = 50

    @staticmethod
    def _stop(aux: Aux) -> tuple[torch.Tensor, torch.Tensor]:
        """(stop − margin, has_stop), each (B, 1): where the penalty starts, and whether it applies."""
        stop, has_stop = red_light_stop(aux[REF_LINE])
        return (stop - STOP_MARGIN)[..., None], has_stop[..., None]

    def prepare(self, aux: Aux) -> dict[str, torch.Tensor]:
        return dict(zip((_START, _HAS_STOP), self._stop(aux)))

    @classmethod
    def _parts(cls, traj: torch.Tensor, aux: Aux) -> tuple[torch.Tensor, torch.Tensor]:
        s = torch.cumsum(traj[..., StateCol.V] * DT, dim=-1)
        start, has_stop = (aux[_START], aux[_HAS_STOP]) if _START in aux else cls._stop(aux)
        excess = s - start
        active = (excess > 0) & has_stop
        return excess, active.to(traj.dtype)

    def traj_residual(self, traj: torch.Tensor, aux: Aux) -> torch.Tensor:
        excess, active = self._parts(traj, aux)
        return excess * active

    def traj_residual_grad(self, traj: torch.Tensor, aux: Aux):
        excess, active = self._parts(traj, aux)
        steps = step_index(traj)
        g = channel_grad(active.shape[0], active.shape[1], EXT_S, active) * active[..., None]
        return excess * active, steps, g
