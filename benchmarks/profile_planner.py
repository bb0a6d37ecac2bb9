"""Where the planner's time goes: cProfile of `bench_planner`'s calls per mode and batch size.

`python -m benchmarks.profile_planner [--variant fused] [--batches 1 32 128] [--modes train test]
[--top 12] [--threads 1] [--blocks]` prints, per (mode, B), process CPU seconds per call measured without
the profiler, then the top functions by own time (cProfile `tottime`) and by cumulative time among the
planner's own and Theseus' functions, each as a share of the profiled total. With `--blocks`, instead of
cProfile (whose per-call overhead inflates small Python functions): wall-clock time per call in a few
named blocks (`BLOCKS`: the solve, the point evaluations, normal equations, linear solves, backward),
timed by wrappers around those methods, as shares of the call. Train = forward + backward
(2 GN iterations, unrolled: the backward shows as `run_backward`), test = solve (50 iterations).
Same scenes, weights and calls as `bench_planner` (its variant names; "compiled" compiles in the
warm-up call).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import functools
import pstats
import time
from collections import Counter
from collections.abc import Iterator, Sequence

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
from dipp_til.planning.fused import FusedTermsCost
from dipp_til.planning.rollout_rows import RolloutRows
from dipp_til.warning_filters import theseus_import_quiet

with theseus_import_quiet():
    import theseus as th

OWN = ("dipp_til", "theseus")
# (class, method, label) of the blocks `block_case` times; nested blocks are shares of the same call.
BLOCKS = (
    (th.TheseusLayer, "forward", "Theseus solve (layer forward)"),
    (
        FusedTermsCost,
        "_compute",
        "  point evaluations (rollout, residuals, search, once-per-solve constants)",
    ),
    (FusedTermsCost, "normal_equations", "  normal equations"),
    (RolloutRows, "_compute_factors", "    rollout Jacobian factors"),
    (th.GaussNewton, "compute_delta", "  linear solves"),
    (torch.Tensor, "backward", "backward (train)"),
)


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


@contextlib.contextmanager
def _timed_blocks(seconds: Counter, calls: Counter) -> Iterator[None]:
    """Wrap the `BLOCKS` methods with wall-clock timers (restored on exit)."""
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in BLOCKS]

    def timed(method, label):
        @functools.wraps(method)
        def call(*args, **kwargs):
            start = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                seconds[label] += time.perf_counter() - start
                calls[label] += 1

        return call

    try:
        for (owner, name, method), (_, _, label) in zip(saved, BLOCKS):
            setattr(owner, name, timed(method, label))
        yield
    finally:
        for owner, name, method in saved:
            setattr(owner, name, method)


def block_case(variant: str, mode: str, batch: int, calls: int) -> dict:
    """Wall-clock seconds per call in total and per `BLOCKS` label (with the label's calls per call)."""
    scene = bench_scene(batch)
    make = train_step if mode == "train" else solve_call
    planner = MotionPlanner(config=planner_config(variant), mode=mode)
    fn = make(planner, scene, torch.tensor([DEFAULT_WEIGHTS]))
    fn()  # warm-up
    seconds: Counter = Counter()
    counts: Counter = Counter()
    with _timed_blocks(seconds, counts):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        total = (time.perf_counter() - start) / calls
    blocks = {label: (seconds[label] / calls, counts[label] / calls) for _, _, label in BLOCKS}
    return {"total_s": total, "blocks": blocks}


def format_blocks(variant: str, mode: str, batch: int, result: dict) -> str:
    total = result["total_s"]
    lines = [f"## {variant} {mode} B={batch}: {total * 1e3:.2f} ms wall per call (timed blocks)"]
    for label, (sec, count) in result["blocks"].items():
        lines.append(f"  {100 * sec / total:5.1f}%  {sec * 1e3:8.3f} ms  {count:4.0f} calls  {label}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variant", default="fused", choices=VARIANTS)
    parser.add_argument("--batches", type=int, nargs="*", default=[1, 32, 128])
    parser.add_argument("--modes", nargs="*", default=["train", "test"])
    parser.add_argument("--top", type=int, default=12)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--blocks", action="store_true", help="time named blocks instead of cProfile")
    args = parser.parse_args(argv)
    keep_freed_memory()  # as in the entry points and `bench_planner`
    torch.set_num_threads(args.threads)
    for batch in args.batches:
        for mode in args.modes:
            calls = (5 if mode == "train" else 2) if batch < 128 else (2 if mode == "train" else 1)
            if args.blocks:
                calls *= 40 if batch == 1 and mode == "train" else 4
                result = block_case(args.variant, mode, batch, calls)
                print(format_blocks(args.variant, mode, batch, result), flush=True)
            else:
                print(profile_case(args.variant, mode, batch, calls, args.top), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
