"""2-D cubic spline in chord-length arc parameter, sampled at fixed spacing with yaw and curvature.

Matches the reference-line rule of upstream DIPP data_process.py step 4: knots at the cumulative chord
length s of the waypoints; x(s) and y(s) are natural cubic splines whose interval widths are
h_i = Δs_i + 1e-3 (the 1e-3 keeps repeated waypoints solvable), evaluated at s = 0, ds, 2ds, … < s_end
with the segment found on the unshifted knots. Vectorised: one banded solve per coordinate.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_banded

KNOT_EPS = 1e-3  # m added to every knot interval


class CubicSpline1D:
    """Natural cubic spline y(s) on knots s (n,), n ≥ 2, with intervals widened by KNOT_EPS."""

    def __init__(self, s: np.ndarray, y: np.ndarray) -> None:
        s, y = np.asarray(s, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if s.shape != y.shape or s.ndim != 1 or s.size < 2:
            raise ValueError(f"need matching 1-D knots with at least 2 points, got {s.shape} and {y.shape}")
        self.s = s
        h = np.diff(s) + KNOT_EPS
        n = s.size
        # Tridiagonal system for the second-derivative coefficients c (natural end conditions).
        ab = np.zeros((3, n))
        ab[1, 0] = ab[1, -1] = 1.0
        ab[1, 1:-1] = 2.0 * (h[:-1] + h[1:])
        ab[0, 2:] = h[1:]  # super-diagonal A[i, i+1] for rows 1..n-2
        ab[2, :-2] = h[:-1]  # sub-diagonal A[i, i-1] for rows 1..n-2
        rhs = np.zeros(n)
        rhs[1:-1] = 3.0 * (y[2:] - y[1:-1]) / h[1:] - 3.0 * (y[1:-1] - y[:-2]) / h[:-1]
        c = solve_banded((1, 1), ab, rhs)
        self.a = y[:-1]
        self.b = (y[1:] - y[:-1]) / h - h * (c[1:] + 2.0 * c[:-1]) / 3.0
        self.c = c[:-1]
        self.d = (c[1:] - c[:-1]) / (3.0 * h)

    def _segment(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip(np.searchsorted(self.s, t, side="right") - 1, 0, self.s.size - 2)
        return i, t - self.s[i]

    def __call__(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        """Value (order 0), first (1) or second (2) derivative at t (k,)."""
        return self.at_segments(*self._segment(np.asarray(t, dtype=np.float64)), order)

    def at_segments(self, i: np.ndarray, dx: np.ndarray, order: int = 0) -> np.ndarray:
        """Like `__call__` for precomputed segments i (k,) and offsets dx = t − s[i] (k,)."""
        if order == 0:
            return self.a[i] + self.b[i] * dx + self.c[i] * dx**2 + self.d[i] * dx**3
        if order == 1:
            return self.b[i] + 2.0 * self.c[i] * dx + 3.0 * self.d[i] * dx**2
        if order == 2:
            return 2.0 * self.c[i] + 6.0 * self.d[i] * dx
        raise ValueError(f"order must be 0, 1 or 2, got {order}")


def chord_length(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cumulative chord length (n,) of waypoints, starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])


def spline_course(x: np.ndarray, y: np.ndarray, ds: float = 0.1) -> np.ndarray:
    """Sample a 2-D spline through waypoints (n ≥ 2) every `ds` metres of arc parameter.

    Returns (k, 4) [x m, y m, yaw rad, curvature 1/m] for s = 0, ds, … < total chord length
    (k = 0 when all waypoints coincide).
    """
    s = chord_length(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    sx, sy = CubicSpline1D(s, x), CubicSpline1D(s, y)
    t = np.arange(0.0, s[-1], ds)
    seg = sx._segment(t)  # both splines share the knots: one segment search for all six evaluations
    dx, dy = sx.at_segments(*seg, 1), sy.at_segments(*seg, 1)
    ddx, ddy = sx.at_segments(*seg, 2), sy.at_segments(*seg, 2)
    yaw = np.arctan2(dy, dx)
    with np.errstate(divide="ignore", invalid="ignore"):
        curvature = (ddy * dx - ddx * dy) / (dx**2 + dy**2) ** 1.5
    return np.column_stack([sx.at_segments(*seg), sy.at_segments(*seg), yaw, curvature])
