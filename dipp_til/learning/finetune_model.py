"""Model side of PP-TIL fine-tuning: pretrained initialisation, final plan, fine-tuned checkpoints.

A fine-tuned checkpoint (`learning.checkpoint` format, `kind = "finetune"`) holds: `model` (network
state dict), `model_config`, `cost_weights` (C, K) per-class weights (rows `cost_weight_classes`,
columns `cost_terms`), `user_expectations` {class: (7,)}, `feature_names`, `config` (FinetuneConfig),
`user`, `repeat`, `seed`, `step`, `metrics`, optimizer/scheduler states. `load_finetuned` reads it back.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dipp_til.config import FinetuneConfig, ModelConfig
from dipp_til.learning.checkpoint import (
    CheckpointError,
    build_state,
    load_checkpoint,
    load_weights,
    save_checkpoint,
    saved_model_config,
)
from dipp_til.learning.cost_weights import ClassCostWeights, network_initial_weights
from dipp_til.learning.losses import score_mode, select_mode
from dipp_til.learning.saved_terms import saved_terms
from dipp_til.model.predictor import DIPPPredictor
from dipp_til.planning.costs import import_cost_module
from dipp_til.planning.kinematics import rollout_to_states
from dipp_til.planning.plan_head import PlanHead, PlanResult
from dipp_til.style.features import FEATURE_NAMES, trajectory_features
from dipp_til.types import FrameClass, PredictorOutput, ScenarioBatch

log = logging.getLogger(__name__)


@dataclass
class Pretrained:
    """A pretrained network: its state dict, config (from the checkpoint or `--model_config`) and the
    planner term names its cost head was made for."""

    path: str
    state_dict: dict[str, torch.Tensor]
    model_config: ModelConfig
    cost_terms: tuple[str, ...]

    def build_model(self) -> DIPPPredictor:
        model = DIPPPredictor(self.model_config, self.cost_terms)
        load_weights(model, self.state_dict, self.path)
        return model


def load_pretrained(cfg: FinetuneConfig) -> Pretrained:
    """Read `cfg.pretrained` (a dipp_til checkpoint); the model config comes from `cfg.model_config`
    when given, else from the checkpoint (`model_config` or `config.model`); CheckpointError otherwise.
    The checkpoint's term list must be `cfg.planner.cost_terms` (CheckpointError naming both)."""
    import_cost_module(cfg.planner.cost_module)
    state = load_checkpoint(cfg.pretrained)
    saved = saved_terms(state)[0]
    if list(saved) != list(cfg.planner.cost_terms):
        raise CheckpointError(
            f"{cfg.pretrained} was pretrained with cost terms {list(saved)} but the "
            f"fine-tuning planner has {list(cfg.planner.cost_terms)}"
        )
    if cfg.model_config:
        model_cfg = ModelConfig.from_json(cfg.model_config)
    else:
        model_cfg = saved_model_config(state, cfg.pretrained, "; pass --model_config JSON")
    pretrained = Pretrained(str(cfg.pretrained), state["model"], model_cfg, tuple(cfg.planner.cost_terms))
    pretrained.build_model()  # a size mismatch fails now (CheckpointError), not mid-run
    return pretrained


def make_cost_weights(cfg: FinetuneConfig, model: DIPPPredictor, head: PlanHead) -> ClassCostWeights:
    """Per-class CF over the head's terms, initialised by `cfg.cost_weights` (pretrained = the cost head)."""
    init = network_initial_weights(cfg.cost_weights, head.terms, model)
    return ClassCostWeights(init, head.style_mask, head.term_names)


def final_plan(
    model: torch.nn.Module, batch: ScenarioBatch, head: PlanHead, weights: torch.Tensor | None = None
) -> tuple[PredictorOutput, PlanResult]:
    """Network → score-argmax mode → plan head (network plan, or the planner with weights (1|B, K))."""
    out = model(batch.ego, batch.neighbors, batch.map_lanes, batch.map_crosswalks)
    controls, predictions = select_mode(out, score_mode(out))
    return out, head(controls, predictions, batch.ref_line, batch.current_state, weights)


