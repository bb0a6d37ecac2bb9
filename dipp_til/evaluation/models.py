"""Build `EvalModel`s from checkpoints: pretrained (train_pretrain.py) or fine-tuned (finetune_til.py).

Fine-tuned checkpoints (kind "finetune") are read with `learning.finetune_model.load_finetuned` (network,
structure, user, per-class cost weights). Pretrained ones hold the network and its ModelConfig (`config.model`
or `model_config`); they are evaluated as NN, or inside the planner with initial cost weights. Options
override the saved structure / weights (e.g. `structure="nn_cf", cost_weights="human"` = the CF / Human row).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import torch

from dipp_til.choices import CostInit, Structure
from dipp_til.config import PlannerConfig
from dipp_til.evaluation.inference import EvalModel
from dipp_til.learning.checkpoint import load_checkpoint, load_weights, saved_model_config
from dipp_til.learning.cost_weights import network_initial_weights
from dipp_til.learning.finetune_model import load_finetuned
from dipp_til.learning.saved_terms import planner_config_for
from dipp_til.model import DIPPPredictor
from dipp_til.planning.plan_head import make_plan_head
from dipp_til.style import STYLE_CLASSES

log = logging.getLogger(__name__)


def resolve_checkpoints(
    checkpoints: Sequence[str | Path] | None, run_dir: Path | None, pattern: str = "*.pth"
) -> list[Path]:
    """The checkpoint files a command line names: `checkpoints` as given, else `run_dir`'s files matching
    `pattern` (sorted). ValueError (the CLI's message) when none are found or a named one is missing."""
    if checkpoints:
        files = [Path(f) for f in checkpoints]
    else:
        files = sorted(run_dir.glob(pattern)) if run_dir is not None and run_dir.is_dir() else []
    if not files:
        raise ValueError(f"no checkpoints found ({run_dir or checkpoints})")
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise ValueError(f"missing checkpoint(s): {missing}")
    return files


def load_eval_model(
    path: str | Path,
    structure: str | None = None,
    cost_weights: str | None = None,
    planner_config: PlannerConfig = PlannerConfig(),
    device: str = "cpu",
    cost_terms: Sequence[str] | None = None,
    heads: dict | None = None,
) -> EvalModel:
    """EvalModel of a checkpoint. structure / cost_weights (equal|human|pretrained) override the saved
    ones; planner_config: test-mode planner settings, its term list replaced by the checkpoint's (which
    an explicit `cost_terms` must match, ValueError naming both); heads: cache shared between models."""
    state = load_checkpoint(path, map_location=device)
    pcfg = planner_config_for(state, planner_config, cost_terms, planner_config.cost_module, path)
    if state.get("kind") == "finetune":
        fm = load_finetuned(path, device, term_names=pcfg.cost_terms)
        net, user, saved_structure = fm.model, fm.user, fm.config.structure
        if list(fm.cost_weights.classes) != list(STYLE_CLASSES):
            raise ValueError(f"{path}: cost-weight rows {fm.cost_weights.classes} != {STYLE_CLASSES}")
        with torch.no_grad():
            saved = fm.cost_weights.all_weights().detach().float()
    else:
        net = DIPPPredictor(saved_model_config(state, path), pcfg.cost_terms)
        load_weights(net, state["model"], path)
        net.to(device).eval()
        user, saved_structure, saved = None, Structure.NN, None
    structure = structure or saved_structure
    heads = {} if heads is None else heads
    if (structure, pcfg) not in heads:
        heads[(structure, pcfg)] = make_plan_head(structure, pcfg, "test", device)
    head = heads[(structure, pcfg)]
    weights = None
    if structure == Structure.NN_CF:
        weights = saved if cost_weights is None and saved is not None else None
        if weights is None:
            weights = _initial_class_weights(cost_weights or CostInit.EQUAL, head.terms, net)
    name = Path(path).stem if user is None else f"{Path(path).stem}-user{user}"
    log.info("loaded %s: structure %s, user %s, cost terms %s", path, structure, user, pcfg.cost_terms)
    return EvalModel(net, head, weights.to(device) if weights is not None else None, user, name)


def _initial_class_weights(init: str, terms: list, net: torch.nn.Module) -> torch.Tensor:
    """(C, K) initial weights (equal | human | pretrained cost head), the same for every class."""
    w = network_initial_weights(init, terms, net)
    return w[None].expand(len(STYLE_CLASSES), -1).clone()
