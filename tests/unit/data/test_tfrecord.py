"""TFRecord framing, CRC32C, corruption handling, schema field numbers and the Scenario round trip."""

from __future__ import annotations

import random
import struct
from pathlib import Path

import pytest

from dipp_til.data import schema, tfrecord, womd
from dipp_til.data.tfrecord import CorruptRecordError, read_records, scan_records, write_records

PAYLOADS = [b"first record", b"", bytes(range(256)) * 40, b"last"]


def _offsets(payloads: list[bytes]) -> list[int]:
    out, pos = [], 0
    for p in payloads:
        out.append(pos)
        pos += 16 + len(p)
    return out


def test_crc32c_known_vector_and_backends_agree() -> None:
    assert tfrecord.crc32c_python(b"123456789") == 0xE3069283  # CRC-32C check value
    assert tfrecord.crc32c(b"123456789") == 0xE3069283
    rng = random.Random(0)
    for n in (0, 1, 7, 64, 1000):
        data = bytes(rng.getrandbits(8) for _ in range(n))
        assert tfrecord.crc32c_python(data) == tfrecord.crc32c(data)


def test_masked_crc_formula() -> None:
    crc = tfrecord.crc32c(b"abc")
    expected = ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF
    assert tfrecord.masked_crc32c(b"abc") == expected


def test_record_layout_is_tfrecord() -> None:
    rec = tfrecord.encode_record(b"xyz")
    assert len(rec) == 8 + 4 + 3 + 4
    assert struct.unpack("<Q", rec[:8])[0] == 3
    assert struct.unpack("<I", rec[8:12])[0] == tfrecord.masked_crc32c(rec[:8])
    assert rec[12:15] == b"xyz"
    assert struct.unpack("<I", rec[15:])[0] == tfrecord.masked_crc32c(b"xyz")


