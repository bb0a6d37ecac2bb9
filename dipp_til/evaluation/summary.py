"""Per-frame records → per-domain summary → one row of the paper's table (SPEC §10).

A record is a flat dict: `domain` ("in" user frames / "out" test split), `user` (1-based, 0 for a
model without a user), `class` (straight / turn), `frame_id`, the metric keys of `metrics.METRIC_KEYS`
(NaN where invalid), the 7 plan features `f_{name}` and `style_error_frame`.

Aggregation: rates and errors are means over all frames of a domain (pooled over users and classes,
each metric over its valid frames); the style error of a domain is the mean over its (user, class)
cells of (1/7)·Σ|mean plan features of the cell − the user's class expectation|.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dipp_til.evaluation.dipp_metrics import DIPP_FLAG_KEYS, DIPP_METRIC_KEYS
from dipp_til.evaluation.metrics import METRIC_KEYS
from dipp_til.style import FEATURE_NAMES

FEATURE_KEYS = tuple(f"f_{n}" for n in FEATURE_NAMES)
DOMAINS = ("in", "out")
IN_DOMAIN_KEYS = ("plan_error_1s", "plan_error_3s", "plan_error_5s")
OUT_DOMAIN_KEYS = ("red_light", "off_route", "collision", "prediction_ade", "prediction_fde")


def nanmean(values: Sequence[float]) -> float:
    """Mean of the finite values (NaN when there are none)."""
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else math.nan


def cell_style_errors(
    records: Sequence[dict], expectations: dict[tuple[int, str], Sequence[float]]
) -> dict[str, float]:
    """{"u{user}/{class}": style error} over the records' (user, class) cells with a known expectation.

    Records of user 0 (a model without a user, e.g. pretrained) count towards every user's cells."""
    all_users = sorted({u for u, _ in expectations})
    cells: dict[tuple[int, str], list[list[float]]] = {}
    for r in records:
        users = [int(r["user"])] if int(r["user"]) > 0 else all_users  # user 0: a model without a user
        for u in users:
            cells.setdefault((u, str(r["class"])), []).append([r[k] for k in FEATURE_KEYS])
    out = {}
    for (user, cls), feats in sorted(cells.items()):
        target = expectations.get((user, cls))
        if target is None:
            continue
        mean = np.nanmean(np.asarray(feats, dtype=np.float64), axis=0)
        out[f"u{user}/{cls}"] = float(np.abs(mean - np.asarray(target, dtype=np.float64)).mean())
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
        out[domain] = {
            "frames": len(rows),
            "class_counts": counts,
            "metrics": {k: nanmean([r.get(k, math.nan) for r in rows]) for k in METRIC_KEYS},
            "style_error": nanmean(list(cells.values())),
            "style_cells": cells,
            "per_class": {
                cls: {
                    k: nanmean([r.get(k, math.nan) for r in rows if r["class"] == cls]) for k in METRIC_KEYS
                }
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
