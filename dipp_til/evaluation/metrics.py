"""Open-loop metrics (README: open loop): pure tensor functions returning a `MetricResult(value, valid)`.

Every metric takes batched tensors in the ego frame and returns one value per frame, shape (B,),
with a boolean validity mask of the same shape (a frame without any valid neighbour has no ADE, for
example). Metric names are stable string keys (`METRIC_KEYS`) used in CSV/JSON outputs.

Conventions: trajectories `traj` (B, T, ≥3) [x m, y m, θ rad, ...]; `current_state` (B, 11, 8)
[x, y, θ, vx, vy, length, width, height] of ego then neighbours; `gt` = `ground_truth`
(B, 11, T, 5); a neighbour step is valid where its ground-truth x ≠ 0 (DIPP's padding rule).

Non-finite plans never count as success: every metric of a plan is invalid where the plan (x, y, θ)
holds a NaN or inf (`finite_plan`), so a flag computed by a comparison with NaN is never read as "no
collision" / "on route"; callers count such plans (`open_loop.run_open_loop`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from dipp_til.planning import reference
from dipp_til.types import AgentCol

OFF_ROUTE_DISTANCE = 5.0  # m (README "Open-loop evaluation")
COLLISION_DIVISOR = math.sqrt(3.8)  # DIPP: disks collide when closer than (w_ego + w_nbr) / √3.8
PLAN_ERROR_STEPS = {"plan_error_1s": 9, "plan_error_3s": 29, "plan_error_5s": 49}  # steps 10/30/50

METRIC_KEYS = (
    "plan_error_1s",
    "plan_error_3s",
    "plan_error_5s",
    "collision",
    "red_light",
    "red_light_overshoot",
    "off_route",
    "route_distance",
    "prediction_ade",
    "prediction_fde",
    "prediction_agents",
)


class MetricResult(NamedTuple):
    """value: (B,) float per frame; valid: (B,) bool, False where the metric is undefined."""

    value: torch.Tensor
    valid: torch.Tensor


def finite_plan(traj: torch.Tensor) -> torch.Tensor:
    """(B, T, ≥3) plan → (B,) bool: every x, y, θ of the plan is finite."""
    return torch.isfinite(traj[..., :3]).flatten(1).all(dim=1)


def finite_checked(value: torch.Tensor, valid: torch.Tensor, traj: torch.Tensor) -> MetricResult:
    """MetricResult with validity also requiring a finite plan and a finite value."""
    return MetricResult(value, valid & finite_plan(traj) & torch.isfinite(value))


def neighbor_valid(gt: torch.Tensor) -> torch.Tensor:
    """(B, 11, T, 5) ground truth → (B, 10, T) bool: neighbour step valid where GT x ≠ 0."""
    return gt[:, 1:, :, 0] != 0


def disk_centers(traj: torch.Tensor, length: torch.Tensor, width: torch.Tensor) -> torch.Tensor:
    """Disk centres covering a box (DIPP's collision model).

    traj: (..., T, ≥3) [x, y, θ]; length, width: (...) m. Length < 4 m → 2 centres at ±(l−w)/2
    along the heading; 4–8 m → 3 (centre and both ends); ≥ 8 m → 5 (plus the quarter points
    ±(l−w)/4). Returns (..., T, 5, 2); classes with fewer disks repeat one of their own centres
    in the unused slots, which leaves any minimum-distance test unchanged.
    """
    half = ((length - width) / 2)[..., None]  # (..., 1)
    direction = torch.stack([torch.cos(traj[..., 2]), torch.sin(traj[..., 2])], dim=-1)  # (..., T, 2)
    centre = traj[..., :2]
    short = (length < 4.0)[..., None]
    long_ = (length >= 8.0)[..., None]
    offsets = torch.stack(
        [
            torch.where(short, -half, torch.zeros_like(half)),  # centre (or rear end if short)
            -half,
            half,
            torch.where(long_, -half / 2, half),  # quarter points only for long vehicles
            torch.where(long_, half / 2, half),
        ],
        dim=-1,
    )  # (..., 1, 5)
    return centre[..., None, :] + offsets[..., None] * direction[..., None, :]


def collision(traj: torch.Tensor, current_state: torch.Tensor, gt: torch.Tensor) -> MetricResult:
    """Any of T steps where an ego disk and a neighbour ground-truth disk are closer than
    (w_ego + w_nbr)/√3.8. Sizes from the current state; invalid neighbour steps skipped.

    traj: (B, T, ≥3) ego plan; current_state (B, 11, 8); gt (B, 11, T, 5). value 1.0 = collision.
    """
    steps = traj.shape[1]
    ego_l, ego_w = current_state[:, 0, AgentCol.LENGTH], current_state[:, 0, AgentCol.WIDTH]
    nbr_l, nbr_w = current_state[:, 1:, AgentCol.LENGTH], current_state[:, 1:, AgentCol.WIDTH]
    ego_c = disk_centers(traj[:, :, :3], ego_l, ego_w)  # (B, T, 5, 2)
    nbr_c = disk_centers(gt[:, 1:, :steps, :3], nbr_l, nbr_w)  # (B, N, T, 5, 2)
    diff = ego_c[:, None, :, :, None, :] - nbr_c[:, :, :, None, :, :]  # (B, N, T, 5, 5, 2)
    dist = torch.linalg.vector_norm(diff, dim=-1).amin(dim=(-1, -2))  # (B, N, T)
    threshold = ((ego_w[:, None] + nbr_w) / COLLISION_DIVISOR)[..., None]  # (B, N, 1)
    hit = (dist < threshold) & neighbor_valid(gt)[:, :, :steps]
    value = hit.flatten(1).any(dim=1).to(traj.dtype)
    return finite_checked(value, torch.ones_like(value, dtype=torch.bool), traj)


def path_length(traj: torch.Tensor, start_xy: torch.Tensor | None = None) -> torch.Tensor:
    """Cumulative distance travelled (B, T) m along traj (B, T, ≥2), starting from start_xy (B, 2)
    (default: the ego-frame origin)."""
    xy = traj[..., :2]
    if start_xy is None:
        start_xy = torch.zeros_like(xy[:, 0])
    prev = torch.cat([start_xy[:, None], xy[:, :-1]], dim=1)
    return torch.linalg.vector_norm(xy - prev, dim=-1).cumsum(dim=1)


def red_light_overshoot(
    traj: torch.Tensor, ref_line: torch.Tensor, current_state: torch.Tensor
) -> MetricResult:
    """Distance travelled beyond the first red-light stop point ahead (m, ≥ 0); 0 without a red
    light. traj (B, T, ≥2); ref_line (B, 1200, 5); current_state (B, 11, 8). Valid everywhere (a
    frame without a red light cannot violate one, as in PP-TIL's rate). As PP-TIL's `stop_point != 0`
    test, a stop at the ego's own row (distance 0) counts as none. Travelled = Σ‖p_k − p_{k−1}‖ from
    the ego, which is PP-TIL's cumsum(v·0.1) for a bicycle-model plan."""
    stop, has_stop = reference.red_light_stop(ref_line)
    has_stop = has_stop & (stop > 0)
    travelled = path_length(traj, current_state[:, 0, :2])[:, -1]
    value = torch.where(has_stop, (travelled - stop).clamp(min=0.0), torch.zeros_like(travelled))
    return finite_checked(value, torch.ones_like(has_stop), traj)


def red_light(traj: torch.Tensor, ref_line: torch.Tensor, current_state: torch.Tensor) -> MetricResult:
    """1.0 where the plan runs past the first red-light stop point (overshoot > 0)."""
    over = red_light_overshoot(traj, ref_line, current_state)
    return MetricResult((over.value > 0).to(traj.dtype), over.valid)


def route_distance(traj: torch.Tensor, ref_line: torch.Tensor) -> MetricResult:
    """Minimum over steps of the distance (m) from the plan (B, T, ≥2) to the nearest ref-line row."""
    d = reference.nearest_distance(traj[..., :2], ref_line[..., :2]).amin(dim=-1)
    return finite_checked(d, torch.ones_like(d, dtype=torch.bool), traj)


def off_route(traj: torch.Tensor, ref_line: torch.Tensor) -> MetricResult:
    """1.0 where the plan's minimum distance to the ref line exceeds 5 m (README: open loop, PP-TIL rule)."""
    d = route_distance(traj, ref_line)
    return MetricResult((d.value > OFF_ROUTE_DISTANCE).to(traj.dtype), d.valid)


def plan_error(traj: torch.Tensor, gt: torch.Tensor, step: int) -> MetricResult:
    """L2 (m) between plan (B, T, ≥2) and ground-truth ego (gt (B, 11, T, 5)) at index `step`."""
    err = torch.linalg.vector_norm(traj[:, step, :2] - gt[:, 0, step, :2], dim=-1)
    return finite_checked(err, torch.ones_like(err, dtype=torch.bool), traj)


def prediction_errors_pptil(
    predictions: torch.Tensor, gt: torch.Tensor
) -> tuple[MetricResult, MetricResult, MetricResult]:
    """PP-TIL's prediction ADE and FDE (m) per frame, and the number of neighbours they average.

    predictions: (B, N, T, ≥2) the chosen mode; gt (B, 1+N, T, 5). As PP-TIL's open-loop test, each
    coordinate of a prediction is masked by its own ground truth (a coordinate whose GT is 0 counts
    as 0 error), so the step error is e_ik = sqrt(Σ_{c∈x,y} [g_ikc ≠ 0]·(q_ikc − g_ikc)²), averaged
    over all T steps (ADE) or taken at step T (FDE) for each neighbour valid at the first future step
    (GT x ≠ 0). Per frame: the mean over those neighbours (value) and their count (third result,
    `prediction_agents`); PP-TIL pools neighbours over a batch, which `summary` reproduces as
    Σ count·value / Σ count per group. A frame without any neighbour is invalid.
    """
    truth = gt[:, 1:, :, :2]
    diff = torch.where(truth != 0, predictions[..., :2] - truth, torch.zeros_like(truth))
    err = torch.linalg.vector_norm(diff, dim=-1)  # (B, N, T)
    counted = neighbor_valid(gt)[:, :, 0]
    ade = _masked_mean(err.mean(dim=-1), counted)
    fde = _masked_mean(err[:, :, -1], counted)
    agents = counted.sum(dim=1).to(predictions.dtype)
    ok = counted.any(dim=1) & torch.isfinite(predictions[..., :2]).flatten(1).all(dim=1)
    return (
        MetricResult(ade, ok & torch.isfinite(ade)),
        MetricResult(fde, ok & torch.isfinite(fde)),
        MetricResult(agents, ok),
    )


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x (B, N) over mask along N; 0 where the mask is empty."""
    return (x * mask).sum(dim=1) / mask.sum(dim=1).clamp(min=1)


def open_loop_metrics(
    traj: torch.Tensor,
    predictions: torch.Tensor | None,
    batch_ref_line: torch.Tensor,
    current_state: torch.Tensor,
    gt: torch.Tensor,
) -> dict[str, MetricResult]:
    """All per-frame metrics of METRIC_KEYS for one batch (prediction ones only with predictions)."""
    out = {key: plan_error(traj, gt, step) for key, step in PLAN_ERROR_STEPS.items()}
    out["collision"] = collision(traj, current_state, gt)
    out["red_light_overshoot"] = red_light_overshoot(traj, batch_ref_line, current_state)
    out["red_light"] = red_light(traj, batch_ref_line, current_state)
    out["route_distance"] = route_distance(traj, batch_ref_line)
    out["off_route"] = off_route(traj, batch_ref_line)
    if predictions is not None:
        ade, fde, agents = prediction_errors_pptil(predictions, gt)
        out["prediction_ade"], out["prediction_fde"], out["prediction_agents"] = ade, fde, agents
    return out
