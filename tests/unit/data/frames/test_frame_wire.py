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


def _field(number: int, payload: bytes) -> bytes:
    """One length-delimited field (tag and length < 2^14)."""
    size = (
        bytes([len(payload)])
        if len(payload) < 0x80
        else bytes([len(payload) & 0x7F | 0x80, len(payload) >> 7])
    )
    return bytes([number << 3 | wire.WIRE_LEN]) + size + payload


def _assert_same_parts(sc, data: bytes) -> wire.ScenarioWire:
    """Tracks and map built from the record bytes equal those built by serialising (bit for bit)."""
    from dipp_til.data.frames.map_data import MapData

    parts = wire.ScenarioWire.of(sc, data)
    fast, ref = agents.Tracks.from_scenario(sc, parts), agents.Tracks.from_scenario(sc)
    assert fast.states.tobytes() == ref.states.tobytes()
    np.testing.assert_array_equal(fast.valid, ref.valid)
    m_fast, m_ref = MapData.from_scenario(sc, parts), MapData.from_scenario(sc)
    assert list(m_fast.lanes) == list(m_ref.lanes)
    assert m_fast.all_points.tobytes() == m_ref.all_points.tobytes()
    assert {k: m_fast.roads.raw(k)[0].tobytes() for k in m_ref.roads} == {
        k: m_ref.roads.raw(k)[0].tobytes() for k in m_ref.roads
    }
    assert [p.tobytes() for p in m_fast.crosswalk_polygons] == [p.tobytes() for p in m_ref.crosswalk_polygons]
    return parts


@pytest.mark.parametrize("sc", _cases(), ids=lambda sc: sc.scenario_id)
def test_parts_cut_from_the_record_bytes_decode_as_serialised_ones(sc):
    data = sc.SerializeToString()
    parts = _assert_same_parts(sc, data)
    assert parts.tracks == [tr.SerializeToString() for tr in sc.tracks]  # cut exactly at the tracks
    kinds = [f.WhichOneof("feature_data") for f in sc.map_features]
    assert parts.features == [getattr(f, k).SerializeToString() for f, k in zip(sc.map_features, kinds)]


def test_record_bytes_with_merged_replaced_or_interleaved_parts():
    """The parser merges a repeated `lane`, resets a `feature_data` member that another one replaced, and
    keeps repeated tracks in wire order whatever lies between them: a feature whose member occurs more
    than once is serialised instead of cut, and what is cut decodes as the parsed scenario."""
    base = grid_scenario(num_steps=31, seed=4, vehicles=3, pedestrians=1)
    lane_a, lane_b, road = schema.LaneCenter(), schema.LaneCenter(), schema.RoadLine(type=6)
    for k in range(5):
        lane_a.polyline.add(x=float(k), y=1.0)
        lane_b.polyline.add(x=float(k), y=-7.0)  # as many points as lane_a: a count cannot tell them apart
        road.polyline.add(x=float(k), y=3.0)
    ident = bytes([1 << 3]) + bytes([101])  # id = 101 (varint)
    merged = ident + _field(3, lane_a.SerializeToString()) + _field(3, lane_b.SerializeToString())
    replaced = (
        ident[:1] + bytes([102]) + _field(3, lane_a.SerializeToString()) + _field(4, road.SerializeToString())
    )
    replaced += _field(3, lane_b.SerializeToString())  # lane, road line, lane: the lane is lane_b alone
    tracks = [_field(2, tr.SerializeToString()) for tr in base.tracks]
    rest = schema.Scenario()
    rest.CopyFrom(base)
    del rest.tracks[:]
    reordered = _field(3, lane_a.SerializeToString()) + ident[:1] + bytes([103])  # the id after the lane
    data = tracks[0] + _field(8, merged) + rest.SerializeToString() + _field(8, replaced)
    data += b"".join(tracks[1:]) + _field(8, reordered)
    sc = schema.Scenario.FromString(data)
    assert len(sc.tracks) == len(base.tracks) and sc.tracks[0] == base.tracks[0]
    assert len(sc.map_features[0].lane.polyline) == 10  # merged: lane_a's points then lane_b's
    assert sc.map_features[-2].lane == lane_b and sc.map_features[-1].id == 103
    parts = _assert_same_parts(sc, data)
    assert parts.tracks == [t[2:] if t[1] < 0x80 else t[3:] for t in tracks]
    assert parts.features[0] is None and parts.features[-2] is None  # serialised instead
    assert all(f is not None for f in parts.features[1:-2])
    assert parts.features[-1] == lane_a.SerializeToString()  # another layout: cut after walking it


