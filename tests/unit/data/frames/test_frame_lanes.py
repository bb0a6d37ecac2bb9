"""Lane search, DFS, overlap removal and lane features on tiny synthetic maps."""

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data import schema
from dipp_til.data.frames.lanes import (
    _sequence_rows,
    agent_lanes,
    depth_first_search,
    find_current_lanes,
    find_neighbor_lanes,
    remove_overlapping,
)
from dipp_til.data.frames.map_data import MapData
from dipp_til.types import LaneCol
from tests.unit.data.frames.frame_scenes import add_lane, add_road, line, straight_scenario

CFG = DataConfig()


def test_vehicle_search_thresholds_grow():
    straight = straight_scenario()
    m = MapData.from_scenario(straight)
    # start = the first point within the thresholds (x = 6.5), not the closest one
    assert find_current_lanes(np.array([10.0, 0.0, 0.0]), 1, m, CFG) == {1: 13}
    # 6 m from lane 1: nothing within 3.5 m, found at the second try (7 m); first point with x ≥ 16.4
    assert find_current_lanes(np.array([20.0, -6.0, 0.0]), 1, m, CFG) == {1: 33}
    # heading 15°: rejected at 10°, accepted at 20° with the 7-m radius, which now reaches lane 2 too
    assert find_current_lanes(np.array([10.0, 0.0, np.radians(15)]), 1, m, CFG) == {1: 6, 2: 9}
    # opposite heading: only after the heading threshold has grown past 180°
    assert find_current_lanes(np.array([10.0, 0.0, np.pi]), 1, m, CFG) == {1: 0, 2: 0}
    far = DataConfig(lane_search_max_tries=3)
    assert find_current_lanes(np.array([10.0, -50.0, 0.0]), 1, m, far) == {}


def test_pedestrian_search_uses_polyline_distance():
    straight = straight_scenario()
    m = MapData.from_scenario(straight)
    assert find_current_lanes(np.array([10.0, -4.9, 1.0]), 2, m, CFG) == {1: 0}
    assert find_current_lanes(np.array([10.0, 2.0, 1.0]), 2, m, CFG) == {1: 0, 2: 0}
    assert find_current_lanes(np.array([10.0, -7.0, 1.0]), 2, m, CFG) == {1: 0}  # second try (10 m)


def test_neighbor_lanes_cover_current_index():
    straight = straight_scenario()
    m = MapData.from_scenario(straight)
    pose = np.array([10.0, 0.0, 0.0])
    assert find_neighbor_lanes({1: 13}, pose, m) == {2: 20}  # start = closest point of the neighbour
    assert find_neighbor_lanes({1: 20, 2: 20}, pose, m) == {}  # already a current lane


def _graph() -> MapData:
    sc = schema.Scenario()
    add_lane(sc, 1, line(0, 4.5, 0), exits=[2, 3])  # 10 points
    add_lane(sc, 2, line(5, 9.5, 0), exits=[4])
    add_lane(sc, 3, line(5, 154.5, 1))  # 300 points
    add_lane(sc, 4, line(10, 159.5, 0), exits=[5])
    add_lane(sc, 5, line(160, 200, 0))
    return MapData.from_scenario(sc)


def test_dfs_follows_exits_in_order_and_stops_after_threshold():
    m = _graph()
    assert depth_first_search(1, m, 10, 200) == [[1, 2, 4], [1, 3]]
    assert depth_first_search(1, m, 201, 200) == [[1]]
    assert depth_first_search(5, m, 5, 200) == [[5]]  # dead end


def test_remove_overlapping_sequences():
    seqs = [[1, 2, 3], [4, 2, 3], [1, 2], [5], [5]]
    assert remove_overlapping(seqs) == [[1, 2, 3], [5]]
    assert remove_overlapping([[1, 2], [1, 3]]) == [[1, 2], [1, 3]]
    assert remove_overlapping([[1], [2]]) == [[1]]  # upstream rule: equal (empty) tails overlap


