"""`python -m dipp_til.evaluation score --test_set FRAMES_DIR --plans PLANS.npz --out DIR`.

Scores plans produced by any planner with DIPP's and PP-TIL's open-loop metrics
(`dipp_til.evaluation.score`). PLANS.npz: `frame_ids` (F,) frame file stems (repeats allowed),
`plans` (F, 50, 3) ego-frame x, y, heading, optional `predictions` (F, 10, 50, 3). Writes
DIR/frames.csv, DIR/summary.json, DIR/summary.md. Bad input: one error line, exit code 2, nothing
written.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from dipp_til.entry import setup_entry_point
from dipp_til.evaluation.score import ScoreInputError, run_score


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m dipp_til.evaluation",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("score", help="score any planner's plans on a frame folder")
    s.add_argument("--test_set", type=Path, required=True, help="folder of frames (.npz)")
    s.add_argument("--plans", type=Path, required=True, help="PLANS.npz (frame_ids, plans[, predictions])")
    s.add_argument("--out", type=Path, required=True, help="output folder")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    try:
        result = run_score(a.test_set, a.plans, a.out)
    except ScoreInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    d = result["dipp"]
    print(
        f"scored {result['plans']} plans on {result['unique_frames']} frames: "
        f"collision {d['collision']:.2f} %, red light {d['red_light_dipp']:.2f} %, "
        f"off route {d['off_route_dipp']:.2f} % → {a.out}/summary.md"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
