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

from dipp_til.cli import add_config_args, parse_into
from dipp_til.entry import setup_entry_point
from dipp_til.evaluation.models import resolve_checkpoints
from dipp_til.evaluation.open_loop import OpenLoopConfig, check_cost_terms, run_open_loop


def build_parser() -> argparse.ArgumentParser:
    """The models to test (--checkpoint / --run_dir) and every other OpenLoopConfig field."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", action="append", type=Path, help="a .pth checkpoint (repeatable)")
    src.add_argument("--run_dir", type=Path, help="fine-tuning run folder: evaluate all its user checkpoints")
    add_config_args(p, OpenLoopConfig())
    return p


def parse_config(argv: list[str] | None = None) -> OpenLoopConfig:
    """CLI → OpenLoopConfig; bad values exit 2 before anything is written."""
    p = build_parser()
    args = vars(p.parse_args(argv))
    try:
        files = resolve_checkpoints(args.pop("checkpoint"), args.pop("run_dir"), "*.pth")
    except ValueError as exc:
        p.error(str(exc))
    for name in ("test_set", "users"):
        if args.get(name) and not Path(args[name]).is_dir():
            p.error(f"--{name} {args[name]} is not a folder")
    cfg = parse_into(p, OpenLoopConfig(checkpoints=tuple(str(f) for f in files)), args)
    try:
        check_cost_terms(cfg)
    except (ValueError, KeyError) as exc:
        p.error(str(exc))
    return cfg


def main(argv: list[str] | None = None) -> int:
    cfg = parse_config(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    report = run_open_loop(cfg)
    if report["nonfinite_plans"]:
        print(f"error: {report['nonfinite_plans']} plan(s) are non-finite (NaN / inf)", file=sys.stderr)
        return 3
    if report.get("missing_classes"):
        return 1  # a style class without frames: its metrics are missing (logged)
    return 0 if report["summary"]["out"]["frames"] else 1


if __name__ == "__main__":
    sys.exit(main())
