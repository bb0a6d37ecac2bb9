"""Parity with upstream DIPP's frames on real WOMD (../shared/data/dipp_reference; skipped when absent).

Ours: `python -m dipp_til.data process --ego sdc` (`process.main`) on ../shared/data/womd.
Upstream emulation: the same extraction with our two upstream bug fixes undone (`upstream_rules`:
headings compared with upstream's single fold of |a − b|, repeated route waypoints kept). The emulation
must equal the reference on every array, slot and row: that proves the deviations explain every
difference. Ours must equal the reference everywhere except exactly where a documented deviation
(README "Deviations") changes the frame:
- lane headings modulo 2π → the `map_lanes` slots of agents whose logged heading at t lies outside
  [−π, π] and whose lanes upstream's fold changes;
- repeated route waypoints merged (10) → the `ref_line` rows the merge changes, only in frames whose
  route has repeated waypoints;
- invalid log states are zero → `gt_future_states` steps flagged invalid in the log.
Tolerances: ego, neighbors, map_lanes, map_crosswalks 1e-3; gt 1e-3 where the log state is
valid; ref_line x, y 0.05 m and info identical.

Other scenarios: set DIPP_PARITY_WOMD (TFRecord folder) and DIPP_PARITY_REF (upstream frames) to run the
same comparison on them; the fixture-specific known-answer test then skips.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from dipp_til.config import DataConfig
from dipp_til.data import process
from dipp_til.data.frames import route as route_mod
from dipp_til.data.frames import scenario_frames
from dipp_til.data.frames.agents import Tracks, select_neighbors
from dipp_til.data.frames.map_data import MapData
from dipp_til.data.womd import read_scenarios
from tests.unit.data.frames.upstream_rules import upstream_rules

pytestmark = pytest.mark.womd
SHARED = Path(__file__).resolve().parents[4] / ".." / "shared" / "data"
WOMD = Path(os.environ.get("DIPP_PARITY_WOMD", SHARED / "womd"))
REF = Path(os.environ.get("DIPP_PARITY_REF", SHARED / "dipp_reference"))
DEFAULT_DATA = "DIPP_PARITY_WOMD" not in os.environ and "DIPP_PARITY_REF" not in os.environ
CFG = DataConfig()
TOL = 1e-3
REF_XY_TOL = 0.05
KEYS = ("ego", "neighbors", "map_lanes", "map_crosswalks", "ref_line", "gt_future_states")


def _extract(scenarios, **rules) -> dict[str, dict[str, np.ndarray]]:
    with upstream_rules(**rules):
        return {
            fr.frame_id: fr.arrays
            for sc in scenarios
            for fr in scenario_frames(sc, CFG, "sdc")
            if fr.arrays is not None
        }


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    if not REF.is_dir() or not any(REF.glob("*.npz")) or not any(WOMD.glob("*.tfrecord")):
        pytest.skip(f"parity data not available ({WOMD}, {REF})")
    out = tmp_path_factory.mktemp("parity") / "frames"
    argv = ["--load_path", str(WOMD), "--save_path", str(out), "--ego", "sdc", "--workers", "1"]
    assert process.main(argv) == 0
    refs = {p.stem: dict(np.load(p)) for p in sorted(REF.glob("*.npz"))}
    ours = {k: dict(np.load(out / f"{k}.npz")) for k in refs}
    scenarios = [sc for path in sorted(WOMD.glob("*.tfrecord")) for sc in read_scenarios(path)]
    validity = {}  # frame id → (11, 50) log validity of the GT rows (ego, then neighbours in slot order)
    for sc in scenarios:
        tracks = Tracks.from_scenario(sc)
        ego = sc.sdc_track_index
        for t in range(CFG.first_step, tracks.num_steps - CFG.future_len, CFG.stride):
            agents = np.concatenate([[ego], select_neighbors(tracks, ego, t, CFG.num_neighbors)])
            v = np.zeros((1 + CFG.num_neighbors, CFG.future_len), dtype=bool)
            v[: len(agents)] = tracks.valid[agents, t + 1 : t + 1 + CFG.future_len]
            validity[f"{sc.scenario_id}_{t}"] = v
    return {
        "out": out,
        "ref": refs,
        "ours": ours,
        "upstream": _extract(scenarios),
        "heading_only": _extract(scenarios, repeated_waypoints=False),
        "merge_only": _extract(scenarios, headings=False),
        "scenarios": {sc.scenario_id: sc for sc in scenarios},
        "validity": validity,
    }


def slot_mismatch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Agent slots (leading axis) where two per-agent arrays differ by more than TOL."""
    d = np.abs(a.astype(np.float64) - b.astype(np.float64)).reshape(len(a), -1).max(axis=1)
    return np.flatnonzero(d > TOL)


