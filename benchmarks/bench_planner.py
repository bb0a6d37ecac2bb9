"""Planner benchmark (SPEC §12): reference (all AutoDiffCostFunction) vs analytic-Jacobian planner.

Measures, in one run and on the same inputs: train-mode forward+backward (B = 32, 2 GN iterations)
and test-mode solve (B = 32, 50 iterations, no grad), the fast/reference ratios (goal ≤ 0.4), and
the maximum difference between the two planners' solutions.
"""

from __future__ import annotations

import logging
import statistics
import time

import torch

from dipp_til.config import PlannerConfig
from dipp_til.planning import MotionPlanner
from dipp_til.planning.scenes import random_scene

log = logging.getLogger(__name__)
DEFAULT_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0, 10.0, 10.0)


def _timed(fn, repeats: int) -> tuple[float, object]:
    """Median wall time (s) over `repeats` calls after one warm-up call, and the last result."""
    out = fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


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
            return planner(scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"],
                           weights).controls

    return solve


def run(quick: bool = False, batch: int = 32, seed: int = 0) -> dict:
    """Time both planners; returns seconds per call, ratios and solution differences (JSON-ready)."""
    scene = {k: v.float() for k, v in random_scene(batch, seed).items()}
    scene["controls"] = scene["controls"] * 0.5
    weights = torch.tensor([DEFAULT_WEIGHTS])
    repeats = 1 if quick else 3
    results: dict = {"batch": batch, "threads": torch.get_num_threads(), "repeats": repeats}
    for mode, make, key in (("train", _train_step, "train_fwd_bwd_s"), ("test", _test_solve, "test_solve_s")):
        solutions = {}
        for jac in ("autodiff", "analytic"):
            planner = MotionPlanner(config=PlannerConfig(jacobians=jac), mode=mode)
            seconds, solutions[jac] = _timed(make(planner, scene, weights), repeats)
            results[f"{key}_{jac}"] = seconds
            log.info("planner %s %s: %.3f s", mode, jac, seconds)
        results[f"{mode}_ratio"] = results[f"{key}_analytic"] / results[f"{key}_autodiff"]
        results[f"{mode}_max_abs_diff"] = (solutions["analytic"] - solutions["autodiff"]).abs().max().item()
    results["goal_ratio"] = 0.4
    results["goal_met"] = results["train_ratio"] <= 0.4 and results["test_ratio"] <= 0.4
    return results


if __name__ == "__main__":
    import json

    logging.basicConfig(level=logging.INFO)
    print(json.dumps(run(), indent=2))
