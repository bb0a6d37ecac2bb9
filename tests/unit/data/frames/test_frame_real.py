"""Frames of the two real WOMD scenarios (../shared/data/womd; skipped when absent): meaning, not shapes.

Checked: ego at the origin with heading 0; the ego's GT future equals the raw track in the ego frame;
neighbours sorted by distance and all valid at t; every lane sequence starts near its agent (vehicles:
within the grown search radius + one lane; pedestrians: the polyline passes within their radius); the
reference line passes within 1 m of the ego with 0.1-m spacing; red-light rows (info 0) on the SDC
route of the first file exactly where a red signal's stop point lies within 0.2 m of the line.
"""

import numpy as np
import pytest

from dipp_til.config import DataConfig
from dipp_til.data.frames import scenario_frames
from dipp_til.data.frames.agents import Tracks, choose_ego, select_neighbors
from dipp_til.data.frames.geometry import heading_difference, to_ego_xy, wrap_angle
from dipp_til.data.frames.map_data import MapData
from dipp_til.data.frames.route import red_stop_points
from dipp_til.types import FRAME_SHAPES, ObjectType, RefCol
from tests.unit.data.frames.frame_scenes import load_real

pytestmark = pytest.mark.womd
CFG = DataConfig()
CASES = [
    ("motion_data_one_scenario.tfrecord", "auto"),
    ("motion_data_one_scenario.tfrecord", "sdc"),
    ("womd_scenario_input.tfrecord", "sdc"),
]
_CACHE: dict = {}


def _frames(name: str, ego: str):
    if (name, ego) not in _CACHE:
        sc = load_real(name)
        tracks = Tracks.from_scenario(sc)
        _CACHE[name, ego] = (
            sc,
            tracks,
            MapData.from_scenario(sc),
            choose_ego(tracks, sc.sdc_track_index, ego, CFG),
            list(scenario_frames(sc, CFG, ego)),
        )
    return _CACHE[name, ego]


def _search_try(pose, m: MapData) -> int:
    """The try k at which the vehicle lane search succeeds (brute force over the map's points)."""
    d = np.hypot(*(m.all_points[:, :2] - pose[:2]).T)
    dh = heading_difference(pose[2], m.all_points[:, 2])
    return next(k for k in range(1, 100) if ((d <= 3.5 * k) & (dh <= np.radians(10 * k))).any())


@pytest.mark.parametrize("name,ego", CASES)
def test_all_frames_written_with_ego_at_origin_and_gt(name, ego):
    sc, tracks, _, ego_idx, results = _frames(name, ego)
    assert [r.t for r in results] == [20, 30, 40] and all(r.skip_reason is None for r in results)
    assert ego_idx == (40 if ego == "auto" and name.startswith("motion") else sc.sdc_track_index)
    for r in results:
        a, pose = r.arrays, tracks.states[ego_idx, r.t, :3]
        assert {k: v.shape for k, v in a.items()} == FRAME_SHAPES
        np.testing.assert_allclose(a["ego"][-1, :3], 0.0, atol=1e-5)
        raw = tracks.states[ego_idx, r.t + 1 : r.t + 51]
        np.testing.assert_allclose(
            a["gt_future_states"][0, :, :2], to_ego_xy(raw[:, :2], pose[:2], pose[2]), atol=2e-3
        )
        np.testing.assert_allclose(
            wrap_angle(a["gt_future_states"][0, :, 2] - (raw[:, 2] - pose[2])), 0.0, atol=1e-5
        )
        speed = np.hypot(*a["gt_future_states"][0, :, 3:5].T)
        np.testing.assert_allclose(speed, np.hypot(*raw[:, 3:5].T), atol=1e-4)


@pytest.mark.parametrize("name,ego", CASES)
def test_neighbors_sorted_valid_and_lanes_near_agents(name, ego):
    sc, tracks, m, ego_idx, results = _frames(name, ego)
    for r in results:
        a = r.arrays
        nbrs = select_neighbors(tracks, ego_idx, r.t, 10)
        assert len(nbrs) == 10 and tracks.valid[nbrs, r.t].all()
        cur = a["neighbors"][:, -1, :2].astype(np.float64)
        assert np.all(np.diff(np.hypot(*cur.T)) >= -1e-3)  # sorted by distance to the ego
        np.testing.assert_array_equal(a["neighbors"][:, -1, 8], tracks.types[nbrs])
        agents = [(ego_idx, ObjectType.VEHICLE, np.zeros(2))] + [
            (i, tracks.types[i], cur[k]) for k, i in enumerate(nbrs)
        ]
        for slot, (idx, kind, xy) in enumerate(agents):
            lanes = a["map_lanes"][slot]
            present = lanes[:, 0, 0] != 0
            assert present.any()
            if kind == ObjectType.PEDESTRIAN:
                gap = np.hypot(*(lanes[present, :, :2] - xy).transpose(2, 0, 1)).min(axis=1)
                assert gap.max() < 5.0 * 4 + 1.5
            else:
                k = _search_try(tracks.states[idx, r.t, :3], m)
                start = np.hypot(*(lanes[present, 0, :2] - xy).T)
                assert start.max() <= 3.5 * k + 6.0, (slot, k, start)
                if slot == 0:
                    assert k == 1 and start.min() <= 3.5


@pytest.mark.parametrize("name,ego", CASES)
def test_reference_line_near_ego_with_fixed_spacing(name, ego):
    *_, results = _frames(name, ego)
    for r in results:
        ref = r.arrays["ref_line"].astype(np.float64)
        assert np.hypot(ref[:, 0], ref[:, 1]).min() < 1.0
        step = np.hypot(*np.diff(ref[:, :2], axis=0).T)
        moving = step > 1e-6  # rows after the route's end repeat the last row
        assert moving[:200].all() and np.all(np.abs(step[moving] - 0.1) < 0.005)
        ahead = np.flatnonzero(moving)[-1] + 1 - np.argmin(np.hypot(ref[:, 0], ref[:, 1]))
        assert ahead > 100  # route continues ahead (≥ 10 m; the parked SDC has ≈ 27 m)


def test_red_light_rows_where_red_stop_points_lie_on_the_sdc_route():
    """First file, SDC (waiting at a red light): its route crosses a red stop point at every frame."""
    sc, tracks, m, ego_idx, results = _frames("motion_data_one_scenario.tfrecord", "sdc")
    for r in results:
        pose = tracks.states[ego_idx, r.t, :3]
        ref = r.arrays["ref_line"].astype(np.float64)
        stops = to_ego_xy(red_stop_points(m, r.t), pose[:2], pose[2])
        d = np.hypot(ref[:, None, 0] - stops[None, :, 0], ref[:, None, 1] - stops[None, :, 1])
        on_route = d.min(axis=0) < 0.2
        assert on_route.any()
        red = ref[:, RefCol.INFO] == 0
        # info 0 exactly on rows within 0.2 m of a red stop point (±0.1 mm for float32 rounding)
        assert not (red & ~(d < 0.2 + 1e-4).any(axis=1)).any()
        assert red[(d < 0.2 - 1e-4).any(axis=1)].all()
        assert red.sum() >= 2
    auto = _frames("motion_data_one_scenario.tfrecord", "auto")[-1]
    assert all(
        (f.arrays["ref_line"][:, RefCol.INFO] != 0).all() for f in auto
    )  # track 40: no red on its route
