"""Cells in parallel: throughput of fine-tuning steps with 1 process × 2 torch threads (two runs one after
the other) vs 2 worker processes × 1 thread (the two runs at once, as `reproduce --jobs 2`). NN structure,
N = 64, P = 0.5, TIL, the small network, `bench_finetune`'s frames. Rounds alternate the two set-ups so that
a shared machine's load hits both alike; reported per set-up: wall seconds per model-step (throughput) and
CPU seconds per model-step (process + workers). quick = N 16, fewer steps.
"""

from __future__ import annotations

import logging
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import torch

LOG = logging.getLogger(__name__)


def _steps(ws: dict[str, Path], batch: int, steps: int, out: Path, threads: int) -> float:
    """`steps` Algorithm-1 steps (after one warm-up step) at `threads` torch threads; returns CPU seconds."""
    from benchmarks.bench_finetune import _time_structure

    torch.set_num_threads(threads)
    start = time.process_time()
    _time_structure(ws, "nn", batch, steps, out)
    return time.process_time() - start


def run(quick: bool = False, rounds: int = 2) -> dict[str, Any]:
    from benchmarks.bench_finetune import _workspace

    batch, steps = (16, 1) if quick else (64, 2)
    ctx = multiprocessing.get_context("spawn")
    seqs, pars = [], []
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(2, mp_context=ctx) as pool:
        ws = _workspace(Path(tmp))
        list(pool.map(_steps, [ws] * 2, [batch] * 2, [1] * 2, [Path(tmp) / "w0", Path(tmp) / "w1"], [1, 1]))
        for _ in range(rounds):
            t = time.perf_counter()
            cpu = sum(pool.submit(_steps, ws, batch, steps, Path(tmp) / "s", 2).result() for _ in range(2))
            seqs.append((time.perf_counter() - t, cpu))
            t = time.perf_counter()
            futures = [pool.submit(_steps, ws, batch, steps, Path(tmp) / f"p{i}", 1) for i in range(2)]
            cpu = sum(f.result() for f in futures)
            pars.append((time.perf_counter() - t, cpu))
            LOG.info("round: jobs 1 × 2 threads %s, jobs 2 × 1 thread %s (wall, cpu s)", seqs[-1], pars[-1])
    model_steps = 2 * (steps + 1)

    def per_step(runs: list[tuple[float, float]]) -> dict[str, float]:
        wall, cpu = (sum(r[i] for r in runs) / len(runs) / model_steps for i in (0, 1))
        return {"wall_s_per_model_step": wall, "cpu_s_per_model_step": cpu}

    seq, par = per_step(seqs), per_step(pars)
    return {
        "batch_size": batch,
        "model_steps_per_round": model_steps,
        "rounds": rounds,
        "jobs1_threads2": seq,
        "jobs2_threads1": par,
        "throughput_ratio_jobs2_vs_jobs1": seq["wall_s_per_model_step"] / par["wall_s_per_model_step"],
    }


if __name__ == "__main__":
    import json

    logging.basicConfig(level=logging.INFO)
    print(json.dumps(run(quick=False), indent=2))
