"""Training before/after ("Training"): one pretraining step at B = 32 without and with the
planner, and one PP-TIL fine-tuning step per structure (nn, nn_cf) at N = 64, each for

- "before": the reference configuration — the literal DIPP network restatement of the tests
  (`tests/unit/model/dipp_reference.py`, nn.MultiheadAttention and Python loops over agents and lanes)
  with the same weights (`dipp_til.model.to_dipp_state_dict`), and the all-AutoDiff Theseus planner
  (`PlannerConfig(jacobians="autodiff")`);
- "after": `DIPPPredictor` and the default planner (`PlannerConfig()`: the fused path).

The steps are the library's own: `learning.pretrain.forward_losses` in `learning.loop.StepRunner`
(forward, MFMA loss, planner, backward, clip, Adam) and `learning.finetune.FineTuner.class_step`
(one straight + one turn optimiser step). Each case runs in its own spawned process so its peak RSS
(resource.ru_maxrss, MB, includes the interpreter and imports) is separable; `peak_rss_steps_mb` is the
growth during the measured steps. Times: median wall seconds per step after one warm-up, with process
CPU seconds, thread count and load average. Data: the tests' synthetic frames (see bench_training,
bench_finetune). B = 32 and N = 64 always; quick: small config, 1 measured step per case; full: 2 steps,
and the pretraining step also at the default config.
"""

from __future__ import annotations

import importlib.util
import multiprocessing as mp
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "tests" / "unit" / "model" / "dipp_reference.py"


class _LiteralDIPP(torch.nn.Module):
    """The literal DIPP restatement, returning a `PredictorOutput` so the library's losses accept it."""

    def __init__(self, ours: torch.nn.Module, config) -> None:
        super().__init__()
        from dipp_til.model import to_dipp_state_dict

        spec = importlib.util.spec_from_file_location("dipp_reference", REFERENCE)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)  # type: ignore[union-attr]
        self.net = module.ReferenceDIPP(config)
        self.net.load_state_dict(to_dipp_state_dict(ours))

    def forward(self, ego, neighbors, map_lanes, map_crosswalks):
        from dipp_til.types import PredictorOutput

        return PredictorOutput(*self.net(ego, neighbors, map_lanes, map_crosswalks))


def _planner_config(variant: str):
    from dipp_til.config import PlannerConfig

    return PlannerConfig(jacobians="autodiff") if variant == "before" else PlannerConfig()


def _measure(step, repeats: int) -> dict[str, Any]:
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    step()  # warm-up
    walls, cpus = [], []
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        step()
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "step_s": statistics.median(walls),
        "step_s_all": walls,
        "step_cpu_s": statistics.median(cpus),
        "peak_rss_mb": peak / 1024.0,
        "peak_rss_steps_mb": (peak - rss_before) / 1024.0,
    }


def _pretrain_case(
    variant: str, config_name: str, batch: int, planning: bool, repeats: int, threads: int
) -> dict[str, Any]:
    """One pretraining optimisation step (runs in a spawned process)."""
    torch.set_num_threads(threads)
    from benchmarks.bench_training import _batch
    from dipp_til.config import ModelConfig
    from dipp_til.learning.loop import StepRunner
    from dipp_til.learning.pretrain import forward_losses
    from dipp_til.model import DIPPPredictor
    from dipp_til.planning import make_plan_head

    torch.manual_seed(0)
    config = ModelConfig() if config_name == "default" else ModelConfig.small()
    model = DIPPPredictor(config)
    if variant == "before":
        model = _LiteralDIPP(model, config)
    model.train()
    head = make_plan_head("nn_cf" if planning else "nn", _planner_config(variant), "train")
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-4)
    opt_step = StepRunner(optimizer, model.parameters(), grad_clip=5.0, max_bad_steps=1000)
    data, _ = _batch(batch)

    def step() -> None:
        opt_step(lambda: forward_losses(model, head, data, train=True, plan_loss=planning))

    return {
        "kind": "pretrain",
        "variant": variant,
        "config": config_name,
        "batch": batch,
        "planner": planning,
        "threads": threads,
        **_measure(step, repeats),
    }


