"""Planner benchmark (SPEC §12): reference (all AutoDiffCostFunction) vs analytic-Jacobian planner.

Measures, in one run and on the same inputs: train-mode forward+backward (B = 32, 2 GN iterations)
and test-mode solve (B = 32, 50 iterations, no grad), the fast/reference ratios (goal ≤ 0.4), and
the maximum difference between the two planners' solutions.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import torch

from dipp_til.config import PlannerConfig
from dipp_til.planning import MotionPlanner
from dipp_til.planning.scenes import random_scene

log = logging.getLogger(__name__)
DEFAULT_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0, 10.0, 10.0)


def _timed_pair(
    fns: dict[str, Callable[[], torch.Tensor]], repeats: int, warmup: bool = True
) -> tuple[dict, dict, dict]:
    """Interleaved timing of several callables (one warm-up each if asked, then `repeats` alternating rounds).

    Returns (min wall s, min CPU s of this process, last result) per name; minima are the robust
    statistic on a shared machine, interleaving keeps both planners under the same load.
    """
    results = {name: fn() for name, fn in fns.items()} if warmup else {}
    wall: dict[str, list[float]] = {name: [] for name in fns}
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            w0, c0 = time.perf_counter(), time.process_time()
            results[name] = fn()
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
    return {n: min(v) for n, v in wall.items()}, {n: min(v) for n, v in cpu.items()}, results


def _train_step(planner: MotionPlanner, scene: dict[str, torch.Tensor], weights: torch.Tensor):
    def step():
        init = scene["controls"].clone().requires_grad_(True)
        w = weights.clone().requires_grad_(True)
        out = planner(init, scene["predictions"], scene["ref_line"], scene["current_state"], w)
        (out.trajectory[..., :2].square().mean() + planner.plan_cost(out)).backward()
        return out.controls.detach()

    return step


def _test_solve(planner: MotionPlanner, scene: dict[str, torch.Tensor], weights: torch.Tensor):
    def solve():
        with torch.no_grad():
            return planner(
                scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"], weights
            ).controls

    return solve


def run(quick: bool = False, batch: int = 32, seed: int = 0) -> dict:
    """Time both planners on the same inputs; seconds per call, fast/reference ratios, solution gaps."""
    scene = {k: v.float() for k, v in random_scene(batch, seed).items()}
    scene["controls"] = scene["controls"] * 0.5
    weights = torch.tensor([DEFAULT_WEIGHTS])
    repeats = 1 if quick else 3
    results: dict = {
        "quick": quick,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "repeats": repeats,
        "statistic": "min over interleaved repeats",
    }
    for mode, make, key in (("train", _train_step, "train_fwd_bwd"), ("test", _test_solve, "test_solve")):
        fns = {
            jac: make(MotionPlanner(config=PlannerConfig(jacobians=jac), mode=mode), scene, weights)
            for jac in ("autodiff", "analytic")
        }
        wall, cpu, solutions = _timed_pair(fns, repeats, warmup=not quick)
        for jac in fns:
            results[f"{key}_{jac}_s"] = wall[jac]
            results[f"{key}_{jac}_cpu_s"] = cpu[jac]
            log.info("planner %s %s: %.3f s wall, %.3f s cpu", mode, jac, wall[jac], cpu[jac])
        results[f"{mode}_ratio"] = wall["analytic"] / wall["autodiff"]
        results[f"{mode}_cpu_ratio"] = cpu["analytic"] / cpu["autodiff"]
        results[f"{mode}_max_abs_diff"] = (solutions["analytic"] - solutions["autodiff"]).abs().max().item()
    results["goal_ratio"] = 0.4
    results["goal_met"] = results["train_ratio"] <= 0.4 and results["test_ratio"] <= 0.4
    return results


if __name__ == "__main__":
    import json

    logging.basicConfig(level=logging.INFO)
    print(json.dumps(run(), indent=2))
