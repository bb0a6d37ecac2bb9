"""Known-answer tests for the open-loop metrics (README "Open-loop evaluation")."""

from __future__ import annotations

import math

import pytest
import torch

from dipp_til.evaluation import metrics

T = 50


def _state(ego_size=(4.5, 2.0), nbr_sizes=((4.5, 2.0),)) -> torch.Tensor:
    """current_state (1, 11, 8) with sizes; positions irrelevant for the metrics under test."""
    cs = torch.zeros(1, 11, 8, dtype=torch.float64)
    cs[0, 0, 5:7] = torch.tensor(ego_size, dtype=torch.float64)
    for i, size in enumerate(nbr_sizes):
        cs[0, 1 + i, 5:7] = torch.tensor(size, dtype=torch.float64)
        cs[0, 1 + i, 7] = 1.5
    return cs


def _static(x: float, y: float, heading: float = 0.0) -> torch.Tensor:
    """A (T, 5) ground-truth row standing still at (x, y)."""
    row = torch.zeros(T, 5, dtype=torch.float64)
    row[:, 0], row[:, 1], row[:, 2] = x, y, heading
    return row


def _gt(nbrs: list[torch.Tensor]) -> torch.Tensor:
    gt = torch.zeros(1, 11, T, 5, dtype=torch.float64)
    for i, row in enumerate(nbrs):
        gt[0, 1 + i] = row
    return gt


def _ego_still(heading: float = 0.0) -> torch.Tensor:
    return _static(0.0, 0.0, heading)[None, :, :3]


@pytest.mark.parametrize(
    "length,width,expected",
    [
        (3.0, 2.0, [-0.5, 0.5]),
        (6.0, 2.0, [0.0, -2.0, 2.0]),
        (10.0, 2.5, [0.0, -3.75, 3.75, -1.875, 1.875]),
    ],
)
def test_disk_centres_per_length_class(length, width, expected):
    traj = torch.zeros(1, 3, dtype=torch.float64)
    c = metrics.disk_centers(
        traj, torch.tensor(length, dtype=torch.float64), torch.tensor(width, dtype=torch.float64)
    )
    assert c.shape == (1, 5, 2)
    assert sorted(set(round(v, 6) for v in c[0, :, 0].tolist())) == sorted(expected)
    assert torch.all(c[..., 1] == 0)


def test_disk_centres_follow_heading():
    traj = torch.tensor([[1.0, 2.0, math.pi / 2]], dtype=torch.float64)
    c = metrics.disk_centers(
        traj, torch.tensor(6.0, dtype=torch.float64), torch.tensor(2.0, dtype=torch.float64)
    )
    ys = sorted(set(round(v, 6) for v in c[0, :, 1].tolist()))
    assert ys == [0.0, 2.0, 4.0]
    assert torch.allclose(c[0, :, 0], torch.full((5,), 1.0, dtype=torch.float64))


@pytest.mark.parametrize("length", [3.0, 6.0, 10.0])
def test_collision_overlapping_touching_separated(length):
    width = 2.0
    half = (length - width) / 2
    threshold = 2 * width / math.sqrt(3.8)
    cs = _state((length, width), ((length, width),))
    ego = _ego_still()
    # Nose of ego against the tail of the neighbour ahead: closest disks are 2·half apart less dx.
    for gap, expected in [(0.5, 1.0), (threshold - 1e-6, 1.0), (threshold + 1e-6, 0.0), (3.0, 0.0)]:
        res = metrics.collision(ego, cs, _gt([_static(2 * half + gap, 0.0)]))
        assert res.value.item() == expected, (length, gap)
        assert res.valid.all()


