"""Closed-loop test runner (`closed_loop_test.py`): scenarios × models → scenarios.csv, summary.{json,md}.

For each model (a checkpoint, or the user checkpoints of a fine-tuning run) every scenario of the test
files (WOMD TFRecords, synthetic or real) is simulated (`episode`, `driver`), `batch_scenarios` at a
time; a scenario that cannot be simulated is recorded with its end reason and the run goes on.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipp_til.choices import CostInit, Structure
from dipp_til.cli import choice, coerce_choices, option
from dipp_til.config import ConfigBase, DataConfig
from dipp_til.data.process_io import resolve_inputs
from dipp_til.data.womd import read_scenarios
from dipp_til.evaluation.models import load_eval_model
from dipp_til.evaluation.open_loop import load_expectations, planner_config
from dipp_til.evaluation.summary import json_safe
from dipp_til.simulation.driver import simulate
from dipp_til.simulation.episode import Episode, SimConfig
from dipp_til.simulation.policies import NetworkPolicy, Policy
from dipp_til.simulation.scores import SCENARIO_KEYS, scenario_metrics

log = logging.getLogger(__name__)
ID_KEYS = ("model", "user", "file", "scenario_id", "end_reason")
RATE_KEYS = ("collision", "off_route")


@dataclass(frozen=True)
class ClosedLoopConfig(ConfigBase):
    """Closed-loop test settings (closed_loop_test.py); each field's help is its metadata."""

    name: str = option("closed_loop", "run name: outputs go to OUT/NAME")
    test_set: str = option("", "WOMD TFRecord file, folder or glob (raw scenarios)", required=True)
    checkpoints: tuple[str, ...] = option((), ".pth files to simulate", skip=True)
    out: str = option("testing_log", "output folder")
    structure: str = choice(Structure, "", "override the checkpoint's structure", optional=True)
    cost_weights: str = choice(
        CostInit,
        "",
        "planner weights for nn_cf instead of the checkpoint's (pretrained = the network's cost head)",
        optional=True,
    )
    users: str = option("", "user-set folder (style expectations)")
    user: int = option(0, "user to score (and, with --run_dir, to load); 0 = each model's own")
    max_scenarios: int = option(0, "cap on scenarios (0 = all)")
    render: int = option(0, "animate N scenarios (a bare --render animates 1)", const=1)
    device: str = option("cpu", "torch device")
    batch_scenarios: int = option(4, "scenarios simulated per network call")
    planner_iterations: int = option(50, "test-mode Gauss-Newton iterations (upstream 50)")
    planner_compile: bool = option(
        False, "run the planner's per-point kernels through torch.compile (PlannerConfig.compile)"
    )
    horizon: int = option(150, "simulated steps (DIPP: 150 = 15 s)")
    cost_terms: tuple[str, ...] = option(
        (), "planner cost terms, comma-separated (default each checkpoint's own; must match it)"
    )
    cost_module: str = option("", "python module(s), comma-separated, registering user terms")

    def __post_init__(self) -> None:
        coerce_choices(self)
        if min(self.max_scenarios, self.render, self.user) < 0:
            raise ValueError("max_scenarios, render and user must be >= 0")
        if self.batch_scenarios < 1 or self.horizon < 1 or self.planner_iterations < 1:
            raise ValueError("batch_scenarios, horizon and planner_iterations must be >= 1")


def iter_scenarios(test_set: str, limit: int = 0) -> Iterator[tuple[str, object]]:
    """(file name, Scenario) of every record of the test files, in file order, at most `limit` (0 = all)."""
    count = 0
    for path in resolve_inputs(test_set):
        for scenario in read_scenarios(path):
            if limit and count >= limit:
                return
            count += 1
            yield path.name, scenario


def start_episode(scenario, sim: SimConfig, data: DataConfig) -> Episode:
    """Episode.start that never raises: an unexpected error ends the episode at once with its reason."""
    try:
        return Episode.start(scenario, sim, data)
    except Exception as exc:  # noqa: BLE001 — recorded, the run goes on
        log.warning("scenario %s: %r at reset", scenario.scenario_id, exc, exc_info=True)
        ep = Episode(str(scenario.scenario_id), sim, data)
        ep.end_reason = f"error:{type(exc).__name__}"
        return ep


