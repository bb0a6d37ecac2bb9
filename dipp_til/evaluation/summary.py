"""Per-frame records → per-domain summary → one row of the paper's table (README "Open-loop evaluation").

A record is a flat dict: `domain` ("in" user frames / "out" test split), `user` (1-based, 0 for a
model without a user), `class` (straight / turn), `frame_id`, the metric keys of `metrics.METRIC_KEYS`
(NaN where invalid), the 7 plan features `f_{name}` and `style_error_frame`.

Aggregation, as PP-TIL's open-loop test: in domain, each metric is the mean over the domain's frames
(each over its valid frames); out of domain (records with `test_batch`, the frame's batch of
`UPSTREAM_BATCH` in test-split order, -1 = none), PP-TIL scores each batch of 64 per behaviour class
and averages those group values: a metric is the mean over (model, test_batch, class) groups of the
group's mean, the prediction ADE / FDE of a group pools its neighbours (Σ agents·value / Σ agents,
`prediction_agents`). The style error of a domain is the mean over its (user, class[, test_batch])
cells of (1/7)·Σ|mean plan features of the cell − the user's class expectation|.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dipp_til.evaluation.dipp_metrics import DIPP_FLAG_KEYS, DIPP_METRIC_KEYS
from dipp_til.evaluation.metrics import METRIC_KEYS
from dipp_til.style import FEATURE_NAMES
from dipp_til.style.error import feature_distance

FEATURE_KEYS = tuple(f"f_{n}" for n in FEATURE_NAMES)
DOMAINS = ("in", "out")
UPSTREAM_BATCH = 64  # PP-TIL's open-loop test batch (3_open_loop_batch_Test.py --batch_size)
POOLED_BY = {"prediction_ade": "prediction_agents", "prediction_fde": "prediction_agents"}


def nanmean(values: Sequence[float]) -> float:
    """Mean of the finite values (NaN when there are none)."""
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else math.nan


def _pooled(rows: Sequence[dict], key: str) -> float:
    """A group's value of `key`: the mean over its valid rows, or for POOLED_BY keys the mean over
    the group's neighbours (Σ agents·value / Σ agents; NaN without any)."""
    weight_key = POOLED_BY.get(key)
    if weight_key is None:
        return nanmean([r.get(key, math.nan) for r in rows])
    pairs = [(float(r.get(key, math.nan)), float(r.get(weight_key, math.nan))) for r in rows]
    pairs = [(v, w) for v, w in pairs if math.isfinite(v) and math.isfinite(w) and w > 0]
    total = sum(w for _, w in pairs)
    return sum(v * w for v, w in pairs) / total if total else math.nan


def record_test_batch(record: dict) -> int:
    """The record's PP-TIL test batch (-1 = not from the test split)."""
    return int(record.get("test_batch", -1))


def aggregate(rows: Sequence[dict], key: str, grouped: bool) -> float:
    """`key` over rows: one group (`grouped` False), or the mean over (model, test_batch, class)
    groups of each group's value (PP-TIL's out-of-domain batches)."""
    if not grouped:
        return _pooled(rows, key)
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((str(r.get("model", "")), record_test_batch(r), str(r["class"])), []).append(r)
    return nanmean([_pooled(g, key) for g in groups.values()])


def cell_style_errors(
    records: Sequence[dict], expectations: dict[tuple[int, str], Sequence[float]]
) -> dict[str, float]:
    """{"u{user}/{class}[/b{test_batch}]": style error} over the records' (user, class, test_batch)
    cells with a known expectation (the batch only for test-split records, as PP-TIL's per-batch
    error). Records of user 0 (a model without a user, e.g. pretrained) count towards every user's
    cells."""
    all_users = sorted({u for u, _ in expectations})
    cells: dict[tuple[int, str, int], list[list[float]]] = {}
    for r in records:
        users = [int(r["user"])] if int(r["user"]) > 0 else all_users  # user 0: a model without a user
        for u in users:
            cell = (u, str(r["class"]), record_test_batch(r))
            cells.setdefault(cell, []).append([r[k] for k in FEATURE_KEYS])
    out = {}
    for (user, cls, batch), feats in sorted(cells.items()):
        target = expectations.get((user, cls))
        if target is None:
            continue
        mean = np.nanmean(np.asarray(feats, dtype=np.float64), axis=0)
        name = f"u{user}/{cls}" + (f"/b{batch}" if batch >= 0 else "")
        out[name] = float(feature_distance(mean, np.asarray(target, dtype=np.float64)))
    return out


