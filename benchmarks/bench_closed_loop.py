"""Closed-loop simulation speed: ms per simulated step and scenarios per minute.

Synthetic 20-s scenarios (in memory), episodes of `steps` steps from step 19, for: the log-replay
policy (the simulator alone: observation from the frame-extraction code, rollout, collision and
off-route checks; the baseline), the network's plan (small and default `ModelConfig`, random
weights: the network's cost does not depend on them; the planner may stop early on convergence) and
network + test-mode Theseus planner (equal weights, upstream's 50 GN iterations, best solution). Each is
run one scenario at a time and `batch` scenarios per policy call. ms per step = wall time / simulated
steps over all scenarios (episodes may end early, e.g. off route); cpu_ms_per_step is the same with
the process CPU time (robust to other jobs on a shared machine); scenarios per minute are for full
151-step episodes at the wall (and CPU) rate.
Ratios are against the log-replay baseline measured in the same run. Single-threaded torch.
"""

from __future__ import annotations

import time
from typing import Any

import torch

FULL_EPISODE = 151  # steps of DIPP's 15-s closed-loop episode (t = 20 … 170)


def _scenarios(n: int) -> list:
    from dipp_til.data.synth.convert import to_proto
    from dipp_til.data.synth.scenario import generate

    return [to_proto(generate(11, i, 20.0)) for i in range(n)]


def _policies(quick: bool) -> dict[str, Any]:
    from dipp_til.config import ModelConfig, PlannerConfig
    from dipp_til.evaluation.inference import EvalModel
    from dipp_til.learning.cost_weights import initial_weights
    from dipp_til.model import DIPPPredictor
    from dipp_til.planning.plan_head import make_plan_head
    from dipp_til.simulation.policies import LogReplayPolicy, NetworkPolicy
    from dipp_til.style import STYLE_CLASSES

    torch.manual_seed(0)
    heads = {s: make_plan_head(s, PlannerConfig(), "test") for s in ("nn", "nn_cf")}
    weights = initial_weights("equal", heads["nn_cf"].terms)[None].expand(len(STYLE_CLASSES), -1).clone()
    out: dict[str, Any] = {"log_replay": LogReplayPolicy()}
    sizes = (
        {"small": ModelConfig.small()} if quick else {"small": ModelConfig.small(), "default": ModelConfig()}
    )
    for size, cfg in sizes.items():
        net = DIPPPredictor(cfg).eval()
        out[f"{size}_nn"] = NetworkPolicy(EvalModel(net, heads["nn"], name=size))
        out[f"{size}_nn_cf"] = NetworkPolicy(EvalModel(net, heads["nn_cf"], weights, name=size))
    return out


def _time(policy, scenarios: list, steps: int, batch: int) -> dict[str, float]:
    from dipp_til.simulation.driver import simulate
    from dipp_til.simulation.episode import Episode, SimConfig

    sim = SimConfig(horizon=steps - 1)  # the episode ends once t > 19 + horizon: `steps` steps
    episodes = [Episode.start(sc, sim) for sc in scenarios]
    start, cpu = time.perf_counter(), time.process_time()
    simulate(episodes, policy, batch)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    done = max(sum(len(e.steps) for e in episodes), 1)
    ms = 1000.0 * wall / done
    return {
        "ms_per_step": ms,
        "cpu_ms_per_step": 1000.0 * cpu / done,
        "steps": done,
        "scenarios_per_minute": 60000.0 / (ms * FULL_EPISODE),
        "scenarios_per_minute_cpu": 60000.0 * done / (1000.0 * max(cpu, 1e-9) * FULL_EPISODE),
        "end_reasons": sorted({str(e.end_reason) for e in episodes}),
    }


def run(quick: bool = False) -> dict[str, Any]:
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        n, steps, batch = (2, 5, 2) if quick else (4, 20, 4)
        scenarios = _scenarios(n)
        result: dict[str, Any] = {"scenarios": n, "steps_per_episode": steps, "batch": batch, "threads": 1}
        for name, policy in _policies(quick).items():
            one = _time(policy, scenarios, steps, 1)
            many = _time(policy, scenarios, steps, batch)
            result[name] = {"one_at_a_time": one, f"batch_{batch}": many}
        base = result["log_replay"]["one_at_a_time"]["ms_per_step"]
        for name in result:
            if isinstance(result[name], dict) and name != "log_replay":
                result[name]["ratio_to_log_replay"] = result[name]["one_at_a_time"]["ms_per_step"] / base
        return result
    finally:
        torch.set_num_threads(previous)


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=2))
