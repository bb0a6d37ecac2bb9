"""Rule-based manoeuvre classifier (README "Users", paper Table "classification rules").

On the ego's 5-s future (ego frame) between its first and last valid steps:
    stationary  if max speed < 2 m/s and displacement < 2 m
    straight    elif |wrap(Δheading)| < π/6
    turn        otherwise (left, right, sharp and U-turns)
A future with no valid first step or fewer than two valid steps is classed stationary, i.e. excluded
from fine-tuning (upstream returns None and maps it to the same class 0). A step is valid when its
row is not all zeros (the frame padding), unless an explicit mask is given.
Deviation from upstream (README deviations): Δheading is wrapped to [−π, π), so crossing ±π is no turn.
"""

from __future__ import annotations

import math

import torch

from dipp_til.planning.kinematics import wrap_angle
from dipp_til.types import FrameClass, GTCol

STATIONARY_SPEED = 2.0  # m/s
STATIONARY_DISPLACEMENT = 2.0  # m
STRAIGHT_HEADING = math.pi / 6  # rad
STYLE_CLASSES: tuple[FrameClass, ...] = (FrameClass.STRAIGHT, FrameClass.TURN)  # classes that carry style


def future_valid(ego_future: torch.Tensor) -> torch.Tensor:
    """(B, T) bool: rows of ego_future (B, T, 5) that are not all-zero padding."""
    return (ego_future != 0).any(dim=-1)


def classify(ego_future: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Class per frame: (B,) long tensor of `FrameClass` values.

    ego_future: (B, T, 5) [x m, y m, θ rad, vx m/s, vy m/s]; valid: optional (B, T) bool mask.
    """
    if valid is None:
        valid = future_valid(ego_future)
    steps = torch.arange(ego_future.shape[1], device=ego_future.device)
    last = torch.where(valid, steps, torch.full_like(steps, -1)).amax(dim=-1)  # (B,)
    usable = valid[:, 0] & (last >= 1)
    gather_at = last.clamp(min=0)[:, None, None].expand(-1, 1, ego_future.shape[-1])
    last_row = ego_future.gather(1, gather_at)[:, 0]
    first_row = ego_future[:, 0]
    displacement = torch.hypot(
        last_row[:, GTCol.X] - first_row[:, GTCol.X], last_row[:, GTCol.Y] - first_row[:, GTCol.Y]
    )
    speed = torch.hypot(ego_future[..., GTCol.VX], ego_future[..., GTCol.VY])
    max_speed = torch.where(valid, speed, torch.zeros_like(speed)).amax(dim=-1)
    dheading = wrap_angle(last_row[:, GTCol.HEADING] - first_row[:, GTCol.HEADING]).abs()

    out = torch.full_like(last, int(FrameClass.TURN))
    out = torch.where(dheading < STRAIGHT_HEADING, torch.full_like(out, int(FrameClass.STRAIGHT)), out)
    stationary = (max_speed < STATIONARY_SPEED) & (displacement < STATIONARY_DISPLACEMENT)
    out = torch.where(stationary | ~usable, torch.full_like(out, int(FrameClass.STATIONARY)), out)
    return out


def classify_ground_truth(ground_truth: torch.Tensor) -> torch.Tensor:
    """Classes (B,) from the ego row of ground_truth (B, 11, T, 5)."""
    return classify(ground_truth[:, 0])