def test_record_bytes_that_do_not_walk_cut_nothing():
    sc = grid_scenario(num_steps=31, seed=5, vehicles=2, pedestrians=0)
    data = sc.SerializeToString()
    for bad in (data[:-3], data + bytes([0x0B]), data + bytes([0x12, 0x7F])):  # truncated, group, past end
        parts = wire.ScenarioWire.of(sc, bad)
        assert parts.tracks is None and parts.features == [None] * len(sc.map_features)
    assert wire.payload_spans(bytes([0x12, 0x02, 0x08, 0x01, 0x12, 0x00]), (2,)) == {2: [(2, 4), (6, 6)]}
    assert wire.payload_spans(bytes([0x12, 0x02, 0x08, 0x01]), (2,), 2, 4) == {2: []}  # inside: a varint


def test_given_bytes_are_decoded_instead_of_a_serialisation():
    """`polylines_xy` / `track_states` read the bytes they are handed (None: serialise that message)."""
    a, b = schema.LaneCenter(), schema.LaneCenter()
    for k in range(3):
        a.polyline.add(x=float(k), y=1.0)
        b.polyline.add(x=float(k), y=2.0)
    got = wire.polylines_xy([a, a], 8, "polyline", [b.SerializeToString(), None])
    assert got[0][:, 1].tolist() == [2.0] * 3 and got[1][:, 1].tolist() == [1.0] * 3
    sc = grid_scenario(num_steps=21, seed=6, vehicles=2, pedestrians=0)
    first, second = (tr.SerializeToString() for tr in sc.tracks[:2])
    states, _ = wire.track_states(sc.tracks[:2], 21, agents._fill_from_api, [second, first])
    ref, _ = wire.track_states(sc.tracks[:2], 21, agents._fill_from_api)
    assert states[0].tobytes() == ref[1].tobytes() and states[1].tobytes() == ref[0].tobytes()


def _frames(sc, record=None):
    from dipp_til.config import DataConfig
    from dipp_til.data.frames import scenario_frames

    out = []
    for fr in scenario_frames(sc, DataConfig(), "auto", record=record):
        arrays = None if fr.arrays is None else {k: v.tobytes() for k, v in fr.arrays.items()}
        out.append((fr.frame_id, fr.skip_reason, arrays))
    return out


def test_frames_from_the_record_bytes_equal_frames_without_them(monkeypatch):
    """`scenario_frames(record=...)` end to end: the same frames, byte for byte (grid scenarios, and the
    real samples when present), the parts cut from the record; a record of another type is refused."""
    from dipp_til.data.frames import extract
    from dipp_til.data.tfrecord import read_records

    cuts = []
    cut = wire.ScenarioWire.of
    monkeypatch.setattr(
        extract.ScenarioWire, "of", lambda sc, record: cuts.append(len(record)) or cut(sc, record)
    )

    records = [
        grid_scenario(num_steps=91, seed=s, vehicles=6, pedestrians=2).SerializeToString() for s in (1, 2)
    ]
    for path in sorted(WOMD_DIR.glob("*.tfrecord")):
        records += [item for _, item in read_records(path)]
    for record in records:
        sc = schema.Scenario.FromString(record)
        cuts.clear()
        frames = _frames(sc, record)
        assert cuts == [len(record)]  # the parts were cut from this record
        assert frames == _frames(sc) and any(arrays for _, _, arrays in frames)
        parts = wire.ScenarioWire.of(sc, record)
        assert parts.tracks is not None and all(f is not None for f in parts.features)
        assert _frames(sc, memoryview(record)) == frames
    with pytest.raises(TypeError):
        next(iter(_frames(sc, record="not bytes")))


