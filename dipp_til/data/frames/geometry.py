"""Vectorised 2-D geometry for frame extraction: angles, polylines, polygons, ego-frame normalisation.

Conventions: points are (..., 2) [x, y] in metres, headings in radians, wrapped to [-π, π).
Ego-frame normalisation (upstream DIPP data_process.py): translate by −center, rotate by −angle; headings
minus angle, wrapped; velocities rotated. Entries whose raw value is exactly 0 stay 0 (per coordinate),
which is how DIPP marks padding.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# Detection fan in the agent frame (upstream DIPP data_process.py): (0,−5), (L,−20), (L,20), (0,5).
FAN_HALF_WIDTH_NEAR = 5.0  # m
FAN_HALF_WIDTH_FAR = 20.0  # m


TWO_PI = 2.0 * np.pi
WRAP_BY_SHIFT_SIZE = 1500  # elements from which `wrap_angle` shifts by ±2π instead of calling np.mod


def wrap_angle(theta: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-π, π): np.mod(θ + π, 2π) − π, bit for bit.

    np.mod costs about 12 ns per element; for large arrays a = θ + π in (−2π, 4π), which covers
    differences of two wrapped angles, is shifted by 2π instead: a − 2π is exact on [2π, 4π) (Sterbenz)
    and equals fmod there, a + 2π is np.mod's own correction on (−2π, 0). Anything else (far angles,
    inf, NaN) goes through np.mod."""
    a = np.asarray(theta, dtype=np.float64) + np.pi
    if a.size < WRAP_BY_SHIFT_SIZE:
        return np.mod(a, TWO_PI) - np.pi
    out = a - TWO_PI * (a >= TWO_PI)
    out += TWO_PI * (a < 0.0)
    far = ~((a > -TWO_PI) & (a < 2.0 * TWO_PI))
    if far.any():
        out[far] = np.mod(a[far], TWO_PI)
    out -= np.pi
    return out


