"""Frame deviations from upstream DIPP (README "Deviations"): each builds upstream's failure case and
shows upstream's result (its rule restated here) next to ours.

- lane headings compared modulo 2π (upstream folds |a − b| once);
- repeated route waypoints merged before the spline (deviation 10), and the effect is local;
- log states flagged invalid are zeros (upstream copies whatever the proto holds into GT and ego rows).
"""

import numpy as np
import pytest

from dipp_til.config import DataConfig
from dipp_til.data import schema
from dipp_til.data.frames import lanes as lanes_mod
from dipp_til.data.frames import route as route_mod
from dipp_til.data.frames import scenario_frames
from dipp_til.data.frames.geometry import heading_difference
from dipp_til.data.frames.lanes import find_current_lanes
from dipp_til.data.frames.map_data import MapData
from dipp_til.data.frames.route import map_waypoint, merge_repeated
from dipp_til.data.frames.spline import chord_length, spline_course
from tests.unit.data.frames.frame_scenes import add_lane, line, straight_scenario
from tests.unit.data.frames.upstream_rules import upstream_heading_difference, upstream_rules

CFG = DataConfig()


def _two_way_road() -> MapData:
    """Lane 1 eastbound at y = 0, lane 2 westbound at y = 1 (x 0…100)."""
    sc = schema.Scenario(scenario_id="two_way")
    add_lane(sc, 1, line(0.0, 100.0, 0.0))
    add_lane(sc, 2, line(100.0, 0.0, 1.0))
    return MapData.from_scenario(sc)


def test_upstream_heading_fold_is_wrong_outside_minus_pi_pi():
    east = 0.0
    # a logged heading of east + 2π (WOMD stores such unwrapped headings, up to ±10 rad on the samples)
    assert float(heading_difference(east + 2 * np.pi, east)) == pytest.approx(0.0, abs=1e-12)
    assert float(heading_difference(east + 2 * np.pi, -np.pi)) == pytest.approx(np.pi)
    assert float(upstream_heading_difference(east + 2 * np.pi, -np.pi)) == pytest.approx(-np.pi)  # "≤ 10°"
    # inside [−π, π] both agree
    a, b = np.linspace(-np.pi, np.pi, 37), np.linspace(np.pi, -np.pi, 37)
    np.testing.assert_allclose(upstream_heading_difference(a, b), heading_difference(a, b), atol=1e-12)


def test_lane_search_with_unwrapped_heading_keeps_only_lanes_of_its_direction():
    m = _two_way_road()
    pose = np.array([50.0, 0.4, 2 * np.pi])  # eastbound, heading logged as 2π
    ours = find_current_lanes(pose, 1, m, CFG)
    with upstream_rules(repeated_waypoints=False):
        upstream = lanes_mod.find_current_lanes(pose, 1, m, CFG)
    assert ours == {1: 94}  # first eastbound point within 3.5 m (x = 47)
    assert upstream == {1: 94, 2: 94}  # upstream also takes the westbound lane (x = 53)
    # the same pose logged as 0 rad: both give ours
    with upstream_rules(repeated_waypoints=False):
        assert lanes_mod.find_current_lanes(np.array([50.0, 0.4, 0.0]), 1, m, CFG) == ours


def test_route_waypoint_with_unwrapped_heading_snaps_to_its_own_direction():
    m = _two_way_road()
    pose = np.array([50.2, 0.7, 2 * np.pi])  # nearer the westbound lane
    assert map_waypoint(pose, m, CFG) == (1, 100)
    with upstream_rules(repeated_waypoints=False):
        assert route_mod.map_waypoint(pose, m, CFG) == (2, 100)  # the opposite lane's nearest point


def _parked_waypoints(repeats: int) -> np.ndarray:
    """Knots every 2.5 m on a 60-m radius arc, knot 12 repeated `repeats` times (a parked ego)."""
    phi = np.arange(25) * 2.5 / 60.0
    xy = np.column_stack([60.0 * np.sin(phi), 60.0 * (1.0 - np.cos(phi))])
    return np.concatenate([xy[:12], np.repeat(xy[12:13], repeats, axis=0), xy[13:]])


def test_repeated_waypoint_bends_upstream_spline_and_merging_fixes_it_locally():
    wp = _parked_waypoints(repeats=5)
    upstream = spline_course(wp[:, 0], wp[:, 1])  # upstream keeps the repeated knots
    merged = merge_repeated(wp)
    assert len(merged) == len(wp) - 4
    ours = spline_course(merged[:, 0], merged[:, 1])
    assert len(ours) == len(upstream)  # chord length, so the 0.1-m grid of s, is the same
    up_step = np.hypot(*np.diff(upstream[:, :2], axis=0).T)
    our_step = np.hypot(*np.diff(ours[:, :2], axis=0).T)
    # upstream: the spline nearly stops at the repeated knot (bunched samples); ours stays at 0.1 m
    assert up_step.min() < 0.03 and np.all(np.abs(our_step - 0.1) < 1e-3)
    assert np.abs(upstream[:, 3]).max() > 10 * np.abs(ours[:, 3]).max()  # curvature spike
    # local: the two differ by > 1 cm only within 10 m of the knot, and by < 1 mm beyond 15 m
    s = np.arange(len(ours)) * 0.1
    s_knot = chord_length(wp[:, 0], wp[:, 1])[12]
    d = np.hypot(*(upstream[:, :2] - ours[:, :2]).T)
    assert d.max() > 0.05
    assert np.all(np.abs(s[d > 0.01] - s_knot) < 10.0)
    assert d[np.abs(s - s_knot) > 15.0].max() < 1e-3


def test_route_of_a_parked_ego_is_the_lane_line():
    """A parked ego's route through its repeated waypoint stays on the lane (upstream's bends off it)."""
    sc = straight_scenario(speed=0.0)
    frames = list(scenario_frames(sc, CFG, "sdc"))
    with upstream_rules(headings=False):
        upstream = list(scenario_frames(sc, CFG, "sdc"))
    ours_ref, up_ref = frames[0].arrays["ref_line"], upstream[0].arrays["ref_line"]
    assert np.abs(ours_ref[:, 1]).max() < 1e-6  # the lane is y = 0 in the ego frame
    step = np.hypot(*np.diff(ours_ref[:300, :2].astype(np.float64), axis=0).T)
    assert np.all(np.abs(step - 0.1) < 1e-3)
    up_step = np.hypot(*np.diff(up_ref[:300, :2].astype(np.float64), axis=0).T)
    assert np.abs(up_step - 0.1).max() > 0.01  # upstream: uneven spacing at the parked point


def test_invalid_log_states_are_zero_where_upstream_copies_the_proto():
    """A neighbour's future state flagged invalid but holding values: upstream's GT keeps the values."""
    sc = straight_scenario()
    nb = sc.tracks[1]
    for k in (45, 46):
        nb.states[k].valid = False  # values stay in the proto, as in WOMD
    frame = next(f for f in scenario_frames(sc, CFG, "sdc") if f.t == 40)
    gt = frame.arrays["gt_future_states"][1]
    upstream_raw = np.array([[s.center_x, s.center_y] for s in nb.states[41:91]])  # copied unchecked
    assert np.all(upstream_raw[4:6] != 0)  # upstream: targets from invalid states
    assert np.all(gt[4:6] == 0)  # ours: zero = "missing" in DIPP's convention (x == 0)
    assert np.all(gt[[3, 6], 0] != 0)
