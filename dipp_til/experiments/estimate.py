"""Time estimate of the reproduction presets from the times measured in a study folder.

Measured there: stage times (`timings.json`: wall and process-CPU seconds), pretraining epoch times
(`pretrain/epoch_times.jsonl`) and, per finished cell (`cells/cells.jsonl`), the fine-tuning and
evaluation seconds. Extrapolation: data stages scale with the number of scenarios; pretraining = the mean
epoch time (scaled by the train + valid scenarios) × the epochs run, or `max_epochs` (an upper
bound) when the measured run was not a full one; a preset's cells (deduplicated
by settings as the runner does) cost repeats × steps × (seconds per fine-tuning step of their structure)
+ evaluated frames × (seconds per evaluated frame of their structure), with the evaluated share of the
capped test frames as measured. CPU seconds are reported next to wall
seconds: on a shared machine the wall time overstates what an idle one needs.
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


def cell_seconds(p: Preset, times: dict, clock: str) -> float:
    """Seconds of a preset's unique cells under measured per-step / per-frame times."""
    seen, total = set(), 0.0
    for c in study_cells(p):
        o = {
            "alpha": FinetuneConfig.alpha,
            "proportion": FinetuneConfig.proportion,
            "steps": p.steps,
            **c.options,
        }
        key = (tuple(sorted(o.items())), c.user) if c.trains else (o["structure"], o.get("cost_weights"))
        if key in seen:
            continue
        seen.add(key)
        t = times.get(o["structure"], {})
        models = p.repeats if c.trains else 1
        steps = o["steps"] if c.trains else 0
        in_frames = 2 * p.frames_per_user * (models if c.trains else p.num_users)
        frames = in_frames + models * p.test_frames * t.get("evaluated_share", math.nan)
        total += steps * models * t.get(f"finetune_step_{clock}", math.nan)
        total += frames * t.get(f"evaluate_frame_{clock}", math.nan)
    return total


def estimate(p: Preset, measured: Preset, out: Path) -> dict:
    """{clock: {stage: seconds, "total": seconds}} for preset p from the times measured in `out` (run with
    `measured`)."""
    stages = json.loads((out / "timings.json").read_text()) if (out / "timings.json").is_file() else {}
    epochs = _jsonl(out / "pretrain" / "epoch_times.jsonl")
    records = load_done(out / "cells") if (out / "cells" / CELLS_FILE).is_file() else {}
    times = cell_times({r["key"]: r for r in records.values()})
    result = {}
    for clock in ("wall", "cpu"):
        scale = p.scenarios / measured.scenarios
        data = sum(stages.get(s, {}).get(clock, math.nan) for s in DATA_STAGES) * scale
        epoch = sum(e[clock] for e in epochs) / len(epochs) if epochs else math.nan
        epoch *= (p.scenarios * (1 - p.test_fraction) + p.valid_scenarios) / (
            measured.scenarios * (1 - measured.test_fraction) + measured.valid_scenarios
        )
        same_data = (p.scenarios, p.valid_scenarios) == (measured.scenarios, measured.valid_scenarios)
        n_epochs = len(epochs) if "pretrain" in stages and same_data else p.max_epochs
        fixed = sum(stages.get(s, {}).get(clock, 0.0) for s in FIXED_STAGES)
        parts = {
            "data": data,
            "pretrain": epoch * n_epochs,
            "users": fixed,
            "cells": cell_seconds(p, times, clock),
        }
        parts["total"] = sum(parts.values())
        result[clock] = {k: round(v / 3600, 2) for k, v in parts.items()}
    result["basis"] = {
        "pretrain_epochs": len(epochs),
        "pretrain_finished": "pretrain" in stages,
        "cells_measured": len(records),
        "per_structure": times,
        "unit": "hours",
    }
    return result


def estimate_presets(out: Path) -> dict:
    """Estimates of the default and full presets from a study folder (its preset.json says how it ran)."""
    measured = Preset.from_dict(json.loads((out / "preset.json").read_text()))
    return {name: estimate(PRESETS[name], measured, out) for name in ("default", "full")}
