"""Build `EvalModel`s from checkpoints: pretrained (train_pretrain.py) or fine-tuned (finetune_til.py).

Fine-tuned checkpoints (kind "finetune") are read with `learning.finetune_model.load_finetuned` (network,
structure, user, per-class cost weights). Pretrained ones hold the network and its ModelConfig (`config.model`
or `model_config`); they are evaluated as NN, or inside the planner with initial cost weights. Options
override the saved structure / weights (e.g. `structure="nn_cf", cost_weights="human"` = the CF / Human row).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dipp_til.config import ModelConfig
from dipp_til.evaluation.inference import EvalModel
from dipp_til.learning.checkpoint import load_checkpoint, load_weights
from dipp_til.learning.cost_weights import initial_weights
from dipp_til.learning.finetune_model import load_finetuned
from dipp_til.model import DIPPPredictor
from dipp_til.style import STYLE_CLASSES

log = logging.getLogger(__name__)


def model_config(state: Mapping[str, Any]) -> ModelConfig:
    """The predictor's ModelConfig saved in a checkpoint (`model_config`, else `config.model`); DIPP's
    default size when neither is present."""
    data = state.get("model_config") or (state.get("config") or {}).get("model")
    return ModelConfig.from_dict(dict(data)) if isinstance(data, Mapping) else ModelConfig()


def load_eval_model(
    path: str | Path,
    structure: str | None = None,
    cost_weights: str | None = None,
    planner=None,
    device: str = "cpu",
) -> EvalModel:
    """EvalModel of a checkpoint. structure / cost_weights (equal|human|pretrained) override the saved
    ones; planner: the test MotionPlanner (its term names are checked against a fine-tuned checkpoint)."""
    state = load_checkpoint(path, map_location=device)
    terms = tuple(planner.term_names) if planner is not None else None
    if state.get("kind") == "finetune":
        fm = load_finetuned(path, device, term_names=terms)
        net, user, saved_structure = fm.model, fm.user, fm.config.structure
        if list(fm.cost_weights.classes) != list(STYLE_CLASSES):
            raise ValueError(f"{path}: cost-weight rows {fm.cost_weights.classes} != {STYLE_CLASSES}")
        with torch.no_grad():
            saved = fm.cost_weights.all_weights().detach().float()
    else:
        net = DIPPPredictor(model_config(state))
        load_weights(net, state["model"], path)
        net.to(device).eval()
        user, saved_structure, saved = None, "nn", None
    structure = structure or saved_structure
    weights = None
    if structure == "nn_cf":
        if planner is None:
            raise ValueError("structure nn_cf needs the planner (for its term names)")
        if cost_weights is None and saved is not None:
            weights = saved
        else:
            weights = _initial_class_weights(cost_weights or "equal", list(terms), net)
    name = Path(path).stem if user is None else f"{Path(path).stem}-user{user}"
    log.info("loaded %s: structure %s, user %s", path, structure, user)
    return EvalModel(net, structure, weights.to(device) if weights is not None else None, user, name)


def _initial_class_weights(init: str, terms: list[str], net: torch.nn.Module) -> torch.Tensor:
    """(C, K) initial weights (equal | human | pretrained cost head), the same for every class."""
    pretrained = None
    if init == "pretrained":
        with torch.no_grad():
            pretrained = net.av_decoder.cost_weights()
    w = initial_weights(init, terms, pretrained)
    return w[None].expand(len(STYLE_CLASSES), -1).clone()