def test_quarter_disks_of_long_vehicles_matter():
    # A small agent beside the ego's quarter point: only the 5-disk (≥ 8 m) model sees it.
    nbr = _gt([_static(2.0, 2.0)])
    long_hit = metrics.collision(_ego_still(), _state((10.0, 2.0), ((2.0, 2.0),)), nbr)
    medium_hit = metrics.collision(_ego_still(), _state((7.9, 2.0), ((2.0, 2.0),)), nbr)
    assert long_hit.value.item() == 1.0
    assert medium_hit.value.item() == 0.0


def test_collision_uses_heading_and_skips_invalid_neighbours():
    cs = _state((4.5, 2.0), ((4.5, 2.0),))
    # ego heading north: a car 3 m north overlaps, a car 3 m east does not
    assert (
        metrics.collision(_ego_still(math.pi / 2), cs, _gt([_static(0.01, 3.0, math.pi / 2)])).value.item()
        == 1.0
    )
    assert (
        metrics.collision(_ego_still(math.pi / 2), cs, _gt([_static(3.0, 0.0, math.pi / 2)])).value.item()
        == 0.0
    )
    # neighbour padding (GT x = 0) is never a collision even when it overlaps in y
    assert metrics.collision(_ego_still(), cs, _gt([_static(0.0, 0.5)])).value.item() == 0.0


def test_collision_any_step():
    cs = _state()
    row = _static(30.0, 0.0)
    row[40, 0] = 4.0  # the neighbour cuts in at one step only
    assert metrics.collision(_ego_still(), cs, _gt([row])).value.item() == 1.0


def _ref_line(red_rows: tuple[int, ...] = ()) -> torch.Tensor:
    """Straight line along +x from −20 m at 0.1 m (ego at row 200), 10 m/s limit."""
    ref = torch.zeros(1, 1200, 5, dtype=torch.float64)
    ref[0, :, 0] = -20.0 + 0.1 * torch.arange(1200, dtype=torch.float64)
    ref[0, :, 4] = 10.0
    for r in red_rows:
        ref[0, r, 4] = 0.0
    return ref


def _drive(speed: float, y: float = 0.0) -> torch.Tensor:
    t = torch.arange(1, T + 1, dtype=torch.float64) * 0.1
    traj = torch.zeros(1, T, 3, dtype=torch.float64)
    traj[0, :, 0] = speed * t
    traj[0, :, 1] = y
    return traj


def test_red_light_overshoot_known_answers():
    cs = _state()
    ref = _ref_line(red_rows=(400, 450))  # first red stop 20 m ahead of the ego
    over = metrics.red_light_overshoot(_drive(5.0), ref, cs)  # 25 m travelled
    assert over.value.item() == pytest.approx(5.0)
    assert metrics.red_light(_drive(5.0), ref, cs).value.item() == 1.0
    assert metrics.red_light(_drive(3.0), ref, cs).value.item() == 0.0  # stops short (15 m)
    assert metrics.red_light(_drive(5.0), _ref_line(), cs).value.item() == 0.0  # no red light
    assert metrics.red_light(_drive(5.0), _ref_line(red_rows=(100,)), cs).value.item() == 0.0  # behind
    # PP-TIL's `stop_point != 0`: a stop at the ego's own row counts as none, one row on counts
    assert metrics.red_light(_drive(5.0), _ref_line(red_rows=(200, 450)), cs).value.item() == 0.0
    assert metrics.red_light_overshoot(_drive(5.0), _ref_line(red_rows=(201,)), cs).value.item() == (
        pytest.approx(24.9)
    )


def test_off_route_uses_minimum_distance():
    ref = _ref_line()
    assert metrics.route_distance(_drive(5.0, y=6.0), ref).value.item() == pytest.approx(6.0)
    assert metrics.off_route(_drive(5.0, y=6.0), ref).value.item() == 1.0
    assert metrics.off_route(_drive(5.0, y=4.0), ref).value.item() == 0.0
    veer = _drive(5.0)
    veer[0, :, 1] = torch.linspace(0.0, 12.0, T, dtype=torch.float64)  # starts on the route
    assert metrics.off_route(veer, ref).value.item() == 0.0


