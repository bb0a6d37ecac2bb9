"""One evaluation forward pass: network → score-selected mode → (test-mode planner) → plan, features.

`EvalModel` bundles what open-loop testing needs from a checkpoint: the predictor, its plan head
(`planning.plan_head`: `nn` rolls the network's plan out directly; `nn_cf`, the Theseus planner in test
mode, refines it with the frame class's cost weights) and the per-class weights (rows follow
`style.STYLE_CLASSES`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dipp_til.choices import ClassifyBy
from dipp_til.learning.losses import score_mode, select_mode
from dipp_til.planning.kinematics import bicycle_rollout, rollout_to_states
from dipp_til.planning.plan_head import PlanHead
from dipp_til.style import STYLE_CLASSES, classify, classify_ground_truth, trajectory_features
from dipp_til.types import FrameClass, ScenarioBatch


@dataclass
class EvalModel:
    """predictor: DIPPPredictor; head: its plan head (`head.structure` nn | nn_cf);
    class_weights: (C, K) planner weights per style class (C = len(STYLE_CLASSES)) or None (the
    network plan uses none); user: 1-based user id or None (pretrained)."""

    predictor: nn.Module
    head: PlanHead
    class_weights: torch.Tensor | None = None
    user: int | None = None
    name: str = "model"

    @property
    def structure(self) -> str:
        return self.head.structure

    @property
    def term_names(self) -> tuple[str, ...]:
        return self.head.term_names


@dataclass
class BatchOutput:
    """Results for the kept (non-stationary) frames of a batch.

    kept: (B',) indices into the input batch; classes: (B',) FrameClass values; traj: (B', T, 4)
    [x, y, θ, v] final plan rollout; predictions: (B', N, T, 3) chosen-mode neighbour predictions;
    features: (B', 7) style features of the plan; stationary: number of frames left out.
    """

    kept: torch.Tensor
    classes: torch.Tensor
    traj: torch.Tensor
    predictions: torch.Tensor
    features: torch.Tensor
    stationary: int


def frame_classes(batch: ScenarioBatch, network_traj: torch.Tensor, classify_by: str) -> torch.Tensor:
    """(B,) classes from the ground-truth future (`gt`) or the network's plan rollout (`plan`)."""
    if classify_by == ClassifyBy.GT:
        return classify_ground_truth(batch.ground_truth)
    if classify_by == ClassifyBy.PLAN:
        return classify(rollout_to_states(network_traj))
    raise ValueError(f"classify_by must be one of {', '.join(ClassifyBy)}, got {classify_by!r}")


def class_weight_rows(classes: torch.Tensor, class_weights: torch.Tensor) -> torch.Tensor:
    """(B, K) weights: the row of each frame's class (classes must all be style classes)."""
    rows = torch.full_like(classes, -1)
    for r, c in enumerate(STYLE_CLASSES):
        rows = torch.where(classes == int(c), torch.full_like(rows, r), rows)
    if bool((rows < 0).any()):
        raise ValueError("frames without a style class (stationary) have no cost weights")
    return class_weights.to(classes.device)[rows]


@torch.no_grad()
def run_batch(model: EvalModel, batch: ScenarioBatch, classify_by: str = "gt") -> BatchOutput:
    """Plan for every non-stationary frame of `batch` with the model's plan head."""
    model.predictor.eval()
    # 1. Network forward and the score-selected mode.
    out = model.predictor(batch.ego, batch.neighbors, batch.map_lanes, batch.map_crosswalks)
    controls, predictions = select_mode(out, score_mode(out))
    ego_state = batch.current_state[:, 0]
    network_traj = bicycle_rollout(controls, ego_state)
    # 2. Class of each frame; stationary frames carry no style and are left out.
    classes = frame_classes(batch, network_traj, classify_by)
    kept = torch.nonzero(classes != int(FrameClass.STATIONARY)).flatten()
    sub = batch.index(kept.cpu())
    classes, controls, predictions = classes[kept], controls[kept], predictions[kept]
    # 3. The plan head (the planner in test mode with each frame's class weights, or the network plan).
    traj = network_traj[kept]
    if len(kept):
        weights = class_weight_rows(classes, model.class_weights) if model.class_weights is not None else None
        traj = model.head(controls, predictions, sub.ref_line, sub.current_state, weights).trajectory
    # 4. Style features of the final plan (neighbours' ground truth for the safety feature).
    features = trajectory_features(
        rollout_to_states(traj), sub.ref_line, sub.ground_truth[:, 1:], sub.current_state
    )
    return BatchOutput(
        kept.cpu(), classes.cpu(), traj.cpu(), predictions.cpu(), features.cpu(), int(len(batch) - len(kept))
    )
