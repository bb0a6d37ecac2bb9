"""Tiny Scenario protobufs built in code for the frame-extraction tests (imported by name)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dipp_til.data import schema

WOMD_DIR = Path(__file__).resolve().parents[4] / ".." / "shared" / "data" / "womd"


def add_lane(sc, lane_id: int, xy: np.ndarray, exits=(), entries=(), speed_mph: float = 22.37, **kw):
    """Append a lane map feature with polyline xy (n, 2); returns the LaneCenter message."""
    f = sc.map_features.add(id=lane_id)
    lane = f.lane
    lane.speed_limit_mph = speed_mph
    lane.type = kw.get("lane_type", 2)
    lane.interpolating = kw.get("interpolating", False)
    for x, y in xy:
        lane.polyline.add(x=float(x), y=float(y))
    lane.exit_lanes.extend(exits)
    lane.entry_lanes.extend(entries)
    return lane


def add_road(sc, feature_id: int, xy: np.ndarray, kind: str = "road_line", road_type: int = 6):
    f = sc.map_features.add(id=feature_id)
    road = getattr(f, kind)
    road.type = road_type
    for x, y in xy:
        road.polyline.add(x=float(x), y=float(y))
    return road


def add_crosswalk(sc, feature_id: int, corners: np.ndarray):
    f = sc.map_features.add(id=feature_id)
    for x, y in corners:
        f.crosswalk.polygon.add(x=float(x), y=float(y))


def line(x0: float, x1: float, y: float, step: float = 0.5) -> np.ndarray:
    """Points along y = const from x0 towards x1 at `step` m (both ends included)."""
    n = int(round(abs(x1 - x0) / step)) + 1
    return np.column_stack([np.linspace(x0, x1, n), np.full(n, y)])


def add_track(
    sc,
    xy: np.ndarray,
    heading: float | np.ndarray = 0.0,
    speed: float = 0.0,
    object_type: int = 1,
    valid: np.ndarray | None = None,
):
    """Append a track with positions xy (T, 2), constant or per-step heading, speed along the heading."""
    tr = sc.tracks.add(id=len(sc.tracks), object_type=object_type)
    heading = np.broadcast_to(np.asarray(heading, dtype=float), (len(xy),))
    valid = np.ones(len(xy), dtype=bool) if valid is None else valid
    for (x, y), h, v in zip(xy, heading, valid):
        if not v:
            tr.states.add(valid=False)
            continue
        tr.states.add(
            center_x=float(x),
            center_y=float(y),
            heading=float(h),
            velocity_x=speed * np.cos(h),
            velocity_y=speed * np.sin(h),
            length=4.5,
            width=2.0,
            height=1.6,
            valid=True,
        )
    return tr


def straight_scenario(num_steps: int = 91, speed: float = 5.0) -> schema.Scenario:
    """A 300-m straight road: lane 1 (y=0, x 0…150, 301 points) → lane 3 (x 150.5…300); lane 2 at y=4 is
    lane 1's left neighbour; lane 1 has a road-line left and road-edge right boundary. Ego drives at y=0."""
    sc = schema.Scenario(scenario_id="synthetic", sdc_track_index=0)
    t = np.arange(num_steps) * 0.1
    add_track(sc, np.column_stack([10.0 + speed * t, np.zeros(num_steps)]), 0.0, speed)
    add_track(sc, np.column_stack([30.0 + speed * t, np.full(num_steps, 4.0)]), 0.0, speed)
    l1 = add_lane(sc, 1, line(0.0, 150.0, 0.0), exits=[3])
    add_lane(sc, 2, line(0.0, 150.0, 4.0))
    add_lane(sc, 3, line(150.5, 300.0, 0.0), entries=[1])
    l1.left_neighbors.add(feature_id=2, self_start_index=0, self_end_index=300)
    add_road(sc, 10, line(0.0, 150.0, 1.75), "road_line", 6)
    add_road(sc, 11, line(0.0, 150.0, -1.75), "road_edge", 1)
    l1.left_boundaries.add(boundary_feature_id=10, lane_start_index=0, lane_end_index=300, boundary_type=6)
    l1.right_boundaries.add(boundary_feature_id=11, lane_start_index=0, lane_end_index=300, boundary_type=0)
    for _ in range(num_steps):
        sc.dynamic_map_states.add()
    return sc


def load_real(name: str):
    """First scenario of a real WOMD file, or skip when ../shared is absent."""
    path = WOMD_DIR / name
    if not path.exists():
        pytest.skip(f"{path} not available")
    from dipp_til.data.womd import read_scenarios

    return next(read_scenarios(path))


GRID = (-100.0, 0.0, 100.0, 200.0, 300.0)  # m, road coordinates and segment ends of `grid_scenario`
LANE_OFFSETS = (1.75, 5.25)  # m right of the road centre, inner then outer lane of each direction