def test_boundary_features_and_types():
    straight = straight_scenario()
    m = MapData.from_scenario(straight)
    f = m.lane_features(1)
    np.testing.assert_allclose(f[20, LaneCol.LEFT_X : LaneCol.LEFT_HEADING + 1], [10.0, 1.75, 0.0])
    np.testing.assert_allclose(f[20, LaneCol.RIGHT_X : LaneCol.RIGHT_HEADING + 1], [10.0, -1.75, 0.0])
    assert f[0, LaneCol.LEFT_TYPE] == 6  # road-line type as given
    assert f[0, LaneCol.RIGHT_TYPE] == 1 + 8  # boundary type 0 → road-edge type + 8
    np.testing.assert_allclose(f[:, LaneCol.SPEED_LIMIT], 22.37 / 2.237)
    assert (f[:, LaneCol.LANE_TYPE] == 2).all() and (m.lane_features(2)[:, LaneCol.LEFT_TYPE] == 0).all()


def _shared_boundaries() -> schema.Scenario:
    """Lanes 1 (y=0) and 2 (y=4) both bounded by road 10 (y=2); lane 1's second left segment overlaps
    its first (points 5–9) and names road 11 (y=-3) with boundary type 0; lane 2 names a missing road."""
    sc = schema.Scenario()
    l1, l2 = add_lane(sc, 1, line(0, 9.5, 0)), add_lane(sc, 2, line(0, 9.5, 4))
    add_road(sc, 10, line(0, 9.5, 2))
    add_road(sc, 11, line(0, 9.5, -3), "road_edge", 2)
    l1.left_boundaries.add(boundary_feature_id=10, lane_start_index=0, lane_end_index=9, boundary_type=6)
    l1.left_boundaries.add(boundary_feature_id=11, lane_start_index=5, lane_end_index=99, boundary_type=0)
    l2.right_boundaries.add(boundary_feature_id=10, lane_start_index=2, lane_end_index=19, boundary_type=7)
    l2.right_boundaries.add(boundary_feature_id=99, lane_start_index=0, lane_end_index=19, boundary_type=5)
    return sc


def test_boundary_rows_of_lanes_built_together_equal_each_built_alone():
    together = MapData.from_scenario(_shared_boundaries())
    table = together.feature_table([2, 1])  # both lanes built by one request
    for lane_id in (1, 2):
        alone = MapData.from_scenario(_shared_boundaries()).lane_features(lane_id)
        start = together.lane_rows[lane_id]
        np.testing.assert_array_equal(table[start : start + len(together.lanes[lane_id].points)], alone)
    f1, f2 = together.lane_features(1), together.lane_features(2)
    np.testing.assert_allclose(f1[:5, LaneCol.LEFT_Y], 2.0)  # first segment, road 10
    np.testing.assert_allclose(f1[5:, LaneCol.LEFT_Y], -3.0)  # the later segment wins where both cover
    assert (f1[:5, LaneCol.LEFT_TYPE] == 6).all() and (f1[5:, LaneCol.LEFT_TYPE] == 2 + 8).all()
    np.testing.assert_allclose(f1[:, LaneCol.LEFT_X], f1[:, 0])  # nearest point straight across
    assert (f2[:2, LaneCol.RIGHT_TYPE] == 0).all() and (f2[2:, LaneCol.RIGHT_TYPE] == 7).all()
    np.testing.assert_allclose(f2[2:, LaneCol.RIGHT_Y], 2.0)
    assert (f2[:2, LaneCol.RIGHT_X : LaneCol.RIGHT_HEADING + 1] == 0).all()  # uncovered rows stay zero


def test_traffic_light_columns_on_lane_and_entry():
    straight = straight_scenario()
    straight.dynamic_map_states[30].lane_states.add(
        lane=3, state=4, stop_point=schema.MapPoint(x=150.5, y=0.0)
    )
    m = MapData.from_scenario(straight)
    signals = m.signal_table(30)
    assert signals == {3: (4, 150.5, 0.0), 1: (4, 150.5, 0.0)}  # controlled lane and its entry lane
    rows = _sequence_rows([1, 3], {1: 280}, m, signals, CFG)
    assert rows.shape == (300, 17)  # 21 points of lane 1, then lane 3 until 300 points
    assert (rows[:, LaneCol.TRAFFIC_LIGHT] == 4).all()
    np.testing.assert_allclose(rows[rows[:, LaneCol.STOP_POINT] == 1, 0], [150.0, 150.5, 151.0])  # < 1 m
    assert m.signal_table(20) == {}


