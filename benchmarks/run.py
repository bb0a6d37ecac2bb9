"""`make bench`: run every benchmarks/bench_*.py `run(quick)` and write one JSON per benchmark.

Timings are reported as ratios against a baseline measured in the same run where a benchmark has one;
nothing here is asserted (no timing thresholds in tests).
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import platform
import sys
import time
from pathlib import Path

import torch

LOG = logging.getLogger("benchmarks")


def discover() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(p.stem for p in here.glob("bench_*.py"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="benchmarks/results", help="folder for the JSON results")
    parser.add_argument("--only", nargs="*", default=None, help="benchmark module names (e.g. bench_planner)")
    parser.add_argument("--quick", action=argparse.BooleanOptionalAction, default=False)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = {
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "processor": platform.processor(),
    }
    failures = 0
    for name in args.only or discover():
        LOG.info("running %s", name)
        start = time.perf_counter()
        try:
            result = importlib.import_module(f"benchmarks.{name}").run(quick=args.quick)
        except Exception as exc:  # keep the other benchmarks going; report the failure
            LOG.exception("%s failed", name)
            result, failures = {"error": repr(exc)}, failures + 1
        record = {"benchmark": name, "env": env, "wall_s": time.perf_counter() - start, "result": result}
        (out / f"{name}.json").write_text(json.dumps(record, indent=2, default=float))
        print(json.dumps(record, indent=2, default=float))
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
