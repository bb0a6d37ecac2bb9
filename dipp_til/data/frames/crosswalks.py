"""Per-agent crosswalks: the first 4 (map order) intersecting the agent's 50-m forward fan.

The fan is the trapezoid (0, −5), (L, −20), (L, 20), (0, 5) in the agent frame (L = 50 m); each
crosswalk is stored as its densified polygon resampled to 100 points [x, y, heading] (world frame;
`MapData.crosswalk_polylines`).
"""

from __future__ import annotations

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.frames.geometry import detection_fan, polygons_intersect
from dipp_til.data.frames.map_data import MapData


def crosswalks_in_fan(pose: np.ndarray, m: MapData, cfg: DataConfig) -> list[int]:
    """Indices (map order) of the crosswalks intersecting the fan at pose (3,), at most num_crosswalks."""
    fan = detection_fan(pose[0], pose[1], pose[2], cfg.crosswalk_fan_length)
    lo, hi = fan.min(axis=0), fan.max(axis=0)
    boxes = m.crosswalk_boxes
    near = (boxes[:, 0] <= hi[0]) & (boxes[:, 2] >= lo[0]) & (boxes[:, 1] <= hi[1]) & (boxes[:, 3] >= lo[1])
    found: list[int] = []
    for k in np.flatnonzero(near):  # bounding boxes overlap: exact polygon test
        if len(found) >= cfg.num_crosswalks:
            break
        if polygons_intersect(fan, m.crosswalk_polygons[k]):
            found.append(int(k))
    return found


def agent_crosswalks(pose: np.ndarray, m: MapData, cfg: DataConfig) -> np.ndarray:
    """(num_crosswalks, num_map_points, 3) world-frame crosswalk polylines for an agent (zeros = absent)."""
    out = np.zeros((cfg.num_crosswalks, cfg.num_map_points, 3))
    for slot, k in enumerate(crosswalks_in_fan(pose, m, cfg)):
        out[slot] = m.crosswalk_polylines[k]
    return out
