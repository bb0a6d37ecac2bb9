"""Pretraining step time (README "Benchmarks"): one optimisation step at B = 32 without and with the planner,
at the default (DIPP) and the small network config; peak memory; frame-loader throughput.

A step is exactly what `dipp_til.learning.pretrain` runs: forward, MFMA loss (+ Theseus planner in
train settings, plan imitation and plan cost), NaN guard, backward, clip, Adam. Each case runs in a
fresh spawned process so that its peak RSS (resource.ru_maxrss) is its own; times are medians after
one warm-up step, with the thread count reported; `step_cpu_s` (process CPU seconds per step) is
less sensitive to other load on a shared machine. Data: the test suite's tiny synthetic frames
(`dipp_til.data.frame_factory.write_tiny_frames`), repeated to fill the batch. Upstream DIPP on the project's
2-core machine: ≈ 10 s per step at the default without planner (README "Pretraining").
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch


def _tiny_frames(folder: Path, count: int) -> list[Path]:
    from dipp_til.data.frame_factory import write_tiny_frames

    return write_tiny_frames(folder, num_frames=count, seed=0)


def _batch(batch_size: int):
    from dipp_til.data.dataset import FrameDataset, collate_frames

    with tempfile.TemporaryDirectory() as tmp:
        dataset = FrameDataset(_tiny_frames(Path(tmp), min(batch_size, 16)))
        items = [dataset[i % len(dataset)] for i in range(batch_size)]
        start = time.perf_counter()
        batch = collate_frames(items)
        collate_s = time.perf_counter() - start
        start = time.perf_counter()
        for item in range(len(dataset)):
            dataset[item]
        load_s = (time.perf_counter() - start) / len(dataset)
    return batch, {
        "frame_load_ms": 1e3 * load_s,
        "collate_ms": 1e3 * collate_s,
        "loader_frames_per_s_one_worker": 1.0 / (load_s + collate_s / batch_size),
    }


def _case(config_name: str, batch_size: int, planning: bool, repeats: int, threads: int) -> dict[str, Any]:
    """One (config, planner on/off) measurement; runs inside a spawned worker process."""
    torch.set_num_threads(threads)
    from dipp_til.config import ModelConfig, PlannerConfig
    from dipp_til.learning.loop import StepRunner
    from dipp_til.learning.pretrain import forward_losses
    from dipp_til.model import DIPPPredictor, num_parameters
    from dipp_til.planning import make_plan_head

    torch.manual_seed(0)
    config = ModelConfig() if config_name == "default" else ModelConfig.small()
    model = DIPPPredictor(config).train()
    head = make_plan_head("nn_cf" if planning else "nn", PlannerConfig(), "train")
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-4)
    step = StepRunner(optimizer, model.parameters(), grad_clip=5.0, max_bad_steps=1000)
    batch, loader = _batch(batch_size)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    def one_step() -> tuple[float, float]:
        start, cpu = time.perf_counter(), time.process_time()
        step(lambda: forward_losses(model, head, batch, train=True, plan_loss=planning))
        return time.perf_counter() - start, time.process_time() - cpu

    one_step()  # warm-up
    measured = [one_step() for _ in range(repeats)]
    times = [wall for wall, _ in measured]
    rss_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "config": config_name,
        "batch": batch_size,
        "planner": planning,
        "threads": threads,
        "parameters": num_parameters(model),
        "step_s": statistics.median(times),
        "step_s_all": times,
        "step_cpu_s": statistics.median(cpu for _, cpu in measured),
        "frames_per_s": batch_size / statistics.median(times),
        "skipped_steps": step.skipped,
        "peak_rss_mb": rss_peak / 1024.0,
        "peak_rss_before_steps_mb": rss_before / 1024.0,
        **loader,
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Quick: small config at B = 4, 1 repeat. Full: default and small at B = 32, 2 repeats each."""
    threads = torch.get_num_threads()
    cases = (
        [("small", 4, False, 1), ("small", 4, True, 1)]
        if quick
        else [(c, 32, p, 2) for c in ("small", "default") for p in (False, True)]
    )
    results = []
    ctx = mp.get_context("spawn")
    for name, batch, planning, repeats in cases:
        with ctx.Pool(1) as pool:
            results.append(pool.apply(_case, (name, batch, planning, repeats, threads)))
    return {"cases": results, "note": "median seconds per optimisation step; peak RSS of the case's process"}


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action=argparse.BooleanOptionalAction, default=False)
    print(json.dumps(run(quick=parser.parse_args().quick), indent=2))
