"""Known-answer tests for the reference-line spline."""

import numpy as np
import pytest

from dipp_til.data.frames.spline import CubicSpline1D, spline_course


def test_straight_line_spacing_yaw_curvature():
    x = np.array([0.0, 10.0, 20.0, 35.0])
    y = 0.5 * x
    out = spline_course(x, y, 0.1)
    length = np.hypot(35.0, 17.5)
    assert len(out) == len(np.arange(0.0, length, 0.1))
    steps = np.hypot(*np.diff(out[:, :2], axis=0).T)
    np.testing.assert_allclose(steps, 0.1, atol=2e-3)  # the 1e-3 knot widening shifts knots slightly
    np.testing.assert_allclose(np.median(steps), 0.1, atol=1e-4)
    np.testing.assert_allclose(out[:, 2], np.arctan2(0.5, 1.0), atol=1e-4)
    np.testing.assert_allclose(out[:, 3], 0.0, atol=1e-4)
    np.testing.assert_allclose(out[:, 1], 0.5 * out[:, 0], atol=1e-3)


def test_circle_yaw_and_curvature():
    radius = 30.0
    phi = np.linspace(0.0, np.pi, 40)
    out = spline_course(radius * np.cos(phi), radius * np.sin(phi), 0.1)
    inner = out[50:-50]  # away from the natural (zero-curvature) end conditions
    steps = np.hypot(*np.diff(inner[:, :2], axis=0).T)
    np.testing.assert_allclose(steps, 0.1, rtol=0.01)
    ang = np.arctan2(inner[:, 1], inner[:, 0])
    np.testing.assert_allclose(np.hypot(inner[:, 0], inner[:, 1]), radius, atol=0.01)
    tangent = np.angle(np.exp(1j * (inner[:, 2] - ang - np.pi / 2)))
    np.testing.assert_allclose(tangent, 0.0, atol=3e-3)
    np.testing.assert_allclose(inner[100:-100, 3], 1.0 / radius, rtol=0.02)  # far from the free ends


def test_repeated_waypoints_are_solvable():
    x = np.array([0.0, 0.0, 0.0, 5.0, 10.0])
    out = spline_course(x, np.zeros(5), 0.1)
    assert np.isfinite(out).all() and len(out) == 100


def test_one_dimensional_spline_interpolates_knots():
    s = np.array([0.0, 1.0, 3.0, 4.0])
    sp = CubicSpline1D(s, np.array([0.0, 2.0, -1.0, 5.0]))
    np.testing.assert_allclose(sp(s[:-1]), [0.0, 2.0, -1.0])
    assert sp(s[:1], order=2)[0] == 0.0  # natural start condition
    assert abs(sp(s[-1:], order=2)[0]) < 0.05  # natural end, up to the 1e-3 knot widening
    with pytest.raises(ValueError):
        CubicSpline1D(np.array([0.0]), np.array([1.0]))