def _finetune_case(
    variant: str, ws: dict[str, str], structure: str, batch: int, repeats: int, threads: int, out: str
) -> dict[str, Any]:
    """One Algorithm-1 step (straight + turn class steps) for one structure (runs in a spawned process)."""
    torch.set_num_threads(threads)
    from dipp_til.config import FinetuneConfig
    from dipp_til.learning.finetune import FineTuner, load_inputs
    from dipp_til.learning.finetune_data import expert_classes
    from dipp_til.learning.finetune_model import make_cost_weights
    from dipp_til.planning import make_plan_head
    from dipp_til.style.classify import STYLE_CLASSES

    cfg = FinetuneConfig(
        pretrained=ws["pre"],
        train_set=ws["train"],
        users=ws["users"],
        user="1",
        num_users=1,
        structure=structure,
        update="nn_cf" if structure == "nn_cf" else "nn",
        batch_size=batch,
        out=out,
        planner=_planner_config(variant),
    )
    inputs = load_inputs(cfg)
    files, classes = expert_classes(cfg.train_set)
    model = inputs.pretrained.build_model()
    head = make_plan_head(structure, cfg.planner, "train")
    weights = make_cost_weights(cfg, model, head)
    if variant == "before":
        model = _LiteralDIPP(model, inputs.pretrained.model_config)
    tuner = FineTuner(cfg, model, weights, head, inputs.users[1], files, classes, 0)

    ok: list[float] = []

    def step() -> None:
        ok.extend(tuner.class_step(c).get("ok", 0.0) for c in STYLE_CLASSES)

    timing = _measure(step, repeats)
    return {
        "kind": "finetune",
        "variant": variant,
        "structure": structure,
        "batch": batch,
        "threads": threads,
        "class_steps_ok": int(sum(ok)),
        "class_steps": len(ok),
        **timing,
    }


def _run_case(fn, *args) -> dict[str, Any]:
    with mp.get_context("spawn").Pool(1) as pool:
        result = pool.apply(fn, args)
    result["load_avg_1min"] = os.getloadavg()[0]
    return result


def _ratios(cases: list[dict[str, Any]]) -> dict[str, float]:
    """after / before step time (and peak RSS) per matching case."""

    def key(c):
        return tuple(c.get(k) for k in ("kind", "config", "batch", "planner", "structure"))

    before = {key(c): c for c in cases if c["variant"] == "before"}
    out = {}
    for c in cases:
        if c["variant"] == "after" and key(c) in before:
            b = before[key(c)]
            label = "_".join(str(v) for v in key(c) if v is not None)
            out[f"{label}_time_ratio"] = c["step_s"] / b["step_s"]
            out[f"{label}_rss_ratio"] = c["peak_rss_mb"] / b["peak_rss_mb"]
    return out


def table(cases: list[dict[str, Any]]) -> str:
    """Markdown before/after table of one run: median wall (CPU) s per step and after / before."""

    def label(c):
        if c["kind"] == "pretrain":
            return f"pretrain {c['config']} B={c['batch']} " + ("planner" if c["planner"] else "no planner")
        return f"finetune {c['structure']} N={c['batch']}"

    before = {label(c): c for c in cases if c["variant"] == "before"}
    lines = ["| step | before s (CPU s) | after s (CPU s) | after / before (CPU) |", "|---|---|---|---|"]
    for c in cases:
        b = before.get(label(c))
        if c["variant"] != "after" or b is None:
            continue
        ratio, cpu_ratio = c["step_s"] / b["step_s"], c["step_cpu_s"] / b["step_cpu_s"]
        lines.append(
            f"| {label(c)} | {b['step_s']:.3f} ({b['step_cpu_s']:.3f}) | {c['step_s']:.3f} "
            f"({c['step_cpu_s']:.3f}) | {ratio:.2f} ({cpu_ratio:.2f}) |"
        )
    return "\n".join(lines)


def run(quick: bool = False) -> dict[str, Any]:
    """Every case before and after (interleaved), with after/before ratios."""
    from benchmarks.bench_finetune import _workspace

    threads = torch.get_num_threads()
    batch, n, repeats = 32, 64, (1 if quick else 2)
    configs = ("small",) if quick else ("small", "default")
    cases = []
    for config_name in configs:
        for planning in (False, True):
            for variant in ("before", "after"):
                args = (variant, config_name, batch, planning, repeats, threads)
                cases.append(_run_case(_pretrain_case, *args))
    with tempfile.TemporaryDirectory() as tmp:
        ws = {k: str(v) for k, v in _workspace(Path(tmp)).items()}
        for structure in ("nn", "nn_cf"):
            for variant in ("before", "after"):
                out = str(Path(tmp) / f"{structure}_{variant}")
                cases.append(_run_case(_finetune_case, variant, ws, structure, n, repeats, threads, out))
    return {
        "quick": quick,
        "threads": threads,
        "cases": cases,
        "ratios": _ratios(cases),
        "table": table(cases),
        "note": "median wall s per step; peak RSS per case process (spawned)",
    }


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action=argparse.BooleanOptionalAction, default=False)
    result = run(quick=parser.parse_args().quick)
    print(json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2))
    print(result["table"])
