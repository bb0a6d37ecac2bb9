"""DIPP's open-loop metrics with DIPP's own definitions (upstream DIPP utils/test_utils.py).

The PP-TIL set lives in `metrics` (README: open loop); where the two upstreams define a metric differently
both exist under distinct names and each table uses its own upstream's:

- red light: PP-TIL `red_light` = distance travelled beyond the first red stop ahead of the ego
  is > 0; DIPP `red_light_dipp` = some point's nearest ref-line row lies beyond the first
  info == 0 row of the whole line.
- off route: PP-TIL `off_route` = the plan's *minimum* distance to the ref line > 5 m; DIPP
  `off_route_dipp` = *any* point > 5 m from the ref line.
- prediction: both count neighbours valid at the first step and average all T steps, FDE at step
  T. PP-TIL `metrics.prediction_errors_pptil` masks each coordinate by its own GT (x, y ≠ 0) and its
  table pools neighbours over a batch; DIPP `prediction_errors_dipp` zeroes a step's whole error
  where GT x = 0, per frame the mean over its neighbours, then the mean over frames.
- style error: set-level `style.error.style_error` (error of the mean features, PP-TIL open loop)
  vs per-frame `style.error.frame_style_error` averaged over frames (PP-TIL closed loop).

Shared by both sets (one definition, in `metrics`): `collision` and the plan errors (L2 at points
9 / 29 / 49, DIPP's "similarity"). DIPP-only: the dynamics (`dynamics`: Acc, Jerk, Lat. acc of a plan
and of the human ground truth).

Every function is pure and batched and returns `MetricResult(value (B,), valid (B,))`; a plan with a
non-finite x, y or θ is invalid in every metric (`metrics.finite_plan`). Ref-line searches run in
float64 like upstream's `scipy.spatial.distance.cdist`, so nearest-row ties break the same way
(the first row wins).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from dipp_til.evaluation.metrics import (
    OFF_ROUTE_DISTANCE,
    PLAN_ERROR_STEPS,
    MetricResult,
    collision,
    finite_checked,
    finite_plan,
    neighbor_valid,
    plan_error,
)
from dipp_til.planning.reference import RED_LIGHT, pairwise_sq_dist
from dipp_til.types import DT, RefCol

# The DIPP set's per-frame keys, in DIPP's table order (`tables.DIPP_COLUMNS`).
DIPP_METRIC_KEYS = (
    "collision",
    "red_light_dipp",
    "off_route_dipp",
    "acc",
    "jerk",
    "lat_acc",
    "human_acc",
    "human_jerk",
    "human_lat_acc",
    "plan_error_1s",
    "plan_error_3s",
    "plan_error_5s",
    "prediction_ade_dipp",
    "prediction_fde_dipp",
)
DIPP_FLAG_KEYS = ("collision", "red_light_dipp", "off_route_dipp")  # 0/1 per frame, rates in tables


class Dynamics(NamedTuple):
    """Mean absolute longitudinal acceleration (m/s²), longitudinal jerk (m/s³) and lateral
    acceleration (m/s²) of a path, each a MetricResult over the batch."""

    acc: MetricResult
    jerk: MetricResult
    lat_acc: MetricResult


def body_speeds(path: torch.Tensor, dt: float = DT) -> tuple[torch.Tensor, torch.Tensor]:
    """Longitudinal and lateral speed (B, T−1) m/s of a path (B, T, ≥3) [x, y, θ, ...].

    Velocity by forward differences, (x_{k+1} − x_k)/dt, rotated into the heading θ_{k+1} of the later
    point (DIPP: θ of points 1…T−1): lon = vx cos θ + vy sin θ, lat = vy cos θ − vx sin θ.
    """
    vx = torch.diff(path[..., 0], dim=-1) / dt
    vy = torch.diff(path[..., 1], dim=-1) / dt
    cos, sin = torch.cos(path[..., 1:, 2]), torch.sin(path[..., 1:, 2])
    return vx * cos + vy * sin, vy * cos - vx * sin


def dynamics(path: torch.Tensor, dt: float = DT) -> Dynamics:
    """DIPP's `check_dynamics` on any path (B, T, ≥3) [x, y, θ, ...] sampled every `dt` s (T ≥ 4).

    acc = mean_k |Δlon_k / dt| (T−2 terms), jerk = mean_k |Δ²lon_k / dt²| (T−3 terms), lat_acc =
    mean_k |Δlat_k / dt| (T−2 terms), with lon / lat from `body_speeds`. Works on plans, driven
    closed-loop paths and ground-truth futures alike (the Human_* metrics are this on the GT ego
    future, unmasked as upstream). Computed in float64, returned in the path's dtype. A stopped path
    gives 0 for all three. Invalid where the path is not finite.
    """
    if path.shape[-2] < 4:
        raise ValueError(f"dynamics needs at least 4 points, got {path.shape[-2]}")
    lon, lat = body_speeds(path.double(), dt)
    ones = torch.ones(path.shape[0], dtype=torch.bool, device=path.device)
    values = (
        (torch.diff(lon, dim=-1) / dt).abs().mean(dim=-1),
        (torch.diff(lon, n=2, dim=-1) / dt**2).abs().mean(dim=-1),
        (torch.diff(lat, dim=-1) / dt).abs().mean(dim=-1),
    )
    return Dynamics(*(finite_checked(v.to(path.dtype), ones, path) for v in values))


def _nearest_rows(traj: torch.Tensor, ref_line: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest ref-line row (B, T) and its distance (B, T) m, searched over all rows in float64."""
    dist = torch.sqrt(pairwise_sq_dist(traj[..., :2].double(), ref_line.double()))
    d, idx = dist.min(dim=-1)
    return idx, d