def test_agent_lanes_ego_and_neighbor_sequences():
    straight = straight_scenario()
    m = MapData.from_scenario(straight)
    lanes, count = agent_lanes(np.array([10.0, 0.0, 0.0]), 1, m, {}, CFG)
    assert count == 1  # [[1]] and the neighbour's [[2]]: single-lane sequences overlap (empty tails)
    lanes, count = agent_lanes(np.array([140.0, 0.0, 0.0]), 1, m, {}, CFG)
    assert count == 2 and lanes.shape == (6, 100, 17)
    # lane 1 from index 273 (28 points) then lane 3: 300 points → every third point
    np.testing.assert_allclose(
        lanes[0, :, 0], np.concatenate([136.5 + 0.5 * np.arange(28), 150.5 + 0.5 * np.arange(272)])[::3]
    )
    # the left neighbour from its closest point (x = 140): 21 points, each repeated to fill 100
    idx = np.linspace(0, 21, 100, endpoint=False).astype(int)
    np.testing.assert_allclose(
        lanes[1, :, :3], np.column_stack([140.0 + 0.5 * idx, np.full(100, 4.0), np.zeros(100)])
    )
    assert (lanes[2:] == 0).all()


def _loop_map(exits_per_lane: int) -> MapData:
    """Two 2-point lanes exiting into each other (each lists the other `exits_per_lane` times)."""
    sc = schema.Scenario(scenario_id="loop")
    add_lane(sc, 1, line(0.0, 0.5, 0.0), exits=[2] * exits_per_lane)
    add_lane(sc, 2, line(0.5, 1.0, 0.0), exits=[1] * exits_per_lane)
    return MapData.from_scenario(sc)


