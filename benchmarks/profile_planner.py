"""Where the planner's time goes: cProfile of `bench_planner`'s calls per mode and batch size.

`python -m benchmarks.profile_planner [--variant fused] [--batches 1 32 128] [--modes train test]
[--top 12] [--threads 1]` prints, per (mode, B), process CPU seconds per call measured without the
profiler, then the top functions by own time (cProfile `tottime`) and by cumulative time among the
planner's own and Theseus' functions, each as a share of the profiled total. Train = forward + backward
(2 GN iterations, unrolled: the backward shows as `run_backward`), test = solve (50 iterations).
Same scenes, weights and calls as `bench_planner` (its variant names; "compiled" compiles in the
warm-up call).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from collections.abc import Sequence

import torch

from benchmarks.bench_planner import (
    DEFAULT_WEIGHTS,
    VARIANTS,
    bench_scene,
    planner_config,
    solve_call,
    train_step,
)
from dipp_til.allocator import keep_freed_memory
from dipp_til.planning import MotionPlanner

OWN = ("dipp_til", "theseus")


def _label(key: tuple) -> str:
    path, line, name = key
    for root in OWN + ("torch",):
        if f"/{root}/" in path:
            path = root + "/" + path.split(f"/{root}/", 1)[1]
            break
    return f"{name} ({path}:{line})" if path != "~" else name


def profile_case(variant: str, mode: str, batch: int, calls: int, top: int) -> str:
    scene = bench_scene(batch)
    make = train_step if mode == "train" else solve_call
    planner = MotionPlanner(config=planner_config(variant), mode=mode)
    fn = make(planner, scene, torch.tensor([DEFAULT_WEIGHTS]))
    fn()  # warm-up
    start = time.process_time()
    for _ in range(calls):
        fn()
    cpu = (time.process_time() - start) / calls
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in stats.values())
    lines = [f"## {variant} {mode} B={batch}: {cpu * 1e3:.1f} ms CPU per call (unprofiled)", "", "own time:"]
    for key, v in sorted(stats.items(), key=lambda kv: -kv[1][2])[:top]:
        lines.append(f"  {100 * v[2] / total:5.1f}%  {v[1] / calls:7.0f} calls  {_label(key)}")
    lines.append("cumulative (dipp_til / theseus):")
    own = [(k, v) for k, v in stats.items() if any(f"/{r}/" in k[0] for r in OWN)]
    for key, v in sorted(own, key=lambda kv: -kv[1][3])[:top]:
        lines.append(f"  {100 * v[3] / total:5.1f}%  {v[1] / calls:7.0f} calls  {_label(key)}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variant", default="fused", choices=VARIANTS)
    parser.add_argument("--batches", type=int, nargs="*", default=[1, 32, 128])
    parser.add_argument("--modes", nargs="*", default=["train", "test"])
    parser.add_argument("--top", type=int, default=12)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    keep_freed_memory()  # as in the entry points and `bench_planner`
    torch.set_num_threads(args.threads)
    for batch in args.batches:
        for mode in args.modes:
            calls = (5 if mode == "train" else 2) if batch < 128 else (2 if mode == "train" else 1)
            print(profile_case(args.variant, mode, batch, calls, args.top), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