def test_plan_errors_at_1s_and_3s():
    gt = torch.zeros(1, 11, T, 5)
    gt[0, 0, :, 0] = torch.arange(T, dtype=torch.float32)
    traj = gt[:, 0, :, :3].clone()
    traj[0, 9, :2] += torch.tensor([3.0, 4.0])
    traj[0, 29, 1] += 2.0
    assert metrics.plan_error(traj, gt, 9).value.item() == pytest.approx(5.0)
    assert metrics.plan_error(traj, gt, 29).value.item() == pytest.approx(2.0)
    assert metrics.plan_error(traj, gt, 49).value.item() == pytest.approx(0.0)


def test_prediction_pptil_counts_all_steps_and_neighbours_valid_at_step_one():
    gt = torch.zeros(2, 11, T, 5)
    gt[0, 1, :, :2] = 10.0  # valid everywhere, error 1
    gt[0, 2, 5:, :2] = 20.0  # invalid at the first future step → not counted
    gt[0, 3, :25, :2] = 30.0  # valid at the first step, padded after step 25, error 2 while valid
    pred = gt[:, 1:, :, :3].clone()
    pred[0, 0, :, 0] += 1.0
    pred[0, 1, :, 0] += 50.0
    pred[0, 2, :, 0] += 2.0
    ade, fde, agents = metrics.prediction_errors_pptil(pred, gt)
    # neighbour 3: ADE 2·25/50 = 1 (padded steps count as 0 error), FDE 0; frame: mean over 2
    assert ade.value[0].item() == pytest.approx(1.0) and fde.value[0].item() == pytest.approx(0.5)
    assert agents.value[0].item() == 2.0
    assert ade.valid.tolist() == [True, False] and agents.valid.tolist() == [True, False]


def test_prediction_pptil_masks_each_coordinate_unlike_dipp():
    # PP-TIL multiplies the prediction by (GT ≠ 0) per coordinate; DIPP zeroes the whole step error
    # where GT x = 0. A neighbour on the ego's x axis (GT y = 0) and one crossing x = 0 differ.
    from dipp_til.evaluation import dipp_metrics

    gt = torch.zeros(1, 11, T, 5, dtype=torch.float64)
    gt[0, 1, :, 0] = 12.0  # y = 0 exactly
    gt[0, 2, :, 0], gt[0, 2, :, 1] = 5.0, 3.0
    gt[0, 2, 25:, 0] = 0.0  # x = 0 from step 26 on (y still logged)
    pred = gt[:, 1:, :, :3].clone()
    pred[0, 0, :, 1] += 1.0  # off by 1 m in y, where the truth is y = 0
    pred[0, 1, :, 1] += 4.0  # off by 4 m in y throughout
    ade, fde, _ = metrics.prediction_errors_pptil(pred, gt)
    # PP-TIL: neighbour 1 error 0 (y masked); neighbour 2 error 4 at every step → ADE 2, FDE 2
    assert ade.value.item() == pytest.approx(2.0) and fde.value.item() == pytest.approx(2.0)
    d_ade, d_fde = dipp_metrics.prediction_errors_dipp(pred, gt)
    # DIPP: neighbour 1 error 1; neighbour 2 error 4 on 25 steps, 0 after → ADE (1 + 2)/2, FDE 0.5
    assert d_ade.value.item() == pytest.approx(1.5) and d_fde.value.item() == pytest.approx(0.5)


def test_open_loop_metrics_keys_are_stable():
    gt = torch.zeros(3, 11, T, 5)
    out = metrics.open_loop_metrics(
        torch.zeros(3, T, 3),
        torch.zeros(3, 10, T, 3),
        _ref_line().float().expand(3, -1, -1),
        torch.zeros(3, 11, 8),
        gt,
    )
    assert set(out) == set(metrics.METRIC_KEYS)
    assert all(r.value.shape == (3,) and r.valid.shape == (3,) for r in out.values())
