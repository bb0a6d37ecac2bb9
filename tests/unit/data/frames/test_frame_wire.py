"""Processing speed-ups give exactly the reference answers: wire decoding of tracks and polylines (with
the protobuf-API fallback), the iterative lane DFS and the overlap removal."""

from types import SimpleNamespace

import numpy as np
import pytest

from dipp_til.data import schema
from dipp_til.data.frames import agents, lanes, wire
from tests.unit.data.frames.frame_scenes import WOMD_DIR, grid_scenario, load_real


def _api_tracks(sc):
    t_max = max((len(tr.states) for tr in sc.tracks), default=0)
    states, valid = np.zeros((len(sc.tracks), t_max, 8)), np.zeros((len(sc.tracks), t_max), dtype=bool)
    for i, tr in enumerate(sc.tracks):
        agents._fill_from_api(i, tr, states, valid)
    return states, valid


def _odd_scenario():
    """Tracks and polylines with every kind of entry: full, partial, empty, repeated fields, unknown
    fields, non-canonical bools, NaN and -0.0 values, no states at all."""
    sc = schema.Scenario(scenario_id="odd")
    tr = sc.tracks.add(id=0, object_type=1)
    tr.states.add(center_x=1.5, center_y=-2.0, center_z=0.1, heading=0.25, velocity_x=3.0, velocity_y=-1.0,
                  length=4.5, width=2.0, height=1.5, valid=True)  # fmt: skip
    tr.states.add(valid=False)
    tr.states.add()  # empty entry
    tr.states.add(center_x=-0.0, center_y=float("nan"), valid=True)  # partial, -0.0, NaN
    tr.states.add(center_z=7.0, valid=False)
    sc.tracks.add(id=1, object_type=2)  # no states
    odd = sc.tracks.add(id=2, object_type=1)
    odd.states.add(center_x=5.0, valid=True)
    odd.states.add(center_x=6.0, valid=True)
    # a repeated field (last wins), a bool sent as 2 (true; protobuf re-serialises it as 1)
    repeated = (
        schema.ObjectState(center_x=8.0, valid=True).SerializeToString()
        + bytes([0x11])
        + np.float64(9.0).tobytes()
    )
    odd.states.add().MergeFromString(repeated)
    two = sc.tracks.add(id=3, object_type=1)
    two.states.add(center_x=2.0).MergeFromString(bytes([0x58, 0x02]))
    unknown = sc.tracks.add(id=4, object_type=1)
    s = unknown.states.add(center_x=1.0, valid=True)
    s.MergeFromString(bytes([0x78, 0x05]))  # unknown field 15 (varint): only the API can read this track
    lane = sc.map_features.add(id=10).lane
    for x, y in [(0.0, 1.0), (2.0, float("inf")), (-0.0, 3.0)]:
        lane.polyline.add(x=x, y=y, z=0.5)
    lane.polyline.add(x=4.0)  # no y, no z
    sc.map_features.add(id=11).lane.SetInParent()  # no points
    return sc


def _cases():
    cases = [_odd_scenario(), grid_scenario(num_steps=41, seed=3, vehicles=8, pedestrians=3)]
    if (WOMD_DIR / "womd_scenario_input.tfrecord").exists():
        cases.append(load_real("womd_scenario_input.tfrecord"))
    return cases


@pytest.mark.parametrize("sc", _cases(), ids=lambda sc: sc.scenario_id)
def test_track_states_equal_protobuf_api(sc):
    fast = agents.Tracks.from_scenario(sc)
    states, valid = _api_tracks(sc)
    assert fast.states.tobytes() == states.tobytes()  # bit-identical, NaN and -0.0 included
    np.testing.assert_array_equal(fast.valid, valid)


