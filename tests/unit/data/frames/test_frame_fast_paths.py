"""The pruned / vectorised searches give exactly the brute-force answers (ties and fallbacks included)."""

import numpy as np
import pytest

from dipp_til.config import DataConfig
from dipp_til.data import schema
from dipp_til.data.frames import map_data as md
from dipp_til.data.frames.agents import Tracks, impute
from dipp_til.data.frames.geometry import (
    PointGrid,
    Polygons,
    heading_difference,
    point_segment_distance,
    points_in_polygon,
    points_in_polygons,
    polygons_intersect_all,
    resample_indices,
    segments_intersect,
)
from dipp_til.data.frames.lanes import find_current_lanes
from dipp_til.data.frames.route import WAYPOINT_NEAR, map_waypoint
from tests.unit.data.frames.frame_scenes import grid_scenario

CFG = DataConfig()


@pytest.fixture(scope="module")
def grid_map() -> md.MapData:
    return md.MapData.from_scenario(grid_scenario(num_steps=31, seed=1, vehicles=2, pedestrians=0))


def _brute_rows(points, line):
    d = (points[:, None, 0] - line[None, :, 0]) ** 2 + (points[:, None, 1] - line[None, :, 1]) ** 2
    return line[np.argmin(d, axis=1)]


@pytest.mark.parametrize("k, m", [(5, 40), (300, 400), (1000, 70)])
def test_nearest_rows_equals_brute_force_with_ties(k, m):
    rng = np.random.default_rng(k + m)
    line = np.column_stack([np.cumsum(rng.uniform(0.0, 1.0, m)), rng.normal(0, 0.2, m), rng.normal(size=m)])
    line[m // 2] = line[m // 2 - 1] * [1, 1, 0] + [0, 0, 7.0]  # duplicate position, other heading: a tie
    points = np.column_stack([rng.uniform(-5, line[-1, 0] + 5, k), rng.normal(0, 3, k)])
    points[0] = line[m // 2, :2]  # exactly on the duplicated point: the first copy wins
    out = md._nearest_rows(points, line)
    np.testing.assert_array_equal(out, _brute_rows(points, line))
    assert out[0, 2] == line[m // 2 - 1, 2]


def test_nearest_rows_of_non_finite_points_and_lines_are_the_brute_force_rows():
    """Above BRUTE_FORCE_PAIRS the k-d tree answers; it takes finite coordinates only, so NaN / inf points
    (and lines holding one) get the brute-force argmin's rows instead of an error."""
    rng = np.random.default_rng(5)
    line = np.column_stack([np.arange(300.0), rng.normal(0, 0.3, 300), rng.normal(size=300)])
    points = np.column_stack([rng.uniform(0, 300, 400), rng.normal(0, 2, 400)])
    points[[3, 50]] = [np.nan, 1.0], [np.inf, 0.0]
    assert len(points) * len(line) > md.BRUTE_FORCE_PAIRS
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(md._nearest_rows(points, line), _brute_rows(points, line))
        bad_line = line.copy()
        bad_line[7, 1] = np.nan
        np.testing.assert_array_equal(md._nearest_rows(points, bad_line), _brute_rows(points, bad_line))


def test_impute_batched_equals_per_track():
    rng = np.random.default_rng(0)
    traj = rng.normal(size=(6, 20, 9))
    traj[rng.random((6, 20)) < 0.4] = 0.0
    traj[1] = 0.0  # an absent track stays zero
    out = impute(traj[..., :5])
    for i in range(6):
        np.testing.assert_array_equal(out[i], impute(traj[i, :, :5]))
    np.testing.assert_array_equal(out[1], 0.0)


def _brute_waypoint(pose, m):
    ok = heading_difference(pose[2], m.all_points[:, 2]) <= np.radians(CFG.route_heading)
    if not ok.any():
        return None
    d = np.hypot(m.all_points[:, 0] - pose[0], m.all_points[:, 1] - pose[1])
    k = int(np.argmin(np.where(ok, d, np.inf)))
    return int(m.lane_ids[m.point_lane[k]]), int(m.point_index[k])


def test_map_waypoint_near_and_fallback(grid_map):
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-150, 350, 40), rng.uniform(-150, 350, 40), rng.uniform(-3, 3, 40)])
    far = np.array([500.0, 500.0, 0.3])  # > WAYPOINT_NEAR from every lane point: the whole-map fallback
    assert np.hypot(*(grid_map.all_points[:, :2] - far[:2]).T).min() > WAYPOINT_NEAR
    for pose in [*poses, far]:
        assert map_waypoint(pose, grid_map, CFG) == _brute_waypoint(pose, grid_map)


