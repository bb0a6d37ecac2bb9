"""Build `EvalModel`s from checkpoints: pretrained (train_pretrain.py) or fine-tuned (finetune_til.py).

A checkpoint (learning.checkpoint format) holds `model` (predictor state dict) and `config` (nested
dicts with a `model` ModelConfig section). Fine-tuned ones also hold `structure`, `user` and the
per-class cost weights (`cost_weights`: a `ClassCostWeights` state dict or a (C, K) tensor); each may
also sit inside `config`. Options override what the checkpoint says (e.g. evaluate a pretrained
network inside the planner with `structure="nn_cf", cost_weights="human"`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dipp_til.config import ModelConfig
from dipp_til.evaluation.inference import EvalModel
from dipp_til.learning.checkpoint import load_checkpoint
from dipp_til.learning.cost_weights import ClassCostWeights, initial_weights
from dipp_til.model import DIPPPredictor
from dipp_til.style import STYLE_CLASSES

log = logging.getLogger(__name__)


def _lookup(state: Mapping[str, Any], key: str) -> Any:
    """state[key], else state["config"][key], else the first nested config section holding key."""
    if key in state:
        return state[key]
    config = state.get("config") or {}
    if key in config:
        return config[key]
    for value in config.values():
        if isinstance(value, Mapping) and key in value:
            return value[key]
    return None


def model_config(state: Mapping[str, Any]) -> ModelConfig:
    """The predictor's ModelConfig saved in a checkpoint (DIPP's default when absent)."""
    data = _lookup(state, "model_config")
    if data is None:
        data = (state.get("config") or {}).get("model")
    if data is None:
        for value in (state.get("config") or {}).values():
            if isinstance(value, Mapping) and isinstance(value.get("model"), Mapping):
                data = value["model"]
                break
    return ModelConfig.from_dict(dict(data)) if isinstance(data, Mapping) else ModelConfig()


def saved_class_weights(saved: Any, term_names: list[str], style_mask: torch.Tensor) -> torch.Tensor:
    """(C, K) weights from a saved `ClassCostWeights` state dict or tensor."""
    if isinstance(saved, torch.Tensor):
        return saved.detach().float().reshape(len(STYLE_CLASSES), -1)
    if isinstance(saved, Mapping) and "fixed" in saved:
        module = ClassCostWeights(
            saved["fixed"][0].clone().abs().clamp(min=1e-6), saved["style_mask"], term_names
        )
        module.load_state_dict(dict(saved))
        with torch.no_grad():
            return module.all_weights().detach().float()
    raise ValueError(f"unrecognised cost weights in checkpoint: {type(saved).__name__}")


def load_eval_model(
    path: str | Path,
    structure: str | None = None,
    cost_weights: str | None = None,
    planner=None,
    device: str = "cpu",
) -> EvalModel:
    """EvalModel of a checkpoint. structure/cost_weights (equal|human|pretrained) override the saved ones;
    planner: the test MotionPlanner (term names and style mask, needed for nn_cf)."""
    state = load_checkpoint(path, map_location=device)
    net = DIPPPredictor(model_config(state))
    net.load_state_dict(state["model"])
    net.to(device).eval()
    structure = structure or _lookup(state, "structure") or "nn"
    user = _lookup(state, "user")
    user = int(user) if isinstance(user, (int, float, str)) and str(user).isdigit() else None
    weights = None
    if structure == "nn_cf":
        if planner is None:
            raise ValueError("structure nn_cf needs the planner (for its term names)")
        terms = list(planner.term_names)
        saved = _lookup(state, "cost_weights")
        if cost_weights is None and saved is not None and not isinstance(saved, str):
            weights = saved_class_weights(saved, terms, torch.as_tensor(planner.style_mask))
        else:
            weights = _initial_class_weights(
                cost_weights or (saved if isinstance(saved, str) else "equal"), terms, net, device
            )
    name = Path(path).stem if user is None else f"{Path(path).stem}-user{user}"
    log.info("loaded %s: structure %s, user %s", path, structure, user)
    return EvalModel(net, structure, weights.to(device) if weights is not None else None, user, name)


def _initial_class_weights(init: str, terms: list[str], net: torch.nn.Module, device: str) -> torch.Tensor:
    pretrained = None
    if init == "pretrained":
        with torch.no_grad():
            pretrained = net.av_decoder.cost_weights()
    w = initial_weights(init, terms, pretrained)
    return w[None].expand(len(STYLE_CLASSES), -1).clone()