def test_write_read_round_trip_with_offsets(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "a.tfrecord"
    assert write_records(path, PAYLOADS) == len(PAYLOADS)
    got = list(read_records(path))
    assert [p for _, p in got] == PAYLOADS
    assert [o for o, _ in got] == _offsets(PAYLOADS)
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.tfrecord"]  # no temp file left


def test_empty_file_has_no_records(tmp_path: Path) -> None:
    write_records(tmp_path / "e.tfrecord", [])
    assert list(read_records(tmp_path / "e.tfrecord")) == []


def _corrupt(tmp_path: Path, position: int) -> Path:
    path = tmp_path / "c.tfrecord"
    write_records(path, PAYLOADS)
    data = bytearray(path.read_bytes())
    data[position] ^= 0x10
    path.write_bytes(bytes(data))
    return path


def test_flipped_data_byte_reports_record_offset(tmp_path: Path) -> None:
    off = _offsets(PAYLOADS)[2]
    path = _corrupt(tmp_path, off + 12 + 500)
    it = read_records(path)
    assert [p for _, p in (next(it), next(it))] == PAYLOADS[:2]
    with pytest.raises(CorruptRecordError) as err:
        next(it)
    assert err.value.offset == off and err.value.path == str(path)
    assert (
        "data CRC mismatch" in str(err.value) and str(path) in str(err.value) and str(off) in str(err.value)
    )


@pytest.mark.parametrize("where", [0, 9])  # inside the length / inside its CRC
def test_flipped_length_byte_is_length_crc_mismatch(tmp_path: Path, where: int) -> None:
    off = _offsets(PAYLOADS)[1]
    path = _corrupt(tmp_path, off + where)
    with pytest.raises(CorruptRecordError, match="length CRC mismatch") as err:
        list(read_records(path))
    assert err.value.offset == off


@pytest.mark.parametrize("cut", [3, 12 + 100, 16 + 10240 - 2])  # header, data, footer of record 2
def test_truncated_file_raises_short_read(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "t.tfrecord"
    write_records(path, PAYLOADS)
    off = _offsets(PAYLOADS)[2]
    path.write_bytes(path.read_bytes()[: off + cut])
    with pytest.raises(CorruptRecordError, match="truncated file") as err:
        list(read_records(path))
    assert err.value.offset == off


def test_error_is_picklable() -> None:
    import pickle

    err = pickle.loads(pickle.dumps(CorruptRecordError("f.tfrecord", 42, "data CRC mismatch")))
    assert (err.path, err.offset, err.reason) == ("f.tfrecord", 42, "data CRC mismatch")


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    def payloads():
        yield b"ok"
        raise RuntimeError("producer died")

    with pytest.raises(RuntimeError):
        write_records(tmp_path / "x.tfrecord", payloads())
    assert list(tmp_path.iterdir()) == []


# --- schema ------------------------------------------------------------------------------------

FIELD_NUMBERS = {  # docs/ARCHITECTURE.md
    "Scenario": dict(timestamps_seconds=1, tracks=2, objects_of_interest=4, scenario_id=5, sdc_track_index=6,
                     dynamic_map_states=7, map_features=8, current_time_index=10, tracks_to_predict=11),
    "RequiredPrediction": dict(track_index=1, difficulty=2),
    "Track": dict(id=1, object_type=2, states=3),
    "ObjectState": dict(center_x=2, center_y=3, center_z=4, length=5, width=6, height=7, heading=8,
                        velocity_x=9, velocity_y=10, valid=11),
    "DynamicMapState": dict(lane_states=1),
    "TrafficSignalLaneState": dict(lane=1, state=2, stop_point=3),
    "MapFeature": dict(id=1, lane=3, road_line=4, road_edge=5, stop_sign=7, crosswalk=8, speed_bump=9,
                       driveway=10),
    "LaneCenter": dict(speed_limit_mph=1, type=2, interpolating=3, polyline=8, entry_lanes=9, exit_lanes=10,
                       left_neighbors=11, right_neighbors=12, left_boundaries=13, right_boundaries=14),
    "RoadLine": dict(type=1, polyline=2), "RoadEdge": dict(type=1, polyline=2),
    "StopSign": dict(lane=1, position=2), "Crosswalk": dict(polygon=1), "SpeedBump": dict(polygon=1),
    "Driveway": dict(polygon=1), "MapPoint": dict(x=1, y=2, z=3),
    "BoundarySegment": dict(lane_start_index=1, lane_end_index=2, boundary_feature_id=3, boundary_type=4),
    "LaneNeighbor": dict(feature_id=1, self_start_index=2, self_end_index=3, neighbor_start_index=4,
                         neighbor_end_index=5, boundaries=6),
}  # fmt: skip


def test_schema_field_numbers_match_spec() -> None:
    for msg, fields in FIELD_NUMBERS.items():
        desc = getattr(schema, msg).DESCRIPTOR
        assert {f.name: f.number for f in desc.fields} == fields, msg
    assert schema.Scenario.DESCRIPTOR.full_name.startswith("dipp_til.")


def test_wire_bytes_known_answers() -> None:
    assert schema.Scenario(scenario_id="ab").SerializeToString() == b"\x2a\x02ab"  # field 5, length-delimited
    assert schema.LaneCenter(entry_lanes=[1, 2]).SerializeToString() == b"\x4a\x02\x01\x02"  # packed field 9
    assert schema.Track(object_type=3).SerializeToString() == b"\x10\x03"  # enum as varint field 2
    oneof = schema.MapFeature(id=7, crosswalk=schema.Crosswalk())
    assert oneof.WhichOneof("feature_data") == "crosswalk"


# --- Scenario round trip -----------------------------------------------------------------------


def _pt(x: float, y: float, z: float = 0.0):
    return schema.MapPoint(x=x, y=y, z=z)


def build_scenario(scenario_id: str = "roundtrip01", steps: int = 91):
    """A small Scenario that sets every field the pipeline reads (all map feature kinds)."""
    s = schema.Scenario(scenario_id=scenario_id, sdc_track_index=1, current_time_index=10)
    s.timestamps_seconds.extend(0.1 * i for i in range(steps))
    for k, obj_type in enumerate((1, 1, 2)):
        tr = s.tracks.add(id=100 + k, object_type=obj_type)
        for t in range(steps):
            tr.states.add(
                center_x=1.5 * t + k,
                center_y=-2.0 * k,
                center_z=0.25,
                length=4.5,
                width=1.9,
                height=1.6,
                heading=0.01 * t,
                velocity_x=15.0,
                velocity_y=-0.5,
                valid=(t % 7 != 3),
            )
    s.objects_of_interest.extend([0, 2])
    s.tracks_to_predict.add(track_index=0, difficulty=1)
    s.tracks_to_predict.add(track_index=2, difficulty=2)
    lane = s.map_features.add(id=11).lane
    lane.speed_limit_mph, lane.type, lane.interpolating = 25.0, 2, True
    lane.polyline.extend(_pt(0.5 * i, 0.0, 1.0) for i in range(40))
    lane.entry_lanes.extend([9, 10])
    lane.exit_lanes.extend([12, 13])
    lane.left_boundaries.add(lane_start_index=0, lane_end_index=39, boundary_feature_id=21, boundary_type=6)
    lane.right_boundaries.add(lane_start_index=0, lane_end_index=20, boundary_feature_id=22, boundary_type=15)
    nb = lane.left_neighbors.add(
        feature_id=14, self_start_index=0, self_end_index=39, neighbor_start_index=1, neighbor_end_index=38
    )
    nb.boundaries.add(lane_start_index=0, lane_end_index=39, boundary_feature_id=21, boundary_type=6)
    lane.right_neighbors.add(feature_id=15, self_start_index=2, self_end_index=30)
    s.map_features.add(id=21).road_line.CopyFrom(
        schema.RoadLine(type=6, polyline=[_pt(0, 1.8), _pt(20, 1.8)])
    )
    s.map_features.add(id=22).road_edge.CopyFrom(schema.RoadEdge(type=1, polyline=[_pt(0, -2), _pt(20, -2)]))
    s.map_features.add(id=31).stop_sign.CopyFrom(schema.StopSign(lane=[11, 14], position=_pt(19.5, -2.5)))
    square = [_pt(22, -3), _pt(26, -3), _pt(26, 3), _pt(22, 3)]
    s.map_features.add(id=41).crosswalk.polygon.extend(square)
    s.map_features.add(id=51).speed_bump.polygon.extend(square)
    s.map_features.add(id=61).driveway.polygon.extend(square)
    for t in range(steps):
        dyn = s.dynamic_map_states.add()
        dyn.lane_states.add(lane=11, state=4 if t < 50 else 6, stop_point=_pt(19.75, 0.0, 1.0))
    return s


def test_scenario_writer_reader_round_trip(tmp_path: Path) -> None:
    original = [build_scenario("rt_a"), build_scenario("rt_b", steps=30)]
    path = tmp_path / "s.tfrecord"
    assert womd.write_scenarios(path, original) == 2
    back = list(womd.read_scenarios(path))
    assert back == original  # protobuf equality: every set field identical
    s = back[0]
    assert s.scenario_id == "rt_a" and s.sdc_track_index == 1 and s.current_time_index == 10
    assert len(s.timestamps_seconds) == 91 and s.timestamps_seconds[90] == pytest.approx(9.0)
    st = s.tracks[1].states[3]
    assert (s.tracks[1].id, s.tracks[1].object_type, st.valid) == (101, 1, False)
    assert (st.center_x, st.center_y, st.center_z) == (5.5, -2.0, 0.25)
    assert [st.length, st.width, st.height, st.velocity_x, st.velocity_y] == pytest.approx(
        [4.5, 1.9, 1.6, 15, -0.5]
    )
    assert st.heading == pytest.approx(0.03)
    assert list(s.objects_of_interest) == [0, 2]
    assert [(r.track_index, r.difficulty) for r in s.tracks_to_predict] == [(0, 1), (2, 2)]
    kinds = [m.WhichOneof("feature_data") for m in s.map_features]
    assert kinds == ["lane", "road_line", "road_edge", "stop_sign", "crosswalk", "speed_bump", "driveway"]
    lane = s.map_features[0].lane
    assert (lane.speed_limit_mph, lane.type, lane.interpolating, len(lane.polyline)) == (25.0, 2, True, 40)
    assert list(lane.entry_lanes) == [9, 10] and list(lane.exit_lanes) == [12, 13]
    assert lane.left_boundaries[0].boundary_feature_id == 21 and lane.right_boundaries[0].boundary_type == 15
    assert (
        lane.left_neighbors[0].neighbor_end_index == 38
        and lane.left_neighbors[0].boundaries[0].lane_end_index == 39
    )
    assert lane.right_neighbors[0].self_start_index == 2
    assert (
        list(s.map_features[3].stop_sign.lane) == [11, 14] and s.map_features[3].stop_sign.position.x == 19.5
    )
    assert len(s.map_features[4].crosswalk.polygon) == 4
    sig = s.dynamic_map_states[60].lane_states[0]
    assert (sig.lane, sig.state, sig.stop_point.x) == (11, 6, 19.75)


def test_undecodable_record_is_corrupt(tmp_path: Path) -> None:
    path = tmp_path / "bad.tfrecord"
    good = build_scenario().SerializeToString()
    write_records(path, [good, b"\x2a\xff\xff\xff"])  # valid CRCs, truncated length-delimited field
    it = womd.iter_scenarios(path)
    assert next(it)[1].scenario_id == "roundtrip01"
    with pytest.raises(CorruptRecordError, match="not a Scenario") as err:
        next(it)
    assert err.value.offset == 16 + len(good)


def _scan(path: Path) -> list:
    return [
        (o, x if isinstance(x, bytes) else type(x).__name__ + ":" + x.reason) for o, x in scan_records(path)
    ]


def test_scan_continues_after_data_corruption(tmp_path: Path) -> None:
    offs = _offsets(PAYLOADS)
    got = _scan(_corrupt(tmp_path, offs[2] + 12 + 7))  # a byte inside record 2's payload
    assert got == [
        (offs[0], PAYLOADS[0]),
        (offs[1], PAYLOADS[1]),
        (offs[2], "CorruptRecordError:data CRC mismatch"),
        (offs[3], PAYLOADS[3]),
    ]


@pytest.mark.parametrize("where", [2, 10])
def test_scan_resynchronises_after_header_corruption(tmp_path: Path, where: int) -> None:
    offs = _offsets(PAYLOADS)
    got = _scan(_corrupt(tmp_path, offs[2] + where))
    assert got == [
        (offs[0], PAYLOADS[0]),
        (offs[1], PAYLOADS[1]),
        (offs[2], "CorruptRecordError:length CRC mismatch"),
        (offs[3], PAYLOADS[3]),
    ]


def test_scan_reports_truncation_last(tmp_path: Path) -> None:
    path = tmp_path / "t.tfrecord"
    write_records(path, PAYLOADS)
    offs = _offsets(PAYLOADS)
    path.write_bytes(path.read_bytes()[: offs[3] + 5])
    got = _scan(path)
    assert [x for _, x in got[:3]] == PAYLOADS[:3]
    assert got[3][0] == offs[3] and got[3][1].startswith("CorruptRecordError:truncated file")


def test_pure_python_fallback_reads_and_writes(tmp_path: Path, monkeypatch) -> None:
    fast = tmp_path / "fast.tfrecord"
    write_records(fast, PAYLOADS)
    monkeypatch.setattr(tfrecord, "crc32c", tfrecord.crc32c_python)  # as without google-crc32c
    slow = tmp_path / "slow.tfrecord"
    write_records(slow, PAYLOADS)
    assert slow.read_bytes() == fast.read_bytes()
    assert [p for _, p in read_records(fast)] == PAYLOADS
