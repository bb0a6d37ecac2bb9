"""Nearest ref-line rows: the dense search against the pruned one by number of points (`DENSE_POINTS`).

`nearest.dense_is_faster(points)` picks `DenseSearch` up to `DENSE_POINTS` points in all (batch × points
per ref line) and `BlockedSearch` above; both give the same rows. This times both on the planner
benchmark's scenes (`bench_planner.bench_scene`, one torch thread) for the two searches the fused planner
makes:
- "ego": the rollout of the scene's controls at the rollout terms' search steps (the odd steps and the
  safety key steps: 29 per scene), the search object built once (as per solve: searched at every point);
- "neighbours": the ten neighbours' predictions at the safety key steps (100 per scene), the search
  object built in every call (as in the safety term's `prepare`, once per solve).
With the entry points' malloc settings (`dipp_til.allocator.keep_freed_memory`), as `bench_planner`.
Per case: the points in all, µs per search (least-CPU repeat), the search `dense_is_faster` picks and
whether it is the faster one; the two searches' rows are checked equal first.
`python -m benchmarks.bench_nearest [--quick]`; quick = fewer batch sizes and calls.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable

import torch

from benchmarks.bench_planner import bench_scene
from dipp_til.allocator import keep_freed_memory
from dipp_til.planning.costs.lane import ODD_STEPS
from dipp_til.planning.costs.safety import KEY_STEPS
from dipp_til.planning.kinematics import bicycle_rollout
from dipp_til.planning.nearest import DENSE_POINTS, BlockedSearch, DenseSearch, dense_is_faster


def _cpu_us(fn: Callable[[], object], calls: int, repeats: int) -> float:
    """Least process-CPU µs per call over `repeats` runs of `calls` calls (after a short warm-up)."""
    for _ in range(max(1, calls // 10)):
        fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.process_time() - start) / calls)
    return best * 1e6


def _points(batch: int) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """{case: (ref line (B, R, 5), points (B, S, 2))} of one benchmark scene."""
    scene = bench_scene(batch)
    traj = bicycle_rollout(scene["controls"], scene["current_state"][:, 0])
    ego = traj[:, sorted(set(ODD_STEPS) | set(KEY_STEPS)), :2]
    neighbours = scene["predictions"][:, :, list(KEY_STEPS), :2].flatten(1, 2)
    return {"ego": (scene["ref_line"], ego), "neighbours": (scene["ref_line"], neighbours)}


def _times(ref: torch.Tensor, points: torch.Tensor, built: bool, calls: int, repeats: int) -> list[float]:
    """µs per search, [dense, pruned]: with the search object built once (`built`) or in every call."""
    if built:
        searches = (DenseSearch(ref), BlockedSearch(ref))
        return [_cpu_us(functools.partial(s.index, points), calls, repeats) for s in searches]
    return [
        _cpu_us(lambda kind=kind: kind(ref).index(points), calls, repeats)
        for kind in (DenseSearch, BlockedSearch)
    ]


def run(quick: bool = False) -> dict:
    allocator = keep_freed_memory()  # as the entry points and `bench_planner` run
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    batches = (1, 2, 4) if quick else (1, 2, 3, 4, 6, 8)
    calls, repeats = (50, 3) if quick else (300, 5)
    cases = []
    try:
        with torch.no_grad():
            for batch in batches:
                for case, (ref, points) in _points(batch).items():
                    rows = DenseSearch(ref).index(points)
                    if not torch.equal(rows, BlockedSearch(ref).index(points)):
                        raise AssertionError(f"dense and pruned rows differ ({case}, B = {batch})")
                    # the rollout's search object is built once per solve, the neighbours' per `prepare`
                    times = _times(ref, points, case == "ego", calls, repeats)
                    count = points.shape[:-1].numel()
                    picks_dense = dense_is_faster(count)
                    cases.append(
                        {
                            "case": case,
                            "batch": batch,
                            "points": count,
                            "dense_us": times[0],
                            "pruned_us": times[1],
                            "dense_over_pruned": times[0] / times[1],
                            "picks": "dense" if picks_dense else "pruned",
                            "picks_faster": picks_dense == (times[0] <= times[1]),
                        }
                    )
    finally:
        torch.set_num_threads(threads)
    return {
        "dense_points": DENSE_POINTS,
        "keep_freed_memory": allocator,
        "cases": cases,
        "table": table(cases),
    }


def table(cases: list[dict]) -> str:
    lines = [
        "| case | B | points | dense µs | pruned µs | dense / pruned | picked | picked the faster |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        lines.append(
            f"| {c['case']} | {c['batch']} | {c['points']} | {c['dense_us']:.0f} | {c['pruned_us']:.0f} | "
            f"{c['dense_over_pruned']:.2f} | {c['picks']} | {'yes' if c['picks_faster'] else 'no'} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    result = run(quick=parser.parse_args().quick)
    print(json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2))
    print(result["table"])
