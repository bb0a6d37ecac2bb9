"""PP-TIL fine-tuning (paper Algorithm 1, README "Fine-tuning"): one personalised model per user and repeat.

Example (the paper's NN&CF / NN&CF / TIL row for all users):
    python finetune_til.py --pretrained training_log/pre/model_5.pth --train_set data/train \
        --users data/users --structure nn_cf --update nn_cf --method til --out runs/til_nncf

The planner's term list (and `--cost_module`) come from the pretrained checkpoint; `--cost_terms`, when
given, must match it. Every other planner setting is `--planner.NAME` (e.g. `--planner.train_iterations`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from dipp_til.cli import add_config_args, parse_into
from dipp_til.config import FinetuneConfig
from dipp_til.entry import setup_entry_point

D = FinetuneConfig()
# Documented short forms of the planner's term-list options.
ALIASES = {"planner.cost_terms": ("--cost_terms",), "planner.cost_module": ("--cost_module",)}


def build_parser() -> argparse.ArgumentParser:
    """Every FinetuneConfig field (planner settings as `--planner.*`), plus --progress."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p, D, aliases=ALIASES)
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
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
    cost_terms, cost_module = args.pop("planner.cost_terms", None), args.pop("planner.cost_module", "")
    from dipp_til.learning.checkpoint import CheckpointError, load_checkpoint
    from dipp_til.learning.finetune import load_inputs, run_finetuning
    from dipp_til.learning.saved_terms import planner_config_for

    summary = Path(args["users"]) / "user_expectations.json"
    if "num_users" not in args and summary.is_file():  # the user folder says how many users it holds
        try:
            args["num_users"] = int(json.loads(summary.read_text()).get("num_users", D.num_users))
        except (ValueError, AttributeError) as exc:
            parser.error(f"{summary}: unreadable ({type(exc).__name__}: {exc})")
    cfg = parse_into(parser, D, args)
    if not cfg.out:
        cfg = cfg.replace(out=f"runs/finetune/{cfg.structure}_{cfg.update}_{cfg.method}")
    try:
        check_paths(cfg)
        state = load_checkpoint(cfg.pretrained)
        planner = planner_config_for(state, cfg.planner, cost_terms, cost_module, cfg.pretrained)
        cfg = cfg.replace(planner=planner)
        inputs = load_inputs(cfg)
    except (ValueError, FileNotFoundError, KeyError, CheckpointError) as exc:
        parser.error(str(exc))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    for path in run_finetuning(cfg, progress=progress, inputs=inputs):
        logging.getLogger("finetune_til").info("wrote %s", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
