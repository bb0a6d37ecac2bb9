"""Known-answer behaviour of the vectorised simulation on a straight test road."""

from __future__ import annotations

import numpy as np
import pytest

from dipp_til.data.synth.routes import Route
from dipp_til.data.synth.sim import AgentSpec, Obstacles, simulate
from dipp_til.data.synth.styles import PROFILES

LIMIT = 12.0  # m/s
STOP_S = 120.0  # m
STEPS = 400


def _route(signal: int = 0) -> Route:
    s = np.arange(0.0, 400.0, 0.5)
    pts = np.stack([s, np.zeros_like(s)], axis=1)
    n = len(s)
    return Route(
        [1],
        pts,
        np.zeros(n),
        np.full(n, LIMIT),
        np.zeros(n),
        np.zeros(n, bool),
        STOP_S if signal >= 0 else np.nan,
        signal,
        np.nan,
    )


def _run(agents, state: int = 6, peds: Obstacles | None = None):
    states = np.full((STEPS, 1), state)
    if peds is None:
        peds = Obstacles(
            np.zeros((0, STEPS, 2)),
            np.zeros((0, STEPS, 2)),
            np.zeros((0, STEPS), bool),
            np.zeros((0, STEPS), bool),
        )
    return simulate(agents, peds, states, 0, np.array([1e4, 1e4]))


def _car(s0: float, v0: float, profile: str = "moderate", signal: int = 0) -> AgentSpec:
    return AgentSpec(_route(signal), PROFILES[profile], (4.5, 1.9, 1.5), 1, s0, v0)


@pytest.mark.parametrize("profile", list(PROFILES))
def test_free_road_reaches_desired_speed_within_style_limits(profile):
    res = _run([_car(0.0, 0.0, profile, signal=-1)])
    speed = np.linalg.norm(res.vel[0], axis=1)
    style = PROFILES[profile]
    assert abs(speed[-1] - style.speed_factor * LIMIT) < 0.05 * LIMIT
    assert res.accel[0].max() <= style.accel + 1e-9
    assert np.abs(np.diff(res.accel[0])).max() <= style.jerk * 0.1 + 1e-9  # jerk-limited


def test_stops_at_red_stop_line_and_never_crosses():
    res = _run([_car(20.0, 10.0)], state=4)
    front = res.xy[0, :, 0] + 2.25
    assert front.max() < STOP_S
    assert STOP_S - front[-1] < 3.5 and np.linalg.norm(res.vel[0, -1]) < 0.05


def test_passes_on_green_and_heading_follows_velocity():
    res = _run([_car(20.0, 10.0)], state=6)
    assert res.xy[0, -1, 0] > STOP_S + 50
    moving = np.linalg.norm(res.vel[0], axis=1) > 0.1
    assert np.allclose(np.arctan2(res.vel[0, moving, 1], res.vel[0, moving, 0]), res.heading[0, moving])


def test_follower_stops_behind_leader_without_overlap():
    res = _run([_car(60.0, 5.0), _car(10.0, 12.0, "assertive")], state=4)
    gap = res.xy[0, :, 0] - res.xy[1, :, 0] - 4.5
    assert gap.min() > 0.5
    assert np.linalg.norm(res.vel[1, -1]) < 0.05


def test_yields_to_pedestrian_on_the_road():
    xy = np.tile([[80.0, 0.5]], (1, STEPS, 1))
    peds = Obstacles(xy, np.zeros_like(xy), np.ones((1, STEPS), bool), np.ones((1, STEPS), bool))
    res = _run([_car(10.0, 10.0, signal=-1)], peds=peds)
    front = res.xy[0, :, 0] + 2.25
    assert front.max() < 80.0 - 0.25
    standing = Obstacles(xy, np.zeros_like(xy), np.ones((1, STEPS), bool), np.zeros((1, STEPS), bool))
    assert _run([_car(10.0, 10.0, signal=-1)], peds=standing).xy[0, -1, 0] > 200  # not on the road


def test_stop_sign_full_stop_then_proceeds_when_clear():
    route = _route(-1)
    route.sign_s = STOP_S
    res = _run([AgentSpec(route, PROFILES["moderate"], (4.5, 1.9, 1.5), 1, 20.0, 10.0)])
    speed = np.linalg.norm(res.vel[0], axis=1)
    front = res.xy[0, :, 0] + 2.25
    stopped = np.nonzero((speed < 0.2) & (front < STOP_S) & (front > STOP_S - 5.0))[0]
    assert len(stopped) >= 10  # at least 1 s at a standstill before the line
    assert res.xy[0, -1, 0] > STOP_S + 20  # then goes on
