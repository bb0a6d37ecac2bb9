"""PP-TIL fine-tuning (paper Algorithm 1, README "Fine-tuning"): one personalised model per user and repeat.

Example (the paper's NN&CF / NN&CF / TIL row for all users):
    python finetune_til.py --pretrained training_log/pre/model_5.pth --train_set data/train \
        --users data/users --structure nn_cf --update nn_cf --method til --out runs/til_nncf

The planner's term list (and `--cost_module`) come from the pretrained checkpoint; `--cost_terms`, when
given, must match it.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from dipp_til.config import (
    FINETUNE_COST_INITS,
    FINETUNE_IRL_LOSSES,
    FINETUNE_METHODS,
    FINETUNE_STRUCTURES,
    FINETUNE_UPDATES,
    FINETUNE_USERS,
    FinetuneConfig,
)
from dipp_til.warning_filters import install_warning_filters

D = FinetuneConfig()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pretrained", required=True, help="pretrained predictor checkpoint")
    p.add_argument("--train_set", required=True, help="folder of training-split frames (expert data)")
    p.add_argument("--users", required=True, help="folder from `python -m dipp_til.data users`")
    p.add_argument("--user", choices=FINETUNE_USERS, default=D.user)
    p.add_argument("--structure", choices=FINETUNE_STRUCTURES, default=D.structure)
    p.add_argument("--update", choices=FINETUNE_UPDATES, default=D.update)
    p.add_argument("--method", choices=FINETUNE_METHODS, default=D.method)
    p.add_argument("--alpha", type=float, default=D.alpha, help="L_TIL = L_IL + alpha·L_IRL")
    p.add_argument("--proportion", type=float, default=D.proportion, help="expert share P in [0, 1]")
    p.add_argument("--steps", type=int, default=D.steps)
    p.add_argument("--batch_size", type=int, default=D.batch_size, help="N frames per class step")
    p.add_argument("--lr", type=float, default=D.lr, help="network learning rate")
    p.add_argument("--cf_lr", type=float, default=D.cf_lr, help="cost-weight learning rate")
    p.add_argument("--cost_weights", choices=FINETUNE_COST_INITS, default=D.cost_weights)
    p.add_argument("--irl_loss", choices=FINETUNE_IRL_LOSSES, default=D.irl_loss)
    p.add_argument("--repeats", type=int, default=D.repeats)
    p.add_argument("--seed", type=int, default=D.seed)
    p.add_argument("--device", default=D.device)
    p.add_argument("--out", default="", help="run folder (default runs/finetune/STRUCTURE_UPDATE_METHOD)")
    p.add_argument("--model_config", default="", help="ModelConfig JSON if the checkpoint has none")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
    from dipp_til.planning.costs import add_cost_term_args

    add_cost_term_args(p)
    return p


def check_paths(cfg: FinetuneConfig) -> None:
    """Raise ValueError on a missing input (before anything is written)."""
    from dipp_til.data.users import user_set_path
    from dipp_til.style.classify import STYLE_CLASSES

    for name in ("pretrained", "model_config"):
        value = getattr(cfg, name)
        if value and not Path(value).is_file():
            raise ValueError(f"--{name} {value} not found")
    if not Path(cfg.train_set).is_dir():
        raise ValueError(f"--train_set {cfg.train_set} is not a folder")
    for u in cfg.user_ids():
        for c in STYLE_CLASSES:
            if not user_set_path(cfg.users, c, u).is_file():
                raise ValueError(f"missing user set {user_set_path(cfg.users, c, u)} for user {u}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = vars(parser.parse_args(argv))
    progress = args.pop("progress")
    cost_terms, cost_module = args.pop("cost_terms"), args.pop("cost_module")
    args["out"] = args["out"] or f"runs/finetune/{args['structure']}_{args['update']}_{args['method']}"
    from dipp_til.learning.checkpoint import CheckpointError, load_checkpoint
    from dipp_til.learning.finetune import load_inputs, run_finetuning
    from dipp_til.learning.saved_terms import planner_config_for

    summary = Path(args["users"]) / "user_expectations.json"
    if summary.is_file():  # the user folder says how many users per class it holds
        try:
            args["num_users"] = int(json.loads(summary.read_text()).get("num_users", D.num_users))
        except (ValueError, AttributeError) as exc:
            parser.error(f"{summary}: unreadable ({type(exc).__name__}: {exc})")
    try:
        cfg = FinetuneConfig(**args)
        check_paths(cfg)
        state = load_checkpoint(cfg.pretrained)
        planner = planner_config_for(state, cfg.planner, cost_terms, cost_module, cfg.pretrained)
        cfg = cfg.replace(planner=planner)
        inputs = load_inputs(cfg)
    except (ValueError, FileNotFoundError, KeyError, CheckpointError) as exc:
        parser.error(str(exc))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    install_warning_filters()
    for path in run_finetuning(cfg, progress=progress, inputs=inputs):
        logging.getLogger("finetune_til").info("wrote %s", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