def plan_features(
    model: torch.nn.Module, batch: ScenarioBatch, head: PlanHead, weights: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """No-grad final plans and their style features: (trajectory (B, T, 4), features (B, 7)).

    The caller sets the model's mode (eval for evaluation); head / weights as in `final_plan`.
    """
    with torch.no_grad():
        traj = final_plan(model, batch, head, weights)[1].trajectory
        feats = trajectory_features(
            rollout_to_states(traj), batch.ref_line, batch.ground_truth[:, 1:], batch.current_state
        )
    return traj, feats


def _mean_metrics(rows: list[dict[str, float]]) -> dict[str, float]:
    """Means over the last step's rows of the numeric log columns (NaNs dropped)."""
    if not rows:
        return {}
    last = [r for r in rows if r["step"] == rows[-1]["step"]]
    keys = [k for k, v in last[0].items() if isinstance(v, float)]
    out = {}
    for k in keys:
        vals = [r[k] for r in last if isinstance(r.get(k), float) and not math.isnan(r[k])]
        if vals:
            out[k] = sum(vals) / len(vals)
    return out


def save_finetuned(
    path: Path,
    cfg: FinetuneConfig,
    pretrained: Pretrained,
    model: DIPPPredictor,
    cf: ClassCostWeights,
    user: dict[FrameClass, Any],
    user_id: int,
    repeat: int,
    seed: int,
    rows: list[dict[str, float]],
    train: Any,
) -> Path:
    """Write one fine-tuned checkpoint (see the module docstring)."""
    state = build_state(
        model,
        train.optimizer,
        train.scheduler,
        config=cfg.to_dict(),
        step=cfg.steps,
        metrics=_mean_metrics(rows),
        cost_terms=cf.term_names,
        cost_module=cfg.planner.cost_module,
        kind="finetune",
        model_config=pretrained.model_config.to_dict(),
        pretrained=pretrained.path,
        cost_weights=cf.all_weights().detach().cpu(),
        cost_style_mask=cf.style_mask.tolist(),
        cost_weight_classes=[c.name.lower() for c in cf.classes],
        user_expectations={c.name.lower(): d.expectation.detach().cpu() for c, d in user.items()},
        feature_names=list(FEATURE_NAMES),
        user=int(user_id),
        repeat=int(repeat),
        seed=int(seed),
    )
    return save_checkpoint(path, state)


@dataclass
class FinetunedModel:
    """A loaded fine-tuned checkpoint: network (eval mode), per-class weights, user expectations."""

    model: DIPPPredictor
    cost_weights: ClassCostWeights
    expectations: dict[FrameClass, torch.Tensor]  # {STRAIGHT, TURN: (7,)}
    config: FinetuneConfig
    user: int
    term_names: tuple[str, ...]

    def weights(self, frame_class: FrameClass | int) -> torch.Tensor:
        """(1, K) planner weights of a class."""
        with torch.no_grad():
            return self.cost_weights(frame_class)


def load_finetuned(
    path: str | Path, device: str | torch.device = "cpu", term_names: tuple[str, ...] | None = None
) -> FinetunedModel:
    """Load a checkpoint written by `save_finetuned`; `term_names` (the planner's) must match if given."""
    state = load_checkpoint(path, cost_terms=term_names, map_location=device)
    if state.get("kind") != "finetune":
        raise CheckpointError(f"{path} is not a fine-tuned checkpoint (kind {state.get('kind')!r})")
    names, module = saved_terms(state)
    import_cost_module(module)
    model = DIPPPredictor(saved_model_config(state, path), names)
    load_weights(model, state["model"], path)
    model.to(device).eval()
    classes = [FrameClass[c.upper()] for c in state["cost_weight_classes"]]
    weights = state["cost_weights"]
    mask = torch.tensor([bool(m) for m in state["cost_style_mask"]])
    cf = ClassCostWeights(weights[0], mask, names, classes)
    with torch.no_grad():
        cf.log_style.copy_(weights[:, mask].log())
        cf.fixed.copy_(weights)
    cf.to(device).requires_grad_(False)
    expect = {FrameClass[c.upper()]: v.to(device) for c, v in state["user_expectations"].items()}
    config = FinetuneConfig.from_dict(state["config"])
    return FinetunedModel(model, cf, expect, config, int(state["user"]), names)
