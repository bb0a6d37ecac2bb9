"""Synthetic map structure: lane graph, neighbours, boundaries, junction connectors, features."""

from __future__ import annotations

import numpy as np
import pytest

from dipp_til.data.synth import geometry as geo
from dipp_til.data.synth.builder import build_scene
from dipp_til.data.synth.templates import TEMPLATES, sample_layout


@pytest.fixture(scope="module", params=TEMPLATES)
def scene(request):
    return build_scene(sample_layout(np.random.default_rng(11), request.param))


def test_lane_graph_links_are_symmetric_and_continuous(scene):
    lanes = scene.roadmap.lanes
    for lane in lanes.values():
        for nxt in lane.exit:
            assert lane.id in lanes[nxt].entry
            assert np.linalg.norm(lanes[nxt].points[0] - lane.points[-1]) < 1e-6  # no gaps
        for prev in lane.entry:
            assert lane.id in lanes[prev].exit


def test_polylines_are_sampled_about_every_half_metre(scene):
    rm = scene.roadmap
    for poly in [lane.points for lane in rm.lanes.values()] + [line.points for line in rm.lines.values()]:
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        assert seg.max() < 0.51 and np.median(seg) > 0.4


def test_neighbours_and_boundaries_reference_valid_features(scene):
    rm = scene.roadmap
    lines, lanes = rm.lines, rm.lanes
    n_neighbors = 0
    for lane in lanes.values():
        n = len(lane.points)
        for b in lane.left_boundaries + lane.right_boundaries:
            assert b.feature_id in lines and 0 <= b.start <= b.end < n
            assert b.line_type == (0 if lines[b.feature_id].edge else lines[b.feature_id].line_type)
        for nb in lane.left_neighbors + lane.right_neighbors:
            n_neighbors += 1
            other = lanes[nb.feature_id]
            assert 0 <= nb.self_start <= nb.self_end < n
            assert 0 <= nb.neighbor_start <= nb.neighbor_end < len(other.points)
            assert nb.boundaries and all(b.feature_id in lines for b in nb.boundaries)
    road_lanes = [r.lanes for r in scene.params.roads]
    assert (n_neighbors > 0) == (max(road_lanes) > 1)
    outer = [lane for arm in scene.arms for lane in arm.inbound[-1] + arm.outbound[-1]]
    assert all(any(lines[b.feature_id].edge for b in lane.right_boundaries) for lane in outer)
    assert {line.line_type for line in lines.values() if not line.edge} >= {7}  # double yellow somewhere


def test_junction_has_left_straight_right_connectors_with_signals(scene):
    rm = scene.roadmap
    signalled = {s.lane_id: s for s in rm.signals}
    for arm in range(4):
        kinds = {m.kind for m in scene.movements if m.arm == arm}
        assert kinds == {"left", "straight", "right"}
    for m in scene.movements:
        conn = rm.lanes[m.connector]
        assert conn.interpolating and m.connector in signalled
        turn = geo.wrap(geo.headings(conn.points)[-2] - geo.headings(conn.points)[0])
        expected = {"left": 1.0, "straight": 0.0, "right": -1.0}[m.kind]
        assert abs(turn - expected * np.pi / 2) < np.deg2rad(40)
        assert np.allclose(signalled[m.connector].stop_point, conn.points[0])
        assert signalled[m.connector].arrow == (m.kind == "left" and scene.params.road(m.arm).lanes > 1)


def test_feature_kinds_present(scene):
    rm = scene.roadmap
    assert sum(a.kind == "crosswalk" for a in rm.areas.values()) == 4
    assert sum(a.kind == "speed_bump" for a in rm.areas.values()) == 1
    assert len(rm.stop_signs) == 1
    sign = next(iter(rm.stop_signs.values()))
    assert all(lane in rm.lanes for lane in sign.lanes)
    assert any(line.edge and line.line_type == 1 for line in rm.lines.values())
    assert len(set(rm.order)) == len(rm.order) == len(rm.lanes) + len(rm.lines) + len(rm.areas) + 1


def test_layouts_vary_and_speed_limits_differ_between_roads():
    layouts = [sample_layout(np.random.default_rng(s)) for s in range(30)]
    assert len({p.template for p in layouts}) == len(TEMPLATES)
    assert sum(p.roads[0].limit_mph != p.roads[1].limit_mph for p in layouts) >= 15
    assert len({round(p.angles[0], 3) for p in layouts}) == 30
