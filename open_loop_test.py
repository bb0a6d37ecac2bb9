"""Open-loop test of a pretrained or fine-tuned model (README "Open-loop evaluation").

    python open_loop_test.py --checkpoint training_log/DIPP/model_5_0.7052.pth --test_set FRAMES/test \
        --users USERS --out testing_log/pretrained [--structure nn_cf --cost_weights human]
    python open_loop_test.py --run_dir finetune_log/nn_til --test_set FRAMES/test --users USERS \
        --out testing_log/nn_til --label "NN / TIL" --render 4

Writes frames.csv (per frame), summary.json, results.md / results.csv (the paper's table layout,
our row next to the paper's) and dipp_results.md / .csv (DIPP's open-loop metrics and layout, on the
test split). In domain: the user's frames; out of domain: the test split. Exit code 1 without test
frames or when a ground-truth style class has none (its metrics would be missing), 3 when any plan
is non-finite (the count is printed; such plans count in no metric).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from dipp_til.evaluation.inference import CLASSIFY_BY
from dipp_til.evaluation.models import resolve_checkpoints
from dipp_til.evaluation.open_loop import OpenLoopConfig, check_cost_terms, run_open_loop
from dipp_til.planning.costs import add_cost_term_args
from dipp_til.planning.plan_head import STRUCTURES
from dipp_til.warning_filters import install_warning_filters


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", action="append", type=Path, help="a .pth checkpoint (repeatable)")
    src.add_argument("--run_dir", type=Path, help="fine-tuning run folder: evaluate all its user checkpoints")
    p.add_argument("--test_set", type=Path, required=True, help="folder of test-split frames")
    p.add_argument("--users", type=Path, default=None, help="user-set folder (python -m dipp_til.data users)")
    p.add_argument("--out", type=Path, default=Path("testing_log/open_loop"))
    p.add_argument(
        "--classify_by",
        choices=CLASSIFY_BY,
        default="gt",
        help="frame class from the ground-truth future (default, as upstream) or the network plan",
    )
    p.add_argument(
        "--structure", choices=STRUCTURES, default=None, help="override the checkpoint's structure"
    )
    p.add_argument(
        "--cost_weights",
        choices=("equal", "human", "pretrained"),
        default=None,
        help="planner weights for nn_cf instead of the checkpoint's",
    )
    p.add_argument("--label", default="", help="table row label, e.g. 'NN&CF / TIL' (default 'None')")
    p.add_argument("--structure_label", choices=("NN", "NN&CF"), default=None)
    p.add_argument("--batch_size", type=int, default=32)
    p.add_argument("--device", default="cpu")
    p.add_argument("--max_frames", type=int, default=0, help="cap on test frames (0 = all)")
    p.add_argument("--render", type=int, nargs="?", const=8, default=0, help="draw N scenes (default 8)")
    p.add_argument("--num_workers", type=int, default=0)
    p.add_argument(
        "--planner_iterations",
        type=int,
        default=0,
        help="test-mode Gauss-Newton iterations (default 0 = upstream's 50; fewer for quick runs)",
    )
    add_cost_term_args(p)
    return p


def parse_config(argv: list[str] | None = None) -> OpenLoopConfig:
    """CLI → OpenLoopConfig; bad values exit 2 before anything is written."""
    p = build_parser()
    a = p.parse_args(argv)
    try:
        files = resolve_checkpoints(a.checkpoint, a.run_dir, "*.pth")
    except ValueError as exc:
        p.error(str(exc))
    if not a.test_set.is_dir():
        p.error(f"--test_set {a.test_set} is not a folder")
    if a.users is not None and not a.users.is_dir():
        p.error(f"--users {a.users} is not a folder")
    try:
        cfg = OpenLoopConfig(
            checkpoints=tuple(str(f) for f in files),
            test_set=str(a.test_set),
            users=str(a.users or ""),
            out=str(a.out),
            classify_by=a.classify_by,
            batch_size=a.batch_size,
            device=a.device,
            max_frames=a.max_frames,
            render=a.render,
            structure=a.structure or "",
            cost_weights=a.cost_weights or "",
            label=a.label,
            structure_label=a.structure_label or "",
            num_workers=a.num_workers,
            planner_iterations=a.planner_iterations,
            cost_terms=a.cost_terms or (),
            cost_module=a.cost_module,
        )
        check_cost_terms(cfg)
    except (ValueError, KeyError) as exc:
        p.error(str(exc))
    return cfg


def main(argv: list[str] | None = None) -> int:
    cfg = parse_config(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    install_warning_filters()
    report = run_open_loop(cfg)
    if report["nonfinite_plans"]:
        print(f"error: {report['nonfinite_plans']} plan(s) are non-finite (NaN / inf)", file=sys.stderr)
        return 3
    if report.get("missing_classes"):
        return 1  # a style class without frames: its metrics are missing (logged)
    return 0 if report["summary"]["out"]["frames"] else 1


if __name__ == "__main__":
    sys.exit(main())
