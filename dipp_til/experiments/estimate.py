"""Time estimate of the reproduction presets from the times measured in a study folder.

Measured there: stage times (`timings.json`: wall and process-CPU seconds), pretraining epoch times
(`pretrain/epoch_times.jsonl`) and, per finished cell (`cells/cells.jsonl`), the fine-tuning and
evaluation seconds. Extrapolation: data stages scale with the number of scenarios; pretraining = the mean
epoch time (scaled by the train + valid scenarios) × the epochs run, or `max_epochs` (an upper
bound) when the measured run was not a full one; a preset's cells (deduplicated
by settings and sharing one fine-tuning run per group of cells that differ only in steps, as the runner
does) cost repeats × the group's largest step count × (seconds per fine-tuning step of their structure)
+ evaluated frames × (seconds per evaluated frame of their structure), with the evaluated share of the
capped test frames as measured (documented single-thread CPU costs, `DOCUMENTED`, where nothing was
measured yet); `cells_jobs` spreads them over the preset's `jobs` single-thread workers and `total_jobs`
is the total with them spread so. CPU seconds are reported next to wall seconds: on a shared machine the
wall time overstates what an idle one needs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from dipp_til.config import FinetuneConfig
from dipp_til.experiments.presets import PRESETS, Preset
from dipp_til.experiments.report import cell_times, study_cells
from dipp_til.experiments.runner import CELLS_FILE, load_done

DATA_STAGES = ("synthesise", "synthesise_valid", "process", "process_valid")
FIXED_STAGES = ("users", "user_recovery", "expert_classes")


def _jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


# Fallback per-structure costs (single-thread CPU seconds, this 2-core machine, README "Time"): used for a
# structure no cell of the folder has measured yet. evaluated_share: non-stationary share of test frames.
DOCUMENTED = {
    "nn": {"finetune_step_cpu": 3.9, "evaluate_frame_cpu": 0.015, "evaluated_share": 0.75},
    "nn_cf": {"finetune_step_cpu": 5.3, "evaluate_frame_cpu": 0.073, "evaluated_share": 0.75},
}


def cell_plan(p: Preset) -> list[dict]:
    """The preset's fine-tuning runs and evaluations as the runner does them: cells deduplicated by
    settings, cells differing only in steps served by one run to their largest step count.
    One entry per run / untrained cell: {structure, model_steps, models_evaluated, frames_in_per_model}."""
    seen: set = set()
    runs: dict = {}
    for c in study_cells(p):
        o = {"alpha": FinetuneConfig.alpha, "proportion": FinetuneConfig.proportion, "steps": p.steps,
             **c.options}  # fmt: skip
        key = (tuple(sorted(o.items())), c.user) if c.trains else (o["structure"], o.get("cost_weights"))
        if key in seen:
            continue
        seen.add(key)
        group = (tuple(sorted((k, v) for k, v in o.items() if k != "steps")), c.user) if c.trains else key
        run = runs.setdefault(group, {"structure": o["structure"], "model_steps": 0, "models_evaluated": 0})
        models = p.repeats if c.trains else 1
        run["model_steps"] = max(run["model_steps"], o["steps"] * models if c.trains else 0)
        run["models_evaluated"] += models
        run["in_frames"] = run.get("in_frames", 0) + 2 * p.frames_per_user * (
            models if c.trains else p.num_users
        )
    return list(runs.values())


def run_seconds(p: Preset, times: dict, clock: str) -> list[float]:
    """Seconds of each run / untrained cell of `cell_plan(p)` under measured per-step / per-frame times
    (the documented ones for what the folder has not measured; no documented wall times)."""
    out = []
    for run in cell_plan(p):
        measured = {k: v for k, v in times.get(run["structure"], {}).items() if not math.isnan(v)}
        t = {**DOCUMENTED.get(run["structure"], {}), **measured}
        frames = run["in_frames"] + run["models_evaluated"] * p.test_frames * t.get(
            "evaluated_share", math.nan
        )
        seconds = run["model_steps"] * t.get(f"finetune_step_{clock}", math.nan)
        out.append(seconds + frames * t.get(f"evaluate_frame_{clock}", math.nan))
    return out


def cell_seconds(p: Preset, times: dict, clock: str) -> float:
    """Seconds of a preset's cells in one process."""
    return sum(run_seconds(p, times, clock))


