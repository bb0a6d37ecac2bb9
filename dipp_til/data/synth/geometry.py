"""Planar polyline helpers for the synthetic map: resampling, offsets, Hermite connectors, curvature.

All points are (n, 2) float64 arrays in metres; headings in radians; spacing in metres.
"""

from __future__ import annotations

import numpy as np

SPACING = 0.5  # m, WOMD lane/road-line sampling


def wrap(theta: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-π, π)."""
    return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi


def unit(angle: float) -> np.ndarray:
    """Unit vector (2,) of heading `angle`."""
    return np.array([np.cos(angle), np.sin(angle)])


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (n,) of a polyline (n, 2), starting at 0."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, spacing: float = SPACING) -> np.ndarray:
    """Resample a polyline (n, 2) at (almost) uniform arc-length `spacing`, keeping both end points.

    The spacing is adjusted so that the segments are equal: k = ceil(length / spacing) segments.
    """
    s = arc_length(points)
    count = max(int(np.ceil(s[-1] / spacing - 1e-9)), 1)
    targets = np.linspace(0.0, s[-1], count + 1)
    return np.stack([np.interp(targets, s, points[:, 0]), np.interp(targets, s, points[:, 1])], axis=1)


def headings(points: np.ndarray) -> np.ndarray:
    """Per-point heading (n,) of successive segments; the last point repeats the last segment's."""
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


def curvature(points: np.ndarray) -> np.ndarray:
    """Unsigned curvature (n,) [1/m] from heading change per arc length, centred differences."""
    h = np.unwrap(headings(points))
    s = arc_length(points)
    if len(points) < 3:
        return np.zeros(len(points))
    return np.abs(np.gradient(h, s, edge_order=1))


def offset(points: np.ndarray, lateral: float) -> np.ndarray:
    """Offset a polyline (n, 2) by `lateral` metres to its left (negative: right)."""
    h = headings(points)
    # average neighbouring segment headings at interior points for a smooth offset
    hs = np.unwrap(h)
    mid = hs.copy()
    mid[1:-1] = 0.5 * (hs[:-2] + hs[1:-1])
    normal = np.stack([-np.sin(mid), np.cos(mid)], axis=1)
    return points + lateral * normal


def hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, spacing: float = SPACING) -> np.ndarray:
    """Cubic Hermite curve from p0 (heading h0) to p1 (heading h1), resampled at `spacing`.

    Tangent magnitudes are the chord length scaled by the turn angle, which gives near-circular arcs
    for 90° turns and straight lines for collinear end poses.
    """
    chord = float(np.linalg.norm(p1 - p0))
    turn = abs(float(wrap(h1 - h0)))
    scale = chord * (1.0 if turn < 0.1 else 0.55 + 0.45 * np.cos(turn / 2.0))
    m0, m1 = scale * unit(h0), scale * unit(h1)
    u = np.linspace(0.0, 1.0, max(int(chord / spacing * 4), 16))[:, None]
    h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
    h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
    dense = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
    return resample(dense, spacing)


def bent_centerline(
    origin: np.ndarray, angle: float, start: float, length: float, bend_at: float, bend_curv: float
) -> np.ndarray:
    """Centre line of a road arm: straight from `start` to `bend_at` m along `angle`, then a constant
    curvature `bend_curv` [1/m] arc up to `length` m. Returns a dense polyline (n, 2)."""
    s = np.arange(start, length + 1e-9, 0.25)
    if s[-1] < length:
        s = np.append(s, length)
    ds = np.diff(s, prepend=s[0])
    heading = angle + bend_curv * np.clip(s - bend_at, 0.0, None)
    step = np.stack([np.cos(heading), np.sin(heading)], axis=1) * ds[:, None]
    return origin + start * unit(angle) + np.cumsum(step, axis=0)


def rect_polygon(center: np.ndarray, angle: float, along: float, across: float) -> np.ndarray:
    """Four corners (4, 2) of a rectangle of size `along` × `across` m rotated by `angle`."""
    u, v = unit(angle), unit(angle + np.pi / 2)
    a, b = 0.5 * along, 0.5 * across
    return np.stack(
        [center - a * u - b * v, center + a * u - b * v, center + a * u + b * v, center - a * u + b * v]
    )


def project(points: np.ndarray, query: np.ndarray) -> tuple[int, float]:
    """Index of the polyline point nearest to `query` (2,) and its distance [m]."""
    d = np.linalg.norm(points - query, axis=1)
    i = int(np.argmin(d))
    return i, float(d[i])
