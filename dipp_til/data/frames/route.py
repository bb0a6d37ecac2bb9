"""Reference line (route) from the ego's whole logged track (upstream DIPP data_process.py, reference line).

`Route.build` does the per-scenario part once: map waypoints of the log every 10 steps, a prefix
(first entry lane if the start index < 40, then start-lane points before the start index) and a suffix
(end-lane points from the end index, plus the first exit lane if fewer than 40), subsampled [::5],
a cubic spline sampled at 0.1 m. `Route.ref_line(pose, t)` crops 20 m behind / 100 m ahead of the
pose, fills the info column (0 red-light stop within 0.2 m, 1 inside a crosswalk, else the current
lane's speed limit in m/s) and pads by repeating the last row. World frame; normalise afterwards.

Deviations (README "Deviations" 10): only valid log states are used as waypoints (upstream uses every
state; identical when the track is valid throughout, as for the SDC); consecutive identical waypoints
are merged before the spline fit (`merge_repeated`). They occur whenever the last log state is also a
10-step waypoint (9-s scenarios: the suffix starts at the last waypoint) and wherever the ego stands
still for 10 steps or more (its waypoints snap to one lane point). Upstream keeps them, and its 1e-3
knot widening turns each zero-length knot interval into a near-stop of x(s), y(s): samples bunch up
(spacing down to 5 mm instead of 0.1 m), yaw is off by up to 0.15 rad and curvature spikes (9 1/m on the
real sample), positions move by up to 0.4 m. The effect is local: it dies out within a few knots
(≈ 10 m) of the repeated waypoint. Where the ego itself stands at that point, its nearest sample (and so
the whole 1200-row crop) can move by one 0.1-m row: same curve, indices shifted by one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.frames.geometry import heading_difference, points_in_polygon
from dipp_til.data.frames.map_data import MapData
from dipp_til.data.frames.spline import spline_course
from dipp_til.types import REF_LINE_BEHIND, REF_LINE_SPACING, RefCol

RED_STATES = (1, 4, 7)  # arrow-stop, stop, flashing-stop
WAYPOINT_STRIDE = 10  # steps between log waypoints
SHORT_LANE_POINTS = 40  # threshold for adding an entry / exit lane
SUBSAMPLE = 5  # prefix / suffix point stride
WAYPOINT_NEAR = 10.0  # m, map-waypoint search looks here first (exact: falls back to the whole map)


class RouteError(ValueError):
    """The route cannot be built (no lane within the heading threshold of a waypoint, degenerate spline)."""


def map_waypoint(pose: np.ndarray, m: MapData, cfg: DataConfig) -> tuple[int, int] | None:
    """(lane id, point index) of the nearest lane point within `route_heading` degrees of pose (3,)."""
    if len(m.all_points) == 0:
        return None
    max_turn = np.radians(cfg.route_heading)
    near, d_near = m.points_near(pose, WAYPOINT_NEAR)  # usually holds the answer
    ok = heading_difference(pose[2], m.point_columns[2][near]) <= max_turn
    if ok.any():  # every point nearer than the best of `near` is in `near`; ties keep map order
        k = int(near[ok][np.argmin(d_near[ok])])
    else:
        d = np.hypot(m.all_points[:, 0] - pose[0], m.all_points[:, 1] - pose[1])
        ok = heading_difference(pose[2], m.all_points[:, 2]) <= max_turn
        if not ok.any():
            return None
        k = int(np.argmin(np.where(ok, d, np.inf)))
    return int(m.lane_ids[m.point_lane[k]]), int(m.point_index[k])


def merge_repeated(waypoints: np.ndarray) -> np.ndarray:
    """Drop each waypoint (n, ≥2) whose x, y equal the previous one's (deviation 10, see module docstring)."""
    keep = np.concatenate([[True], np.any(np.diff(waypoints[:, :2], axis=0) != 0, axis=1)])
    return waypoints[keep]


def _waypoint_or_raise(pose: np.ndarray, m: MapData, cfg: DataConfig) -> tuple[int, int]:
    wp = map_waypoint(pose, m, cfg)
    if wp is None:
        raise RouteError(f"no lane point within {cfg.route_heading}° of pose {pose.tolist()}")
    return wp


