"""Known-answer tests for DIPP's open-loop metrics, and where DIPP's and PP-TIL's definitions differ."""

from __future__ import annotations

import math

import pytest
import torch

from dipp_til.evaluation import dipp_metrics as dm
from dipp_til.evaluation import metrics

T = 50
DT = 0.1
t = torch.arange(1, T + 1, dtype=torch.float64) * DT


def _path(x, y, heading=None) -> torch.Tensor:
    """(1, T, 3) path from per-point x, y (tensors or scalars) and heading (default 0)."""
    p = torch.zeros(1, T, 3, dtype=torch.float64)
    p[0, :, 0], p[0, :, 1] = x, y
    if heading is not None:
        p[0, :, 2] = heading
    return p


def _ref_line(red_rows: tuple[int, ...] = (), rows: int = 1200) -> torch.Tensor:
    """Straight line along +x from −20 m every 0.1 m (ego at row 200), 10 m/s limit, padded to 1200
    rows by repeating the last point as upstream does."""
    ref = torch.zeros(1, 1200, 5, dtype=torch.float64)
    ref[0, :rows, 0] = -20.0 + 0.1 * torch.arange(rows, dtype=torch.float64)
    ref[0, rows:] = ref[0, rows - 1]
    ref[0, :rows, 4] = 10.0
    for r in red_rows:
        ref[0, r, 4] = 0.0
    ref[0, rows:, 4] = ref[0, rows - 1, 4]
    return ref


def _state() -> torch.Tensor:
    cs = torch.zeros(1, 11, 8, dtype=torch.float64)
    cs[0, :, 5:7] = torch.tensor([4.5, 2.0], dtype=torch.float64)
    return cs


# --- Acc, Jerk, Lat. acc ------------------------------------------------------------------------


def test_dynamics_of_constant_acceleration_jerk_and_lateral_acceleration():
    acc = dm.dynamics(_path(0.5 * 2.0 * t**2, 0.0))  # 2 m/s² along the heading
    assert acc.acc.value.item() == pytest.approx(2.0)
    assert acc.jerk.value.item() == pytest.approx(0.0, abs=1e-8)
    assert acc.lat_acc.value.item() == pytest.approx(0.0)
    jerk = dm.dynamics(_path(3.0 * t**3 / 6.0, 0.0))  # 3 m/s³: acc grows linearly (mean |a| = mean of 3·t)
    assert jerk.jerk.value.item() == pytest.approx(3.0)
    lat = dm.dynamics(_path(10.0 * t, 0.5 * 1.5 * t**2))  # heading 0 while drifting left at 1.5 m/s²
    assert lat.lat_acc.value.item() == pytest.approx(1.5)
    assert lat.acc.value.item() == pytest.approx(0.0, abs=1e-8)


def test_dynamics_rotate_into_the_heading_and_ignore_the_first_heading():
    # Driving north at 10 m/s with heading π/2: no lateral motion. The first point's heading is not
    # used (DIPP rotates the velocity into θ of points 1…49), so a wrong θ_0 changes nothing.
    heading = torch.full((T,), math.pi / 2, dtype=torch.float64)
    heading[0] = 0.0
    d = dm.dynamics(_path(0.0, 10.0 * t, heading))
    assert [r.value.item() for r in d] == pytest.approx([0.0, 0.0, 0.0], abs=1e-8)
    lon, lat = dm.body_speeds(_path(0.0, 10.0 * t, heading))
    assert lon.shape == (1, T - 1) and torch.allclose(lon, torch.full_like(lon, 10.0))


def test_dynamics_on_stopped_plans_other_dt_and_bad_input():
    stopped = dm.dynamics(_path(3.0, -1.0, 0.7))
    assert [r.value.item() for r in stopped] == [0.0, 0.0, 0.0] and all(r.valid.item() for r in stopped)
    slow = _path(0.5 * 2.0 * (t * 5) ** 2, 0.0)  # same points, sampled every 0.5 s
    assert dm.dynamics(slow, dt=0.5).acc.value.item() == pytest.approx(2.0)
    nan = _path(0.5 * 2.0 * t**2, 0.0)
    nan[0, 7, 2] = math.nan
    assert not any(r.valid.item() for r in dm.dynamics(nan))
    with pytest.raises(ValueError, match="4 points"):
        dm.dynamics(torch.zeros(1, 3, 3))


