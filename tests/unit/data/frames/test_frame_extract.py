"""Reference line and whole-frame extraction on synthetic scenarios, including every skip reason."""

import numpy as np
import pytest

from dipp_til.config import DataConfig
from dipp_til.data import schema
from dipp_til.data.frames import FrameResult, frame_steps, scenario_frames
from dipp_til.data.frames import extract as extract_mod
from dipp_til.data.frames.agents import Tracks
from dipp_til.data.frames.map_data import MapData
from dipp_til.data.frames.route import Route, RouteError
from dipp_til.types import FRAME_SHAPES, RefCol
from tests.unit.data.frames.frame_scenes import add_crosswalk, straight_scenario

CFG = DataConfig()


def _route_scenario():
    sc = straight_scenario()
    sc.dynamic_map_states[20].lane_states.add(lane=1, state=4, stop_point=schema.MapPoint(x=100.0, y=0.0))
    sc.dynamic_map_states[20].lane_states.add(lane=2, state=6, stop_point=schema.MapPoint(x=60.0, y=0.0))
    add_crosswalk(sc, 100, np.array([[50.0, -3.0], [54.0, -3.0], [54.0, 3.0], [50.0, 3.0]]))
    return sc


def test_reference_line_geometry_and_info():
    sc = _route_scenario()
    m, tr = MapData.from_scenario(sc), Tracks.from_scenario(sc)
    route = Route.build(tr.states[0, :, :3], tr.valid[0], m, CFG)
    pose = tr.states[0, 20, :3]  # x = 20
    ref = route.ref_line(pose, 20, m, CFG)
    assert ref.shape == (1200, 5)
    np.testing.assert_allclose(ref[:, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.diff(ref[:, 0]), 0.1, atol=2e-3)
    np.testing.assert_allclose(ref[200, 0], 20.0, atol=0.06)  # 20 m behind the ego
    info = ref[:, RefCol.INFO]
    red = ref[info == 0, 0]
    assert len(red) > 0 and np.all(np.abs(red - 100.0) < 0.2)  # only the red stop point (green ignored)
    cw = ref[info == 1, 0]
    assert len(cw) > 30 and cw.min() >= 50.0 - 1e-6 and cw.max() <= 54.0 + 1e-6
    np.testing.assert_allclose(info[(info != 0) & (info != 1)], 10.0)  # 22.37 mph
    assert (info == 0).sum() == 4 and np.isin(info, [0.0, 1.0, 10.0]).all()


def test_route_fails_without_aligned_lane():
    sc = straight_scenario()
    for s in sc.tracks[0].states:
        s.heading = np.pi / 2
    m, tr = MapData.from_scenario(sc), Tracks.from_scenario(sc)
    with pytest.raises(RouteError):
        Route.build(tr.states[0, :, :3], tr.valid[0], m, CFG)


def test_frames_meaning_on_synthetic_scenario():
    sc = _route_scenario()
    results = list(scenario_frames(sc))
    assert [r.t for r in results] == frame_steps(91, CFG) == [20, 30, 40]
    assert all(isinstance(r, FrameResult) and r.skip_reason is None for r in results)
    assert results[0].frame_id == "synthetic_20"
    a = results[0].arrays
    assert {k: v.shape for k, v in a.items()} == FRAME_SHAPES and all(
        v.dtype == np.float32 for v in a.values()
    )
    np.testing.assert_allclose(a["ego"][-1, :3], 0.0, atol=1e-6)
    np.testing.assert_allclose(a["ego"][:, 0], 0.5 * np.arange(-19, 1), atol=1e-5)
    np.testing.assert_allclose(a["gt_future_states"][0, :, 0], 0.5 * np.arange(1, 51), atol=1e-5)
    np.testing.assert_allclose(a["neighbors"][0, -1, :2], [20.0, 4.0], atol=1e-5)  # the vehicle on lane 2
    assert a["neighbors"][0, -1, 8] == 1 and (a["neighbors"][1:] == 0).all()
    np.testing.assert_allclose(
        a["map_lanes"][0, 0, 0, :3], [-3.5, 0.0, 0.0], atol=1e-5
    )  # first point ≤ 3.5 m
    assert (a["map_lanes"][2:] == 0).all()
    assert (a["ref_line"][:, RefCol.INFO] == 0).sum() == 4


def _frames(sc, **kw):
    return [r.skip_reason for r in scenario_frames(sc, **kw)]


def test_skip_reasons_never_raise(monkeypatch):
    assert _frames(straight_scenario(60)) == ["too_short"]
    sc = straight_scenario()
    sc.sdc_track_index = 7
    assert _frames(sc) == ["no_sdc"] * 3
    sc = straight_scenario()
    sc.tracks[0].states[30].valid = False
    assert _frames(sc) == [None, "ego_invalid", None]
    sc = straight_scenario()
    sc.tracks[0].states[85].velocity_x = float("nan")  # in the ground truth of t = 40 only
    assert _frames(sc) == [None, None, "nonfinite_state"]
    sc = straight_scenario()
    sc.tracks[0].states[20].center_x = float("inf")  # in the history of t = 20 and 30
    assert _frames(sc) == ["nonfinite_state", "nonfinite_state", None]
    sc = straight_scenario()
    for s in sc.tracks[0].states:
        s.heading = np.pi / 2
    assert _frames(sc) == ["no_route"] * 3
    sc = straight_scenario()
    for s in sc.tracks[0].states:
        s.center_y = 100.0  # the route still finds aligned lane points, the lane search gives up at 70 m
    assert _frames(sc) == ["no_lane"] * 3

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(extract_mod, "frame_lanes", broken)
    assert _frames(straight_scenario()) == ["error:RuntimeError"] * 3
    with pytest.raises(ValueError):
        next(scenario_frames(straight_scenario(), ego="nearest"))