def ref_rows_mismatch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ref_line rows whose x, y differ by more than 5 cm or whose info differs."""
    a, b = a.astype(np.float64), b.astype(np.float64)
    far = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]) > REF_XY_TOL
    return np.flatnonzero(far | (a[:, 4] != b[:, 4]))


def gt_mismatch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(agent, step) pairs (k, 2) where the GT rows differ by more than TOL."""
    return np.argwhere(np.abs(a.astype(np.float64) - b.astype(np.float64)).max(axis=-1) > TOL)


def test_every_reference_frame_is_written(data):
    assert sorted(data["ours"]) == sorted(data["ref"]) == sorted(data["upstream"])


def test_upstream_emulation_equals_reference_everywhere(data):
    """With our two fixes undone, every array equals upstream's (gt: every log-valid step)."""
    for fid, ref in data["ref"].items():
        emu = data["upstream"][fid]
        for key in ("ego", "neighbors", "map_lanes", "map_crosswalks"):
            assert slot_mismatch(emu[key], ref[key]).size == 0, (fid, key)
        assert ref_rows_mismatch(emu["ref_line"], ref["ref_line"]).size == 0, fid
        bad = gt_mismatch(emu["gt_future_states"], ref["gt_future_states"])
        assert data["validity"][fid][tuple(bad.T)].sum() == 0, fid


def test_ours_equals_reference_except_where_a_deviation_changes_the_frame(data):
    for fid, ref in data["ref"].items():
        ours = data["ours"][fid]
        for key in ("ego", "neighbors", "map_crosswalks"):
            assert slot_mismatch(ours[key], ref[key]).size == 0, (fid, key)
        # map_lanes: exactly the slots that upstream's heading fold changes, each an agent whose
        # logged heading at t is outside [−π, π]
        lane_slots = slot_mismatch(ours["map_lanes"], ref["map_lanes"])
        by_heading = slot_mismatch(ours["map_lanes"], data["heading_only"][fid]["map_lanes"])
        np.testing.assert_array_equal(lane_slots, by_heading, err_msg=fid)
        if lane_slots.size:
            assert np.all(np.abs(_raw_headings(data, fid)[lane_slots]) > np.pi), fid
        # ref_line: exactly the rows the repeated-waypoint merge changes
        rows = ref_rows_mismatch(ours["ref_line"], ref["ref_line"])
        by_merge = ref_rows_mismatch(ours["ref_line"], data["merge_only"][fid]["ref_line"])
        np.testing.assert_array_equal(rows, by_merge, err_msg=fid)
        if rows.size:
            assert _has_repeated_waypoints(data, fid), fid
        # gt: only log-invalid steps differ, and ours is zero there
        bad = gt_mismatch(ours["gt_future_states"], ref["gt_future_states"])
        assert not data["validity"][fid][tuple(bad.T)].any(), fid
        invalid = ~data["validity"][fid]
        assert np.all(ours["gt_future_states"][invalid] == 0), fid


def _raw_headings(data, fid: str) -> np.ndarray:
    """Logged heading at t of the agent in each map slot (ego first), NaN for empty slots."""
    sid, t = fid.rsplit("_", 1)
    t = int(t)
    tracks = Tracks.from_scenario(data["scenarios"][sid])
    ego = data["scenarios"][sid].sdc_track_index
    agents = np.concatenate([[ego], select_neighbors(tracks, ego, t, CFG.num_neighbors)])
    out = np.full(1 + CFG.num_neighbors, np.nan)
    out[: len(agents)] = tracks.states[agents, t, 2]
    return out