# --- red light: DIPP's nearest-row rule vs PP-TIL's distance travelled -----------------------------


def _both_red(traj, ref) -> tuple[float, float]:
    return (
        dm.red_light_dipp(traj, ref).value.item(),
        metrics.red_light(traj, ref, _state()).value.item(),
    )


def test_red_light_agree_ahead_of_the_ego():
    ref = _ref_line(red_rows=(400, 450))  # first stop 20 m ahead
    assert _both_red(_path(5.0 * t, 0.0), ref) == (1.0, 1.0)  # 25 m: beyond
    assert _both_red(_path(3.0 * t, 0.0), ref) == (0.0, 0.0)  # 15 m: short of it
    assert _both_red(_path(5.0 * t, 0.0), _ref_line()) == (0.0, 0.0)  # no red light on the route


def test_red_light_behind_the_ego_counts_for_dipp_only():
    # DIPP takes info == 0 rows of the whole line: a stop 10 m behind flags even a stopped plan.
    ref = _ref_line(red_rows=(100,))
    assert _both_red(_path(0.0, 0.0), ref) == (1.0, 0.0)


def test_red_light_row_zero_alone_counts_as_none_but_not_with_others():
    only_zero = _ref_line(red_rows=(0,))
    assert dm.first_red_light_row(only_zero)[1].item() is False
    assert _both_red(_path(5.0 * t, 0.0), only_zero) == (0.0, 0.0)
    # Row 0 plus a stop ahead: DIPP's first stop is row 0, so any point past row 0 flags (stopped too).
    with_zero = _ref_line(red_rows=(0, 400))
    assert dm.first_red_light_row(with_zero)[0].item() == 0
    assert _both_red(_path(0.0, 0.0), with_zero) == (1.0, 0.0)


def test_red_light_dipp_uses_progress_not_path_length():
    # 15 m of progress (stop at 20 m) while weaving 1 m sideways: 52 m of path for PP-TIL's rule.
    weave = _path(3.0 * t, (torch.arange(T) % 2).to(torch.float64))
    assert _both_red(weave, _ref_line(red_rows=(400,))) == (0.0, 1.0)


def test_red_light_dipp_ties_take_the_first_row():
    # Line of 600 rows, padded with its last point (a stop row): plans beyond the end map to the first
    # of the equal rows, which is not *beyond* the stop.
    ref = _ref_line(red_rows=(599,), rows=600)
    assert dm.red_light_dipp(_path(8.0 * t, 0.0), ref).value.item() == 0.0
    assert dm.red_light_dipp(_path(8.0 * t, 0.0), _ref_line(red_rows=(598,), rows=600)).value.item() == 1.0


# --- off route: any point vs the minimum ---------------------------------------------------------


def test_off_route_any_point_vs_minimum_distance():
    ref = _ref_line()
    veer = _path(5.0 * t, torch.linspace(0.0, 12.0, T, dtype=torch.float64))  # starts on the route
    assert dm.off_route_dipp(veer, ref).value.item() == 1.0
    assert metrics.off_route(veer, ref).value.item() == 0.0
    assert dm.off_route_dipp(_path(5.0 * t, 6.0), ref).value.item() == 1.0
    assert dm.off_route_dipp(_path(5.0 * t, 5.0), ref).value.item() == 0.0  # 5 m is not > 5 m
    assert dm.off_route_dipp(_path(5.0 * t, -4.0), ref).value.item() == 0.0


# --- prediction ADE / FDE --------------------------------------------------------------------------


