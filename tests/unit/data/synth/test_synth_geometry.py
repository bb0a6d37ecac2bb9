"""Known-answer tests of the synthetic map's polyline helpers."""

from __future__ import annotations

import numpy as np
import pytest

from dipp_til.data.synth import geometry as geo


def test_resample_is_uniform_and_keeps_end_points():
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 7.3]])
    out = geo.resample(pts, 0.5)
    seg = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert np.allclose(out[0], pts[0]) and np.allclose(out[-1], pts[-1])
    assert seg.max() <= 0.5 + 1e-9 and np.allclose(np.median(seg), 17.3 / 35)  # equal arc-length steps
    assert seg.min() > 0.3  # only the chord across the corner is shorter
    assert len(out) == int(np.ceil(17.3 / 0.5)) + 1


def test_offset_of_a_straight_line_is_parallel_at_the_distance():
    line = geo.resample(np.array([[0.0, 0.0], [20.0, 0.0]]))
    left = geo.offset(line, 3.5)
    assert np.allclose(left[:, 1], 3.5) and np.allclose(left[:, 0], line[:, 0])
    assert np.allclose(geo.offset(line, -2.0)[:, 1], -2.0)


@pytest.mark.parametrize("turn", [0.0, np.pi / 2, -np.pi / 2])
def test_hermite_matches_end_poses(turn):
    p0, p1 = np.zeros(2), np.array([15.0, 15.0 * np.sign(turn)]) if turn else np.array([20.0, 0.0])
    curve = geo.hermite(p0, 0.0, p1, turn)
    h = geo.headings(curve)
    assert np.allclose(curve[0], p0) and np.allclose(curve[-1], p1)
    assert abs(h[0]) < 0.05 and abs(geo.wrap(h[-2] - turn)) < 0.05
    assert np.linalg.norm(np.diff(curve, axis=0), axis=1).max() <= 0.5 + 1e-9


def test_circle_curvature():
    theta = np.linspace(0, np.pi / 2, 400)
    arc = 20.0 * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    kappa = geo.curvature(arc)
    assert np.allclose(kappa[5:-5], 1 / 20.0, rtol=0.02)


def test_bent_centerline_turns_by_curvature_times_length():
    c = geo.bent_centerline(np.zeros(2), 0.0, 10.0, 110.0, 50.0, 1 / 200)
    h = geo.headings(c)
    assert np.allclose(c[0], [10.25, 0.0], atol=0.3)
    assert abs(h[-2] - 60.0 / 200) < 0.01 and abs(h[10]) < 1e-9