def _state_bytes(rng, state: dict) -> bytes:
    """An ObjectState's fields in random order, some sent twice (an earlier value first: the last wins),
    an unknown field now and then, `valid` sometimes as 2 (true)."""
    numbers = {"center_x": (2, "<f8"), "center_y": (3, "<f8"), "center_z": (4, "<f8"), "length": (5, "<f4"),
               "width": (6, "<f4"), "height": (7, "<f4"), "heading": (8, "<f4"), "velocity_x": (9, "<f4"),
               "velocity_y": (10, "<f4")}  # fmt: skip
    parts = []
    for name, value in state.items():
        if name == "valid":
            parts.append(bytes([0x58, 2 if value and rng.random() < 0.1 else int(value)]))
            continue
        number, dtype = numbers[name]
        wire_type = 1 if dtype == "<f8" else 5
        one = bytes([number << 3 | wire_type]) + np.array(value, dtype=dtype).tobytes()
        if rng.random() < 0.1:  # sent twice, an earlier value first
            parts.append(bytes([number << 3 | wire_type]) + np.array(value + 1.0, dtype=dtype).tobytes())
        parts.append(one)
    if rng.random() < 0.05:
        parts.append(bytes([0x78, 0x05]))  # unknown field 15
    order = rng.permutation(len(parts))
    return b"".join(parts[i] for i in order)


@pytest.mark.parametrize("seed", range(4))
def test_hand_encoded_records_decode_as_the_parser_reads_them(seed):
    """Records encoded by hand, not by protobuf's serialiser (the bytes `process` now decodes): shuffled
    fields, repeated scalars, unknown fields, `valid` as 2, track ids before and after the states, lanes
    before and after their ids. Tracks and map from the record equal the protobuf API's reading."""
    from dipp_til.data.frames.map_data import MapData

    rng = np.random.default_rng(seed)
    record = b""
    for k in range(6):
        states = []
        for _ in range(int(rng.integers(0, 12))):
            state = {"valid": bool(rng.random() < 0.7)}
            if state["valid"] or rng.random() < 0.5:
                for name in ("center_x", "center_y", "center_z", "length", "heading", "velocity_x"):
                    if rng.random() < 0.9:
                        state[name] = float(np.round(rng.normal(0, 50), 3))
            states.append(_field(3, _state_bytes(rng, state)))
        head = bytes([0x08, k, 0x10, 1])  # id, object type
        record += _field(2, head + b"".join(states) if rng.random() < 0.5 else b"".join(states) + head)
    for k in range(5):
        points = b"".join(
            _field(8, bytes([0x09]) + np.float64(x).tobytes() + bytes([0x11]) + np.float64(y).tobytes())
            for x, y in rng.normal(0, 20, (int(rng.integers(0, 8)), 2))
        )
        ident = bytes([0x08, 100 + k])
        record += _field(8, ident + _field(3, points) if k % 2 else _field(3, points) + ident)
    sc = schema.Scenario.FromString(record)
    assert len(sc.tracks) == 6 and len(sc.map_features) == 5
    parts = wire.ScenarioWire.of(sc, record)
    assert parts.tracks is not None and all(f is not None for f in parts.features)
    fast = agents.Tracks.from_scenario(sc, parts)
    states, valid = _api_tracks(sc)
    assert fast.states.tobytes() == states.tobytes()
    np.testing.assert_array_equal(fast.valid, valid)
    lanes_ = MapData.from_scenario(sc, parts).lanes
    for feature in sc.map_features:
        assert lanes_[feature.id].points[:, :2].tobytes() == wire._points_api(feature.lane.polyline).tobytes()