def _prediction_case():
    gt = torch.zeros(2, 11, T, 5, dtype=torch.float64)
    gt[0, 1, :, 0] = 10.0 + torch.arange(T)  # valid everywhere, error 1
    gt[0, 2, 5:, 0] = 20.0  # invalid at the first future step: not counted (error 50)
    gt[0, 3, :25, 0] = 30.0  # valid at the first step, gone after 25 steps, error 2
    pred = gt[:, 1:, :, :3].clone()
    pred[0, 0, :, 0] += 1.0
    pred[0, 1, :, 0] += 50.0
    pred[0, 2, :, 0] += 2.0
    return pred, gt


def test_prediction_errors_dipp_count_invalid_steps_as_zero():
    pred, gt = _prediction_case()
    ade, fde = dm.prediction_errors_dipp(pred, gt)
    # neighbour 3: ADE 2·25/50 = 1, FDE 0 (invalid at step 50 → 0 error); frame: means over 2 neighbours
    assert ade.value[0].item() == pytest.approx(1.0) and fde.value[0].item() == pytest.approx(0.5)
    assert ade.valid.tolist() == [True, False] and fde.valid.tolist() == [True, False]  # frame 2: none
    pp_ade, pp_fde, agents = metrics.prediction_errors_pptil(pred, gt)  # PP-TIL: same per frame here
    assert pp_ade.value[0].item() == pytest.approx(1.0) and pp_fde.value[0].item() == pytest.approx(0.5)
    assert agents.value[0].item() == 2.0  # what PP-TIL's batch pooling weighs the frame by


def test_prediction_errors_dipp_skip_neighbours_invalid_at_step_zero():
    gt = torch.zeros(1, 11, T, 5, dtype=torch.float64)
    gt[0, 1, 1:, 0] = 5.0  # appears one step late
    ade, fde = dm.prediction_errors_dipp(gt[:, 1:, :, :3] + 3.0, gt)
    assert not ade.valid.item() and not fde.valid.item()


# --- the whole set, non-finite plans ------------------------------------------------------------


def _batch(traj):
    gt = torch.zeros(1, 11, T, 5, dtype=torch.float64)
    gt[0, 0, :, 0] = 8.0 * t
    gt[0, 1, :, 0] = 30.0
    return traj, gt[:, 1:, :, :3].clone(), _ref_line(red_rows=(400,)), _state(), gt


def test_dipp_metrics_keys_and_shared_definitions():
    traj, pred, ref, cs, gt = _batch(_path(8.0 * t, 0.5))
    out = dm.dipp_metrics(traj, pred, ref, cs, gt)
    assert tuple(out) == dm.DIPP_METRIC_KEYS
    assert out["plan_error_5s"].value.item() == pytest.approx(0.5)
    assert out["human_acc"].value.item() == pytest.approx(0.0, abs=1e-8)
    assert out["collision"].value.item() == metrics.collision(traj, cs, gt).value.item() == 1.0
    assert out["red_light_dipp"].value.item() == 1.0  # 40 m > 20 m
    assert "prediction_ade_dipp" not in dm.dipp_metrics(traj, None, ref, cs, gt)


def test_non_finite_plans_are_invalid_in_every_metric_of_both_sets():
    traj = _path(8.0 * t, 0.0)
    traj[0, 20, 0] = math.nan  # a NaN would compare as "no collision / on route"
    traj, pred, ref, cs, gt = _batch(traj)
    both = {**metrics.open_loop_metrics(traj, pred, ref, cs, gt), **dm.dipp_metrics(traj, pred, ref, cs, gt)}
    plan_keys = set(both) - {"human_acc", "human_jerk", "human_lat_acc", "prediction_ade", "prediction_fde"}
    plan_keys -= {"prediction_ade_dipp", "prediction_fde_dipp", "prediction_agents"}
    assert all(not both[k].valid.item() for k in plan_keys), [k for k in plan_keys if both[k].valid.item()]
    assert both["human_acc"].valid.item() and both["prediction_ade_dipp"].valid.item()  # not the plan's
    assert not metrics.finite_plan(traj).item()
    pred[0, 0, 3, 1] = math.inf
    assert not dm.prediction_errors_dipp(pred, gt)[0].valid.item()
    assert not metrics.prediction_errors_pptil(pred, gt)[0].valid.item()
