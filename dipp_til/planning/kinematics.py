"""The one differentiable kinematic bicycle model (README deviation 1) for planner, losses, metrics, features.

Semi-implicit Euler with cumulative sums, dt = 0.1 s, wheelbase 3.089 m:
    a = clip(a, ±5 m/s²), δ = clip(δ, ±0.6 rad)
    v_t = max(0, v0 + Σ_{k≤t} a_k·dt)
    θ_t = wrap(θ0 + Σ_{k≤t} v_k·tan(δ_k)/L·dt)
    x_t = x0 + Σ_{k≤t} v_k cos θ_k·dt,  y_t = y0 + Σ_{k≤t} v_k sin θ_k·dt
with v0 = hypot(vx, vy) of the current state. Pure tensor code: vmap-safe, no in-place writes.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from dipp_til.planning.caching import constant
from dipp_til.types import DT, StateCol

WHEELBASE = 3.089  # m
MAX_ACCELERATION = 5.0  # m/s²
MAX_STEERING = 0.6  # rad


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Wrap angles to [-π, π)."""
    return torch.remainder(theta + math.pi, 2.0 * math.pi) - math.pi


def clip_masks(controls: torch.Tensor) -> torch.Tensor:
    """controls (..., T, 2) → (..., T, 2) [m^a, m^δ]: 1 where a control lies inside its clip range (its
    derivative passes the clip), else 0 (NaN included)."""
    return (controls.abs() <= _bounds(controls.dtype, controls.device)).to(controls.dtype)


@constant
def _bounds(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.tensor([MAX_ACCELERATION, MAX_STEERING], dtype=dtype, device=device)


def clip_controls(controls: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """controls (..., T, 2) [a m/s², δ rad] → clipped (a, δ), each (..., T)."""
    a = controls[..., 0].clamp(-MAX_ACCELERATION, MAX_ACCELERATION)
    delta = controls[..., 1].clamp(-MAX_STEERING, MAX_STEERING)
    return a, delta


class RolloutStart(NamedTuple):
    """The start of a rollout from an ego state row: x0, y0, θ0 and v0 = hypot(vx, vy), each (..., 1)."""

    x: torch.Tensor
    y: torch.Tensor
    theta: torch.Tensor
    v: torch.Tensor

    @classmethod
    def of(cls, state: torch.Tensor) -> RolloutStart:
        """state (..., ≥5) [x, y, θ, vx, vy, ...] (an ego row of `current_state`)."""
        return cls(
            state[..., 0:1], state[..., 1:2], state[..., 2:3], torch.hypot(state[..., 3:4], state[..., 4:5])
        )


def bicycle_rollout(controls: torch.Tensor, current_state: torch.Tensor) -> torch.Tensor:
    """Roll out controls from the current state.

    controls: (..., T, 2) [a m/s², δ rad]; current_state: (..., ≥5) [x, y, θ, vx, vy, ...]
    (an ego row of `current_state`). Returns (..., T, 4) [x m, y m, θ rad (wrapped), v m/s].
    """
    a, delta = clip_controls(controls)
    x0, y0, theta0, v0 = RolloutStart.of(current_state)
    v = (v0 + torch.cumsum(a * DT, dim=-1)).clamp(min=0.0)
    theta = theta0 + torch.cumsum(v * torch.tan(delta) / WHEELBASE * DT, dim=-1)
    x = x0 + torch.cumsum(v * torch.cos(theta) * DT, dim=-1)
    y = y0 + torch.cumsum(v * torch.sin(theta) * DT, dim=-1)
    return torch.stack([x, y, wrap_angle(theta), v], dim=-1)


def rollout_to_states(traj: torch.Tensor) -> torch.Tensor:
    """(..., T, 4) [x, y, θ, v] → (..., T, 5) [x, y, θ, vx, vy] (the ground-truth column layout)."""
    v, theta = traj[..., StateCol.V], traj[..., StateCol.THETA]
    x, y = traj[..., StateCol.X], traj[..., StateCol.Y]
    return torch.stack([x, y, theta, v * torch.cos(theta), v * torch.sin(theta)], dim=-1)
