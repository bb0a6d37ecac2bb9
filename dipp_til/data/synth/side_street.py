"""The stop-controlled side street (T-junction) on one arm: lanes, connectors, stop sign, edges."""

from __future__ import annotations

import numpy as np

from dipp_til.data.synth import geometry as geo
from dipp_til.data.synth.builder import SIDE_LANE_WIDTH, Arm, Movement, _connector
from dipp_til.data.synth.roadmap import EDGE_BOUNDARY, SOLID_DOUBLE_YELLOW, RoadMap, bound
from dipp_til.data.synth.templates import LayoutParams


def build_side_street(
    rm: RoadMap,
    p: LayoutParams,
    arms: list[Arm],
    pieces: dict[tuple[int, int], list[np.ndarray]],
    moves: list[Movement],
) -> tuple[list[list[int]], np.ndarray]:
    """Add the side street; returns the lane routes that start on it and its stop line point (2,)."""
    arm, sg, w = arms[p.side_arm], p.side_sign, SIDE_LANE_WIDTH
    s = geo.arc_length(arm.center) + arm.stop_r
    j = int(np.clip(np.searchsorted(s, p.side_at), 1, len(s) - 2))
    h = float(geo.headings(arm.center)[j])
    phi = h + sg * np.pi / 2  # outward direction of the side street
    start = arm.center[j] + (arm.half_width + 2.0) * geo.unit(phi)
    center = start + np.arange(0.0, p.side_length + 1e-9, 0.25)[:, None] * geo.unit(phi)
    lane_in = rm.add_lane(geo.resample(geo.offset(center, w / 2)[::-1]), p.side_limit_mph)
    lane_out = rm.add_lane(geo.resample(geo.offset(center, -w / 2)), p.side_limit_mph)
    yellow = rm.add_line(geo.resample(center), SOLID_DOUBLE_YELLOW, edge=False)
    bound(lane_in, yellow, "left")
    bound(lane_out, yellow, "left")
    edges = {}
    for side, lane in ((1, lane_in), (-1, lane_out)):
        edges[side] = geo.resample(geo.offset(center, side * w))
        bound(lane, rm.add_line(edges[side], EDGE_BOUNDARY, edge=True), "right")
    near, far = pieces[(arm.index, sg)]
    rm.add_line(geo.hermite(near[-1], h, edges[sg][0], phi), EDGE_BOUNDARY, edge=True)
    rm.add_line(geo.hermite(edges[-sg][0], phi + np.pi, far[0], h), EDGE_BOUNDARY, edge=True)
    stop = lane_in.points[-1].copy()
    rm.add_stop_sign([lane_in.id], stop + (w / 2 + 1.0) * geo.unit(phi + np.pi / 2))
    near_dir, far_dir = (arm.inbound, arm.outbound) if sg > 0 else (arm.outbound, arm.inbound)
    right_in = _connector(rm, lane_in, near_dir[-1][1], p.side_limit_mph)
    _connector(rm, lane_in, far_dir[0][1], p.side_limit_mph)
    _connector(rm, near_dir[-1][0], lane_out, p.side_limit_mph)
    _connector(rm, far_dir[0][0], lane_out, p.side_limit_mph)
    head = [lane_in.id, right_in.id]
    if sg < 0:
        return [head + [near_dir[-1][1].id]], stop
    target = near_dir[-1][1].id
    routes = [
        head + m.lanes[1:] for m in moves if m.arm == arm.index and m.lanes[1] == target and m.kind != "left"
    ]
    return routes, stop
