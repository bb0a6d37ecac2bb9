"""Internal (numpy) map model of a synthetic scene, mirroring WOMD's map features.

Ids are allocated in creation order and become `MapFeature.id`. Polylines are (n, 2) float64 arrays in
the local scene frame [m]; the global rigid transform is applied when converting to protobuf.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dipp_til.data.synth.geometry import project

# WOMD enums (map_pb2): RoadLine.RoadLineType, RoadEdge.RoadEdgeType, LaneCenter.LaneType
BROKEN_SINGLE_WHITE, SOLID_SINGLE_WHITE, SOLID_DOUBLE_YELLOW = 1, 2, 7
EDGE_BOUNDARY, EDGE_MEDIAN = 1, 2
LANE_SURFACE_STREET = 2


@dataclass
class Boundary:
    """A lane boundary segment: lane point indices [start, end] bounded by `feature_id` (WOMD type)."""

    feature_id: int
    start: int
    end: int
    line_type: int  # RoadLineType of a road line; 0 for a road edge (as WOMD)


@dataclass
class Neighbor:
    feature_id: int
    self_start: int
    self_end: int
    neighbor_start: int
    neighbor_end: int
    boundaries: list[Boundary] = field(default_factory=list)


@dataclass
class Lane:
    id: int
    points: np.ndarray  # (n, 2)
    speed_limit_mph: float
    interpolating: bool = False
    entry: list[int] = field(default_factory=list)
    exit: list[int] = field(default_factory=list)
    left_neighbors: list[Neighbor] = field(default_factory=list)
    right_neighbors: list[Neighbor] = field(default_factory=list)
    left_boundaries: list[Boundary] = field(default_factory=list)
    right_boundaries: list[Boundary] = field(default_factory=list)
    lane_type: int = LANE_SURFACE_STREET


@dataclass
class Line:
    """A road line (`edge=False`, type = RoadLineType) or road edge (`edge=True`, type = RoadEdgeType)."""

    id: int
    points: np.ndarray
    line_type: int
    edge: bool


@dataclass
class Area:
    """A crosswalk or speed bump polygon (k, 2)."""

    id: int
    polygon: np.ndarray
    kind: str  # "crosswalk" | "speed_bump"


@dataclass
class StopSignFeature:
    id: int
    lanes: list[int]
    position: np.ndarray  # (2,)


@dataclass
class SignalLane:
    """A signal-controlled connector lane: its phase group, arrow or ball head, and stop point (2,)."""

    lane_id: int
    group: str  # phase name, see signals.PHASES
    arrow: bool
    stop_point: np.ndarray


@dataclass
class RoadMap:
    lanes: dict[int, Lane] = field(default_factory=dict)
    lines: dict[int, Line] = field(default_factory=dict)
    areas: dict[int, Area] = field(default_factory=dict)
    stop_signs: dict[int, StopSignFeature] = field(default_factory=dict)
    signals: list[SignalLane] = field(default_factory=list)
    order: list[int] = field(default_factory=list)  # feature ids in creation order
    elevation: float = 0.0
    _next: int = 100

    def _new_id(self) -> int:
        self._next += 1 + int(self._next % 7 == 3)  # WOMD ids are sparse; keep a few gaps
        self.order.append(self._next)
        return self._next

    def add_lane(self, points: np.ndarray, speed_limit_mph: float, interpolating: bool = False) -> Lane:
        lane = Lane(self._new_id(), points, float(speed_limit_mph), interpolating)
        self.lanes[lane.id] = lane
        return lane

    def add_line(self, points: np.ndarray, line_type: int, edge: bool) -> Line:
        line = Line(self._new_id(), points, line_type, edge)
        self.lines[line.id] = line
        return line

    def add_area(self, polygon: np.ndarray, kind: str) -> Area:
        area = Area(self._new_id(), polygon, kind)
        self.areas[area.id] = area
        return area

    def add_stop_sign(self, lanes: list[int], position: np.ndarray) -> StopSignFeature:
        sign = StopSignFeature(self._new_id(), lanes, position)
        self.stop_signs[sign.id] = sign
        return sign


def connect(a: Lane, b: Lane) -> None:
    """Link lane `a` → lane `b` (a's exit, b's entry)."""
    if b.id not in a.exit:
        a.exit.append(b.id)
    if a.id not in b.entry:
        b.entry.append(a.id)


def bound(lane: Lane, line: Line, side: str, start: int = 0, end: int | None = None) -> Boundary:
    """Attach `line` as a left/right boundary of lane points [start, end] (end defaults to the last)."""
    end = len(lane.points) - 1 if end is None else end
    b = Boundary(line.id, start, end, 0 if line.edge else line.line_type)
    (lane.left_boundaries if side == "left" else lane.right_boundaries).append(b)
    return b


def make_neighbors(left: Lane, right: Lane) -> None:
    """Declare parallel lanes `left` (to the left of `right` in the driving direction) as neighbours.

    Index ranges cover the overlap found by projecting the end points of each lane onto the other; the
    neighbour's `boundaries` are the boundary segments the two lanes share (each in its own indices).
    """
    r0, _ = project(right.points, left.points[0])
    r1, _ = project(right.points, left.points[-1])
    l0, _ = project(left.points, right.points[0])
    l1, _ = project(left.points, right.points[-1])
    shared = {b.feature_id for b in left.right_boundaries} & {b.feature_id for b in right.left_boundaries}
    right.left_neighbors.append(
        Neighbor(left.id, r0, r1, l0, l1, [b for b in right.left_boundaries if b.feature_id in shared])
    )
    left.right_neighbors.append(
        Neighbor(right.id, l0, l1, r0, r1, [b for b in left.right_boundaries if b.feature_id in shared])
    )
