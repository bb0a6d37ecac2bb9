"""Closed-loop log-replay test (DIPP's closed_loop_test.py, PP-TIL's closed-loop style test).

    python closed_loop_test.py --name pretrained --test_set SCENARIOS/ --checkpoint training_log/DIPP/m.pth
    python closed_loop_test.py --name dipp_planner --test_set 'test_20s/*.tfrecord*' --checkpoint MODEL.pth \
        --structure nn_cf --cost_weights pretrained
    python closed_loop_test.py --name til_user1 --test_set SCENARIOS/ --run_dir finetune_log/nn_cf_til \
        --users USERS --user 1 --render 2

The ego is driven by the model's own plans from step 19 (15 s), the other agents replay the log.
Writes OUT/NAME/scenarios.csv (one row per scenario and model), summary.json, summary.md and, with
--render N, OUT/NAME/animations/*.gif (+ *_last.png) for the first N scenarios of each model.
The planner term list is each checkpoint's own; --cost_terms, if given, must match it (exit 2 naming
both lists) and --cost_module imports user terms, as in open_loop_test.py.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from dipp_til.cli import add_config_args, parse_into
from dipp_til.data.process_io import resolve_inputs
from dipp_til.entry import setup_entry_point
from dipp_til.evaluation.models import resolve_checkpoints
from dipp_til.evaluation.open_loop import check_cost_terms
from dipp_til.simulation.runner import ClosedLoopConfig, run_closed_loop

# The script's own defaults where they differ from the library's.
BASE = ClosedLoopConfig(name="Test1")


def build_parser() -> argparse.ArgumentParser:
    """The models to drive (--checkpoint / --run_dir) and every other ClosedLoopConfig field."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", action="append", type=Path, help="a .pth checkpoint (repeatable)")
    src.add_argument("--run_dir", type=Path, help="fine-tuning run folder: its user checkpoints")
    add_config_args(p, BASE)
    return p


def parse_config(argv: list[str] | None = None) -> ClosedLoopConfig:
    """CLI → ClosedLoopConfig; bad values exit 2 before anything is written."""
    p = build_parser()
    args = vars(p.parse_args(argv))
    user = args.get("user", BASE.user)
    pattern = f"user{user}_*.pth" if user else "*.pth"
    try:
        files = resolve_checkpoints(args.pop("checkpoint"), args.pop("run_dir"), pattern)
    except ValueError as exc:
        p.error(str(exc))
    if not resolve_inputs(args["test_set"]):
        p.error(f"--test_set {args['test_set']}: no TFRecord files")
    if args.get("users") and not Path(args["users"]).is_dir():
        p.error(f"--users {args['users']} is not a folder")
    return parse_into(p, BASE.replace(checkpoints=tuple(str(f) for f in files)), args)


def check_checkpoints(cfg: ClosedLoopConfig) -> None:
    """Exit 2 before anything is written where a checkpoint's term list disagrees with --cost_terms
    (the message names both lists), a term is not registered or a --cost_weights preset lacks one."""
    try:
        check_cost_terms(cfg)
    except (ValueError, KeyError) as exc:
        build_parser().error(str(exc))


def main(argv: list[str] | None = None) -> int:
    cfg = parse_config(argv)
    check_checkpoints(cfg)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    summary = run_closed_loop(cfg)
    return 0 if any(s["scenarios"] for s in summary.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
