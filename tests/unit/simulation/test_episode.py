"""Closed-loop episodes: log replay, scripted collisions / off-route, the frame hook, batching, reruns."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dipp_til.config import DataConfig, ModelConfig
from dipp_til.data.frames.agents import history
from dipp_til.data.frames.extract import frame_at, scenario_context, scenario_frames, with_ego_history
from dipp_til.evaluation.inference import EvalModel
from dipp_til.evaluation.metrics import COLLISION_DIVISOR
from dipp_til.model import DIPPPredictor
from dipp_til.planning.plan_head import make_plan_head
from dipp_til.simulation.driver import simulate
from dipp_til.simulation.episode import Episode, SimConfig
from dipp_til.simulation.policies import LogReplayPolicy, NetworkPolicy
from dipp_til.simulation.scores import scenario_metrics
from dipp_til.types import DT
from tests.unit.simulation.sim_scenes import (
    EGO_SPEED,
    EGO_X0,
    ConstantControls,
    Drift,
    road_scenario,
    synthetic,
)

SHORT = SimConfig(horizon=30)


def _run(scenarios, policy, sim=SHORT, batch=1):
    episodes = [Episode.start(sc, sim) for sc in scenarios]
    simulate(episodes, policy, batch)
    return episodes


def _logged_xy(ep):
    steps = np.arange(ep.sim.start_step, ep.sim.start_step + len(ep.driven))
    return ep.ctx.tracks.states[ep.ctx.ego, steps, :2]


@pytest.fixture(scope="module")
def replayed():
    return _run([synthetic(0), synthetic(1)], LogReplayPolicy())


def test_log_replay_reproduces_the_logged_path(replayed):
    for ep in replayed:
        m = scenario_metrics(ep)
        assert ep.end_reason == "horizon" and len(ep.steps) == SHORT.horizon + 1
        assert np.abs(np.array(ep.driven)[:, :2] - _logged_xy(ep)).max() < 1e-3
        assert m["human_l2_3s"] < 1e-3 and m["collision"] == 0 and m["off_route"] == 0
        assert m["progress"] == pytest.approx(np.linalg.norm(np.diff(_logged_xy(ep), axis=0), axis=1).sum())
        assert math.isnan(m["human_l2_5s"]) is False  # padded with the last pose, as DIPP


def test_reruns_are_identical(replayed):
    again = _run([synthetic(0), synthetic(1)], LogReplayPolicy())
    for a, b in zip(replayed, again):
        assert np.array_equal(np.array(a.driven), np.array(b.driven))
        ma, mb = scenario_metrics(a), scenario_metrics(b)
        ma.pop("ms_per_step"), mb.pop("ms_per_step")
        assert ma.keys() == mb.keys() and all(
            (math.isnan(ma[k]) and math.isnan(mb[k])) or ma[k] == mb[k] for k in ma
        )


def test_driving_into_a_stopped_vehicle_collides_at_the_expected_step():
    stop_x = 70.0
    ep = _run([road_scenario(stopped_at=stop_x)], ConstantControls(), SimConfig())[0]
    # constant speed from the logged state at step 19; 4.5 × 2 m boxes: end disks (4.5 − 2)/2 from centre
    x0, half, threshold = EGO_X0 + EGO_SPEED * 19 * DT, 1.25, 4.0 / COLLISION_DIVISOR
    k = math.floor((stop_x - 2 * half - threshold - x0) / (EGO_SPEED * DT)) + 1
    assert ep.end_reason == "collision" and len(ep.steps) == k and ep.t == 19 + k
    assert ep.driven[-1][0] == pytest.approx(x0 + k * EGO_SPEED * DT, abs=1e-3)
    assert scenario_metrics(ep)["collision"] == 1.0


def test_leaving_the_road_ends_off_route():
    ep = _run([road_scenario()], Drift(0.15), SimConfig())[0]
    lateral = [abs(s[1]) for s in ep.driven]
    assert ep.end_reason == "off_route" and scenario_metrics(ep)["off_route"] == 1.0
    assert lateral[-1] > 5.0 >= lateral[-2]  # the ref line is the lane centre y = 0


def test_frame_hook_is_the_process_code_path():
    sc, cfg = synthetic(0), DataConfig()
    ctx = scenario_context(sc, cfg)
    t = cfg.first_step
    frames = {f.t: f.arrays for f in scenario_frames(sc, cfg)}
    logged = history(ctx.tracks, ctx.ego, t, cfg)
    for arrays in (frame_at(ctx, t, cfg), frame_at(with_ego_history(ctx, t, logged.copy()), t, cfg)):
        assert all(np.array_equal(arrays[k], frames[t][k]) for k in arrays)
    moved = logged.copy()
    moved[:, 1] += 1.0  # the simulated ego 1 m to the left: everything is normalised to it
    shifted = frame_at(with_ego_history(ctx, t, moved), t, cfg)
    assert not np.array_equal(shifted["ref_line"], frames[t]["ref_line"])
    assert np.array_equal(shifted["ego"], frames[t]["ego"])  # same history relative to its own pose


def test_batched_scenarios_equal_one_at_a_time():
    torch.manual_seed(0)
    head = make_plan_head("nn")
    policy = NetworkPolicy(EvalModel(DIPPPredictor(ModelConfig.small()).eval(), head, name="small"))
    scenarios = [synthetic(0), synthetic(2), synthetic(3)]
    sim = SimConfig(horizon=5)
    alone, batched = _run(scenarios, policy, sim, 1), _run(scenarios, policy, sim, 3)
    for a, b in zip(alone, batched):
        assert a.end_reason == b.end_reason and len(a.steps) == len(b.steps)
        np.testing.assert_allclose(np.array(a.driven), np.array(b.driven), atol=1e-4)


@pytest.mark.womd
def test_real_womd_replay(womd_dir):
    from dipp_til.data.womd import read_scenarios

    for path in sorted(womd_dir.glob("*.tfrecord")):
        ep = _run([next(read_scenarios(path))], LogReplayPolicy(), SimConfig(horizon=8))[0]
        assert ep.end_reason is not None and not ep.end_reason.startswith("error"), ep.end_reason
        assert len(ep.steps) >= 1 and np.isfinite(np.array(ep.driven)).all()


def test_style_error_of_the_driven_window():
    from dipp_til.simulation.scores import style_error

    ep = _run([synthetic(1)], LogReplayPolicy(), SimConfig(horizon=50))[0]
    assert sorted(ep.windows) == [0, 50] and len(ep.driven) == 52  # one full 5-s window
    zero = style_error(ep, {"straight": [0.0] * 7, "turn": [0.0] * 7})  # = mean feature
    assert np.isfinite(zero) and zero > 0
    high = 10.0  # above every feature: error = high − mean feature
    assert style_error(ep, {"straight": [high] * 7, "turn": [high] * 7}) == pytest.approx(high - zero)
    assert math.isnan(style_error(ep, {}))


def test_path_dynamics_known_answers():
    from dipp_til.simulation.scores import path_dynamics

    t = np.arange(30) * DT
    for heading in (0.0, 1.2):  # constant acceleration 2 m/s² along the heading
        s = 3.0 * t + 0.5 * 2.0 * t**2
        poses = np.stack([s * np.cos(heading), s * np.sin(heading), np.full_like(t, heading)], axis=1)
        acc, jerk, lat = path_dynamics(poses)
        assert (
            acc == pytest.approx(2.0)
            and jerk == pytest.approx(0.0, abs=1e-6)
            and lat == pytest.approx(0.0, abs=1e-9)
        )
    assert all(math.isnan(v) for v in path_dynamics(poses[:3]))
