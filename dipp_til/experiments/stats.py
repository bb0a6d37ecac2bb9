"""95 % confidence intervals for the table columns: a seeded hierarchical bootstrap over per-frame records.

A row of a grid (one configuration) is made of *units*: one (user, fine-tuned model) each — users × repeats
for a trained row, (user, pretrained network) for an untrained one. A unit's frames are the `frames.csv`
records (`evaluation.open_loop.write_records`) of its model: in domain those of its user, out of domain the
test split. A unit's value of a column follows `evaluation.summary` (means over valid frames; style error
= mean over classes of (1/7)·Σ|mean plan features − the user's class expectation|, rates in %); the row's
value is the mean over its units. Each bootstrap replicate resamples the units with replacement (outer
level) and, inside each unit, its frames with replacement (inner level; a unit drawn twice in one
replicate reuses that replicate's frame draw); the interval is the 2.5–97.5 % percentile range.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dipp_til.evaluation.summary import FEATURE_KEYS
from dipp_til.evaluation.tables import COLUMN_KEYS, RATE_KEYS

# column → (domain, per-frame metric key or "style")
COLUMN_SOURCES: dict[str, tuple[str, str]] = {
    "plan_error_1s": ("in", "plan_error_1s"),
    "plan_error_3s": ("in", "plan_error_3s"),
    "style_error_in": ("in", "style"),
    "red_light": ("out", "red_light"),
    "off_route": ("out", "off_route"),
    "collision": ("out", "collision"),
    "prediction_ade": ("out", "prediction_ade"),
    "prediction_fde": ("out", "prediction_fde"),
    "style_error_out": ("out", "style"),
}
assert tuple(COLUMN_SOURCES) == COLUMN_KEYS
METRIC_KEYS = tuple(key for _, key in COLUMN_SOURCES.values() if key != "style")
TEXT_COLUMNS = ("model", "domain", "user", "class")
FRAME_COLUMNS = (*TEXT_COLUMNS, *FEATURE_KEYS, *METRIC_KEYS)  # what the intervals read of a frames.csv
CHUNK = 64  # bootstrap replicates evaluated at once (memory: CHUNK × frames × 7 floats)


class Estimate(NamedTuple):
    """Point value and 95 % interval [low, high] (NaN when undefined); units / frames behind it."""

    value: float
    low: float
    high: float
    units: int
    frames: int

    def fmt(self, digits: int = 4) -> str:
        if not math.isfinite(self.value):
            return "–"
        return f"{self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


@dataclass(frozen=True)
class Frames:
    """A unit's frames of one domain: classes (n,), features (n, 7), metrics {key: (n,)}, NaN = invalid."""

    classes: np.ndarray
    features: np.ndarray
    metrics: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.classes)


@dataclass(frozen=True)
class Unit:
    """One (user, model): its frames per domain and the user's expectation per class name (7,)."""

    user: int
    model: str
    frames: dict[str, Frames]
    expectations: dict[str, np.ndarray]


def record_value(text: str) -> float:
    """A frames.csv value as a float; blank, "nan" and "None" are NaN (invalid)."""
    return float(text) if text not in ("", "nan", "None") else math.nan


def _frames(rows: list[dict]) -> Frames:
    features = [[record_value(r[k]) for k in FEATURE_KEYS] for r in rows]
    return Frames(
        classes=np.array([r["class"] for r in rows], dtype=object),
        features=np.array(features, dtype=np.float64).reshape(-1, len(FEATURE_KEYS)),
        metrics={
            k: np.array([record_value(r.get(k, "")) for r in rows], dtype=np.float64) for k in METRIC_KEYS
        },
    )


