"""Score plans from any planner on a folder of frames with both metric sets (DIPP's and PP-TIL's).

`PLANS.npz` holds `frame_ids` (F,) strings (frame file stems; a frame may appear several times),
`plans` (F, 50, 3) ego-frame x, y, heading and optionally `predictions` (F, 10, 50, 3) neighbour
x, y, heading. Every plan is scored against its frame's ground truth, ref line and sizes; outputs:
`frames.csv` (one row per plan, input order: `frame_id` then `SCORE_KEYS`, flags 0/1, `nan` where a
metric is undefined), `summary.json` and `summary.md` (means over the valid plans; rates in %).

All input problems (unreadable file, missing key, wrong shape or dtype, non-finite value, unknown
frame id, unloadable frame) raise `ScoreInputError` naming the problem before anything is written.
"""

from __future__ import annotations

import csv
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dipp_til.data.dataset import FrameLoadError, list_frames, load_frame
from dipp_til.evaluation import dipp_metrics, metrics, summary
from dipp_til.evaluation.tables import dipp_table_lines
from dipp_til.types import FUTURE_LEN, NUM_NEIGHBORS, ScenarioBatch

SCORE_KEYS = dipp_metrics.DIPP_METRIC_KEYS + tuple(
    k for k in metrics.METRIC_KEYS if k not in dipp_metrics.DIPP_METRIC_KEYS
)
FLAG_KEYS = (*dipp_metrics.DIPP_FLAG_KEYS, "red_light", "off_route")
PPTIL_KEYS = metrics.METRIC_KEYS
CHUNK = 64  # plans scored together (bounds the (B, T, 1200) ref-line distance tensors)


class ScoreInputError(ValueError):
    """Bad plans file, frame folder or frame id; the message names the problem."""


@dataclass(frozen=True)
class PlanSet:
    """frame_ids: F frame stems; plans: (F, 50, 3) float64; predictions: (F, 10, 50, 3) or None."""

    frame_ids: tuple[str, ...]
    plans: torch.Tensor
    predictions: torch.Tensor | None


def _array(data, key: str, shape: tuple[int, ...], path: Path) -> torch.Tensor:
    arr = data[key]
    if arr.dtype.kind not in "fiu" or arr.shape != shape:
        raise ScoreInputError(f"{path}: {key} has shape {arr.shape} / dtype {arr.dtype}, expected {shape}")
    bad = ~np.isfinite(arr.astype(np.float64)).reshape(shape[0], -1).all(axis=1)
    if bad.any():
        raise ScoreInputError(
            f"{path}: {key} has non-finite values (NaN / inf) in {int(bad.sum())} of {shape[0]} rows "
            f"(first: row {int(np.argmax(bad))})"
        )
    return torch.from_numpy(arr.astype(np.float64))


