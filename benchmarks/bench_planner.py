"""Planner benchmark (README "Benchmarks"): planner variants against the all-AutoDiff reference.

Variants (`PlannerConfig.jacobians`), all measured in one run on the same inputs, interleaved:
- "autodiff": the reference ("before"), one `th.AutoDiffCostFunction` per term;
- "analytic": the issue-7 path (the previous default), one hand-written cost function per term;
- "fused": the issue-16 path ("after", the default), one cost function built from the term list with
  the normal equations assembled from the shared rollout's Jacobian factors and batched weights;
- "compiled": "fused" with `PlannerConfig.compile` (its per-point kernels through `torch.compile`). Its
  compilation happens in the untimed warm-up call, reported as `compiled_first_call_s`.

For each batch size (1, 32, 128) and mode: train = forward + backward (2 GN iterations, unrolled),
test = solve (50 iterations, no grad). Reports min wall / CPU seconds over interleaved rounds (at least
`--repeats`; cheap cases get more, up to 40, until the case's timed calls took `--min-seconds`: at B = 1 a
train call is ~10 ms and three samples of it are mostly noise), each
variant's ratio to the reference (goals: train ≤ 0.15, test ≤ 0.08; the ratio of the minima, and the
median and range of the rounds' paired CPU ratios: how far the machine's speed moved), the maximum absolute
difference of its solution from the reference's and the 1-minute load average around each case (the
machine may be shared: CPU-time ratios are the robust figure there). With `--float64`, each float32
solution's (the reference's included) max abs error against the reference solved in float64: where
variants differ from the float32 reference by more than the tests' 1e-4, this shows which is nearer.

The planner runs in the processes of the entry points (training, fine-tuning, the open- and closed-loop
tests), which keep freed memory in the process (`dipp_til.allocator.keep_freed_memory`); `run` applies the
same glibc malloc settings before timing (process-wide; `keep_freed_memory` in the result says whether
they are in effect), so every variant is measured as it runs there.
"""

from __future__ import annotations

import logging
import os
import statistics
import time
from collections.abc import Callable, Sequence

import torch

from dipp_til.allocator import keep_freed_memory
from dipp_til.config import PlannerConfig
from dipp_til.planning import MotionPlanner
from dipp_til.planning.scenes import random_scene

log = logging.getLogger(__name__)
DEFAULT_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0, 10.0, 10.0)
REFERENCE = "autodiff"
VARIANTS = ("autodiff", "analytic", "fused", "compiled")
GOALS = {"train": 0.15, "test": 0.08}
# Rounds of one case: at least `repeats`, more while all timed calls together took under MIN_SECONDS (wall).
MIN_SECONDS = 3.0
MAX_ROUNDS = 40


def _timed(
    fns: dict[str, Callable[[], torch.Tensor]],
    repeats: int,
    warmup: bool = True,
    min_seconds: float = 0.0,
    max_rounds: int = MAX_ROUNDS,
):
    """Interleaved timing (a warm-up each if asked, always for "compiled"), then alternating rounds: at least
    `repeats`, and more (up to `max_rounds`) until the timed calls of all variants together took
    `min_seconds` of wall time, so that cheap calls (B = 1) get as many samples as their noise needs.

    Returns (min wall s, min CPU s of this process, last result, warm-up wall s, rounds, CPU s of every round)
    per name; minima are the robust statistic on a shared machine, interleaving keeps the variants under the
    same load (and pairs them round by round: `paired_ratios`).
    """
    results, first = {}, {}
    for name, fn in fns.items():
        if not warmup and name != "compiled":  # compilation is never timed
            continue
        w0 = time.perf_counter()
        results[name] = fn()
        first[name] = time.perf_counter() - w0
    wall: dict[str, list[float]] = {name: [] for name in fns}
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    rounds, spent = 0, 0.0
    while rounds < repeats or (rounds < max_rounds and spent < min_seconds):
        for name, fn in fns.items():
            w0, c0 = time.perf_counter(), time.process_time()
            results[name] = fn()
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
            spent += wall[name][-1]
        rounds += 1
    minima = {n: min(v) for n, v in wall.items()}, {n: min(v) for n, v in cpu.items()}
    return (*minima, results, first, rounds, cpu)


