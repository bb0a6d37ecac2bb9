"""DIPP predictor: forward and forward+backward time at B = 32 (default and small config), parameters.

Forward is eval mode under `torch.no_grad()`; forward+backward is train mode (dropout on) with a
loss touching every output. Times are medians over `repeats` after one warm-up call, with the
process's current torch thread count (reported). Upstream DIPP on the project's 2-core machine:
≈ 3.0 s forward, ≈ 10 s per training step at the default (README "Pretraining"). The full run also times the
literal DIPP restatement of the tests (`tests/unit/model/dipp_reference.py`: nn.MultiheadAttention,
loops over agents and lanes) with the same weights, interleaved in the same process, and reports
our time / its time (robust to machine load, unlike the absolute times).
"""

from __future__ import annotations

import importlib.util
import statistics
import time
from pathlib import Path

import torch

from dipp_til.config import ModelConfig
from dipp_til.model import DIPPPredictor, load_dipp_state_dict, num_parameters, random_inputs

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "unit" / "model" / "dipp_reference.py"


def _loss(model: torch.nn.Module, inputs) -> torch.Tensor:
    """Scalar touching every output (ours: PredictorOutput; the literal reference: a 4-tuple)."""
    out = model(*inputs)
    parts = (out.plans, out.predictions, out.scores, out.cost_weights) if hasattr(out, "plans") else out
    return sum(t.square().mean() for t in parts)


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up (allocator, oneDNN kernels)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _steps(model: torch.nn.Module, inputs):
    def forward() -> None:
        model.eval()
        with torch.no_grad():
            model(*inputs)

    def forward_backward() -> None:
        model.train()
        model.zero_grad(set_to_none=True)
        _loss(model, inputs).backward()

    return forward, forward_backward


def measure(
    config: ModelConfig, batch: int, repeats: int, seed: int = 0, blank_fraction: float = 0.0
) -> dict[str, float]:
    """Times in seconds for one config and batch size (blank_fraction: share of all-zero map elements)."""
    torch.manual_seed(seed)
    model = DIPPPredictor(config)
    inputs = random_inputs(
        batch, seed=seed, num_neighbors=config.num_neighbors, blank_fraction=blank_fraction
    )
    forward, forward_backward = _steps(model, inputs)
    return {
        "batch": batch,
        "blank_fraction": blank_fraction,
        "parameters": num_parameters(model),
        "forward_s": _median_time(forward, repeats),
        "forward_backward_s": _median_time(forward_backward, repeats),
    }


def versus_literal_dipp(
    config: ModelConfig, batch: int, repeats: int, seed: int = 0, blank_fraction: float = 0.0
) -> dict[str, float] | None:
    """Ours / literal-DIPP time ratios with identical weights and inputs (None without the tests folder).

    The literal restatement attends over every point of every map element; ours skips the blank ones, so
    its ratio falls as `blank_fraction` grows.
    """
    if not REFERENCE.is_file():
        return None
    spec = importlib.util.spec_from_file_location("dipp_reference", REFERENCE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    torch.manual_seed(seed)
    reference = module.ReferenceDIPP(config)
    ours = load_dipp_state_dict(DIPPPredictor(config), reference.state_dict())
    inputs = random_inputs(
        batch, seed=seed, num_neighbors=config.num_neighbors, blank_fraction=blank_fraction
    )
    times: dict[str, list[float]] = {}
    pairs = {"ours": _steps(ours, inputs), "literal": _steps(reference, inputs)}
    for fns in pairs.values():
        for fn in fns:
            fn()  # warm-up
    for _ in range(repeats):
        for name, fns in pairs.items():
            for step, label in enumerate(("forward", "forward_backward")):
                start = time.perf_counter()
                fns[step]()
                times.setdefault(f"{name}_{label}_s", []).append(time.perf_counter() - start)
    med = {k: statistics.median(v) for k, v in times.items()}
    med["forward_ratio"] = med["ours_forward_s"] / med["literal_forward_s"]
    med["forward_backward_ratio"] = med["ours_forward_backward_s"] / med["literal_forward_backward_s"]
    return {"batch": batch, "blank_fraction": blank_fraction, **med}


# Share of blank lanes / crosswalks in the reproduction study's synthetic frames (0.55 / 0.54).
STUDY_BLANK_FRACTION = 0.55


def run(quick: bool = False) -> dict:
    """{"threads", "small", "small_padded", "default", "default_padded", "default_vs_literal_dipp",
    "default_padded_vs_literal_dipp"}; "padded": `STUDY_BLANK_FRACTION` of the map elements blank.
    quick: the small config at B = 8 only, without and with blank elements."""
    result: dict = {"threads": torch.get_num_threads()}
    padded = STUDY_BLANK_FRACTION
    if quick:
        result["small"] = measure(ModelConfig.small(), batch=8, repeats=2)
        result["small_padded"] = measure(ModelConfig.small(), batch=8, repeats=2, blank_fraction=padded)
        return result
    for name, config in (("small", ModelConfig.small()), ("default", ModelConfig())):
        result[name] = measure(config, batch=32, repeats=3)
        result[f"{name}_padded"] = measure(config, batch=32, repeats=3, blank_fraction=padded)
    result["default_vs_literal_dipp"] = versus_literal_dipp(ModelConfig(), batch=32, repeats=2)
    result["default_padded_vs_literal_dipp"] = versus_literal_dipp(
        ModelConfig(), batch=32, repeats=2, blank_fraction=padded
    )
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
