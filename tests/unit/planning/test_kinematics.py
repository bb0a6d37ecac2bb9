"""The one bicycle model (README deviation 1): known motions, clipping, heading wrap, differentiability."""

from __future__ import annotations

import math

import torch

from dipp_til.planning.kinematics import (
    DT,
    MAX_ACCELERATION,
    MAX_STEERING,
    WHEELBASE,
    bicycle_rollout,
    clip_masks,
    rollout_to_states,
    wrap_angle,
)


def _state(v: float = 0.0, theta: float = 0.0, vy: float = 0.0) -> torch.Tensor:
    return torch.tensor([[1.0, -2.0, theta, v, vy, 4.5, 2.0, 1.5]], dtype=torch.float64)


def test_straight_constant_speed():
    traj = bicycle_rollout(torch.zeros(1, 50, 2, dtype=torch.float64), _state(v=3.0, vy=4.0))  # |v0| = 5
    t = torch.arange(1, 51, dtype=torch.float64) * DT
    torch.testing.assert_close(traj[0, :, 0], 1.0 + 5.0 * t)
    torch.testing.assert_close(traj[0, :, 1], torch.full_like(t, -2.0))
    torch.testing.assert_close(traj[0, :, 3], torch.full_like(t, 5.0))
    torch.testing.assert_close(traj[0, :, 2], torch.zeros_like(t))


def test_constant_steer_circle_radius():
    delta = 0.3
    controls = torch.zeros(1, 50, 2, dtype=torch.float64)
    controls[..., 1] = delta
    traj = bicycle_rollout(controls, torch.tensor([[0.0, 0, 0, 4.0, 0, 0, 0, 0]], dtype=torch.float64))
    radius = WHEELBASE / math.tan(delta)
    # Semi-implicit Euler traces a regular polygon; its vertices lie on a circle of radius
    # R_poly = (v·dt/2) / sin(Δθ/2) around a centre on the left of the start.
    dtheta = 4.0 * math.tan(delta) / WHEELBASE * DT
    r_poly = 4.0 * DT / 2 / math.sin(dtheta / 2)
    assert abs(r_poly - radius) < 1e-3 * radius
    xy = traj[0, :, :2]
    a, b, c = xy[0], xy[10], xy[20]  # circumcentre of three vertices
    mat = torch.stack([b - a, c - a])
    rhs = 0.5 * torch.stack([(b @ b - a @ a), (c @ c - a @ a)])
    centre = torch.linalg.solve(mat, rhs)
    dist = (xy - centre).norm(dim=-1)
    torch.testing.assert_close(dist, torch.full_like(dist, r_poly), rtol=0, atol=1e-9)
    assert abs(centre[1].item() - radius) < 2e-3 * radius  # centre on the left, at R = L / tan δ
    assert abs(centre[0].item()) <= 4.0 * DT  # within one step of the start (discretisation offset)


def test_clipping_of_controls_and_speed():
    big = torch.tensor([[[20.0, 2.0]] * 50], dtype=torch.float64)
    clipped = torch.tensor([[[MAX_ACCELERATION, MAX_STEERING]] * 50], dtype=torch.float64)
    torch.testing.assert_close(bicycle_rollout(big, _state(2.0)), bicycle_rollout(clipped, _state(2.0)))
    brake = torch.zeros(1, 50, 2, dtype=torch.float64)
    brake[..., 0] = -5.0
    traj = bicycle_rollout(brake, _state(2.0))
    assert traj[0, :, 3].min() == 0.0  # never reverses
    torch.testing.assert_close(traj[0, 3:, 0], torch.full((47,), traj[0, 3, 0].item(), dtype=torch.float64))


def test_heading_wrap():
    angles = torch.tensor([math.pi, -math.pi, 3 * math.pi + 0.1, -2 * math.pi - 0.1, 0.5])
    wrapped = wrap_angle(angles)
    assert torch.all(wrapped >= -math.pi) and torch.all(wrapped < math.pi)
    torch.testing.assert_close(torch.cos(wrapped), torch.cos(angles))
    controls = torch.zeros(1, 50, 2, dtype=torch.float64)
    controls[..., 1] = MAX_STEERING
    traj = bicycle_rollout(controls, _state(15.0, theta=3.0))  # turns by > 2π in total
    assert traj[0, :, 2].min() >= -math.pi and traj[0, :, 2].max() < math.pi
    states = rollout_to_states(traj)
    torch.testing.assert_close(states[..., 3].hypot(states[..., 4]), traj[..., 3])


def test_differentiable_gradcheck():
    g = torch.Generator().manual_seed(0)
    controls = (torch.randn(2, 8, 2, generator=g, dtype=torch.float64) * 0.3).requires_grad_(True)
    state = torch.tensor([[0.0, 0.0, 0.2, 3.0, 0.5, 4.5, 2.0, 1.5]] * 2, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda u: bicycle_rollout(u, state), (controls,))


def test_clip_masks_are_one_inside_the_closed_clip_ranges():
    a = torch.tensor([-5.0, 5.0, 5.001, -7.0, 0.0, float("nan"), float("inf")])
    d = torch.tensor([0.6, -0.6, 0.0, 0.601, -0.7, 0.1, float("-inf")])
    masks = clip_masks(torch.stack([a, d], dim=-1)[None])
    assert masks.dtype == a.dtype and masks.shape == (1, 7, 2)
    assert masks[0, :, 0].tolist() == [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    assert masks[0, :, 1].tolist() == [1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0]