def paired_ratios(times: Sequence[float], reference: Sequence[float]) -> dict[str, float]:
    """Median, least and greatest of the per-round ratios times[r] / reference[r] (the two calls of a round
    run back to back, so each ratio is measured at one moment's machine speed; their spread shows how far
    the speed moved between a variant's call and the reference's, which the ratio of the minima hides)."""
    if len(times) != len(reference) or not times:
        raise ValueError(f"need as many rounds of both, got {len(times)} and {len(reference)}")
    ratios = [t / r for t, r in zip(times, reference)]
    return {"median": statistics.median(ratios), "low": min(ratios), "high": max(ratios)}


def planner_config(variant: str) -> PlannerConfig:
    """The `PlannerConfig` of a variant name."""
    if variant == "compiled":
        return PlannerConfig(jacobians="fused", compile=True)
    return PlannerConfig(jacobians=variant)


def train_step(planner: MotionPlanner, scene: dict[str, torch.Tensor], weights: torch.Tensor):
    """One training-style call: forward through the planner, a loss on the plan, backward."""

    def step():
        init = scene["controls"].clone().requires_grad_(True)
        w = weights.clone().requires_grad_(True)
        out = planner(init, scene["predictions"], scene["ref_line"], scene["current_state"], w)
        (out.trajectory[..., :2].square().mean() + planner.plan_cost(out)).backward()
        return out.controls.detach()

    return step


def solve_call(planner: MotionPlanner, scene: dict[str, torch.Tensor], weights: torch.Tensor):
    def solve():
        with torch.no_grad():
            return planner(
                scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], weights
            ).controls

    return solve