def heading_difference(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Absolute angular difference in [0, π] (broadcasting)."""
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b)))


def polyline_headings(xy: np.ndarray) -> np.ndarray:
    """Per-point heading (n,) of a polyline (n, 2): wrapped atan2 of successive points.

    The last point repeats the last segment's heading; a single point gets heading 0.
    """
    n = xy.shape[0]
    if n < 2:
        return np.zeros(n)
    d = np.diff(xy, axis=0)
    h = wrap_angle(np.arctan2(d[:, 1], d[:, 0]))
    return np.append(h, h[-1])


def with_headings(xy: np.ndarray) -> np.ndarray:
    """(n, 2) → (n, 3) [x, y, heading]."""
    return np.column_stack([xy, polyline_headings(xy)]) if len(xy) else np.zeros((0, 3))


def many_with_headings(lines: list[np.ndarray]) -> list[np.ndarray]:
    """`with_headings` of many polylines (each (n, 2)) in one vectorised pass; same values."""
    counts = np.array([len(xy) for xy in lines], dtype=np.int64)
    if counts.sum() == 0:
        return [np.zeros((0, 3)) for _ in lines]
    xy = np.concatenate([xy.reshape(-1, 2) for xy in lines])
    d = np.diff(xy, axis=0)
    seg = wrap_angle(np.arctan2(d[:, 1], d[:, 0]))  # seg[k]: heading from point k to k + 1
    ends = np.cumsum(counts)  # one past each polyline's last point
    heading = np.append(seg, 0.0)
    last = ends[counts >= 2] - 1
    heading[last] = seg[last - 1]  # the last point repeats its polyline's last segment heading
    heading[ends[counts == 1] - 1] = 0.0  # a single point gets heading 0
    out = np.column_stack([xy, heading])
    return [out[a:b] for a, b in zip((ends - counts).tolist(), ends.tolist())]  # = np.split, faster


def densify_polygon(vertices: np.ndarray) -> np.ndarray:
    """Closed polygon (m, 2) → polyline (k, 3) [x, y, heading] at about 0.5 m.

    Each edge (closing edge included) of length d is split into 2·ceil(d)+1 equal segments; the end
    point of each edge is dropped (it starts the next edge).
    """
    m = vertices.shape[0]
    if m == 0:
        return np.zeros((0, 3))
    start = vertices
    end = np.roll(vertices, -1, axis=0)
    counts = (2 * np.ceil(np.linalg.norm(end - start, axis=1)) + 1).astype(np.int64)
    edge = np.repeat(np.arange(m), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    frac = (np.arange(edge.size) - first) / counts[edge]
    xy = start[edge] + frac[:, None] * (end[edge] - start[edge])
    return with_headings(xy)


@functools.lru_cache(maxsize=1024)
def resample_indices(n: int, num: int) -> np.ndarray:
    """DIPP's resampling rule: int(linspace(0, n, num, endpoint=False)) (repeats points when n < num).

    Cached per (n, num); the returned array is read-only."""
    out = np.linspace(0, n, num, endpoint=False).astype(np.int64)
    out.flags.writeable = False
    return out


GRID_CELL = 4.0  # m, cell side of `PointGrid`
GRID_MAX_CELLS = 1 << 20  # cells per axis at most (the cell grows for larger extents)
GRID_MAX_COLUMNS = 64  # a query spanning more cell columns takes every point
GRID_SLACK = 1e-9  # relative widening of a query (rounding of the cell arithmetic is ~1e-16)


@dataclass(frozen=True)
class PointGrid:
    """Points (P, 2) bucketed in square cells, for radius queries that look only at the cells around a
    query square. `keys` (F,) sorted cell keys (x cell · ny + y cell), `order` (F,) the point of each
    key. Points with a non-finite coordinate are left out: no finite radius reaches them."""

    size: int
    origin: tuple[float, float]
    cell: float
    shape: tuple[int, int]
    keys: np.ndarray
    order: np.ndarray

    @classmethod
    def build(cls, xy: np.ndarray, cell: float = GRID_CELL) -> PointGrid:
        x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])  # columns: fast reductions
        finite = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
        x, y = (x, y) if len(finite) == len(x) else (x[finite], y[finite])
        ox, oy = (float(x.min()), float(y.min())) if len(x) else (0.0, 0.0)
        sx, sy = (float(x.max()) - ox, float(y.max()) - oy) if len(x) else (0.0, 0.0)
        cell = max(cell, sx / GRID_MAX_CELLS, sy / GRID_MAX_CELLS)
        nx, ny = int(sx // cell) + 1, int(sy // cell) + 1
        keys = np.minimum(np.floor((x - ox) / cell), nx - 1).astype(np.int64) * ny
        keys += np.minimum(np.floor((y - oy) / cell), ny - 1).astype(np.int64)
        order = np.argsort(keys)
        return cls(len(xy), (ox, oy), cell, (nx, ny), keys[order], finite[order])

    def candidates(self, xy: np.ndarray, radius: float) -> np.ndarray:
        """Indices (in no particular order) of a superset of the points within the square |Δx|, |Δy| ≤
        radius of xy (2+,): the cells the square touches, widened by far more than any rounding of the
        cell arithmetic; every point when xy or radius is not finite."""
        x, y, radius = float(xy[0]), float(xy[1]), float(radius)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(radius)):
            return np.arange(self.size)
        (ox, oy), (nx, ny), cell = self.origin, self.shape, self.cell
        reach = radius + GRID_SLACK * (1.0 + abs(x) + abs(y) + abs(ox) + abs(oy) + radius)
        x0, x1 = max(math.floor((x - reach - ox) / cell), 0), min(math.floor((x + reach - ox) / cell), nx - 1)
        y0, y1 = max(math.floor((y - reach - oy) / cell), 0), min(math.floor((y + reach - oy) / cell), ny - 1)
        if x0 > x1 or y0 > y1:
            return np.zeros(0, dtype=np.int64)
        if x1 - x0 >= GRID_MAX_COLUMNS:
            return self.order
        columns = np.arange(x0, x1 + 1) * ny
        starts = np.searchsorted(self.keys, columns + y0, side="left").tolist()
        ends = np.searchsorted(self.keys, columns + y1, side="right").tolist()
        return np.concatenate([self.order[a:b] for a, b in zip(starts, ends)])


def point_segment_distance(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (k,) from a point (2,) to segments a→b (k, 2)."""
    ab = b - a
    denom = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", point - a, ab) / np.where(denom > 0, denom, 1.0)
    t = np.clip(np.where(denom > 0, t, 0.0), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(closest - point, axis=1)


@dataclass(frozen=True)
class Polygons:
    """Closed polygons of ≥ 3 vertices each as one flat vertex list (for tests of many polygons at once):
    vertices (V, 2); prev / next (V, 2) the vertex before / after each one in its own polygon (wrapping);
    starts (C,) the index of each polygon's first vertex."""

    vertices: np.ndarray
    prev: np.ndarray
    next: np.ndarray
    starts: np.ndarray

    @classmethod
    def of(cls, polygons: Sequence[np.ndarray]) -> Polygons:
        counts = np.array([len(p) for p in polygons], dtype=np.int64)
        if (counts < 3).any():
            raise ValueError("every polygon needs at least 3 vertices")
        vertices = np.concatenate(polygons) if len(polygons) else np.zeros((0, 2))
        starts = np.cumsum(counts) - counts
        index = np.arange(len(vertices))
        first, size = np.repeat(starts, counts), np.repeat(counts, counts)
        prev = np.where(index == first, index + size - 1, index - 1)
        nxt = np.where(index == first + size - 1, first, index + 1)
        return cls(vertices, vertices[prev], vertices[nxt], starts)

    def __len__(self) -> int:
        return len(self.starts)


def points_in_polygons(points: np.ndarray, polygons: Polygons) -> np.ndarray:
    """Even-odd ray-casting test of points (P, 2) against every polygon: bool (P, C)."""
    if len(points) == 0 or len(polygons) == 0:
        return np.zeros((len(points), len(polygons)), dtype=bool)
    xi, yi = polygons.vertices[:, 0], polygons.vertices[:, 1]
    xj, yj = polygons.prev[:, 0], polygons.prev[:, 1]
    px, py = points[:, 0:1], points[:, 1:2]
    crosses = (yi > py) != (yj > py)
    dy = np.where(yj - yi == 0, 1e-300, yj - yi)
    x_cross = xi + (py - yi) * (xj - xi) / dy
    hits = crosses & (px < x_cross)  # (P, V): the ray from each point crosses each edge
    return np.add.reduceat(hits, polygons.starts, axis=1, dtype=np.intp) % 2 == 1  # odd crossing count


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd ray-casting test: bool (P,) for points (P, 2) inside polygon (m, 2)."""
    if len(polygon) < 3 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    return points_in_polygons(points, Polygons.of([polygon]))[:, 0]


def _orientation(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (
        r[..., 0] - p[..., 0]
    )


def segments_intersect(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Closed-segment intersection test between every segment of A (n, 2) and of B (m, 2): bool (n, m).

    Collinear overlapping segments are not detected (irrelevant for area-polygon tests, which also
    test vertex containment).
    """
    a0, a1 = a0[:, None], a1[:, None]
    b0, b1 = b0[None], b1[None]
    d1 = _orientation(b0, b1, a0)
    d2 = _orientation(b0, b1, a1)
    d3 = _orientation(a0, a1, b0)
    d4 = _orientation(a0, a1, b1)
    return (d1 * d2 <= 0) & (d3 * d4 <= 0) & ~((d1 == 0) & (d2 == 0))


def polygons_intersect_all(p: Polygons, q: Polygons) -> np.ndarray:
    """(len(p), len(q)) bool: the closed polygons share a point (a vertex of one inside the other, or
    crossing edges), for every pair at once."""
    if len(p) == 0 or len(q) == 0:
        return np.zeros((len(p), len(q)), dtype=bool)
    q_in_p = np.logical_or.reduceat(points_in_polygons(q.vertices, p), q.starts, axis=0)  # (Cq, Cp)
    p_in_q = np.logical_or.reduceat(points_in_polygons(p.vertices, q), p.starts, axis=0)  # (Cp, Cq)
    edges = segments_intersect(p.vertices, p.next, q.vertices, q.next)  # (Vp, Vq)
    edges = np.logical_or.reduceat(np.logical_or.reduceat(edges, p.starts, axis=0), q.starts, axis=1)
    return q_in_p.T | p_in_q | edges


def polygons_intersect(p: np.ndarray, q: np.ndarray) -> bool:
    """True if the closed polygons p (n, 2) and q (m, 2) share any point (edge crossing or containment)."""
    if len(p) < 3 or len(q) < 3:
        return False
    return bool(polygons_intersect_all(Polygons.of([p]), Polygons.of([q]))[0, 0])


def detection_fan(x: float, y: float, heading: float, length: float) -> np.ndarray:
    """The forward trapezoid (4, 2) in world coordinates for an agent pose."""
    local = np.array(
        [
            [0.0, -FAN_HALF_WIDTH_NEAR],
            [length, -FAN_HALF_WIDTH_FAR],
            [length, FAN_HALF_WIDTH_FAR],
            [0.0, FAN_HALF_WIDTH_NEAR],
        ]
    )
    return to_world_xy(local, np.array([x, y]), heading)


def rotation(angle: float) -> np.ndarray:
    """2x2 matrix R(angle) (counter-clockwise)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def to_ego_xy(xy: np.ndarray, center: np.ndarray, angle: float) -> np.ndarray:
    """World points (..., 2) → ego frame: R(−angle)·(xy − center) (one (N, 2) × (2, 2) product)."""
    moved = np.asarray(xy, dtype=np.float64) - center
    return (moved.reshape(-1, 2) @ rotation(angle)).reshape(moved.shape)


def to_world_xy(xy: np.ndarray, center: np.ndarray, angle: float) -> np.ndarray:
    """Ego-frame points (..., 2) → world: R(angle)·xy + center (inverse of `to_ego_xy`)."""
    return np.asarray(xy, dtype=np.float64) @ rotation(angle).T + center


def _masked_xy(xy: np.ndarray, center: np.ndarray, angle: float) -> np.ndarray:
    """`to_ego_xy` with each coordinate whose raw value is 0 kept 0. The element-wise steps run on the x
    and y planes (one long loop each): numpy iterates an innermost axis of 2 element pair by pair."""
    xy = np.asarray(xy, dtype=np.float64)
    moved = np.empty(xy.shape)
    np.subtract(xy[..., 0], center[0], out=moved[..., 0])
    np.subtract(xy[..., 1], center[1], out=moved[..., 1])
    moved = (moved.reshape(-1, 2) @ rotation(angle)).reshape(xy.shape)
    np.copyto(moved[..., 0], 0.0, where=xy[..., 0] == 0)
    np.copyto(moved[..., 1], 0.0, where=xy[..., 1] == 0)
    return moved


def _masked_heading(h: np.ndarray, angle: float) -> np.ndarray:
    return np.where(h == 0, 0.0, wrap_angle(h - angle))


def normalise_agents(states: np.ndarray, center: np.ndarray, angle: float) -> np.ndarray:
    """Agent rows (..., ≥5) [x, y, heading, vx, vy, ...] → ego frame (copy; other columns untouched)."""
    out = np.array(states, dtype=np.float64)
    out[..., 0:2] = _masked_xy(states[..., 0:2], center, angle)
    out[..., 2] = _masked_heading(states[..., 2], angle)
    v = np.asarray(states[..., 3:5], dtype=np.float64)
    out[..., 3:5] = np.where(v == 0, 0.0, v @ rotation(angle))
    return out


def normalise_polylines(lines: np.ndarray, center: np.ndarray, angle: float, dtype=np.float64) -> np.ndarray:
    """Map polylines (..., P, F) with F = 17 (lanes) or 3 (crosswalks) → ego frame (a new array of `dtype`;
    the arithmetic is float64 either way).

    Only polylines whose first point has x ≠ 0 are transformed. Centre-line xy keep exact zeros and
    their heading is always shifted; boundary xy (cols 3–4, 6–7) and headings (5, 8) keep zeros.
    Only the transformed columns of the transformed polylines are read and written again.
    """
    lines = np.asarray(lines, dtype=np.float64)
    out = np.array(lines, dtype=dtype)
    num_points, width = lines.shape[-2:]
    flat = lines.reshape(-1, num_points, width)
    present = np.flatnonzero(flat[:, 0, 0] != 0)
    if present.size == 0:
        return out
    groups = 3 if width > 3 else 1  # [x, y, heading] of the centre line (and of the two boundaries)
    sel = flat[present, :, : 3 * groups].reshape(-1, 3)  # every [x, y, heading] triple, a copy
    heading = sel[:, 2]
    turned = wrap_angle(heading - angle)
    if groups > 1:  # boundary headings keep zeros
        boundary = np.arange(len(sel)) % groups != 0
        np.copyto(turned, 0.0, where=boundary & (heading == 0))
    moved = _masked_xy(sel[:, :2], center, angle)
    sel[:, 0], sel[:, 1], sel[:, 2] = moved[:, 0], moved[:, 1], turned  # plane by plane (see _masked_xy)
    out.reshape(-1, num_points, width)[present, :, : 3 * groups] = sel.reshape(len(present), num_points, -1)
    return out


def normalise_ref_line(ref: np.ndarray, center: np.ndarray, angle: float) -> np.ndarray:
    """Reference line (R, 5) → ego frame: xy rotated, yaw shifted and wrapped; curvature, info kept."""
    out = np.array(ref, dtype=np.float64)
    out[:, 0:2] = to_ego_xy(ref[:, 0:2], center, angle)
    out[:, 2] = wrap_angle(ref[:, 2] - angle)
    return out


def denormalise_poses(xyh: np.ndarray, center: np.ndarray, angle: float) -> np.ndarray:
    """Ego-frame poses (..., 3) [x, y, heading] → world (inverse of the normalisation, no masking)."""
    out = np.array(xyh, dtype=np.float64)
    out[..., 0:2] = to_world_xy(xyh[..., 0:2], center, angle)
    out[..., 2] = wrap_angle(xyh[..., 2] + angle)
    return out
