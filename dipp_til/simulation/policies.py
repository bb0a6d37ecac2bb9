"""Closed-loop policies: an observation batch → a plan (controls), behind one small protocol.

`Policy.__call__(batch)` returns a `PolicyPlan`; the driver rolls its controls out with the one
bicycle model (`planning.kinematics`). `NetworkPolicy` is the evaluated model (DIPP / PP-TIL: the
argmax-score mode through the model's plan head, `planning.plan_head`); `LogReplayPolicy` replays
the logged ego path (controls obtained by inverting the bicycle model on the ground-truth future).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

from dipp_til.choices import Structure
from dipp_til.evaluation.inference import EvalModel, class_weight_rows
from dipp_til.learning.losses import score_mode, select_mode
from dipp_til.planning.kinematics import WHEELBASE, bicycle_rollout, rollout_to_states, wrap_angle
from dipp_til.style import classify
from dipp_til.types import DT, FrameClass, ScenarioBatch


@dataclass
class PolicyPlan:
    """controls: (B, 50, 2) [a m/s², δ rad]; predictions: (B, 10, 50, ≥2) neighbours (ego frame) or
    None; classes: (B,) FrameClass of the plan or None (policies without a style class)."""

    controls: torch.Tensor
    predictions: torch.Tensor | None = None
    classes: torch.Tensor | None = None


class Policy(Protocol):
    """What the simulator drives with (rows of the batch are independent episodes)."""

    name: str

    def __call__(self, batch: ScenarioBatch) -> PolicyPlan: ...


class NetworkPolicy:
    """An `EvalModel`: network → argmax-score mode → the model's plan head (`nn`: the network plan;
    `nn_cf`: the test-mode planner refines it with the cost weights of the network plan's class).
    PP-TIL classifies the network plan every step; a stationary plan, which has no style class, uses
    the straight row (upstream drops the scenario). With class weights all equal across classes
    (DIPP's cost head, Human / equal weights) the class does not matter."""

    def __init__(self, model: EvalModel):
        if model.structure == Structure.NN_CF and model.class_weights is None:
            raise ValueError(f"{model.name}: structure nn_cf needs per-class cost weights")
        self.model, self.name = model, model.name

    @torch.no_grad()
    def __call__(self, batch: ScenarioBatch) -> PolicyPlan:
        net = self.model.predictor.eval()
        out = net(batch.ego, batch.neighbors, batch.map_lanes, batch.map_crosswalks)
        controls, predictions = select_mode(out, score_mode(out))
        ego = batch.current_state[:, 0]
        classes = classify(rollout_to_states(bicycle_rollout(controls, ego)))
        weights = None
        if self.model.class_weights is not None:
            styled = torch.where(
                classes == int(FrameClass.STATIONARY),
                torch.full_like(classes, int(FrameClass.STRAIGHT)),
                classes,
            )
            weights = class_weight_rows(styled, self.model.class_weights)
        plan = self.model.head(controls, predictions, batch.ref_line, batch.current_state, weights)
        return PolicyPlan(plan.controls, predictions, classes)


def controls_from_path(path: torch.Tensor, current: torch.Tensor, min_speed: float = 1e-3) -> torch.Tensor:
    """Controls (B, T, 2) whose bicycle rollout from `current` (B, ≥5) passes through `path` (B, T, ≥2).

    Inverts the semi-implicit Euler steps: v_k = |p_k − p_{k−1}|/dt, θ_k = the direction of that
    step, a_k = (v_k − v_{k−1})/dt, δ_k = atan(Δθ_k·L/(v_k·dt)) (0 below `min_speed`). Exact while
    the controls stay inside the model's clips."""
    prev = torch.cat([current[:, None, :2], path[:, :-1, :2]], dim=1)
    step = path[..., :2] - prev
    v = torch.linalg.vector_norm(step, dim=-1) / DT
    moving = v > min_speed
    theta = torch.atan2(step[..., 1], step[..., 0])
    held = current[:, 2]
    for k in range(theta.shape[1]):  # a standing step keeps the heading it had
        held = torch.where(moving[:, k], theta[:, k], held)
        theta[:, k] = held
    theta_prev = torch.cat([current[:, None, 2], theta[:, :-1]], dim=1)
    v0 = torch.hypot(current[:, 3], current[:, 4])
    a = torch.diff(torch.cat([v0[:, None], v], dim=1), dim=1) / DT
    turn = wrap_angle(theta - theta_prev) * WHEELBASE / (v.clamp(min=min_speed) * DT)
    delta = torch.where(moving, torch.atan(turn), torch.zeros_like(turn))
    return torch.stack([a, delta], dim=-1)


class LogReplayPolicy:
    """Replays the logged ego future (the observation's ground truth) — a known-answer policy."""

    name = "log_replay"

    def __call__(self, batch: ScenarioBatch) -> PolicyPlan:
        gt = batch.ground_truth[:, 0].double()
        return PolicyPlan(controls_from_path(gt, batch.current_state[:, 0].double()).float())