def load_plans(path: str | Path) -> PlanSet:
    """Read and check a plans file (see the module docstring)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("frame_ids", "plans") if k not in data.files]
            if missing:
                raise ScoreInputError(f"{path}: missing key(s) {missing} (has {sorted(data.files)})")
            ids = data["frame_ids"]
            if ids.ndim != 1 or ids.dtype.kind not in "US" or len(ids) == 0:
                raise ScoreInputError(
                    f"{path}: frame_ids must be a non-empty 1-D string array, got shape {ids.shape} / "
                    f"dtype {ids.dtype}"
                )
            n = len(ids)
            plans = _array(data, "plans", (n, FUTURE_LEN, 3), path)
            predictions = None
            if "predictions" in data.files:
                predictions = _array(data, "predictions", (n, NUM_NEIGHBORS, FUTURE_LEN, 3), path)
    except ScoreInputError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise ScoreInputError(f"{path}: unreadable plans file ({type(exc).__name__}: {exc})") from exc
    decoded = tuple(i.decode() if isinstance(i, bytes) else str(i) for i in ids.tolist())
    return PlanSet(decoded, plans, predictions)


def load_scored_frames(test_set: str | Path, frame_ids: tuple[str, ...]) -> dict[str, ScenarioBatch]:
    """{frame id: one-frame batch (float64 ref line, current state, ground truth)} for the ids used."""
    try:
        files = {p.stem: p for p in list_frames(test_set)}
    except FileNotFoundError as exc:
        raise ScoreInputError(str(exc)) from exc
    unknown = sorted(set(frame_ids) - set(files))
    if unknown:
        shown = ", ".join(unknown[:5]) + (", …" if len(unknown) > 5 else "")
        raise ScoreInputError(f"{len(unknown)} unknown frame id(s), not in {test_set}: {shown}")
    out = {}
    for fid in dict.fromkeys(frame_ids):
        try:
            arrays = load_frame(files[fid])
        except FrameLoadError as exc:
            raise ScoreInputError(str(exc)) from exc
        out[fid] = ScenarioBatch.from_arrays({k: a[None] for k, a in arrays.items()}, [fid])
    return out


def _stack(frames: dict[str, ScenarioBatch], ids: list[str], name: str) -> torch.Tensor:
    return torch.cat([getattr(frames[i], name) for i in ids]).double()


def score_plans(plans: PlanSet, frames: dict[str, ScenarioBatch]) -> list[dict]:
    """One record per plan (input order): `frame_id` and every key of SCORE_KEYS (NaN if invalid)."""
    rows = []
    for start in range(0, len(plans.frame_ids), CHUNK):
        ids = list(plans.frame_ids[start : start + CHUNK])
        traj = plans.plans[start : start + CHUNK]
        pred = None if plans.predictions is None else plans.predictions[start : start + CHUNK]
        ref, cs, gt = (_stack(frames, ids, n) for n in ("ref_line", "current_state", "ground_truth"))
        values = metrics.open_loop_metrics(traj, pred, ref, cs, gt)
        values.update(dipp_metrics.dipp_metrics(traj, pred, ref, cs, gt))
        for i, fid in enumerate(ids):
            row: dict = {"frame_id": fid}
            for key in SCORE_KEYS:
                res = values.get(key)
                if res is None or not bool(res.valid[i]):
                    row[key] = math.nan
                else:
                    row[key] = int(res.value[i]) if key in FLAG_KEYS else float(res.value[i])
            rows.append(row)
    return rows


def summarise_scores(rows: list[dict]) -> dict:
    """Means over valid plans of both sets (rates in %; PP-TIL's prediction ADE / FDE pooled over all
    plans' neighbours, `summary.aggregate`), and the number of plans behind each mean."""
    pptil = {k: summary.aggregate(rows, k, grouped=False) for k in PPTIL_KEYS}
    pptil.update({k: 100.0 * pptil[k] for k in ("collision", "red_light", "off_route")})
    return {
        "plans": len(rows),
        "unique_frames": len({r["frame_id"] for r in rows}),
        "dipp": summary.dipp_row(rows, "plans"),
        "pptil": pptil,
        "valid_plans": summary.valid_counts(rows, SCORE_KEYS),
    }


PPTIL_HEADERS = {
    "plan_error_1s": "@1s (m)",
    "plan_error_3s": "@3s (m)",
    "plan_error_5s": "@5s (m)",
    "collision": "collision %",
    "red_light": "red light %",
    "red_light_overshoot": "red-light overshoot (m)",
    "off_route": "off route %",
    "route_distance": "min route distance (m)",
    "prediction_ade": "ADE@5s (m)",
    "prediction_fde": "FDE@5s (m)",
    "prediction_agents": "neighbours / plan",
}


def summary_markdown(result: dict) -> str:
    """Both tables: DIPP's layout, then PP-TIL's per-plan metrics (no style error: no users here)."""
    lines = dipp_table_lines([result["dipp"]], "DIPP's metrics")
    p = result["pptil"]
    fmt = [
        "–" if not math.isfinite(p[k]) else (f"{p[k]:.2f}" if k in FLAG_KEYS else f"{p[k]:.4f}")
        for k in PPTIL_KEYS
    ]
    lines += [
        "",
        "### PP-TIL's metrics",
        "",
        "| plans | " + " | ".join(PPTIL_HEADERS[k] for k in PPTIL_KEYS) + " |",
        "|" + "---|" * (len(PPTIL_KEYS) + 1),
        f"| {result['plans']} | " + " | ".join(fmt) + " |",
        "",
        f"{result['plans']} plans on {result['unique_frames']} frames; means over the plans where a metric "
        "is defined (counts in summary.json).",
    ]
    return "\n".join(lines) + "\n"


def run_score(test_set: str | Path, plans_path: str | Path, out: str | Path) -> dict:
    """Check the inputs, score every plan, then write frames.csv, summary.json, summary.md."""
    plans = load_plans(plans_path)
    frames = load_scored_frames(test_set, plans.frame_ids)
    rows = score_plans(plans, frames)
    result = summarise_scores(rows)
    result.update(test_set=str(test_set), plans_file=str(plans_path))
    result["with_predictions"] = plans.predictions is not None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "frames.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["frame_id", *SCORE_KEYS])
        writer.writeheader()
        writer.writerows(rows)
    (out / "summary.json").write_text(json.dumps(summary.json_safe(result), indent=2))
    (out / "summary.md").write_text(summary_markdown(result))
    return result
