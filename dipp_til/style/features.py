"""The seven PP-TIL trajectory style features (README "Users"), batched and differentiable.

Input states (B, T, 5) [x, y, θ, vx, vy] in the ego frame, T = 50, dt = 0.1 s. Ground truth uses the
recorded velocities; plans use v·cos θ, v·sin θ (`planning.kinematics.rollout_to_states`). With
K = 47 (the first 47 values of each series):

    acc_x    = 0.008  · Σ clamp(Δvx / dt,    ±200)           (sum of x-component accelerations)
    acc_y    = 0.008  · Σ clamp(Δvy / dt,    ±200)
    jerk_x   = 0.004  · Σ clamp(Δ²vx / dt², −4000, 2000)
    jerk_y   = 0.01   · Σ clamp(Δ²vy / dt², −4000, 2000)
    speed_gap = 0.004 · mean |v_lim − hypot(vx, vy)|           (v_lim = max of the ref-line info column)
    ref_offset = 0.0005 · Σ distance to the nearest ref-line point
    safety   = 0.01   · Σ planner safety residual at steps {0,2,5,9,14,19,24,29,39,46} vs neighbour GT

and each feature is the absolute value of its scaled sum. The sums telescope, so the acceleration and
jerk features measure net changes (e.g. acc_x ≈ 0.08·|vx[47] − vx[0]| when unclamped), not
magnitudes; this is what produced the paper's numbers. Report labels follow the paper (`PAPER_LABELS`):
its "lat" columns are the ego-frame x components (x points forward, so they are longitudinal).
Deviation from upstream (README "Deviations from upstream"): speed = hypot(vx, vy) instead of vx / cos θ.
"""

from __future__ import annotations

import torch

from dipp_til.planning.costs.safety import safety_residual
from dipp_til.planning.reference import gather_rows, speed_limit
from dipp_til.types import DT, GTCol

FEATURE_NAMES: tuple[str, ...] = ("acc_x", "acc_y", "jerk_x", "jerk_y", "speed_gap", "ref_offset", "safety")
PAPER_LABELS: tuple[str, ...] = (
    "Acc(lat)",
    "Acc(lon)",
    "Jerk(lat)",
    "Jerk(lon)",
    "Efficiency",
    "Road Offset",
    "Safety",
)
FEATURE_SCALES: tuple[float, ...] = (0.008, 0.008, 0.004, 0.01, 0.004, 0.0005, 0.01)
NUM_FEATURES = len(FEATURE_NAMES)
FEATURE_STEPS = 47  # leading values of each series that enter the sums
SAFETY_STEPS: tuple[int, ...] = (0, 2, 5, 9, 14, 19, 24, 29, 39, 46)
ACC_CLAMP = (-200.0, 200.0)  # m/s²
JERK_CLAMP = (-4000.0, 2000.0)  # m/s³


def ref_distance(points: torch.Tensor, ref_line: torch.Tensor) -> torch.Tensor:
    """Distance (B, K) m from points (B, K, 2) to the nearest ref-line row (B, R, 5).

    Same value and gradient as `reference.nearest_distance`; the nearest row is found without grad
    (cdist), so the backward pass does not hold the (B, K, R) distance matrix.
    """
    with torch.no_grad():
        idx = torch.cdist(points.detach(), ref_line[..., :2].detach()).argmin(dim=-1)
    nearest = gather_rows(ref_line, idx)[..., :2]
    return torch.sqrt(((points - nearest) ** 2).sum(dim=-1) + 1e-12)


def _safe_hypot(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """hypot(x, y) with a zero (not NaN) gradient at the origin, e.g. for a plan that has stopped."""
    sq = x * x + y * y
    moving = sq > 0
    return torch.where(moving, torch.sqrt(torch.where(moving, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def raw_feature_sums(
    states: torch.Tensor,
    ref_line: torch.Tensor,
    neighbor_future: torch.Tensor,
    current_state: torch.Tensor,
) -> torch.Tensor:
    """Unscaled, signed feature sums (B, 7) in FEATURE_NAMES order (acc in m/s², jerk in m/s³, m/s, m).

    states: (B, T, 5) [x, y, θ, vx, vy]; ref_line: (B, 1200, 5); neighbor_future: (B, N, T, ≥2) neighbour
    ground truth (x, y used); current_state: (B, 11, 8).
    """
    k = FEATURE_STEPS
    vx = states[..., GTCol.VX]
    vy = states[..., GTCol.VY]
    acc = torch.stack([torch.diff(vx, dim=-1), torch.diff(vy, dim=-1)], dim=-1)[:, :k] / DT
    jerk = torch.stack([torch.diff(vx, n=2, dim=-1), torch.diff(vy, n=2, dim=-1)], dim=-1)[:, :k] / DT**2
    acc = acc.clamp(*ACC_CLAMP).sum(dim=1)
    jerk = jerk.clamp(*JERK_CLAMP).sum(dim=1)
    speed = _safe_hypot(vx[:, :k], vy[:, :k])
    gap = (speed_limit(ref_line)[:, None] - speed).abs().mean(dim=-1)
    offset = ref_distance(states[:, :k, :2], ref_line).sum(dim=-1)
    safety = safety_residual(states, neighbor_future, current_state, ref_line, SAFETY_STEPS).sum(dim=-1)
    return torch.stack([acc[:, 0], acc[:, 1], jerk[:, 0], jerk[:, 1], gap, offset, safety], dim=-1)


def trajectory_features(
    states: torch.Tensor,
    ref_line: torch.Tensor,
    neighbor_future: torch.Tensor,
    current_state: torch.Tensor,
) -> torch.Tensor:
    """The 7 style features f (B, 7) ≥ 0 of trajectories (shapes as `raw_feature_sums`)."""
    scales = torch.tensor(FEATURE_SCALES, dtype=states.dtype, device=states.device)
    return (scales * raw_feature_sums(states, ref_line, neighbor_future, current_state)).abs()


def ground_truth_features(
    ground_truth: torch.Tensor, ref_line: torch.Tensor, current_state: torch.Tensor
) -> torch.Tensor:
    """Features (B, 7) of the recorded ego future; ground_truth (B, 11, T, 5) ego first."""
    return trajectory_features(ground_truth[:, 0], ref_line, ground_truth[:, 1:], current_state)
