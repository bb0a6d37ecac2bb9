"""Synthetic planner inputs built in code (ego frame, ego at the origin heading +x): tests and benchmarks."""

from __future__ import annotations

import torch

from dipp_til.types import FUTURE_LEN, NUM_NEIGHBORS, REF_LINE_BEHIND, REF_LINE_LEN, REF_LINE_SPACING


def ref_line(
    batch: int,
    curvature: float | torch.Tensor = 0.0,
    speed_limit: float = 10.0,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """(B, 1200, 5) line through the origin with constant curvature (1/m), 0.1 m spacing, ego at row 200."""
    s = (torch.arange(REF_LINE_LEN, dtype=dtype) - REF_LINE_BEHIND) * REF_LINE_SPACING
    kappa = torch.as_tensor(curvature, dtype=dtype).reshape(-1, 1).expand(batch, 1)
    yaw = kappa * s
    safe = torch.where(kappa.abs() < 1e-9, torch.ones_like(kappa), kappa)
    x = torch.where(kappa.abs() < 1e-9, s.expand(batch, -1), torch.sin(yaw) / safe)
    y = torch.where(kappa.abs() < 1e-9, torch.zeros_like(yaw), (1 - torch.cos(yaw)) / safe)
    info = torch.full_like(yaw, speed_limit)
    return torch.stack([x, y, yaw, kappa.expand_as(yaw), info], dim=-1)


def current_state(
    batch: int,
    speed: float | torch.Tensor = 5.0,
    dtype: torch.dtype = torch.float64,
    neighbor_xy: torch.Tensor | None = None,
) -> torch.Tensor:
    """(B, 11, 8): ego at the origin with speed along +x; neighbours (B, 10, 2) positions, valid if given."""
    cs = torch.zeros(batch, NUM_NEIGHBORS + 1, 8, dtype=dtype)
    cs[:, 0, 3] = torch.as_tensor(speed, dtype=dtype)
    cs[:, 0, 5:8] = torch.tensor([4.5, 2.0, 1.5], dtype=dtype)
    if neighbor_xy is not None:
        cs[:, 1:, :2] = neighbor_xy
        cs[:, 1:, 5:8] = torch.tensor([4.5, 2.0, 1.5], dtype=dtype)
    return cs


def static_predictions(xy: torch.Tensor) -> torch.Tensor:
    """Neighbours (B, 10, 2) standing still for 50 steps → predictions (B, 10, 50, 3)."""
    pos = xy[:, :, None, :].expand(-1, -1, FUTURE_LEN, -1)
    return torch.cat([pos, torch.zeros_like(pos[..., :1])], dim=-1)


def random_scene(batch: int, seed: int, dtype: torch.dtype = torch.float64) -> dict[str, torch.Tensor]:
    """A random but plausible scene: curved line, moving ego, neighbours near the route, random controls."""
    g = torch.Generator().manual_seed(seed)
    kappa = (torch.rand(batch, generator=g, dtype=dtype) - 0.5) * 0.04
    ref = ref_line(batch, kappa, dtype=dtype)
    ref[:, 700:704, 4] = torch.where(torch.rand(batch, 1, generator=g) < 0.5, 0.0, 10.0).to(
        dtype
    )  # red lights
    speed = 2.0 + 8.0 * torch.rand(batch, generator=g, dtype=dtype)
    nxy = torch.stack(
        [
            torch.rand(batch, NUM_NEIGHBORS, generator=g, dtype=dtype) * 40 - 5,
            torch.randn(batch, NUM_NEIGHBORS, generator=g, dtype=dtype) * 2,
        ],
        dim=-1,
    )
    cs = current_state(batch, speed, dtype, nxy)
    cs[:, 1:, 7] = (torch.rand(batch, NUM_NEIGHBORS, generator=g) < 0.8).to(dtype) * 1.5  # some invalid
    vel = torch.randn(batch, NUM_NEIGHBORS, 1, 2, generator=g, dtype=dtype) * 0.5
    steps = torch.arange(1, FUTURE_LEN + 1, dtype=dtype)[None, None, :, None]
    pred_xy = nxy[:, :, None, :] + vel * steps * 0.1 * 10
    preds = torch.cat([pred_xy, torch.zeros_like(pred_xy[..., :1])], dim=-1)
    controls = torch.stack(
        [
            torch.randn(batch, FUTURE_LEN, generator=g, dtype=dtype) * 1.5,
            torch.randn(batch, FUTURE_LEN, generator=g, dtype=dtype) * 0.1,
        ],
        dim=-1,
    )
    return {"controls": controls, "predictions": preds, "ref_line": ref, "current_state": cs}
