"""Rule-based classifier (README "Users"): every branch, heading wrap-around, U-turns, padding."""

from __future__ import annotations

import math

import torch

from dipp_til.style.classify import classify
from dipp_til.types import FrameClass

T = 50


def future(speed: float, heading_start: float = 0.0, heading_end: float | None = None) -> torch.Tensor:
    """(T, 5) future moving along +x at `speed`, heading interpolated linearly (not wrapped)."""
    t = torch.arange(1, T + 1, dtype=torch.float32) * 0.1
    end = heading_start if heading_end is None else heading_end
    heading = heading_start + (end - heading_start) * (t - t[0]) / (t[-1] - t[0])
    return torch.stack(
        [speed * t, torch.zeros(T), heading, torch.full((T,), speed), torch.full((T,), 1e-3)], -1
    )


def cls(*rows: torch.Tensor) -> list[FrameClass]:
    return [FrameClass(int(c)) for c in classify(torch.stack(rows))]


def test_stationary_needs_low_speed_and_small_displacement():
    slow = future(0.3)  # 1.5 m in 5 s, max speed 0.3
    assert cls(slow) == [FrameClass.STATIONARY]
    creeping = future(1.5)  # max speed < 2 but 7.5 m displacement → not stationary
    assert cls(creeping) == [FrameClass.STRAIGHT]
    jitter = future(0.0)
    jitter[:, 3] = torch.tensor([0.0, 3.0] * 25)  # fast speed spikes, no displacement → not stationary
    jitter[:, 4] = 1e-3
    assert cls(jitter) == [FrameClass.STRAIGHT]


def test_straight_and_turn_threshold_pi_over_6():
    assert cls(
        future(8.0, 0.0, math.pi / 6 - 0.01),
        future(8.0, 0.0, math.pi / 6 + 0.01),
        future(8.0, 0.0, -math.pi / 6 - 0.01),
        future(8.0, 0.2, 0.2 - 0.4),
    ) == [FrameClass.STRAIGHT, FrameClass.TURN, FrameClass.TURN, FrameClass.STRAIGHT]


def test_heading_wrap_around_is_not_a_turn():
    # from +179° to -179°: a 2° change across ±π (upstream's unwrapped difference would be 358°)
    a = math.pi - math.radians(1.0)
    row = future(10.0, a)
    row[-1, 2] = -a
    assert cls(row) == [FrameClass.STRAIGHT]


def test_u_turns_are_turns():
    left_u = future(6.0, 0.0, math.pi)
    right_u = future(6.0, 0.0, -math.pi + 0.05)
    wrapped_u = future(6.0, 3.0, 3.0 + math.pi)  # ends at 6.14 rad ≡ -0.14 rad: Δ wraps to -π
    assert cls(left_u, right_u, wrapped_u) == [FrameClass.TURN] * 3


def test_padding_uses_last_valid_step_and_invalid_futures_are_excluded():
    turn_then_pad = future(8.0, 0.0, 1.2)
    turn_then_pad[30:] = 0.0  # Δheading up to step 29 ≈ 0.72 rad > π/6
    assert cls(turn_then_pad) == [FrameClass.TURN]
    straight_then_pad = future(8.0, 0.0, 1.2)
    straight_then_pad[15:] = 0.0  # Δheading up to step 14 ≈ 0.34 rad < π/6
    assert cls(straight_then_pad) == [FrameClass.STRAIGHT]
    first_missing = future(8.0)
    first_missing[0] = 0.0
    assert cls(first_missing, torch.zeros(T, 5)) == [FrameClass.STATIONARY, FrameClass.STATIONARY]


def test_explicit_mask_and_batch_independence():
    rows = torch.stack([future(8.0, 0.0, 1.0), future(8.0)])
    valid = torch.ones(2, T, dtype=torch.bool)
    valid[0, 10:] = False  # only the first second of the turn: Δ ≈ 0.18 rad
    assert classify(rows, valid).tolist() == [FrameClass.STRAIGHT, FrameClass.STRAIGHT]
    assert classify(rows).tolist() == [FrameClass.TURN, FrameClass.STRAIGHT]