def test_wire_decoding_covers_odd_entries_and_falls_back():
    sc = _odd_scenario()
    counts = [len(tr.states) for tr in sc.tracks]
    e = wire.decode_entries([tr.SerializeToString() for tr in sc.tracks], 3, counts, wire._STATE)
    assert e.decoded.tolist() == [True, True, True, True, False]  # an unknown field: the API
    lanes_ = [f.lane for f in sc.map_features]
    got = wire.polylines_xy(lanes_, 8, "polyline")
    assert [g.shape for g in got] == [(4, 2), (0, 2)]
    want = np.array([(p.x, p.y) for p in lanes_[0].polyline])
    assert got[0].tobytes() == want.tobytes()


@pytest.mark.parametrize("sc", _cases()[1:], ids=lambda sc: sc.scenario_id)
def test_polylines_equal_protobuf_api(sc):
    for kind, field in (("lane", 8), ("road_line", 2), ("road_edge", 2)):
        msgs = [getattr(f, kind) for f in sc.map_features if f.WhichOneof("feature_data") == kind]
        for got, msg in zip(wire.polylines_xy(msgs, field, "polyline"), msgs):
            assert got.tobytes() == wire._points_api(msg.polyline).tobytes()


def test_field_offset_skips_every_wire_type_and_rejects_garbage():
    msg = (
        bytes([0x08, 0x96, 0x01, 0x11])
        + bytes(8)
        + bytes([0x1D])
        + bytes(4)
        + bytes([0x22, 0x01, 0x00, 0x1A, 0x00])
    )
    assert wire.field_offset(msg, 3) == len(msg) - 2
    assert wire.field_offset(msg, 4) == len(msg) - 5
    assert wire.field_offset(msg, 5) is None
    assert wire.field_offset(bytes([0x0B]), 3) is None  # group wire type
    assert wire.field_offset(bytes([0x22, 0x80]), 3) is None  # truncated length


def _dfs_reference(lane, graph, dist, threshold, depth=0, budget=None):
    """The recursive definition (before the iterative rewrite)."""
    exits, sizes = graph
    budget = lanes.SearchBudget() if budget is None else budget
    budget.nodes -= 1
    below = []
    if dist <= threshold and depth < lanes.MAX_DFS_DEPTH:
        for child in exits[lane]:
            if budget.exhausted:
                break
            below.extend(_dfs_reference(child, graph, dist + sizes[child], threshold, depth + 1, budget))
    if not below:
        budget.sequences -= 1
        return [[lane]]
    return [[lane, *seq] for seq in below]


@pytest.mark.parametrize("seed", range(6))
def test_iterative_dfs_equals_recursive_definition(seed):
    rng = np.random.default_rng(seed)
    n = 12
    exits = {k: tuple(int(j) for j in rng.integers(0, n, rng.integers(0, 4))) for k in range(n)}  # cycles
    sizes = {k: int(rng.integers(0, 30)) for k in range(n)}
    m = SimpleNamespace(lane_graph=(exits, sizes))
    for start in range(n):
        for nodes, seqs in ((4096, 512), (40, 512), (4096, 7), (3, 1)):
            b1, b2 = lanes.SearchBudget(nodes, seqs), lanes.SearchBudget(nodes, seqs)
            got = lanes.depth_first_search(start, m, 5, 60, budget=b1)
            assert got == _dfs_reference(start, m.lane_graph, 5, 60, budget=b2)
            assert (b1.nodes, b1.sequences) == (b2.nodes, b2.sequences)


def _overlaps(seq_i, seq_j) -> bool:
    """seq_j duplicates seq_i: same lanes after the first, or seq_j's lanes a subset of seq_i's."""
    return seq_j[1:] == seq_i[1:] or set(seq_j) <= set(seq_i)


def test_remove_overlapping_equals_pairwise_rule():
    rng = np.random.default_rng(0)
    for _ in range(400):
        seqs = [list(rng.integers(0, 6, rng.integers(1, 5))) for _ in range(rng.integers(0, 10))]
        redundant: set[int] = set()
        for i in range(len(seqs)):
            for j in range(len(seqs)):
                if i not in redundant and i != j and _overlaps(seqs[i], seqs[j]):
                    redundant.add(j)
        assert lanes.remove_overlapping(seqs) == [s for k, s in enumerate(seqs) if k not in redundant]
