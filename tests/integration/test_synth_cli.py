"""`python -m dipp_til.data synth` end to end: sharded files, determinism, WOMD content, signals, frames."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dipp_til.data.schema import SIGNAL_ARROW_GO, SIGNAL_ARROW_STOP, SIGNAL_GO, SIGNAL_STOP
from dipp_til.data.synth import generate, main
from dipp_til.data.synth.routes import DS
from dipp_til.data.synth.signals import STOP_STATES
from dipp_til.data.womd import read_scenarios

SEED, N, PER_FILE = 7, 4, 2
KINDS = {"lane", "road_line", "road_edge", "stop_sign", "crosswalk", "speed_bump"}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    one, two = tmp_path_factory.mktemp("w1"), tmp_path_factory.mktemp("w2")
    args = [
        "--scenarios",
        str(N),
        "--seed",
        str(SEED),
        "--scenarios_per_file",
        str(PER_FILE),
        "--no-progress",
    ]
    assert main(["--out", str(one), "--workers", "1", *args]) == 0
    assert main(["--out", str(two), "--workers", "2", *args]) == 0
    return one, two


def test_sharded_and_byte_identical_across_workers(written):
    one, two = written
    names = sorted(p.name for p in one.glob("synth.tfrecord-*"))
    assert names == ["synth.tfrecord-00000-of-00002", "synth.tfrecord-00001-of-00002"]
    for name in names + ["synth_manifest.json"]:
        assert (one / name).read_bytes() == (two / name).read_bytes()
    manifest = json.loads((one / "synth_manifest.json").read_text())
    assert [e["index"] for e in manifest["entries"]] == list(range(N))


def test_different_seed_gives_different_scenarios(written):
    a = generate(SEED, 0)
    b = generate(SEED + 1, 0)
    assert a.scenario_id != b.scenario_id and not np.allclose(a.result.xy[0, 0], b.result.xy[0, 0])


@pytest.fixture(scope="module")
def scenarios(written):
    return [s for p in sorted(written[0].glob("synth.tfrecord-*")) for s in read_scenarios(p)]


def test_womd_scenario_content(scenarios):
    assert len(scenarios) == N
    for sc in scenarios:
        assert len(sc.timestamps_seconds) == 201 and sc.current_time_index == 10
        assert abs(sc.timestamps_seconds[-1] - 20.0) < 1e-6
        assert {f.WhichOneof("feature_data") for f in sc.map_features} == KINDS
        ids = {f.id for f in sc.map_features}
        lanes = {f.id: f.lane for f in sc.map_features if f.WhichOneof("feature_data") == "lane"}
        for lane in lanes.values():
            assert set(lane.exit_lanes) <= lanes.keys() and set(lane.entry_lanes) <= lanes.keys()
            assert all(
                b.boundary_feature_id in ids for b in list(lane.left_boundaries) + list(lane.right_boundaries)
            )
        assert len({lane.speed_limit_mph for lane in lanes.values()}) >= 2
        sdc = sc.tracks[sc.sdc_track_index]
        assert sdc.object_type == 1 and all(s.valid for s in sdc.states)
        types = {t.object_type for t in sc.tracks}
        assert {1, 2} <= types
        valid = np.array([[s.valid for s in t.states] for t in sc.tracks])
        assert (valid.any(axis=1) & ~valid.all(axis=1)).any()  # some agents enter or leave
        assert len(sc.tracks_to_predict) >= 1


def test_dynamic_map_states_cycle_with_stop_points(scenarios):
    seen = set()
    for sc in scenarios:
        lanes = {f.id for f in sc.map_features if f.WhichOneof("feature_data") == "lane"}
        assert len(sc.dynamic_map_states) == 201
        for dyn in sc.dynamic_map_states:
            assert len(dyn.lane_states) >= 12
            for ls in dyn.lane_states:
                assert ls.lane in lanes and 1 <= ls.state <= 6
                seen.add(ls.state)
                assert ls.stop_point.x != 0.0
    assert {SIGNAL_STOP, SIGNAL_GO} <= seen and {SIGNAL_ARROW_STOP, SIGNAL_ARROW_GO} & seen


def _route_s(route, xy: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(route.points[None, :, :] - xy[:, None, :], axis=2)
    return d.argmin(axis=1) * DS


def test_vehicles_stop_at_red_and_do_not_run_it():
    stopped, crossings = 0, 0
    for i in range(3):
        sc = generate(SEED, i)
        r = sc.result
        for k, agent in enumerate(sc.agents):
            if agent.route.signal < 0 or not r.valid[k].any():
                continue
            steps = np.nonzero(r.valid[k])[0]
            s = _route_s(agent.route, r.xy[k, steps])
            red = np.isin(sc.signal_states[steps, agent.route.signal], STOP_STATES)
            speed = np.linalg.norm(r.vel[k, steps], axis=1)
            to_line = agent.route.stop_s - s - 0.5 * agent.size[0]
            stopped += int(np.any(red & (speed < 0.3) & (to_line > -0.5) & (to_line < 4.0)))
            cross = np.nonzero((s[:-1] < agent.route.stop_s) & (s[1:] >= agent.route.stop_s))[0]
            for c in cross:
                crossings += 1
                red_for = 0
                while c - red_for >= 0 and red[c - red_for]:
                    red_for += 1
                assert red_for <= 15, f"agent {k} of scenario {i} crossed after {red_for} red steps"
    assert stopped >= 3 and crossings >= 3


def test_real_frame_pipeline_gives_13_frames_per_scenario(scenarios):
    from dipp_til.data.frames import scenario_frames

    total = skipped = 0
    for sc in scenarios[:3]:
        frames = list(scenario_frames(sc))
        good = [f for f in frames if f.arrays is not None]
        assert len(good) >= 13
        total, skipped = total + len(frames), skipped + len(frames) - len(good)
        assert good[0].arrays["ref_line"].shape == (1200, 5)
    assert skipped / total < 0.05