def load_units(frames_csv: str | Path, expectations: dict[tuple[int, str], Sequence[float]]) -> list[Unit]:
    """Units of one cell's `frames.csv`: every (model, user) with in-domain frames (or out-of-domain ones of
    a user > 0); out-of-domain records of user 0 (a model without a user) belong to each of its units."""
    with open(frames_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    pairs = sorted({(r["model"], int(r["user"])) for r in rows if int(r["user"]) > 0})
    units = []
    for model, user in pairs:
        mine = [r for r in rows if r["model"] == model]
        frames = {
            "in": _frames([r for r in mine if r["domain"] == "in" and int(r["user"]) == user]),
            "out": _frames([r for r in mine if r["domain"] == "out" and int(r["user"]) in (0, user)]),
        }
        expect = {c: np.asarray(v, dtype=np.float64) for (u, c), v in expectations.items() if u == user}
        units.append(Unit(user, model, frames, expect))
    return units


def _mean(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(R,) means over valid entries of values[idx] for resample indices idx (R, n)."""
    v = values[idx]
    ok = np.isfinite(v)
    count = ok.sum(axis=1)
    total = np.where(ok, v, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _style(frames: Frames, expectations: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
    """(R,) style errors: mean over classes of (1/7)·Σ|mean features of the class − its expectation|."""
    per_class = []
    for cls, target in sorted(expectations.items()):
        mask = (frames.classes == cls)[idx]  # (R, n)
        if not mask.any():
            continue
        f = frames.features[idx]  # (R, n, 7)
        ok = mask[..., None] & np.isfinite(f)
        count = ok.sum(axis=1)  # (R, 7)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(ok, f, 0.0).sum(axis=1) / count
        per_class.append(np.abs(mean - target[None]).mean(axis=1))
    if not per_class:
        return np.full(len(idx), np.nan)
    return _nanmean_rows(np.stack(per_class, axis=1))  # classes absent from a resample are left out


def unit_values(unit: Unit, column: str, idx: np.ndarray | None = None) -> np.ndarray:
    """(R,) values of a column for one unit under frame resamples idx (R, n); idx None = the frames as
    they are (R = 1)."""
    domain, key = COLUMN_SOURCES[column]
    frames = unit.frames[domain]
    if idx is None:
        idx = np.arange(len(frames))[None]
    if len(frames) == 0:
        return np.full(len(idx), np.nan)
    values = _style(frames, unit.expectations, idx) if key == "style" else _mean(frames.metrics[key], idx)
    return values * (100.0 if column in RATE_KEYS else 1.0)


def _nanmean_rows(a: np.ndarray) -> np.ndarray:
    ok = np.isfinite(a)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok.any(axis=1), np.where(ok, a, 0.0).sum(axis=1) / ok.sum(axis=1), np.nan)


def _draw(rng: np.random.Generator, n: int, r: int) -> np.ndarray:
    """(r, n) frame indices drawn with replacement."""
    return rng.integers(0, max(n, 1), (r, n))


def bootstrap_column(
    units: Sequence[Unit], column: str, replicates: int = 1000, seed: int = 0
) -> tuple[Estimate, np.ndarray]:
    """The row estimate of one column and its (replicates,) bootstrap samples (seeded)."""
    domain = COLUMN_SOURCES[column][0]
    n_frames = sum(len(u.frames[domain]) for u in units)
    if not units:
        return Estimate(math.nan, math.nan, math.nan, 0, 0), np.full(replicates, np.nan)
    point = float(_nanmean_rows(np.array([[unit_values(u, column)[0] for u in units]]))[0])
    rng = np.random.default_rng(seed)
    samples = []
    for start in range(0, replicates, CHUNK):
        r = min(CHUNK, replicates - start)
        per_unit = np.stack([unit_values(u, column, _draw(rng, len(u.frames[domain]), r)) for u in units], 1)
        pick = rng.integers(0, len(units), (r, len(units)))
        samples.append(_nanmean_rows(np.take_along_axis(per_unit, pick, axis=1)))
    boot = np.concatenate(samples)
    finite = boot[np.isfinite(boot)]
    low, high = np.percentile(finite, [2.5, 97.5]) if finite.size else (math.nan, math.nan)
    return Estimate(point, float(low), float(high), len(units), n_frames), boot


def bootstrap_row(units: Sequence[Unit], replicates: int = 1000, seed: int = 0) -> dict[str, Estimate]:
    """Estimates of every table column (each column with its own seeded stream)."""
    return {c: bootstrap_column(units, c, replicates, seed + i)[0] for i, c in enumerate(COLUMN_KEYS)}
