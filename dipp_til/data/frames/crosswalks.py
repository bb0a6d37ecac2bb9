"""Per-agent crosswalks: the first 4 (map order) intersecting the agent's 50-m forward fan.

The fan is the trapezoid (0, −5), (L, −20), (L, 20), (0, 5) in the agent frame (L = 50 m); each
crosswalk is stored as its densified polygon resampled to 100 points [x, y, heading] (world frame;
`MapData.crosswalk_polylines`). The agents of a frame are tested together: bounding boxes first, then
the exact polygon test for every fan and every crosswalk near one of them.
"""

from __future__ import annotations

import numpy as np

from dipp_til.config import DataConfig
from dipp_til.data.frames.geometry import Polygons, detection_fan, polygons_intersect_all
from dipp_til.data.frames.map_data import MapData


def crosswalks_in_fans(poses: np.ndarray, m: MapData, cfg: DataConfig) -> list[list[int]]:
    """Per pose (A, 3) the indices (map order) of the crosswalks intersecting its fan, at most
    num_crosswalks."""
    if len(poses) == 0:
        return []
    fans = np.stack([detection_fan(x, y, h, cfg.crosswalk_fan_length) for x, y, h in poses.tolist()])
    lo, hi = fans.min(axis=1)[:, None], fans.max(axis=1)[:, None]  # (A, 1, 2)
    boxes = m.crosswalk_boxes
    near = (boxes[:, 0] <= hi[..., 0]) & (boxes[:, 2] >= lo[..., 0]) & (boxes[:, 1] <= hi[..., 1])
    near &= boxes[:, 3] >= lo[..., 1]  # (A, C) bounding boxes overlap
    near &= np.array([len(p) >= 3 for p in m.crosswalk_polygons], dtype=bool)  # an area to intersect
    cols = np.flatnonzero(near.any(axis=0))
    if cols.size:
        polygons = Polygons.of([m.crosswalk_polygons[k] for k in cols])
        near[:, cols] &= polygons_intersect_all(Polygons.of(list(fans)), polygons)  # exact test
    return [np.flatnonzero(row)[: cfg.num_crosswalks].tolist() for row in near]


def crosswalks_in_fan(pose: np.ndarray, m: MapData, cfg: DataConfig) -> list[int]:
    """Indices (map order) of the crosswalks intersecting the fan at pose (3,), at most num_crosswalks."""
    return crosswalks_in_fans(np.asarray(pose)[None], m, cfg)[0]


def agents_crosswalks(poses: np.ndarray, m: MapData, cfg: DataConfig) -> np.ndarray:
    """(A, num_crosswalks, num_map_points, 3) world-frame crosswalk polylines per pose (A, 3) (zeros =
    absent)."""
    out = np.zeros((len(poses), cfg.num_crosswalks, cfg.num_map_points, 3))
    for agent, found in enumerate(crosswalks_in_fans(poses, m, cfg)):
        out[agent, : len(found)] = m.crosswalk_polylines[found]
    return out


def agent_crosswalks(pose: np.ndarray, m: MapData, cfg: DataConfig) -> np.ndarray:
    """(num_crosswalks, num_map_points, 3) world-frame crosswalk polylines for an agent (zeros = absent)."""
    return agents_crosswalks(np.asarray(pose)[None], m, cfg)[0]