def test_lane_search_on_short_lanes_exiting_into_each_other_is_bounded():
    """Hostile graph: 2 points per lane never reach the 200-point threshold; with doubled exit links the
    unbounded search (upstream's) would enumerate 2^100 paths. Ours stops within its work budget."""
    from dipp_til.data.frames.lanes import MAX_DFS_DEPTH, MAX_SEARCH_SEQUENCES, SearchBudget, lane_sequences

    single = depth_first_search(1, _loop_map(1), 2, CFG.dfs_min_points)
    assert single == [[1, 2] * (MAX_DFS_DEPTH // 2) + [1]]  # one path, cut at the depth bound
    m = _loop_map(2)
    budget = SearchBudget()
    seqs = depth_first_search(1, m, 2, CFG.dfs_min_points, budget=budget)
    assert 0 < len(seqs) <= MAX_SEARCH_SEQUENCES and budget.exhausted
    assert all(len(s) <= MAX_DFS_DEPTH + 1 and s[:4] == [1, 2, 1, 2] for s in seqs)
    assert seqs[0] == single[0]  # depth first in exit order: the first path is found as before
    found, starts = lane_sequences(np.array([0.2, 0.0, 0.0]), 1, m, CFG)
    assert found == [single[0]] and starts == {1: 0, 2: 0}  # all others overlap the first
    lanes, count = agent_lanes(np.array([0.2, 0.0, 0.0]), 1, m, {}, CFG)
    assert count == 1 and lanes[0, :4, 0].tolist() == [0.0, 0.5, 0.5, 1.0]  # lane 1, lane 2, …


def test_frames_finish_with_a_cyclic_lane_pair_next_to_a_neighbour():
    """Whole extraction (`scenario_frames`) with the hostile pair under the neighbour at t = 20."""
    from dipp_til.data.frames import scenario_frames

    sc = straight_scenario()  # the neighbour drives along y = 4 from x = 30 at 5 m/s: x = 40 at t = 20
    add_lane(sc, 50, line(40.0, 40.5, 4.2), exits=[51, 51])
    add_lane(sc, 51, line(40.5, 41.0, 4.2), exits=[50, 50])
    frame = next(f for f in scenario_frames(sc, CFG, "sdc") if f.t == 20)
    assert frame.skip_reason is None
    assert (frame.arrays["map_lanes"][1, :, 0, 0] != 0).sum() >= 2  # lane 2's and the loop's sequences


def test_remembered_searches_equal_fresh_ones_whatever_budget_is_left(monkeypatch):
    """`cached_search` on one map, call after call with budgets large and small (random lane graphs with
    cycles): the paths and the budget left equal a fresh `depth_first_search`'s; only searches that no
    budget check stopped are remembered, and a remembered one is not searched again when the budget left
    covers its work."""
    from types import SimpleNamespace

    from dipp_til.data.frames import lanes

    budgets = ((4096, 512), (40, 512), (4096, 7), (3, 1), (4096, 512), (12, 3), (4096, 512))
    searched = []
    search = lanes.depth_first_search
    monkeypatch.setattr(lanes, "depth_first_search", lambda *a, **k: searched.append(a[0]) or search(*a, **k))
    hits = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        n = 12
        exits = {k: tuple(int(j) for j in rng.integers(0, n, rng.integers(0, 4))) for k in range(n)}
        sizes = {k: int(rng.integers(0, 30)) for k in range(n)}
        m = SimpleNamespace(lane_graph=(exits, sizes), search_memo={})
        for start, (dist, threshold) in ((s, k) for s in range(n) for k in ((5, 60), (17, 60), (5, 30))):
            unbounded = lanes.SearchBudget()
            full = search(start, m, dist, threshold, budget=unbounded)
            for nodes, seqs in budgets:
                cached, fresh = lanes.SearchBudget(nodes, seqs), lanes.SearchBudget(nodes, seqs)
                searched.clear()
                before = m.search_memo.get((start, dist, threshold))
                got = lanes.cached_search(start, m, dist, threshold, cached)
                assert got == search(start, m, dist, threshold, budget=fresh)
                assert (cached.nodes, cached.sequences) == (fresh.nodes, fresh.sequences)
                done = m.search_memo.get((start, dist, threshold))
                small = sum(map(len, full)) <= lanes.MEMO_MAX_LANES
                if fresh.nodes > 0 and fresh.sequences > 0 and small:  # not stopped: remembered
                    assert done is not None
                if done is not None:  # only ever the unstopped search
                    assert [list(p) for p in done.paths] == full
                    assert (done.nodes, done.sequences) == (4096 - unbounded.nodes, 512 - unbounded.sequences)
                if before is not None and nodes >= before.nodes and seqs >= before.sequences:
                    assert not searched  # answered from memory
                    hits += 1
        assert m.search_memo
        for (start, dist, threshold), done in m.search_memo.items():  # each key its own search
            assert [list(p) for p in done.paths] == search(start, m, dist, threshold)
    assert hits > 100


def test_what_a_map_remembers_is_bounded(monkeypatch):
    """At most MEMO_MAX_SEARCHES searches, each of at most MEMO_MAX_LANES lanes over its paths."""
    from types import SimpleNamespace

    from dipp_til.data.frames import lanes

    monkeypatch.setattr(lanes, "MEMO_MAX_SEARCHES", 5)
    monkeypatch.setattr(lanes, "MEMO_MAX_LANES", 6)
    exits = {k: (k + 1, k + 2) if k < 8 else () for k in range(10)}  # 1 + 2 + … paths: sizes grow
    m = SimpleNamespace(lane_graph=(exits, dict.fromkeys(range(10), 1)), search_memo={})
    for start in range(10):
        for dist in range(3):
            got = lanes.cached_search(start, m, dist, 100, lanes.SearchBudget())
            assert got == depth_first_search(start, m, dist, 100)
    assert 0 < len(m.search_memo) <= 5
    assert all(sum(map(len, d.paths)) <= 6 for d in m.search_memo.values())
    assert any(sum(map(len, depth_first_search(k, m, 0, 100))) > 6 for k in range(10))  # some too large
