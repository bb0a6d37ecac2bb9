"""A scenario's map as numpy structures, built once per scenario (upstream DIPP data_process.py).

`MapData.from_scenario` converts the protobuf map into: lanes by id (map order) with polyline points and
headings (links read on first use), a flat concatenation of every lane point for vectorised searches
(with a grid) and the static 17-column feature rows of those points (all but the per-step
traffic-light columns; each lane's built on first use, like road-line polylines), road lines/edges,
crosswalks (polygons and their densified 100-point polylines), stop-sign lanes and per-step signal
states.

Robustness (not in upstream, which raises): lane graph links, neighbours and boundaries that name a
missing feature are ignored; map features with no oneof set are skipped.
"""

from __future__ import annotations

import functools
from collections.abc import Container, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from dipp_til.data.frames.geometry import (
    PointGrid,
    densify_polygon,
    many_with_headings,
    resample_indices,
    with_headings,
)
from dipp_til.data.frames.wire import ScenarioWire, polylines_xy
from dipp_til.types import NUM_MAP_POINTS, LaneCol

MPH_TO_MS = 1.0 / 2.237  # upstream's conversion factor
ROAD_EDGE_TYPE_OFFSET = 8  # boundary type 0 → road-edge/line type + 8
LEFT_COLUMNS = (LaneCol.LEFT_X, LaneCol.LEFT_TYPE)  # first of x, y, heading; type
RIGHT_COLUMNS = (LaneCol.RIGHT_X, LaneCol.RIGHT_TYPE)


@dataclass
class Neighbor:
    """A lane neighbour link: the neighbour lane id and the covered index range on this lane."""

    feature_id: int
    self_start: int
    self_end: int


class Lane:
    """One lane centre: id, points (n, 3) [x, y, heading]. Its links (entry / exit lane ids, left / right
    neighbours, all restricted to lanes of the map) and speed limit are read from the protobuf lane on
    first use: a frame's searches visit only the lanes around its agents. Its static feature rows are
    `MapData.lane_features`."""

    def __init__(self, lane_id: int, points: np.ndarray, raw, known: Container[int]) -> None:
        self.id, self.points = lane_id, points
        self._raw, self._known = raw, known

    def __repr__(self) -> str:
        return f"Lane(id={self.id}, points={len(self.points)})"

    @functools.cached_property
    def speed_limit(self) -> float:
        """m/s"""
        return self._raw.speed_limit_mph * MPH_TO_MS

    @functools.cached_property
    def entry(self) -> tuple[int, ...]:
        return tuple([int(i) for i in self._raw.entry_lanes if i in self._known])

    @functools.cached_property
    def exit(self) -> tuple[int, ...]:
        return tuple([int(i) for i in self._raw.exit_lanes if i in self._known])

    @functools.cached_property
    def left(self) -> list[Neighbor]:
        return self._neighbors(self._raw.left_neighbors)

    @functools.cached_property
    def right(self) -> list[Neighbor]:
        return self._neighbors(self._raw.right_neighbors)

    def _neighbors(self, items) -> list[Neighbor]:
        return [
            Neighbor(int(nb.feature_id), nb.self_start_index, nb.self_end_index)
            for nb in items
            if nb.feature_id in self._known
        ]


class _Exits(Mapping):
    """Lane id → exit lane ids, read from each lane on first use (`Lane.exit`)."""

    def __init__(self, lanes: dict[int, Lane]) -> None:
        self._lanes = lanes

    def __getitem__(self, lane_id: int) -> tuple[int, ...]:
        return self._lanes[lane_id].exit

    def __iter__(self) -> Iterator[int]:
        return iter(self._lanes)

    def __len__(self) -> int:
        return len(self._lanes)


BRUTE_FORCE_PAIRS = 60_000  # lane points × boundary points below which the nearest search is brute force
TIE_MARGIN = 1e-7  # relative distance gap below which two boundary points count as tied
NEAR_MARGIN = 1e-6  # m, slack of candidate queries (the exact distance test follows)


