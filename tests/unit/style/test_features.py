"""Known-answer tests of the seven style features (README "Users")."""

from __future__ import annotations

import math

import pytest
import torch

from dipp_til.planning.kinematics import bicycle_rollout, rollout_to_states
from dipp_til.style.features import (
    FEATURE_NAMES,
    FEATURE_SCALES,
    PAPER_LABELS,
    raw_feature_sums,
    trajectory_features,
)

T = 50
STEPS = torch.arange(T, dtype=torch.float64)
IDX = {n: i for i, n in enumerate(FEATURE_NAMES)}


def scene(vx, vy=None, y_offset=0.0, v_lim=10.0, neighbor=None):
    """States (1, T, 5) moving along +x with the given velocity series, a straight ref line on y = 0."""
    vx = torch.as_tensor(vx, dtype=torch.float64).expand(T)
    vy = (
        torch.zeros(T, dtype=torch.float64)
        if vy is None
        else torch.as_tensor(vy, dtype=torch.float64).expand(T)
    )
    x = torch.cumsum(vx * 0.1, 0)
    y = torch.cumsum(vy * 0.1, 0) + y_offset
    states = torch.stack([x, y, torch.zeros(T, dtype=torch.float64), vx, vy], -1)[None]
    ref = torch.zeros(1, 1200, 5, dtype=torch.float64)
    ref[0, :, 0] = -20.0 + 0.1 * torch.arange(1200, dtype=torch.float64)
    ref[0, :, 4] = v_lim
    nbrs = torch.zeros(1, 10, T, 5, dtype=torch.float64)
    cs = torch.zeros(1, 11, 8, dtype=torch.float64)
    cs[0, 0, 5:8] = torch.tensor([4.5, 2.0, 1.5])
    if neighbor is not None:
        nbrs[0, 0, :, 0] = x + neighbor
        cs[0, 1, 5:8] = torch.tensor([4.5, 2.0, 1.5])
    return states, ref, nbrs, cs


def features(*args, **kwargs):
    return trajectory_features(*scene(*args, **kwargs))[0]


def test_names_labels_scales_align():
    assert len(FEATURE_NAMES) == len(PAPER_LABELS) == len(FEATURE_SCALES) == 7
    assert PAPER_LABELS[0] == "Acc(lat)" and FEATURE_NAMES[0] == "acc_x"  # paper's "lat" is the x component
    assert FEATURE_SCALES == (0.008, 0.008, 0.004, 0.01, 0.004, 0.0005, 0.01)


def test_constant_speed_straight_at_limit_on_line_is_all_zero():
    f = features(10.0, v_lim=10.0)
    assert torch.allclose(f, torch.zeros(7, dtype=f.dtype), atol=1e-6)


def test_acceleration_x_hand_computed():
    f = features(5.0 + 0.2 * STEPS)  # a_x = 2 m/s² at every step; 47 values
    assert f[IDX["acc_x"]].item() == pytest.approx(0.008 * 2.0 * 47)
    assert f[IDX["jerk_x"]].item() == pytest.approx(0.0, abs=1e-9)


def test_acceleration_y_hand_computed_and_sign_removed():
    f = features(10.0, vy=-0.1 * STEPS)  # a_y = -1 m/s²
    assert f[IDX["acc_y"]].item() == pytest.approx(0.008 * 47)


def test_acceleration_clamped():
    vx = torch.full((T,), 5.0, dtype=torch.float64)
    vx[10:] = 35.0  # one jump of 30 m/s in 0.1 s → 300 m/s² clamped to 200
    raw = raw_feature_sums(*scene(vx))[0]
    assert raw[IDX["acc_x"]].item() == pytest.approx(200.0)


def test_jerk_hand_computed():
    f = features(10.0 + 0.005 * STEPS**2, vy=0.005 * STEPS**2)  # Δ² = 0.01 m/s per step² → 1 m/s³
    assert f[IDX["jerk_x"]].item() == pytest.approx(0.004 * 47)
    assert f[IDX["jerk_y"]].item() == pytest.approx(0.01 * 47)


def test_jerk_clamped_asymmetrically():
    vx = torch.full((T,), 5.0, dtype=torch.float64)
    vx[5] = -50.0  # Δ² / dt² = -5500, +11000, -5500 → clamped to -4000, +2000, -4000
    raw = raw_feature_sums(*scene(vx))[0]
    assert raw[IDX["jerk_x"]].item() == pytest.approx(-6000.0)