def run_policy(
    policy: Policy,
    scenarios: Sequence[tuple[str, object]],
    sim: SimConfig,
    batch_scenarios: int,
    device: str = "cpu",
    expectations: dict[str, list[float]] | None = None,
    render_dir: Path | None = None,
    render: int = 0,
) -> list[dict]:
    """Simulate `scenarios` with one policy; one record (ID_KEYS + SCENARIO_KEYS) per scenario."""
    data, rows = DataConfig(), []
    for g in range(0, len(scenarios), batch_scenarios):
        chunk = scenarios[g : g + batch_scenarios]
        episodes = [start_episode(sc, sim, data) for _, sc in chunk]
        simulate(episodes, policy, batch_scenarios, device)
        for (fname, _), ep in zip(chunk, episodes):
            row = {
                "model": policy.name,
                "file": fname,
                "scenario_id": ep.scenario_id,
                "end_reason": ep.end_reason,
            }
            row.update(scenario_metrics(ep, expectations))
            rows.append(row)
            if render_dir is not None and len(rows) <= render and ep.steps:
                from dipp_til.simulation.render import animate

                animate(ep, render_dir / f"{policy.name}_{ep.scenario_id}.gif", title=policy.name)
            log.info("%s %s: %s after %d steps", policy.name, ep.scenario_id, ep.end_reason, len(ep.steps))
    return rows


def summarise(rows: Sequence[dict]) -> dict[str, dict]:
    """{model: {"scenarios", "end_reasons", rates in % (RATE_KEYS), means of the other keys}}."""
    out: dict[str, dict] = {}
    for model in dict.fromkeys(r["model"] for r in rows):
        mine = [r for r in rows if r["model"] == model]
        reasons: dict[str, int] = {}
        for r in mine:
            reasons[str(r["end_reason"])] = reasons.get(str(r["end_reason"]), 0) + 1
        entry: dict = {"scenarios": len(mine), "end_reasons": reasons}
        for key in SCENARIO_KEYS:
            vals = np.array([r[key] for r in mine], dtype=np.float64)
            vals = vals[np.isfinite(vals)]
            mean = float(vals.mean()) if vals.size else math.nan
            entry[key] = 100.0 * mean if key in RATE_KEYS else mean
        out[model] = entry
    return out


def write_outputs(out: Path, rows: Sequence[dict], summary: dict, cfg: ClosedLoopConfig) -> None:
    """scenarios.csv, summary.json and summary.md under `out`."""
    with (out / "scenarios.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=[*ID_KEYS, *SCENARIO_KEYS], extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    report = json_safe({"config": cfg.to_dict(), "summary": summary})
    (out / "summary.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "summary.md").write_text(summary_table(summary))


def summary_table(summary: dict) -> str:
    """Markdown table: one row per model (rates in %, means over scenarios)."""
    keys = [k for k in SCENARIO_KEYS if k != "steps"]
    head = ["model", "scenarios", "steps", *keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for model, s in summary.items():
        cells = [model, str(s["scenarios"]), _fmt(s["steps"]), *(_fmt(s[k]) for k in keys)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _fmt(v: float) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"


def run_closed_loop(cfg: ClosedLoopConfig) -> dict:
    """Every model of `cfg` over the test scenarios; writes the outputs; returns the summary dict."""
    out = Path(cfg.out) / cfg.name
    out.mkdir(parents=True, exist_ok=True)
    scenarios = list(iter_scenarios(cfg.test_set, cfg.max_scenarios))
    log.info("closed loop: %d scenarios from %s", len(scenarios), cfg.test_set)
    sim = SimConfig(horizon=cfg.horizon)
    expectations = load_expectations(cfg.users)
    pcfg, heads = planner_config(cfg), {}  # test-mode planner settings; plan heads shared between models
    terms = cfg.cost_terms or None
    rows: list[dict] = []
    for path in cfg.checkpoints:
        model = load_eval_model(
            path, cfg.structure or None, cfg.cost_weights or None, pcfg, cfg.device, terms, heads
        )
        user = cfg.user or model.user or 0
        mine = {cls: v for (u, cls), v in expectations.items() if u == user}
        policy = NetworkPolicy(model)
        render_dir = out / "animations" if cfg.render else None
        part = run_policy(
            policy, scenarios, sim, cfg.batch_scenarios, cfg.device, mine, render_dir, cfg.render
        )
        for r in part:
            r["user"] = user
        rows += part
    summary = summarise(rows)
    write_outputs(out, rows, summary, cfg)
    log.info("closed-loop results in %s", out)
    return summary
