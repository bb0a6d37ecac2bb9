"""The two real WOMD scenarios in <repo>/../shared/data/womd parse with our schema (skip when absent)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from dipp_til.data import womd
from dipp_til.data.tfrecord import read_records

WOMD_DIR = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "womd"
FIRST = WOMD_DIR / "motion_data_one_scenario.tfrecord"
SECOND = WOMD_DIR / "womd_scenario_input.tfrecord"

pytestmark = [
    pytest.mark.womd,
    pytest.mark.skipif(not (FIRST.exists() and SECOND.exists()), reason="../shared/data/womd not available"),
]


@pytest.fixture(scope="module")
def scenarios():
    return {p.name: list(womd.read_scenarios(p)) for p in (FIRST, SECOND)}


@pytest.mark.parametrize(
    "name, sid, tracks, sdc, features",
    [(FIRST.name, "637f20cafde22ff8", 83, 82, 301), (SECOND.name, "ee519cf571686d19", 257, 256, 215)],
)
def test_known_facts(scenarios, name: str, sid: str, tracks: int, sdc: int, features: int) -> None:
    (s,) = scenarios[name]
    assert s.scenario_id == sid
    assert len(s.timestamps_seconds) == 91 and s.current_time_index == 10
    assert len(s.tracks) == tracks and all(len(tr.states) == 91 for tr in s.tracks)
    assert s.sdc_track_index == sdc
    assert s.tracks[sdc].object_type == 1 and all(st.valid for st in s.tracks[sdc].states)
    assert len(s.map_features) == features
    assert len(s.dynamic_map_states) == 91


def test_first_file_details(scenarios) -> None:
    (s,) = scenarios[FIRST.name]
    assert len(s.dynamic_map_states[0].lane_states) == 12
    kinds = Counter(m.WhichOneof("feature_data") for m in s.map_features)
    assert kinds == {"lane": 199, "road_line": 59, "road_edge": 28, "stop_sign": 8, "crosswalk": 4,
                     "speed_bump": 3}  # fmt: skip
    assert Counter(tr.object_type for tr in s.tracks) == {1: 70, 2: 10, 3: 3}
    assert [r.track_index for r in s.tracks_to_predict] == [72, 43, 42]
    lane_ids = {m.id for m in s.map_features if m.WhichOneof("feature_data") == "lane"}
    assert all(ls.lane in lane_ids for d in s.dynamic_map_states for ls in d.lane_states)
    lanes = [m.lane for m in s.map_features if m.WhichOneof("feature_data") == "lane"]
    assert any(len(ln.exit_lanes) for ln in lanes) and any(len(ln.left_neighbors) for ln in lanes)
    assert any(len(ln.right_boundaries) for ln in lanes)
    sdc = s.tracks[s.sdc_track_index].states
    assert abs(sdc[90].center_x - sdc[0].center_x) < 1.0  # the parked SDC


def test_second_file_details(scenarios) -> None:
    (s,) = scenarios[SECOND.name]
    assert all(len(d.lane_states) == 0 for d in s.dynamic_map_states)
    assert len(s.objects_of_interest) == 2 and len(s.tracks_to_predict) == 4
    assert Counter(tr.object_type for tr in s.tracks) == {1: 189, 2: 68}


def test_real_record_reserialises_to_same_length(tmp_path: Path) -> None:
    ((offset, raw),) = list(read_records(FIRST))
    assert offset == 0
    s = womd.parse_scenario(raw)
    assert s.SerializeToString() == raw  # every field of this record is in our schema
    womd.write_scenarios(tmp_path / "copy.tfrecord", [s, s])
    assert [x.scenario_id for x in womd.read_scenarios(tmp_path / "copy.tfrecord")] == [s.scenario_id] * 2