def _grid_roads(sc) -> tuple[dict, list]:
    """Two-lane-per-direction roads along x and y at each GRID coordinate, split into segments between
    crossings. Returns lanes keyed (axis, road, direction, offset index, segment) → id, and entry lanes
    of each crossing's stop line (lane id, stop point) for the signals."""
    ids: dict = {}
    stops: list = []
    next_id = 1000
    for axis in (0, 1):  # 0: road along x at y = c; 1: along y at x = c
        for road, c in enumerate(GRID):
            for direction in (1, -1):
                for k, off in enumerate(LANE_OFFSETS):
                    for seg in range(len(GRID) - 1):
                        a, b = (GRID[seg], GRID[seg + 1]) if direction > 0 else (GRID[seg + 1], GRID[seg])
                        along = line(a + 10.0 * direction, b - 10.0 * direction, 0.0)[:, 0]
                        across = np.full(len(along), c - direction * off * (1 if axis == 0 else -1))
                        xy = np.column_stack([along, across] if axis == 0 else [across, along])
                        lid = ids[axis, road, direction, k, seg] = next_id
                        next_id += 1
                        add_lane(sc, lid, xy, speed_mph=25.0 + 5 * k)
                        if GRID[0] < b < GRID[-1]:  # the lane ends at a crossing's stop line
                            stops.append((lid, xy[-1]))
    for (axis, road, direction, k, seg), lid in ids.items():
        lane = next(f.lane for f in sc.map_features if f.id == lid)
        nxt = seg + direction if direction > 0 else seg - 1
        if 0 <= nxt < len(GRID) - 1:
            lane.exit_lanes.append(ids[axis, road, direction, k, nxt])
        prev = seg - 1 if direction > 0 else seg + 1
        if 0 <= prev < len(GRID) - 1:
            lane.entry_lanes.append(ids[axis, road, direction, k, prev])
        other = ids[axis, road, direction, 1 - k, seg]
        links = lane.right_neighbors if k == 0 else lane.left_neighbors
        n = len(lane.polyline)
        links.add(feature_id=other, self_start_index=0, self_end_index=n - 1)
        boundary = 5000 + lid
        xy = np.array([(p.x, p.y) for p in lane.polyline])
        normal = np.array([-(xy[-1, 1] - xy[0, 1]), xy[-1, 0] - xy[0, 0]]) / np.linalg.norm(xy[-1] - xy[0])
        add_road(sc, boundary, xy + 1.75 * normal, "road_line", 6 if k == 1 else 10)
        lane.left_boundaries.add(
            boundary_feature_id=boundary, lane_start_index=0, lane_end_index=n - 1, boundary_type=6
        )
        if k == 1:
            add_road(sc, boundary + 10000, xy - 1.75 * normal, "road_edge", 1)
            lane.right_boundaries.add(
                boundary_feature_id=boundary + 10000,
                lane_start_index=0,
                lane_end_index=n - 1,
                boundary_type=0,
            )
    return ids, stops


def grid_scenario(num_steps: int = 201, seed: int = 0, vehicles: int = 60, pedestrians: int = 12):
    """A 400 × 400 m town grid (5 × 5 two-way roads, 4 lanes each, 25 signalised crossings with 4
    crosswalks each) with the SDC driving along y = 100 − 1.75 and `vehicles` cars and `pedestrians`
    walkers on random straight paths; tracks enter/leave the log at random steps. For benchmarks."""
    rng = np.random.default_rng(seed)
    sc = schema.Scenario(scenario_id=f"grid{seed}", sdc_track_index=0)
    t = np.arange(num_steps) * 0.1
    add_track(sc, np.column_stack([-80.0 + 8.0 * t, np.full(num_steps, 100.0 - 1.75)]), 0.0, 8.0)
    for _ in range(vehicles):
        axis, c = int(rng.integers(2)), float(rng.choice(GRID))
        direction = int(rng.choice([1, -1]))
        off = c - direction * float(rng.choice(LANE_OFFSETS)) * (1 if axis == 0 else -1)
        v = float(rng.uniform(2.0, 15.0))
        along = rng.uniform(-90.0, 290.0) + direction * v * t
        across = np.full(num_steps, off)
        xy = np.column_stack([along, across] if axis == 0 else [across, along])
        heading = (0.0 if direction > 0 else np.pi) if axis == 0 else direction * np.pi / 2
        valid = (np.abs(along - 100.0) < 200.0) & (t >= rng.uniform(0, 10)) & (t <= rng.uniform(10, 25))
        add_track(sc, xy, heading, v, object_type=int(rng.choice([1, 1, 1, 3])), valid=valid)
    for _ in range(pedestrians):
        start = rng.uniform(-80.0, 280.0, size=2)
        angle = float(rng.uniform(-np.pi, np.pi))
        xy = start + 1.3 * t[:, None] * np.array([np.cos(angle), np.sin(angle)])
        add_track(sc, xy, angle, 1.3, object_type=2)
    ids, stops = _grid_roads(sc)
    fid = 90000
    for cx in GRID[1:-1]:
        for cy in GRID[1:-1]:
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                mx, my = cx + 9.0 * dx, cy + 9.0 * dy
                hx, hy = (2.0, 8.0) if dx else (8.0, 2.0)
                add_crosswalk(
                    sc,
                    fid,
                    np.array(
                        [[mx - hx, my - hy], [mx + hx, my - hy], [mx + hx, my + hy], [mx - hx, my + hy]]
                    ),
                )
                fid += 1
    for step in range(num_steps):
        dyn = sc.dynamic_map_states.add()
        for lid, (x, y) in stops:
            phase = (step // 150 + (lid % 2)) % 2  # alternate red (4) / green (6) every 15 s
            dyn.lane_states.add(lane=lid, state=4 if phase else 6, stop_point=schema.MapPoint(x=x, y=y))
    return sc
