r"""Pretrain the DIPP predictor (+ optional Theseus planner stage): README "Pretraining"

    python train_pretrain.py --name DIPP --train_set FRAMES/train --valid_set FRAMES/test \
        --use_planning --pretrain_epochs 5 --train_epochs 20 --batch_size 32 --learning_rate 2e-4
    torchrun --nproc_per_node=2 train_pretrain.py ...   # DDP (gloo on CPU, nccl on CUDA)
    python train_pretrain.py ... --cost_module examples.cautious_speed \
        --cost_terms cautious_speed,acceleration,jerk,steering,steering_change,lane_xy,red_light,safety

Outputs under {log_dir}/{name}/: train_log.csv, train.log, config.json, model_{epoch}_{valADE}.pth.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from dipp_til.cli import add_config_args, parse_into
from dipp_til.config import DEFAULT_COST_TERMS, ModelConfig, PlannerConfig, TrainConfig
from dipp_til.entry import setup_entry_point

MODEL_CONFIGS = {"default": ModelConfig, "small": ModelConfig.small}
# Documented short forms of the planner's term-list options.
ALIASES = {"planner.cost_terms": ("--cost_terms",), "planner.cost_module": ("--cost_module",)}


def build_parser() -> argparse.ArgumentParser:
    """Every TrainConfig field (`--planner.*`, `--model.*` nested), plus the model size and --resume."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_config_args(parser, TrainConfig(), aliases=ALIASES)
    parser.add_argument(
        "--model_config",
        choices=sorted(MODEL_CONFIGS),
        default="default",
        help="network size: DIPP's default (7.7 M parameters) or the small CPU config; --model.* "
        "options change single sizes of it",
    )
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint (.pth) to continue from")
    return parser


def planner_config(
    cost_terms: tuple[str, ...] | None,
    cost_module: str,
    resume: Path | None,
    base: PlannerConfig = PlannerConfig(),
) -> PlannerConfig:
    """`base`'s settings with the planner's term list: the resumed checkpoint's (an explicit list must
    agree), else the given one, else the nine defaults; the cost module is imported first and every
    name must be registered."""
    from dipp_til.learning.checkpoint import load_checkpoint
    from dipp_til.learning.saved_terms import planner_config_for
    from dipp_til.planning.costs import import_cost_module, make_terms

    import_cost_module(cost_module)
    if resume is not None:
        config = planner_config_for(load_checkpoint(resume), base, cost_terms, cost_module, resume)
    else:
        config = base.replace(cost_terms=cost_terms or DEFAULT_COST_TERMS, cost_module=cost_module)
    make_terms(config.cost_terms)
    return config


def parse_config(argv: list[str] | None = None) -> tuple[TrainConfig, Path | None]:
    """Parse the CLI into a TrainConfig; bad values → argparse error (exit 2), nothing written."""
    parser = build_parser()
    args = vars(parser.parse_args(argv))
    resume = args.pop("resume")
    cost_terms, cost_module = args.pop("planner.cost_terms", None), args.pop("planner.cost_module", "")
    for key in ("train_set", "valid_set"):
        if not Path(args[key]).is_dir():
            parser.error(f"--{key} must be an existing folder of frames, got {args[key]!r}")
    if resume is not None and not resume.is_file():
        parser.error(f"--resume: no such checkpoint {resume}")
    base = TrainConfig(model=MODEL_CONFIGS[args.pop("model_config")]())
    config = parse_into(parser, base, args)
    try:
        planner = planner_config(cost_terms, cost_module, resume, config.planner)
    except (ValueError, KeyError) as exc:
        parser.error(str(exc))
    return config.replace(planner=planner), resume


def main(argv: list[str] | None = None) -> int:
    config, resume = parse_config(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    from dipp_til.learning.checkpoint import CheckpointError
    from dipp_til.learning.pretrain import NoUsableFramesError, pretrain

    try:
        result = pretrain(config, resume=resume)
    except (NoUsableFramesError, CheckpointError) as exc:  # bad data or weights: one line, no traceback
        logging.getLogger("train_pretrain").error("error: %s", exc)
        return 1
    if result["is_main"]:  # under torchrun only rank 0 reports
        logging.getLogger("train_pretrain").info(
            "done: %s (last checkpoint %s)", result["run_dir"], result["last_checkpoint"]
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