def _brute_vehicle_lanes(pose, m):
    dist = np.hypot(m.all_points[:, 0] - pose[0], m.all_points[:, 1] - pose[1])
    ddir = heading_difference(pose[2], m.all_points[:, 2])
    for k in range(1, CFG.lane_search_max_tries + 1):
        hits = np.flatnonzero((dist <= 3.5 * k) & (ddir <= np.radians(10.0 * k)))
        if hits.size:
            lanes, first = np.unique(m.point_lane[hits], return_index=True)
            return {int(m.lane_ids[li]): int(m.point_index[hits[fi]]) for li, fi in zip(lanes, first)}
    return {}


def _brute_pedestrian_lanes(pose, m):
    seg = m.segments
    d = point_segment_distance(pose[:2], m.all_points[seg, :2], m.all_points[seg + 1, :2])
    lane_dist = np.full(len(m.lane_ids), np.inf)
    np.minimum.at(lane_dist, m.point_lane[seg], d)
    for k in range(1, CFG.lane_search_max_tries + 1):
        near = np.flatnonzero(lane_dist < 5.0 * k)
        if near.size:
            return {int(m.lane_ids[i]): 0 for i in near}
    return {}


def test_lane_searches_equal_brute_force(grid_map):
    rng = np.random.default_rng(2)
    # inside the grid, between roads (several tries) and far outside (many tries or none)
    xy = np.concatenate([rng.uniform(-120, 320, (30, 2)), [[50.0, 50.0], [-60.0, 420.0], [900.0, 900.0]]])
    poses = np.column_stack([xy, rng.uniform(-3, 3, len(xy))])
    found_far = False
    for pose in poses:
        assert find_current_lanes(pose, 1, grid_map, CFG) == _brute_vehicle_lanes(pose, grid_map)
        ped = find_current_lanes(pose, 2, grid_map, CFG)
        assert ped == _brute_pedestrian_lanes(pose, grid_map)
        found_far |= bool(ped) and pose[0] == 50.0
    assert found_far  # the 50-m gap point needs grown pedestrian radii and still finds lanes
    assert find_current_lanes(np.array([900.0, 900.0, 0.0]), 1, grid_map, CFG) == {}


def test_signal_states_lazy_sequence():
    sc = schema.Scenario(scenario_id="s")
    for t in range(3):
        dyn = sc.dynamic_map_states.add()
        dyn.lane_states.add(lane=7, state=t + 1, stop_point=schema.MapPoint(x=1.0 * t, y=2.0))
    signals = md.SignalStates(sc.dynamic_map_states)
    assert len(signals) == 3
    assert signals[1] == [(7, 2, 1.0, 2.0)]
    assert signals[-1] == [(7, 3, 2.0, 2.0)]
    with pytest.raises(IndexError):
        signals[3]
    with pytest.raises(TypeError):
        signals[0:2]


def test_resample_indices_cached_and_read_only():
    idx = resample_indices(250, 100)
    np.testing.assert_array_equal(idx, np.linspace(0, 250, 100, endpoint=False).astype(np.int64))
    assert resample_indices(250, 100) is idx
    with pytest.raises(ValueError):
        idx[0] = 1