def _has_repeated_waypoints(data, fid: str) -> bool:
    """Whether the route of this frame's scenario has consecutive identical waypoints (before merging)."""
    seen = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(route_mod, "merge_repeated", lambda w: seen.append(w.copy()) or w)
        sc = data["scenarios"][fid.rsplit("_", 1)[0]]
        tracks = Tracks.from_scenario(sc)
        ego = sc.sdc_track_index
        route_mod.Route.build(tracks.states[ego, :, :3], tracks.valid[ego], MapData.from_scenario(sc), CFG)
    return bool(np.any(np.all(np.diff(seen[0][:, :2], axis=0) == 0, axis=1)))


def test_known_deviation_rows_of_the_two_samples(data):
    """Known answer on ../shared's two samples (which slots / rows each deviation changes)."""
    if not DEFAULT_DATA:
        pytest.skip("known answer of the two repository samples only")
    lanes = {
        fid: slot_mismatch(data["ours"][fid]["map_lanes"], r["map_lanes"]).tolist()
        for fid, r in data["ref"].items()
    }
    assert lanes == {
        "637f20cafde22ff8_20": [],
        "637f20cafde22ff8_30": [],
        "637f20cafde22ff8_40": [],
        "ee519cf571686d19_20": [7],
        "ee519cf571686d19_30": [3],
        "ee519cf571686d19_40": [2, 10],
    }
    for fid, r in data["ref"].items():
        rows = ref_rows_mismatch(data["ours"][fid]["ref_line"], r["ref_line"])
        if fid.startswith("637f"):
            # parked SDC: all its waypoints snap to one lane point, which is where the ego stands; the
            # ego's nearest sample moves by one, so up to the route's end (row 766; the padding repeats
            # the last sample) rows differ by one 0.1-m step, except where that is within 5 cm anyway
            assert rows.size == 754 and rows.max() == 766, (fid, rows.size)
            # compared one row later, they agree except within 4.5 m of the repeated waypoint (row 200)
            shifted = _shifted_rows_mismatch(data["ours"][fid], r)
            assert shifted.size and shifted.min() >= 175 and shifted.max() <= 241, (fid, shifted)
        else:
            # moving SDC, 9-s log: the last waypoint repeats as the suffix's first; one 8-m stretch
            # 10–24 m ahead, just before the route's end (3 m further)
            assert rows.size == 68 and rows.max() - rows.min() < 80 and rows.min() > 290, (fid, rows)


def _shifted_rows_mismatch(ours: dict, ref: dict) -> np.ndarray:
    """Rows k where our row k is more than 5 cm from upstream's row k + 1 (upstream one sample earlier)."""
    a, b = ours["ref_line"][:-1, :2].astype(np.float64), ref["ref_line"][1:, :2].astype(np.float64)
    return np.flatnonzero(np.hypot(*(a - b).T) > REF_XY_TOL)


def test_processing_output_is_byte_identical_whatever_workers(data, tmp_path):
    out2 = tmp_path / "w2"
    argv = ["--load_path", str(WOMD), "--save_path", str(out2), "--ego", "sdc", "--workers", "2"]
    assert process.main(argv) == 0
    names = sorted(p.name for p in data["out"].glob("*.npz"))
    assert names == sorted(p.name for p in out2.glob("*.npz")) and names
    for name in names:
        assert (data["out"] / name).read_bytes() == (out2 / name).read_bytes(), name


def test_our_frames_have_upstream_keys_shapes_and_dtypes(data):
    """What upstream's loader reads (np.load, the six keys): same keys, shapes and dtypes as its files."""
    for fid, ref in data["ref"].items():
        with np.load(data["out"] / f"{fid}.npz") as ours:
            assert sorted(ours.files) == sorted(ref) == sorted(KEYS)
            for key in KEYS:
                assert ours[key].shape == ref[key].shape and ours[key].dtype == ref[key].dtype == np.float32
