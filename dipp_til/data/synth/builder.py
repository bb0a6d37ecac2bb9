"""Build a `RoadMap` from `LayoutParams`: arm lanes, junction connectors, lines, edges, areas, signals.

Frame: junction centre at the origin. For arm `i` the lateral coordinate w is measured to the left of
its outward direction; inbound lanes (towards the junction) lie at w > 0, outbound at w < 0 (right-hand
traffic). Lane `k = 0` is the one next to the centre line (the leftmost in the driving direction).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dipp_til.data.synth import geometry as geo
from dipp_til.data.synth.roadmap import (
    BROKEN_SINGLE_WHITE,
    EDGE_BOUNDARY,
    EDGE_MEDIAN,
    SOLID_DOUBLE_YELLOW,
    SOLID_SINGLE_WHITE,
    Area,
    Lane,
    RoadMap,
    SignalLane,
    bound,
    connect,
    make_neighbors,
)
from dipp_til.data.synth.templates import LayoutParams

SOLID_BEFORE_STOP = 15.0  # m of solid white lane divider before a stop line
SIDE_LANE_WIDTH = 3.4  # m, one lane per direction on the side street


@dataclass
class Arm:
    index: int
    stop_r: float  # m, stop line distance from the centre
    center: np.ndarray  # dense centre line (n, 2) from stop_r outward
    half_width: float  # m, centre line to outer road edge
    inbound: list[list[Lane]] = field(default_factory=list)  # [lane k][segment in driving order]
    outbound: list[list[Lane]] = field(default_factory=list)
    crosswalk: Area | None = None


@dataclass
class Movement:
    """A junction manoeuvre from arm `arm` ("left" | "straight" | "right") with its full lane route."""

    arm: int
    kind: str
    lanes: list[int]
    connector: int


@dataclass
class Scene:
    params: LayoutParams
    roadmap: RoadMap
    arms: list[Arm]
    movements: list[Movement]
    side_routes: list[list[int]]  # lane routes starting on the side street (stop-sign controlled)
    side_stop: np.ndarray  # (2,) stop line of the side street
    bump: Area


def _split_index(center: np.ndarray, start: float, at: float) -> int:
    s = geo.arc_length(center)
    return int(np.clip(np.searchsorted(s, at - start), 2, len(center) - 3))


def _build_arm(rm: RoadMap, p: LayoutParams, i: int, stop_r: float) -> Arm:
    road = p.road(i)
    center = geo.bent_centerline(np.zeros(2), p.angles[i], stop_r, p.lengths[i], p.bend_at[i], p.bend_curv[i])
    arm = Arm(i, stop_r, center, road.median / 2 + road.lanes * road.width)
    j = _split_index(center, stop_r, p.side_at if i == p.side_arm else p.split_at[i])

    def parts(w: float) -> tuple[np.ndarray, np.ndarray]:  # offset first, then split: shared end points
        off = geo.offset(center, w)
        return off[: j + 1], off[j:]

    for k in range(road.lanes):
        w = road.median / 2 + (k + 0.5) * road.width
        inb = [rm.add_lane(geo.resample(c[::-1]), road.limit_mph) for c in parts(w)[::-1]]
        out = [rm.add_lane(geo.resample(c), road.limit_mph) for c in parts(-w)]
        connect(*inb)
        connect(*out)
        arm.inbound.append(inb)
        arm.outbound.append(out)
    _arm_lines(rm, arm, road, parts)
    return arm


def _arm_lines(rm: RoadMap, arm: Arm, road, parts) -> None:
    """Lane dividers (broken white, solid near the stop line), the centre line or median edges.

    `parts(w)` gives the (near, far) halves of the centre line offset by w [m]."""
    for seg in (0, 1):
        for sign, lanes in ((1, arm.inbound), (-1, arm.outbound)):
            d = seg if sign < 0 else 1 - seg  # index of this part in the lanes' driving order
            for k in range(road.lanes - 1):
                line_pts = geo.resample(parts(sign * (road.median / 2 + (k + 1) * road.width))[seg])
                left, right = lanes[k][d], lanes[k + 1][d]
                if seg == 0 and sign > 0:  # inbound near segment: solid white before the stop line
                    cut = int(np.searchsorted(geo.arc_length(line_pts), SOLID_BEFORE_STOP))
                    solid = rm.add_line(line_pts[: cut + 1], SOLID_SINGLE_WHITE, edge=False)
                    broken = rm.add_line(line_pts[cut:], BROKEN_SINGLE_WHITE, edge=False)
                    for lane, side in ((left, "right"), (right, "left")):
                        c = geo.project(lane.points, line_pts[cut])[0]
                        bound(lane, broken, side, 0, c)
                        bound(lane, solid, side, c, None)
                else:
                    line = rm.add_line(line_pts, BROKEN_SINGLE_WHITE, edge=False)
                    bound(left, line, "right")
                    bound(right, line, "left")
                make_neighbors(left, right)
        if road.median == 0:
            yellow = rm.add_line(geo.resample(parts(0.0)[seg]), SOLID_DOUBLE_YELLOW, edge=False)
            bound(arm.inbound[0][1 - seg], yellow, "left")
            bound(arm.outbound[0][seg], yellow, "left")
    if road.median > 0:
        for sign, lanes in ((1, arm.inbound), (-1, arm.outbound)):
            edge = rm.add_line(
                geo.resample(geo.offset(arm.center, sign * road.median / 2)), EDGE_MEDIAN, edge=True
            )
            for lane in lanes[0]:
                bound(lane, edge, "left")


def _edge_pieces(p: LayoutParams, arm: Arm, sign: int, box: float) -> list[np.ndarray]:
    """Outer road edge of one arm side (sign +1: inbound side), with a gap at the side street mouth."""
    s = geo.arc_length(arm.center) + arm.stop_r
    keep = s >= box
    if arm.index == p.side_arm and sign == p.side_sign:
        gap = SIDE_LANE_WIDTH + 4.0
        spans = [(box, p.side_at - gap), (p.side_at + gap, s[-1])]
    else:
        spans = [(box, s[-1])]
    pieces = []
    for lo, hi in spans:
        part = arm.center[keep & (s >= lo) & (s <= hi)]
        pieces.append(geo.resample(geo.offset(part, sign * arm.half_width)))
    return pieces


def _edges(rm: RoadMap, p: LayoutParams, arms: list[Arm]) -> dict[tuple[int, int], list[np.ndarray]]:
    """Road edges of every arm side and the curb returns between neighbouring arms; bound outer lanes."""
    box = {a.index: a.stop_r - p.crosswalk_width - 1.5 for a in arms}
    pieces = {(a.index, sg): _edge_pieces(p, a, sg, box[a.index]) for a in arms for sg in (1, -1)}
    for (i, sg), pts in pieces.items():
        arm = arms[i]
        lanes = arm.inbound[-1] if sg > 0 else arm.outbound[-1]
        feats = [rm.add_line(x, EDGE_BOUNDARY, edge=True) for x in pts]
        for lane in lanes:
            mid = lane.points[len(lane.points) // 2]
            best = min(feats, key=lambda f, m=mid: geo.project(f.points, m)[1])
            bound(lane, best, "right")
    for i in range(4):
        a, b = pieces[(i, 1)][0], pieces[((i + 1) % 4, -1)][0]
        ha, hb = geo.headings(a)[0], geo.headings(b)[0]
        rm.add_line(geo.hermite(b[0], hb + np.pi, a[0], ha), EDGE_BOUNDARY, edge=True)
    return pieces


def _connector(rm: RoadMap, src: Lane, dst: Lane, limit: float) -> Lane:
    p0, p1 = src.points[-1], dst.points[0]
    h0, h1 = geo.headings(src.points)[-1], geo.headings(dst.points)[0]
    lane = rm.add_lane(geo.hermite(p0, h0, p1, h1), limit, interpolating=True)
    connect(src, lane)
    connect(lane, dst)
    return lane


def _junction(rm: RoadMap, p: LayoutParams, arms: list[Arm]) -> list[Movement]:
    """Left (arrow-controlled), straight and right connectors from every arm; signal lanes."""
    moves = []
    for arm in arms:
        i, n = arm.index, len(arm.inbound)
        plan = [("left", 0, (i + 3) % 4, 0), ("right", n - 1, (i + 1) % 4, -1)]
        plan += [("straight", k, (i + 2) % 4, k) for k in range(1 if n > 1 else 0, n)]  # k = 0: left only
        for kind, k, j, kk in plan:
            src, dst = arm.inbound[k], arms[j].outbound[kk]
            limit = min(p.road(i).limit_mph, p.road(j).limit_mph)
            conn = _connector(rm, src[-1], dst[0], limit)
            road = "A" if i % 2 == 0 else "B"
            if n == 1:  # single-lane road: split phasing, one phase slot per approach, ball heads
                group, arrow = road + ("_left" if i < 2 else "_through"), False
            else:  # protected left (arrow) then through + right of both approaches
                group, arrow = road + ("_left" if kind == "left" else "_through"), kind == "left"
            rm.signals.append(SignalLane(conn.id, group, arrow, conn.points[0].copy()))
            moves.append(Movement(i, kind, [x.id for x in src] + [conn.id] + [x.id for x in dst], conn.id))
    return moves


def build_scene(p: LayoutParams) -> Scene:
    """Assemble the full map of one layout."""
    from dipp_til.data.synth.side_street import build_side_street

    rm = RoadMap()
    widest = max(r.median / 2 + r.lanes * r.width for r in p.roads)
    nominal = p.angles[0] + np.arange(4) * np.pi / 2
    skew = float(np.abs(geo.wrap(np.asarray(p.angles) - nominal)).max())
    stop_r = 1.3 * widest + p.crosswalk_width + 2.5 + 15.0 * skew  # skewed arms need a larger junction
    arms = [_build_arm(rm, p, i, stop_r) for i in range(4)]
    moves = _junction(rm, p, arms)
    pieces = _edges(rm, p, arms)
    for arm in arms:
        u = arm.stop_r - 1.0 - p.crosswalk_width / 2
        poly = geo.rect_polygon(
            u * geo.unit(p.angles[arm.index]),
            p.angles[arm.index],
            p.crosswalk_width,
            2 * arm.half_width + 2.0,
        )
        arm.crosswalk = rm.add_area(poly, "crosswalk")
    side_routes, side_stop = build_side_street(rm, p, arms, pieces, moves)
    bump_arm = arms[p.bump_arm]
    idx = _split_index(bump_arm.center, bump_arm.stop_r, p.bump_at)
    heading = geo.headings(bump_arm.center)[idx]
    bump = rm.add_area(
        geo.rect_polygon(bump_arm.center[idx], heading, 0.9, 2 * bump_arm.half_width), "speed_bump"
    )
    return Scene(p, rm, arms, moves, side_routes, side_stop, bump)