def first_red_light_row(ref_line: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """DIPP's stop point: the first row (B,) with info == 0 anywhere on the line (behind the ego
    too), and whether the line counts as having one (B,) bool. As upstream's `stop_point.any()` on
    the row indices, a line whose only info == 0 row is row 0 counts as having none."""
    rows = ref_line.shape[-2]
    idx = torch.arange(rows, device=ref_line.device)
    is_stop = ref_line[..., RefCol.INFO] == RED_LIGHT
    first = torch.where(is_stop, idx, torch.full_like(idx, rows)).amin(dim=-1)
    has = (is_stop & (idx > 0)).any(dim=-1)
    return first, has


def red_light_dipp(traj: torch.Tensor, ref_line: torch.Tensor) -> MetricResult:
    """1.0 where some plan point's nearest ref-line row index is beyond `first_red_light_row`.

    traj (B, T, ≥2); ref_line (B, R, 5). Frames without a (counted) red light score 0."""
    first, has = first_red_light_row(ref_line)
    rows, _ = _nearest_rows(traj, ref_line)
    value = (has & (rows > first[:, None]).any(dim=-1)).to(traj.dtype)
    return finite_checked(value, torch.ones_like(has), traj)


def off_route_dipp(traj: torch.Tensor, ref_line: torch.Tensor) -> MetricResult:
    """1.0 where any plan point (B, T, ≥2) is more than 5 m from its nearest ref-line row."""
    _, dist = _nearest_rows(traj, ref_line)
    value = (dist > OFF_ROUTE_DISTANCE).any(dim=-1).to(traj.dtype)
    return finite_checked(value, torch.ones_like(value, dtype=torch.bool), traj)


def prediction_errors_dipp(predictions: torch.Tensor, gt: torch.Tensor) -> tuple[MetricResult, MetricResult]:
    """DIPP's prediction ADE and FDE (m), from predictions (B, N, T, ≥2) and gt (B, 1+N, T, 5).

    A neighbour counts when valid at the first future step (GT x ≠ 0). Its per-step L2 error is
    multiplied by the step's validity (invalid steps count as 0); ADE = mean over all T steps, FDE
    = the (masked) value at step T. Per frame: the mean over counted neighbours; a frame without any
    is invalid (upstream's NaN, left out of the mean over frames).
    """
    mask = neighbor_valid(gt).to(predictions.dtype)  # (B, N, T)
    err = torch.linalg.vector_norm(predictions[..., :2] - gt[:, 1:, :, :2], dim=-1) * mask
    counted = mask[:, :, 0] > 0
    n = counted.sum(dim=1).clamp(min=1)
    ade = (err.mean(dim=-1) * counted).sum(dim=1) / n
    fde = (err[:, :, -1] * counted).sum(dim=1) / n
    ok = counted.any(dim=1) & torch.isfinite(predictions[..., :2]).flatten(1).all(dim=1)
    return MetricResult(ade, ok & torch.isfinite(ade)), MetricResult(fde, ok & torch.isfinite(fde))


def dipp_metrics(
    traj: torch.Tensor,
    predictions: torch.Tensor | None,
    ref_line: torch.Tensor,
    current_state: torch.Tensor,
    gt: torch.Tensor,
) -> dict[str, MetricResult]:
    """Every DIPP per-frame metric of DIPP_METRIC_KEYS for one batch (prediction ones only with
    predictions). traj (B, T, ≥3) ego-frame plan; ref_line (B, R, 5); current_state (B, 11, 8);
    gt (B, 11, T, 5)."""
    out = {"collision": collision(traj, current_state, gt)}
    out["red_light_dipp"] = red_light_dipp(traj, ref_line)
    out["off_route_dipp"] = off_route_dipp(traj, ref_line)
    out["acc"], out["jerk"], out["lat_acc"] = dynamics(traj[..., :3])
    out["human_acc"], out["human_jerk"], out["human_lat_acc"] = dynamics(gt[:, 0, :, :3])
    out.update({key: plan_error(traj, gt, step) for key, step in PLAN_ERROR_STEPS.items()})
    if predictions is not None:
        out["prediction_ade_dipp"], out["prediction_fde_dipp"] = prediction_errors_dipp(predictions, gt)
    return out


__all__ = [
    "DIPP_FLAG_KEYS",
    "DIPP_METRIC_KEYS",
    "DT",
    "Dynamics",
    "body_speeds",
    "dipp_metrics",
    "dynamics",
    "finite_plan",
    "first_red_light_row",
    "off_route_dipp",
    "prediction_errors_dipp",
    "red_light_dipp",
]