def test_efficiency_uses_hypot_speed():
    # vx = 6, vy = 8 → speed 10 = limit → zero efficiency; upstream's vx/cosθ (θ = 0 here) would give 4.
    assert features(6.0, vy=8.0, v_lim=10.0)[IDX["speed_gap"]].item() == pytest.approx(0.0, abs=1e-9)
    assert features(8.0, v_lim=10.0)[IDX["speed_gap"]].item() == pytest.approx(0.004 * 2.0)


def test_road_offset_hand_computed():
    f = features(10.0, y_offset=1.5)
    assert f[IDX["ref_offset"]].item() == pytest.approx(0.0005 * 1.5 * 47, rel=1e-6)


def test_safety_hand_computed():
    # neighbour 4 m ahead in the same lane at every step: s_eps = (4.5 + 4.5)/2 + 5 = 9.5 → r = 5.5, 10 steps
    f = features(10.0, neighbor=4.0)
    assert f[IDX["safety"]].item() == pytest.approx(0.01 * 5.5 * 10, rel=1e-5)
    assert features(10.0, neighbor=50.0)[IDX["safety"]].item() == pytest.approx(0.0)


def test_plans_and_ground_truth_agree():
    controls = torch.zeros(1, T, 2, dtype=torch.float64)
    controls[..., 0] = 1.0  # constant 1 m/s² from 5 m/s
    start = torch.tensor([[0.0, 0.0, 0.0, 5.0, 0.0]], dtype=torch.float64)
    plan = rollout_to_states(bicycle_rollout(controls, start))
    _, ref, nbrs, cs = scene(5.0)
    f = trajectory_features(plan, ref, nbrs, cs)[0]
    assert f[IDX["acc_x"]].item() == pytest.approx(0.008 * 47 * 1.0)
    gt = features(5.0 + 0.1 * (STEPS + 1))
    assert torch.allclose(f[:5], gt[:5], atol=1e-9)


def test_batched_equals_per_row_and_differentiable():
    rows = [scene(5.0 + 0.2 * STEPS), scene(10.0, y_offset=1.0), scene(7.0, vy=0.3 * torch.sin(STEPS))]
    batch = [torch.cat([r[i] for r in rows]) for i in range(4)]
    states = batch[0].clone().requires_grad_(True)
    f = trajectory_features(states, *batch[1:])
    for i, r in enumerate(rows):
        assert torch.allclose(f[i], trajectory_features(*r)[0])
    f.sum().backward()
    assert torch.isfinite(states.grad).all() and states.grad.abs().sum() > 0
    assert not math.isnan(float(f.detach().sum()))


def test_ref_distance_matches_reference_nearest_distance():
    from dipp_til.planning.reference import nearest_distance
    from dipp_til.style.features import ref_distance

    g = torch.Generator().manual_seed(0)
    ref = torch.zeros(3, 1200, 5, dtype=torch.float64)
    ref[..., 0] = -20.0 + 0.1 * torch.arange(1200, dtype=torch.float64)
    ref[..., 1] = torch.sin(ref[..., 0] / 10.0)
    pts = (torch.rand(3, 47, 2, generator=g, dtype=torch.float64) * 40.0).requires_grad_(True)
    a = ref_distance(pts, ref)
    (ga,) = torch.autograd.grad(a.sum(), pts)
    b = nearest_distance(pts, ref)
    (gb,) = torch.autograd.grad(b.sum(), pts)
    assert torch.allclose(a, b) and torch.allclose(ga, gb)


def test_stopped_plan_has_finite_feature_gradients():
    """A plan that brakes to a standstill (v = 0, so vx = vy = 0) must not give NaN gradients."""
    controls = torch.zeros(1, T, 2, dtype=torch.float64)
    controls[..., 0] = -5.0  # stops after 1 s from 5 m/s
    controls.requires_grad_(True)
    start = torch.tensor([[0.0, 0.0, 0.0, 5.0, 0.0]], dtype=torch.float64)
    plan = rollout_to_states(bicycle_rollout(controls, start))
    _, ref, nbrs, cs = scene(5.0)
    f = trajectory_features(plan, ref, nbrs, cs)
    # speeds 4.5, 4.0, …, 0.5, then 0 for the rest of the 47 feature steps: Σv = 22.5 m/s
    assert f[0, IDX["speed_gap"]].item() == pytest.approx(0.004 * (10.0 - 22.5 / 47))
    (grad,) = torch.autograd.grad(f.sum(), controls)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