def test_tracks_read_valid_states_and_zero_the_rest():
    sc = schema.Scenario(scenario_id="t")
    tr = sc.tracks.add(id=0, object_type=1)
    tr.states.add(center_x=1.0, center_y=2.0, heading=0.5, velocity_x=3.0, velocity_y=-1.0, length=4.5,
                  width=2.0, height=1.5, valid=True)  # fmt: skip
    tr.states.add(center_x=-1.0, center_y=-1.0, length=-1.0, valid=False)  # WOMD-style invalid state
    tr.states.add(center_x=7.0, valid=True)
    short = sc.tracks.add(id=1, object_type=2)
    short.states.add(center_x=9.0, valid=True)
    tracks = Tracks.from_scenario(sc)
    assert tracks.states.shape == (2, 3, 8)
    np.testing.assert_array_equal(tracks.valid, [[True, False, True], [True, False, False]])
    np.testing.assert_allclose(tracks.states[0, 0], [1.0, 2.0, 0.5, 3.0, -1.0, 4.5, 2.0, 1.5])
    np.testing.assert_array_equal(tracks.states[0, 1], 0.0)
    np.testing.assert_array_equal(tracks.states[0, 2], [7.0, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(tracks.states[1], [[9.0, 0, 0, 0, 0, 0, 0, 0], [0] * 8, [0] * 8])
    np.testing.assert_array_equal(tracks.types, [1, 2])


def test_points_near_equals_brute_force_at_the_radius(grid_map):
    pts = grid_map.all_points
    rng = np.random.default_rng(3)
    for i in rng.integers(0, len(pts), 20):
        centre = pts[i, :2] + rng.normal(0, 2, 2)
        d = np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1])
        radius = float(np.sort(d)[rng.integers(1, 200)])  # exactly some point's distance
        idx, dist = grid_map.points_near(centre, radius)
        np.testing.assert_array_equal(idx, np.flatnonzero(d <= radius))
        np.testing.assert_array_equal(dist, d[idx])


def test_point_grid_candidates_cover_the_square_and_skip_nonfinite():
    rng = np.random.default_rng(4)
    xy = np.concatenate([rng.uniform(-50, 250, (400, 2)), [[np.nan, 1.0], [2.0, np.inf], [1e7, -3.0]]])
    grid = PointGrid.build(xy)
    for _ in range(200):
        centre, radius = rng.uniform(-80, 280, 2), float(rng.choice([0.0, rng.uniform(0, 40), 300.0]))
        inside = np.flatnonzero(
            (np.abs(xy[:, 0] - centre[0]) <= radius) & (np.abs(xy[:, 1] - centre[1]) <= radius)
        )
        cand = grid.candidates(centre, radius)
        assert np.isin(inside, cand).all()
        assert np.isfinite(xy[cand]).all()  # no finite radius reaches a non-finite point
    np.testing.assert_array_equal(np.sort(grid.candidates(np.array([np.nan, 0.0]), 1.0)), np.arange(len(xy)))
    assert grid.candidates(np.array([-1e6, 0.0]), 10.0).size == 0


def _inside_reference(point, polygon):
    """Even-odd rule, edge by edge (the loop the vectorised test replaces)."""
    inside = False
    for i in range(len(polygon)):
        (xi, yi), (xj, yj) = polygon[i], polygon[i - 1]
        if (yi > point[1]) != (yj > point[1]):
            dy = yj - yi if yj - yi != 0 else 1e-300
            inside ^= bool(point[0] < xi + (point[1] - yi) * (xj - xi) / dy)
    return inside


def _intersect_reference(p, q):
    if any(_inside_reference(v, p) for v in q) or any(_inside_reference(v, q) for v in p):
        return True
    edges = segments_intersect(p, np.roll(p, -1, axis=0), q, np.roll(q, -1, axis=0))
    return bool(edges.any())


def test_polygon_tests_of_many_polygons_equal_pairwise_rule():
    rng = np.random.default_rng(5)

    def star(n):  # non-convex polygons of n vertices
        angle = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = rng.uniform(0.5, 3.0, n)
        return rng.uniform(-4, 4, 2) + np.column_stack([r * np.cos(angle), r * np.sin(angle)])

    ps, qs = [star(int(n)) for n in rng.integers(3, 9, 12)], [star(int(n)) for n in rng.integers(3, 9, 9)]
    qs.append(ps[0].copy())  # identical polygons: vertices on edges
    got = polygons_intersect_all(Polygons.of(ps), Polygons.of(qs))
    assert got.shape == (12, 10)
    assert got.any() and not got.all()
    for i, p in enumerate(ps):
        for j, q in enumerate(qs):
            assert got[i, j] == _intersect_reference(p, q), (i, j)
    points = rng.uniform(-7, 7, (300, 2))
    inside = points_in_polygons(points, Polygons.of(qs))
    for j, q in enumerate(qs):
        assert inside[:, j].tolist() == [_inside_reference(v, q) for v in points]
        np.testing.assert_array_equal(points_in_polygon(points, q), inside[:, j])