@dataclass
class Route:
    """A whole-log route sampled at 0.1 m: samples (K, 4) [x, y, yaw, curvature] in the world frame."""

    samples: np.ndarray

    @classmethod
    def build(cls, track_xyh: np.ndarray, valid: np.ndarray, m: MapData, cfg: DataConfig) -> Route:
        """From the ego's logged poses (T, 3) and validity (T,); raises RouteError."""
        steps = np.flatnonzero(valid)
        if steps.size == 0:
            raise RouteError("ego has no valid state")
        start_lane, start_idx = _waypoint_or_raise(track_xyh[steps[0]], m, cfg)
        end_lane, end_idx = _waypoint_or_raise(track_xyh[steps[-1]], m, cfg)
        path = []
        for step in steps[np.isin(steps, np.arange(0, len(valid), WAYPOINT_STRIDE))]:
            lane_id, idx = _waypoint_or_raise(track_xyh[step], m, cfg)
            path.append(m.lanes[lane_id].points[idx])
        before = []
        start = m.lanes[start_lane]
        if start_idx < SHORT_LANE_POINTS and start.entry:
            before.append(m.lanes[start.entry[0]].points)
        before.append(start.points[:start_idx])
        end = m.lanes[end_lane]
        after = [end.points[end_idx:]]
        if len(after[0]) < SHORT_LANE_POINTS and end.exit:
            after.append(m.lanes[end.exit[0]].points)
        waypoints = np.concatenate(
            [
                np.concatenate(before)[::SUBSAMPLE],
                np.array(path).reshape(-1, 3),
                np.concatenate(after)[::SUBSAMPLE],
            ]
        )
        waypoints = merge_repeated(waypoints)
        if len(waypoints) < 2:
            raise RouteError("fewer than 2 distinct route waypoints")
        samples = spline_course(waypoints[:, 0], waypoints[:, 1], REF_LINE_SPACING)
        if len(samples) == 0 or not np.isfinite(samples[:, :3]).all():
            raise RouteError("degenerate route spline")
        return cls(samples)

    def ref_line(self, pose: np.ndarray, t: int, m: MapData, cfg: DataConfig) -> np.ndarray:
        """(ref_line_len, 5) world-frame reference line around pose (3,) at step t; raises RouteError."""
        current = _waypoint_or_raise(pose, m, cfg)
        c = int(np.argmin(np.hypot(self.samples[:, 0] - pose[0], self.samples[:, 1] - pose[1])))
        lo = max(c - REF_LINE_BEHIND, 0)
        rows = self.samples[lo : lo + cfg.ref_line_len]
        info = np.full(len(rows), m.lanes[current[0]].speed_limit)
        in_crosswalk = np.zeros(len(rows), dtype=bool)
        lo, hi = rows[:, :2].min(axis=0), rows[:, :2].max(axis=0)
        for polygon, box in zip(m.crosswalk_polygons, m.crosswalk_boxes):
            if box[0] <= hi[0] and box[2] >= lo[0] and box[1] <= hi[1] and box[3] >= lo[1]:
                in_crosswalk |= points_in_polygon(rows[:, :2], polygon)
        info[in_crosswalk] = 1.0
        stops = red_stop_points(m, t)
        if len(stops):
            d = np.hypot(rows[:, None, 0] - stops[None, :, 0], rows[:, None, 1] - stops[None, :, 1])
            info[(d < cfg.red_light_radius).any(axis=1)] = 0.0
        out = np.column_stack([rows, info])
        if len(out) < cfg.ref_line_len:
            out = np.concatenate([out, np.repeat(out[-1:], cfg.ref_line_len - len(out), axis=0)])
        out[:, RefCol.CURVATURE] = np.nan_to_num(out[:, RefCol.CURVATURE], nan=0.0, posinf=0.0, neginf=0.0)
        return out


def red_stop_points(m: MapData, t: int) -> np.ndarray:
    """Stop points (k, 2) of signals in a red state (1, 4, 7) at step t."""
    if t >= len(m.signals):
        return np.zeros((0, 2))
    pts = [(sx, sy) for _, state, sx, sy in m.signals[t] if state in RED_STATES]
    return np.array(pts, dtype=np.float64).reshape(-1, 2)