def estimate(p: Preset, measured: Preset, out: Path) -> dict:
    """{clock: {stage: hours, "total": hours, "cells_jobs": hours, "total_jobs": hours}} for preset p from
    the times measured in `out` (run with `measured`). "cells" and "total" have the cells run one after
    the other; "cells_jobs" spreads them over `p.jobs` single-thread workers (the longest runs first: at
    least the longest run) and "total_jobs" is the total with them spread so, i.e. the run's time with
    `--jobs p.jobs`. Wall seconds per cell measured with that many jobs sharing the machine make "wall"'s
    "total_jobs" the expected wall time of such a run; "cpu"'s is an idle machine's with as many free
    cores."""
    stages = json.loads((out / "timings.json").read_text()) if (out / "timings.json").is_file() else {}
    epochs = _jsonl(out / "pretrain" / "epoch_times.jsonl")
    records = load_done(out / "cells") if (out / "cells" / CELLS_FILE).is_file() else {}
    times = cell_times({r["key"]: r for r in records.values()})
    pretrained = "wall" in stages.get("pretrain", {})  # finished; an entry of only "unfinished" was stopped
    result = {}
    for clock in ("wall", "cpu"):
        scale = p.scenarios / measured.scenarios
        data = sum(stages.get(s, {}).get(clock, math.nan) for s in DATA_STAGES) * scale
        epoch = sum(e[clock] for e in epochs) / len(epochs) if epochs else math.nan
        epoch *= (p.scenarios * (1 - p.test_fraction) + p.valid_scenarios) / (
            measured.scenarios * (1 - measured.test_fraction) + measured.valid_scenarios
        )
        same_data = (p.scenarios, p.valid_scenarios) == (measured.scenarios, measured.valid_scenarios)
        n_epochs = len(epochs) if pretrained and same_data else p.max_epochs
        fixed = sum(stages.get(s, {}).get(clock, 0.0) for s in FIXED_STAGES)
        runs = run_seconds(p, times, clock)
        parts = {"data": data, "pretrain": epoch * n_epochs, "users": fixed, "cells": sum(runs)}
        parts["total"] = sum(parts.values())
        parts["cells_jobs"] = max(sum(runs) / p.jobs, max(runs, default=0.0))
        parts["total_jobs"] = parts["total"] - parts["cells"] + parts["cells_jobs"]
        result[clock] = {k: round(v / 3600, 2) for k, v in parts.items()}
    plan = cell_plan(p)
    result["basis"] = {
        "pretrain_epochs": len(epochs),
        "pretrain_finished": pretrained,
        "cells_measured": len(records),
        "per_structure": times,
        "documented_fallback": DOCUMENTED,
        "jobs": p.jobs,
        "finetune_runs": sum(r["model_steps"] > 0 for r in plan),
        "model_steps": sum(r["model_steps"] for r in plan),
        "models_evaluated": sum(r["models_evaluated"] for r in plan),
        "unit": "hours",
    }
    return result


def estimate_presets(out: Path) -> dict:
    """Estimates of the default and full presets from a study folder (its preset.json says how it ran).
    FileNotFoundError with a message when the folder holds no study."""
    path = out / "preset.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: run (or start) `reproduce --out {out}` first")
    data = json.loads(path.read_text())
    data["planner_iterations"] = data.get("planner_iterations") or 50  # older folders: 0 meant 50
    measured = Preset.from_dict(data)
    return {name: estimate(PRESETS[name], measured, out) for name in ("default", "full")}
