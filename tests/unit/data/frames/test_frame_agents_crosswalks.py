"""Crosswalk fan membership, neighbour selection, ego choice and imputation."""

import numpy as np
import pytest

from dipp_til.config import DataConfig
from dipp_til.data.frames.agents import Tracks, choose_ego, impute, neighbor_history, select_neighbors
from dipp_til.data.frames.crosswalks import agent_crosswalks, crosswalks_in_fan
from dipp_til.data.frames.map_data import MapData
from tests.unit.data.frames.frame_scenes import add_crosswalk, add_track, straight_scenario

CFG = DataConfig()


def _box(x0, x1, y0, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def test_crosswalk_fan_membership_and_limit():
    sc = straight_scenario()
    add_crosswalk(sc, 100, _box(40, 44, -3, 3))  # ahead, on the road: in
    add_crosswalk(sc, 101, _box(0, 4, -3, 3))  # behind: out
    add_crosswalk(sc, 102, _box(28, 32, 12, 16))  # half width 5 + 15·(x−10)/50 ≈ 10.5–11.7 m there: out
    add_crosswalk(sc, 103, _box(28, 32, 10, 14))  # reaches inside the fan edge: in
    add_crosswalk(sc, 104, _box(59, 70, -1, 1))  # crosses the far edge (x = 60): in
    m = MapData.from_scenario(sc)
    pose = np.array([10.0, 0.0, 0.0])
    assert crosswalks_in_fan(pose, m, CFG) == [0, 3, 4]
    assert crosswalks_in_fan(np.array([10.0, 0.0, np.pi]), m, CFG) == [1]  # turned around
    for k in range(5):
        add_crosswalk(sc, 200 + k, _box(20 + 3 * k, 21 + 3 * k, -1, 1))
    m = MapData.from_scenario(sc)
    assert crosswalks_in_fan(pose, m, CFG) == [0, 3, 4, 5]  # first 4 in map order
    out = agent_crosswalks(pose, m, CFG)
    assert out.shape == (4, 100, 3)
    np.testing.assert_allclose(out[0], m.crosswalk_polylines[0])
    # 4 edges of 4, 6, 4, 6 m → 9 + 13 + 9 + 13 = 44 densified points, resampled to 100
    assert len(np.unique(out[0, :, :2], axis=0)) == 44


def _tracks(num_steps=40):
    sc = straight_scenario(num_steps)
    t = np.arange(num_steps)
    add_track(sc, np.column_stack([12.0 + 0 * t, np.full(num_steps, -2.0)]))  # 2: close, parked
    valid = t != 25
    add_track(sc, np.column_stack([10.0 + 0 * t, np.full(num_steps, 6.0)]), valid=valid)  # 3: invalid at 25
    add_track(sc, np.column_stack([13.0 + 0 * t, np.full(num_steps, 0.0)]), object_type=2)  # 4: pedestrian
    return sc, Tracks.from_scenario(sc)


def test_neighbors_sorted_by_distance_and_valid_at_t():
    sc, tr = _tracks()
    ego_x = tr.states[0, 25, 0]
    nbrs = select_neighbors(tr, 0, 25, 10)
    d = np.hypot(tr.states[nbrs, 25, 0] - ego_x, tr.states[nbrs, 25, 1])
    assert 3 not in nbrs and set(nbrs) == {1, 2, 4}
    assert np.all(np.diff(d) >= 0)
    assert list(select_neighbors(tr, 0, 25, 2)) == list(nbrs[:2])
    hist = neighbor_history(tr, np.array([3]), 30, CFG)
    assert hist.shape == (10, 20, 9)
    assert (hist[0, 14] == 0).all() and hist[0, 15, 8] == 1  # step 25 absent, others carry the type
    assert (hist[1:] == 0).all()


def test_choose_ego_auto_replaces_parked_sdc():
    sc, tr = _tracks()
    assert choose_ego(tr, 0, "sdc", CFG) == 0
    assert choose_ego(tr, 0, "auto", CFG) == 0  # the SDC moves 19.5 m
    parked = Tracks(tr.states.copy(), tr.valid, tr.types)
    parked.states[0, :, :2] = [10.0, 0.0]
    assert choose_ego(parked, 0, "auto", CFG) == 1  # the moving vehicle valid at every step
    assert choose_ego(tr, 99, "sdc", CFG) is None
    with pytest.raises(ValueError):
        choose_ego(tr, 0, "nearest", CFG)


def test_impute_backwards_from_next_present_step():
    traj = np.zeros((6, 5))
    traj[3:] = [[10.0, 5.0, 0.5, 2.0, -1.0]] * 3
    traj[3:, 0] += [0.0, 0.2, 0.4]
    out = impute(traj)
    np.testing.assert_allclose(out[:3, 0], [10.0 - 0.6, 10.0 - 0.4, 10.0 - 0.2])
    np.testing.assert_allclose(out[:3, 1], [5.0 + 0.3, 5.0 + 0.2, 5.0 + 0.1])
    np.testing.assert_allclose(out[:3, 2:], [[0.5, 2.0, -1.0]] * 3)
    np.testing.assert_array_equal(out[3:], traj[3:])
    tail = np.zeros((3, 5))
    tail[0] = [1.0, 1.0, 0.0, 1.0, 0.0]
    np.testing.assert_array_equal(impute(tail), tail)  # nothing after the last present step