def bench_scene(batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    scene = {k: v.float() for k, v in random_scene(batch, seed).items()}
    scene["controls"] = scene["controls"] * 0.5
    return scene


def _case(
    mode: str,
    batch: int,
    variants: Sequence[str],
    repeats: int,
    warmup: bool,
    seed: int,
    min_seconds: float = MIN_SECONDS,
    float64: bool = False,
) -> dict:
    scene = bench_scene(batch, seed)
    weights = torch.tensor([DEFAULT_WEIGHTS])
    make = train_step if mode == "train" else solve_call
    fns = {v: make(MotionPlanner(config=planner_config(v), mode=mode), scene, weights) for v in variants}
    load_before = os.getloadavg()[0]
    wall, cpu, solutions, first, rounds, per_round = _timed(fns, repeats, warmup, min_seconds)
    case: dict = {
        "mode": mode,
        "batch": batch,
        "rounds": rounds,
        "load_avg_1min": [load_before, os.getloadavg()[0]],
    }
    for v in variants:
        case[f"{v}_s"], case[f"{v}_cpu_s"] = wall[v], cpu[v]
        if v in first:
            case[f"{v}_first_call_s"] = first[v]
        if v != REFERENCE and REFERENCE in variants:
            case[f"{v}_ratio"] = wall[v] / wall[REFERENCE]
            case[f"{v}_cpu_ratio"] = cpu[v] / cpu[REFERENCE]
            case[f"{v}_cpu_ratio_per_round"] = paired_ratios(per_round[v], per_round[REFERENCE])
            case[f"{v}_max_abs_diff"] = (solutions[v] - solutions[REFERENCE]).abs().max().item()
        log.info("planner %s B=%d %s: %.4f s wall, %.4f s cpu", mode, batch, v, wall[v], cpu[v])
    if float64:  # every float32 solution, the reference's included, against the float64 reference's
        exact = float64_solution(mode, scene, weights)
        for v in variants:
            case[f"{v}_max_abs_err_float64"] = (solutions[v].double() - exact).abs().max().item()
    return case


def float64_solution(mode: str, scene: dict[str, torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
    """The all-AutoDiff reference's solution (B, 50, 2) in float64 for the same scene: the yardstick for
    how far each float32 solution (the reference's own included) is from the exact one."""
    planner = MotionPlanner(config=planner_config(REFERENCE), mode=mode)
    return solve_call(planner, {k: v.double() for k, v in scene.items()}, weights.double())()


LABELS = {
    "autodiff": "before: autodiff (reference)",
    "analytic": "analytic (previous)",
    "fused": "after: fused",
    "compiled": "after: fused, compiled",
}


def table(cases: Sequence[dict], variants: Sequence[str]) -> str:
    """Markdown before/after table of one run: CPU (wall) s per call, CPU (wall) ratio of the minima to the
    reference's, and the median (range) of the rounds' paired CPU ratios."""
    labels = " | ".join(LABELS.get(v, v) for v in variants)
    head = f"| mode | B | rounds | {labels} | goal | load 1 min |"
    lines = [head, "|" + "---|" * (len(variants) + 5)]
    for c in cases:
        cells = []
        for v in variants:
            ratio = c.get(f"{v}_cpu_ratio")
            extra = ""
            if ratio is not None:
                pr = c[f"{v}_cpu_ratio_per_round"]
                extra = (
                    f": {ratio:.3f}× ({c[f'{v}_ratio']:.3f}×); per round {pr['median']:.3f}× "
                    f"({pr['low']:.3f}–{pr['high']:.3f}×)"
                )
            cells.append(f"{c[f'{v}_cpu_s']:.4f} ({c[f'{v}_s']:.4f}) s" + extra)
        load = "–".join(f"{x:.1f}" for x in c["load_avg_1min"])
        lines.append(
            f"| {c['mode']} | {c['batch']} | {c['rounds']} | "
            + " | ".join(cells)
            + f" | ≤ {GOALS[c['mode']]}× | {load} |"
        )
    return "\n".join(lines)


def run(
    quick: bool = False,
    batches: Sequence[int] = (1, 32, 128),
    variants: Sequence[str] = VARIANTS,
    repeats: int | None = None,
    seed: int = 0,
    threads: int | None = 2,
    min_seconds: float | None = None,
    float64: bool = False,
) -> dict:
    """Time the variants per batch size and mode; seconds per call, ratios to the reference, gaps."""
    allocator = keep_freed_memory()
    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    repeats = repeats or (1 if quick else 3)
    min_seconds = (0.0 if quick else MIN_SECONDS) if min_seconds is None else min_seconds
    try:
        cases = [
            _case(mode, b, variants, repeats, not quick, seed, min_seconds, float64)
            for b in batches
            for mode in ("train", "test")
        ]
    finally:
        torch.set_num_threads(old_threads)
    return {
        "quick": quick,
        "keep_freed_memory": allocator,
        "threads": threads or old_threads,
        "repeats": repeats,
        "min_seconds": min_seconds,
        "statistic": "min over interleaved rounds (at least `repeats`; more while under `min_seconds`); "
        "per round: the median and range of the rounds' paired CPU ratios",
        "goals": GOALS,
        "cases": cases,
        "table": table(cases, variants),
        "goal_met": _goal_met(cases, variants, "ratio"),
        "goal_met_cpu": _goal_met(cases, variants, "cpu_ratio"),
        "goal_met_per_round": _goal_met(cases, variants, "cpu_ratio_per_round"),
    }


def _goal_met(cases: Sequence[dict], variants: Sequence[str], ratio: str) -> dict[str, bool]:
    """Per variant measured against the reference: whether every case meets its mode's goal (by the median of
    the paired per-round ratios for "cpu_ratio_per_round")."""

    def value(case: dict, v: str) -> float:
        got = case[f"{v}_{ratio}"]
        return got["median"] if isinstance(got, dict) else got

    return {
        v: all(value(c, v) <= GOALS[c["mode"]] for c in cases)
        for v in variants
        if cases and all(f"{v}_{ratio}" in c for c in cases)
    }


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batches", type=int, nargs="*", default=[1, 32, 128])
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS))
    parser.add_argument("--repeats", type=int, default=3, help="fewest interleaved rounds per case")
    parser.add_argument(
        "--min-seconds",
        type=float,
        default=MIN_SECONDS,
        help=f"more rounds (up to {MAX_ROUNDS}) while all timed calls of a case took less wall time",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--float64",
        action="store_true",
        help="also report each float32 solution's max abs error against the float64 reference's",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO)
    result = run(
        batches=args.batches,
        variants=args.variants,
        repeats=args.repeats,
        threads=args.threads,
        min_seconds=args.min_seconds,
        float64=args.float64,
    )
    print(json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2))
    print(result["table"])