def _nearest_rows(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """For each point (k, ≥2) the row of `line` (m, 3) nearest to it (first on ties): (k, 3).

    Brute force for small k·m; otherwise a k-d tree's two nearest candidates decide every point whose
    nearest distance is unique (beyond a 1e-7 relative margin, far above rounding), and the near-tied
    points fall back to brute force, so the result (first index on ties) equals the brute-force argmin
    (non-finite points and lines, which the tree does not take, are brute force too).
    """
    if len(points) * len(line) <= BRUTE_FORCE_PAIRS or len(line) < 2 or not np.isfinite(line[:, :2]).all():
        return line[_argmin_sq(points, line)]
    finite = np.isfinite(points[:, :2]).all(axis=1)  # the tree takes finite points only
    index = np.zeros(len(points), dtype=np.int64)
    dist, nearest = cKDTree(line[:, :2]).query(points[finite, :2], k=2)
    index[finite] = nearest[:, 0]
    tied = ~finite
    tied[finite] = dist[:, 1] - dist[:, 0] <= TIE_MARGIN * (1.0 + dist[:, 1])
    if tied.any():
        index[tied] = _argmin_sq(points[tied], line)
    return line[index]


def _argmin_sq(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """argmin over line rows of the squared distance dx² + dy² for each point (in-place temporaries)."""
    d = np.subtract.outer(points[:, 0], line[:, 0])
    d *= d
    dy = np.subtract.outer(points[:, 1], line[:, 1])
    dy *= dy
    d += dy
    return np.argmin(d, axis=1)


class SignalStates(Sequence):
    """Per-step traffic-light states [(lane, state, stop_x, stop_y), …] in proto order, converted from the
    scenario's `dynamic_map_states` on first access of a step (a frame reads only its own step)."""

    def __init__(self, dynamic_map_states) -> None:
        self._raw = dynamic_map_states
        self._steps: dict[int, list[tuple[int, int, float, float]]] = {}

    def __len__(self) -> int:
        return len(self._raw)

    def __getitem__(self, t: int) -> list[tuple[int, int, float, float]]:
        if not isinstance(t, (int, np.integer)):
            raise TypeError(f"SignalStates takes an integer step, got {type(t).__name__}")
        t = range(len(self._raw))[t]  # IndexError and negative indices as for a list
        if t not in self._steps:
            self._steps[t] = [
                (int(s.lane), int(s.state), s.stop_point.x, s.stop_point.y) for s in self._raw[t].lane_states
            ]
        return self._steps[t]


class RoadLines(Mapping):
    """Road lines and edges by id → (polyline (m, 3) [x, y, heading], type); headings are added on first
    access of an id (only boundaries of the lanes a frame uses are read)."""

    def __init__(self, raw: dict[int, tuple[np.ndarray, int]]) -> None:
        self._raw = raw  # id → (x, y (m, 2), type)
        self._done: dict[int, tuple[np.ndarray, int]] = {}

    def __getitem__(self, feature_id: int) -> tuple[np.ndarray, int]:
        if feature_id not in self._done:
            xy, kind = self._raw[feature_id]
            self._done[feature_id] = (with_headings(xy), kind)
        return self._done[feature_id]

    def raw(self, feature_id: int) -> tuple[np.ndarray, int] | None:
        """(x, y (m, 2), type) of an id without headings, or None for an unknown id."""
        return self._raw.get(feature_id)

    def build(self, feature_ids: Iterable[int]) -> None:
        """Add the headings of the ids not accessed yet in one vectorised pass (`many_with_headings`, the
        same values as `with_headings` of each)."""
        todo = [i for i in dict.fromkeys(feature_ids) if i not in self._done and i in self._raw]
        for i, line in zip(todo, many_with_headings([self._raw[i][0] for i in todo])):
            self._done[i] = (line, self._raw[i][1])

    def __iter__(self) -> Iterator[int]:
        return iter(self._raw)

    def __len__(self) -> int:
        return len(self._raw)


class _Lookup(NamedTuple):
    """One boundary segment's rows [first, end) of the feature table, its columns and its road."""

    first: int
    end: int
    xy_col: int  # first of the nearest boundary point's x, y, heading
    type_col: int
    boundary_type: int
    road_id: int


def _boundary_lookups(
    start: int, n: int, boundaries, roads: RoadLines, cols: tuple[int, int]
) -> list[_Lookup]:
    """The `_Lookup` of each boundary segment of a lane whose n rows start at feature-table row `start`,
    in proto order (the last covering one wins).

    A boundary segment [lane_start_index, lane_end_index] covers those point indices. Type:
    boundary_type, or the referenced feature's type + 8 when boundary_type is 0 (road edges).
    """
    xy_col, type_col = cols
    found = []
    for seg in boundaries:
        road_id = seg.boundary_feature_id
        road = roads.raw(road_id)
        if road is None or len(road[0]) == 0:
            continue
        lo, hi = max(seg.lane_start_index, 0), min(seg.lane_end_index, n - 1)
        if lo > hi:
            continue
        btype = seg.boundary_type if seg.boundary_type != 0 else road[1] + ROAD_EDGE_TYPE_OFFSET
        found.append(_Lookup(start + lo, start + hi + 1, xy_col, type_col, btype, road_id))
    return found


def _fill_boundaries(table: np.ndarray, lookups: list[_Lookup], roads: RoadLines) -> None:
    """Write the nearest boundary points and the boundary types of the lookups' rows (in place).

    The nearest-point searches of one road are one `_nearest_rows` call over the lane points of all its
    segments (each point's answer is its own); the rows are then written in the lookups' order."""
    by_road: dict[int, list[int]] = {}  # road id → indices into lookups
    for k, lookup in enumerate(lookups):
        by_road.setdefault(lookup.road_id, []).append(k)
    roads.build(by_road)
    nearest: list[np.ndarray] = [np.zeros((0, 3))] * len(lookups)
    for road_id, ks in by_road.items():
        group = [lookups[k] for k in ks]
        points = np.concatenate([table[g.first : g.end, :2] for g in group])  # lane centre points
        rows = _nearest_rows(points, roads[road_id][0])
        at = 0
        for k, g in zip(ks, group):
            nearest[k] = rows[at : at + g.end - g.first]
            at += g.end - g.first
    for g, rows in zip(lookups, nearest):
        table[g.first : g.end, g.xy_col : g.xy_col + 3] = rows
        table[g.first : g.end, g.type_col] = g.boundary_type


@dataclass
class MapData:
    """Numpy view of a scenario map (see module docstring)."""

    lanes: dict[int, Lane]
    roads: RoadLines  # id → (polyline (m, 3), type)
    crosswalk_polygons: list[np.ndarray]  # (m, 2) each, map order
    crosswalk_polylines: np.ndarray  # (C, 100, 3) densified and resampled
    stop_sign_lanes: frozenset[int]
    signals: Sequence[list[tuple[int, int, float, float]]]  # per step: (lane, state, stop_x, stop_y)
    lane_ids: np.ndarray = field(init=False)  # (L,) map order
    all_points: np.ndarray = field(init=False)  # (P, 3) every lane point, lane-major
    point_columns: tuple[np.ndarray, ...] = field(init=False)  # x, y, heading (P,) each, contiguous
    point_lane: np.ndarray = field(init=False)  # (P,) index into lane_ids
    point_index: np.ndarray = field(init=False)  # (P,) index within its lane
    crosswalk_boxes: np.ndarray = field(init=False)  # (C, 4) [xmin, ymin, xmax, ymax] of each polygon
    segments: np.ndarray = field(init=False)  # (S,) index into all_points of each lane segment's start
    segment_boxes: np.ndarray = field(init=False)  # (S, 4) [xmin, ymin, xmax, ymax] of each lane segment
    _features: np.ndarray | None = field(default=None, init=False, repr=False)  # `feature_table`
    _built: set[int] = field(default_factory=set, init=False, repr=False)  # lanes with their rows built
    # (lane id, dist, threshold) → finished lane-sequence search (`lanes.cached_search`)
    search_memo: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.lane_ids = np.array(list(self.lanes), dtype=np.int64)
        pts = [lane.points for lane in self.lanes.values()]
        counts = np.array([len(p) for p in pts], dtype=np.int64)
        self.all_points = np.concatenate(pts) if pts else np.zeros((0, 3))
        # contiguous columns: gathering candidates from them is ~3× faster than from all_points' columns
        self.point_columns = tuple(np.ascontiguousarray(self.all_points[:, c]) for c in range(3))
        self.point_lane = np.repeat(np.arange(len(pts)), counts)
        starts = np.cumsum(counts) - counts
        self.point_index = np.arange(int(counts.sum())) - np.repeat(starts, counts)
        self.segments = np.flatnonzero(self.point_lane[1:] == self.point_lane[:-1])
        a, b = self.all_points[self.segments, :2], self.all_points[self.segments + 1, :2]
        self.segment_boxes = np.concatenate([np.minimum(a, b), np.maximum(a, b)], axis=1)
        boxes = [
            np.concatenate([p.min(0), p.max(0)]) if len(p) else np.full(4, np.nan)
            for p in self.crosswalk_polygons
        ]
        self.crosswalk_boxes = np.array(boxes).reshape(-1, 4)

    @functools.cached_property
    def point_grid(self) -> PointGrid:
        """Grid over the x, y of `all_points` (built on first use, for `points_near`)."""
        return PointGrid.build(self.all_points[:, :2])

    @functools.cached_property
    def lane_graph(self) -> tuple[Mapping[int, tuple[int, ...]], dict[int, int]]:
        """Exit lanes (map order) and point count of every lane id (for the lane-sequence search)."""
        return _Exits(self.lanes), {k: len(lane.points) for k, lane in self.lanes.items()}

    @functools.cached_property
    def lane_rows(self) -> dict[int, int]:
        """Lane id → row of its first point in `all_points` (and in the feature table)."""
        counts = [len(lane.points) for lane in self.lanes.values()]
        return dict(zip(self.lanes, np.cumsum([0, *counts[:-1]]).tolist()))

    def lane_features(self, lane_id: int) -> np.ndarray:
        """Static (n, 17) LaneCol rows of a lane (a view of the feature table; see `feature_table`)."""
        start = self.lane_rows[lane_id]
        return self.feature_table([lane_id])[start : start + len(self.lanes[lane_id].points)]

    def feature_table(self, lane_ids) -> np.ndarray:
        """(P, 17) static LaneCol rows of every lane point (rows as `all_points`), with the rows of
        `lane_ids` built: each lane's rows are built on first request (boundary look-ups are most of a
        map's cost, and a frame reads the lanes of its agents' sequences only); other rows are zero."""
        if self._features is None:
            self._features = np.zeros((len(self.all_points), 17))
            self._features[:, 0:3] = self.all_points
        new = [lane_id for lane_id in dict.fromkeys(lane_ids) if lane_id not in self._built]
        if new:
            self._built.update(new)
            _fill_lane_features(self._features, [(self.lane_rows[i], self.lanes[i]) for i in new], self)
        return self._features

    @functools.cached_property
    def max_segment_length(self) -> float:
        """Longest lane segment, m (0 without segments)."""
        if self.segments.size == 0:
            return 0.0
        a, b = self.all_points[self.segments, :2], self.all_points[self.segments + 1, :2]
        return float(np.hypot(*(b - a).T).max())

    def points_near(self, xy: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Lane points with hypot distance ≤ radius of xy (2+,): indices into `all_points` (ascending)
        and their distances — exactly the brute-force selection (the grid only proposes candidates)."""
        cand = np.sort(self.point_grid.candidates(xy, radius + NEAR_MARGIN))
        x, y, _ = self.point_columns
        d = np.hypot(x[cand] - xy[0], y[cand] - xy[1])
        keep = d <= radius
        return cand[keep], d[keep]

    @classmethod
    def from_scenario(cls, scenario, wire: ScenarioWire | None = None) -> MapData:
        """Build from a `dipp_til.data.schema.Scenario`; `wire`: its parts cut from its record bytes
        (`ScenarioWire`), if at hand."""
        raw_lanes, roads, crosswalks, stop_lanes = {}, {}, [], set()
        lane_bytes, road_bytes, crosswalk_bytes = {}, {}, []  # each part's `wire` bytes (or None)
        parts = wire.features if wire is not None else [None] * len(scenario.map_features)
        for feature, part in zip(scenario.map_features, parts, strict=True):
            kind = feature.WhichOneof("feature_data")
            if kind == "lane":
                raw_lanes[feature.id], lane_bytes[feature.id] = feature.lane, part
            elif kind in ("road_line", "road_edge"):
                roads[feature.id], road_bytes[feature.id] = getattr(feature, kind), part
            elif kind == "crosswalk":
                crosswalks.append(feature.crosswalk)
                crosswalk_bytes.append(part)
            elif kind == "stop_sign":
                stop_lanes.update(int(lane) for lane in feature.stop_sign.lane)
        polygons = polylines_xy(crosswalks, 1, "polygon", crosswalk_bytes)
        road_xy = polylines_xy(list(roads.values()), 2, "polyline", list(road_bytes.values()))
        roads = RoadLines({k: (xy, int(r.type)) for (k, r), xy in zip(roads.items(), road_xy)})
        points = many_with_headings(
            polylines_xy(list(raw_lanes.values()), 8, "polyline", list(lane_bytes.values()))
        )
        lanes = {lid: Lane(lid, pts, raw, raw_lanes) for (lid, raw), pts in zip(raw_lanes.items(), points)}
        polylines = [densify_polygon(p) for p in polygons]
        cw = (
            np.stack([p[resample_indices(len(p), NUM_MAP_POINTS)] for p in polylines])
            if polylines
            else (np.zeros((0, NUM_MAP_POINTS, 3)))
        )
        signals = SignalStates(scenario.dynamic_map_states)
        return cls(lanes, roads, polygons, cw, frozenset(stop_lanes), signals)

    def signal_table(self, t: int) -> dict[int, tuple[int, float, float]]:
        """Traffic-light state of each controlled lane and its entry lanes at step t.

        lane id → (state, stop_x, stop_y); later signals overwrite earlier ones (proto order).
        """
        table: dict[int, tuple[int, float, float]] = {}
        if t >= len(self.signals):
            return table
        for lane_id, state, sx, sy in self.signals[t]:
            table[lane_id] = (state, sx, sy)
            lane = self.lanes.get(lane_id)
            for entry in lane.entry if lane is not None else ():
                table[entry] = (state, sx, sy)
        return table


def _fill_lane_features(table: np.ndarray, lanes: list[tuple[int, Lane]], m: MapData) -> None:
    """Static LaneCol rows of lanes (each (first row in table, lane); centre lines already there) in
    place: boundaries, speed limit, types, flags."""
    lookups = []
    for start, lane in lanes:
        raw, n = lane._raw, len(lane.points)
        lookups += _boundary_lookups(start, n, raw.left_boundaries, m.roads, LEFT_COLUMNS)
        lookups += _boundary_lookups(start, n, raw.right_boundaries, m.roads, RIGHT_COLUMNS)
        feats = table[start : start + n]
        feats[:, LaneCol.SPEED_LIMIT] = lane.speed_limit
        feats[:, LaneCol.LANE_TYPE] = raw.type
        feats[:, LaneCol.INTERPOLATING] = float(raw.interpolating)
        feats[:, LaneCol.STOP_SIGN] = float(lane.id in m.stop_sign_lanes)
    _fill_boundaries(table, lookups, m.roads)
