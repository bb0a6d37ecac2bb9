"""DIPP predictor: forward and forward+backward time at B = 32 (default and small config), parameters.

Forward is eval mode under `torch.no_grad()`; forward+backward is train mode (dropout on) with a
loss touching every output. Times are medians over `repeats` after one warm-up call, with the
process's current torch thread count (reported). Upstream DIPP on the project's 2-core machine:
≈ 3.0 s forward, ≈ 10 s per training step at the default (SPEC §5).
"""

from __future__ import annotations

import statistics
import time

import torch

from dipp_til.config import ModelConfig
from dipp_til.model import DIPPPredictor, num_parameters, random_inputs


def _loss(model: DIPPPredictor, inputs) -> torch.Tensor:
    out = model(*inputs)
    return (
        out.plans.square().mean()
        + out.predictions.square().mean()
        + out.scores.square().mean()
        + (out.cost_weights.sum())
    )


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up (allocator, oneDNN kernels)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(config: ModelConfig, batch: int, repeats: int, seed: int = 0) -> dict[str, float]:
    """Times in seconds for one config and batch size."""
    torch.manual_seed(seed)
    model = DIPPPredictor(config)
    inputs = random_inputs(batch, seed=seed, num_neighbors=config.num_neighbors)

    def forward() -> None:
        model.eval()
        with torch.no_grad():
            model(*inputs)

    def forward_backward() -> None:
        model.train()
        model.zero_grad(set_to_none=True)
        _loss(model, inputs).backward()

    return {
        "batch": batch,
        "parameters": num_parameters(model),
        "forward_s": _median_time(forward, repeats),
        "forward_backward_s": _median_time(forward_backward, repeats),
    }


def run(quick: bool = False) -> dict:
    """{"threads", "small": {...}, "default": {...}}; quick: the small config at B = 8 only."""
    result: dict = {"threads": torch.get_num_threads()}
    if quick:
        result["small"] = measure(ModelConfig.small(), batch=8, repeats=2)
        return result
    result["small"] = measure(ModelConfig.small(), batch=32, repeats=3)
    result["default"] = measure(ModelConfig(), batch=32, repeats=3)
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
