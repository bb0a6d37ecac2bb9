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

from dipp_til.data.process_io import resolve_inputs
from dipp_til.evaluation.models import resolve_checkpoints
from dipp_til.evaluation.open_loop import check_cost_terms
from dipp_til.planning.costs import add_cost_term_args
from dipp_til.planning.plan_head import STRUCTURES
from dipp_til.simulation.runner import ClosedLoopConfig, run_closed_loop
from dipp_til.warning_filters import install_warning_filters


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--name", default="Test1", help="run name: outputs go to OUT/NAME")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", action="append", type=Path, help="a .pth checkpoint (repeatable)")
    src.add_argument("--run_dir", type=Path, help="fine-tuning run folder: its user checkpoints")
    p.add_argument("--test_set", required=True, help="WOMD TFRecord file, folder or glob (raw scenarios)")
    p.add_argument(
        "--structure", choices=STRUCTURES, default=None, help="override the checkpoint's structure"
    )
    p.add_argument(
        "--cost_weights",
        choices=("equal", "human", "pretrained"),
        default=None,
        help="planner weights for nn_cf instead of the checkpoint's (pretrained = the network's cost head)",
    )
    p.add_argument("--users", type=Path, default=None, help="user-set folder (style expectations)")
    p.add_argument("--user", type=int, default=0, help="user to score (and, with --run_dir, to load)")
    p.add_argument("--max_scenarios", type=int, default=0, help="cap on scenarios (0 = all)")
    p.add_argument(
        "--render", type=int, nargs="?", const=1, default=0, help="animate N scenarios (default 1)"
    )
    p.add_argument("--batch_scenarios", type=int, default=4, help="scenarios simulated per network call")
    p.add_argument("--planner_iterations", type=int, default=0, help="test-mode GN iterations (0 = 50)")
    p.add_argument("--horizon", type=int, default=150, help="simulated steps (DIPP: 150 = 15 s)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=Path("testing_log"))
    add_cost_term_args(p)
    return p


def parse_config(argv: list[str] | None = None) -> ClosedLoopConfig:
    """CLI → ClosedLoopConfig; bad values exit 2 before anything is written."""
    p = build_parser()
    a = p.parse_args(argv)
    try:
        files = resolve_checkpoints(a.checkpoint, a.run_dir, f"user{a.user}_*.pth" if a.user else "*.pth")
    except ValueError as exc:
        p.error(str(exc))
    if not resolve_inputs(a.test_set):
        p.error(f"--test_set {a.test_set}: no TFRecord files")
    if a.users is not None and not a.users.is_dir():
        p.error(f"--users {a.users} is not a folder")
    try:
        return ClosedLoopConfig(
            name=a.name,
            test_set=a.test_set,
            checkpoints=tuple(str(f) for f in files),
            out=str(a.out),
            structure=a.structure or "",
            cost_weights=a.cost_weights or "",
            users=str(a.users or ""),
            user=a.user,
            max_scenarios=a.max_scenarios,
            render=a.render,
            device=a.device,
            batch_scenarios=a.batch_scenarios,
            planner_iterations=a.planner_iterations,
            horizon=a.horizon,
            cost_terms=a.cost_terms or (),
            cost_module=a.cost_module,
        )
    except ValueError as exc:
        p.error(str(exc))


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
    install_warning_filters()
    summary = run_closed_loop(cfg)
    return 0 if any(s["scenarios"] for s in summary.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
