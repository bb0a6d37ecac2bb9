"""The one plan interface: network plan (`nn`) or network + Theseus planner (`nn_cf`), same typed result.

Pretraining, fine-tuning and open-loop (and closed-loop) evaluation all call a `PlanHead` on the
network's chosen mode and never ask which structure they have:

    head = make_plan_head(structure, planner_config, mode)     # structure "nn" | "nn_cf"
    result = head(controls, predictions, ref_line, current_state, weights)

Both heads carry the term list (`term_names`, `style_mask`, `objective_dim`), so cost weights and the
plan-cost regulariser are sized the same way whether or not the planner runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from dipp_til.choices import Structure
from dipp_til.config import PlannerConfig
from dipp_til.planning.costs import CostTerm, import_cost_module, make_terms, objective_dim, style_mask
from dipp_til.planning.kinematics import bicycle_rollout
from dipp_til.planning.planner import MotionPlanner, make_planner


@dataclass
class PlanResult:
    """The final plan of a batch.

    trajectory: (B, T, 4) [x m, y m, θ rad, v m/s], the bicycle rollout of `controls` from the ego's
    current state; controls: (B, T, 2) [a m/s², δ rad]; cost: (B,) planner objective Σ_k ||w_k r_k||² at
    the solution, differentiable (zeros for a network plan: no objective was minimised, so the plan-cost
    regulariser vanishes); objective_dim: Σ error_dim of the term list (383 for the default nine);
    info: the Theseus solver info (None for a network plan).
    """

    trajectory: torch.Tensor
    controls: torch.Tensor
    cost: torch.Tensor
    objective_dim: int
    info: Any = None


class PlanHead(nn.Module):
    """Base: a term list and `forward(controls (B, T, 2), predictions (B, N, T, 3), ref_line (B, 1200, 5),
    current_state (B, 11, 8), weights (1|B, K) or None) -> PlanResult`."""

    structure: ClassVar[str]

    def __init__(self, terms: list[CostTerm]) -> None:
        super().__init__()
        self.terms = list(terms)

    @property
    def term_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terms)

    @property
    def style_mask(self) -> torch.Tensor:
        """(K,) bool: True for learnable style terms."""
        return torch.tensor(style_mask(self.terms))

    @property
    def objective_dim(self) -> int:
        return objective_dim(self.terms)


class NetworkPlan(PlanHead):
    """`nn`: the network's controls rolled out directly (predictions, ref line and weights unused)."""

    structure = Structure.NN

    def forward(self, controls, predictions, ref_line, current_state, weights=None) -> PlanResult:
        traj = bicycle_rollout(controls, current_state[:, 0])
        return PlanResult(traj, controls, controls.new_zeros(controls.shape[0]), self.objective_dim)


class PlannerPlan(PlanHead):
    """`nn_cf`: the Theseus planner refines the network's controls with the given weights (1|B, K)."""

    structure = Structure.NN_CF

    def __init__(self, planner: MotionPlanner) -> None:
        super().__init__(planner.terms)
        self.planner = planner

    @property
    def mode(self) -> str:
        return self.planner.mode

    def forward(self, controls, predictions, ref_line, current_state, weights=None) -> PlanResult:
        if weights is None:
            raise ValueError(f"the planner needs cost weights (1|B, {len(self.terms)}) for {self.term_names}")
        out = self.planner(controls, predictions, ref_line, current_state, weights)
        return PlanResult(out.trajectory, out.controls, out.cost, self.objective_dim, out.info)


def make_plan_head(
    structure: str,
    config: PlannerConfig = PlannerConfig(),
    mode: str = "train",
    device: torch.device | str = "cpu",
) -> PlanHead:
    """The plan head of a structure over `config.cost_terms` (planner settings of `mode` for nn_cf)."""
    if structure not in tuple(Structure):
        raise ValueError(f"structure must be one of {', '.join(Structure)}, got {structure!r}")
    if structure == Structure.NN_CF:
        return PlannerPlan(make_planner(config, mode, device))
    import_cost_module(config.cost_module)
    return NetworkPlan(make_terms(config.cost_terms)).to(device)