def summarise(records: Sequence[dict], expectations: dict[tuple[int, str], Sequence[float]]) -> dict:
    """{domain: {"frames", "class_counts", "metrics": {key: mean}, "style_error", "style_cells",
    "per_class": {class: {key: mean}}}}."""
    out = {}
    for domain in DOMAINS:
        rows = [r for r in records if r["domain"] == domain]
        cells = cell_style_errors(rows, expectations)
        counts: dict[str, int] = {}
        for r in rows:
            counts[r["class"]] = counts.get(r["class"], 0) + 1
        grouped = domain == "out"
        out[domain] = {
            "frames": len(rows),
            "class_counts": counts,
            "metrics": {k: aggregate(rows, k, grouped) for k in METRIC_KEYS},
            "style_error": nanmean(list(cells.values())),
            "style_cells": cells,
            "per_class": {
                cls: {k: aggregate([r for r in rows if r["class"] == cls], k, grouped) for k in METRIC_KEYS}
                for cls in sorted(counts)
            },
        }
    return out


def table_row(summary: dict, structure: str, label: str, **extra) -> dict:
    """The paper's columns from a summary: plan errors / style in-domain; rates (%), ADE/FDE and style
    out-of-domain."""
    ins, outs = summary["in"], summary["out"]
    row = {
        "structure": structure,
        "label": label,
        "plan_error_1s": ins["metrics"]["plan_error_1s"],
        "plan_error_3s": ins["metrics"]["plan_error_3s"],
        "style_error_in": ins["style_error"],
        "red_light": 100.0 * outs["metrics"]["red_light"],
        "off_route": 100.0 * outs["metrics"]["off_route"],
        "collision": 100.0 * outs["metrics"]["collision"],
        "prediction_ade": outs["metrics"]["prediction_ade"],
        "prediction_fde": outs["metrics"]["prediction_fde"],
        "style_error_out": outs["style_error"],
    }
    row.update(extra)
    return row


def dipp_row(records: Sequence[dict], label: str, **extra) -> dict:
    """DIPP's table row from per-frame records holding DIPP_METRIC_KEYS (NaN where invalid): each
    metric's mean over its valid frames (as DIPP's pandas means skip NaN), rates (flags) in %."""
    row: dict = {"label": label, "frames": len(records)}
    for key in DIPP_METRIC_KEYS:
        mean = nanmean([r.get(key, math.nan) for r in records])
        row[key] = 100.0 * mean if key in DIPP_FLAG_KEYS else mean
    row.update(extra)
    return row


def valid_counts(records: Sequence[dict], keys: Sequence[str]) -> dict[str, int]:
    """{key: number of records with a finite value} (the frames each mean is taken over)."""
    return {k: sum(1 for r in records if math.isfinite(float(r.get(k, math.nan)))) for k in keys}


def average_rows(rows: Sequence[dict]) -> dict:
    """Mean of numeric columns over rows that share structure and label (users × repeats);
    `n` = number of rows averaged."""
    if not rows:
        raise ValueError("average_rows needs at least one row")
    first = rows[0]
    out = {"structure": first["structure"], "label": first["label"], "n": len(rows)}
    for key, value in first.items():
        if key in out or not isinstance(value, (int, float)):
            continue
        out[key] = nanmean([r.get(key, math.nan) for r in rows])
    return out


def json_safe(obj):
    """Replace NaN/inf floats by None (strict JSON) recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj
