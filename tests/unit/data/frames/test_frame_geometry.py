"""Known-answer tests for the frame geometry helpers."""

import numpy as np

from dipp_til.data.frames import geometry as geo


def test_wrap_angle_range_and_values():
    a = np.array([0.0, np.pi, -np.pi, 3 * np.pi, 2 * np.pi + 0.1, -2 * np.pi - 0.1, 7.0])
    w = geo.wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(w[[0, 1, 4, 5]], [0.0, -np.pi, 0.1, -0.1], atol=1e-12)


def test_wrap_angle_large_arrays_equal_np_mod_bit_for_bit():
    """The ±2π shift used from WRAP_BY_SHIFT_SIZE elements on gives np.mod's bits, sign of zero included."""
    rng = np.random.default_rng(3)
    pi, two = np.pi, 2 * np.pi
    edges = [0.0, -0.0, pi, -pi, 3 * pi, -3 * pi, 5 * pi, -5 * pi, two, -two, 4 * pi, 1e-300, -1e-300, 1e-17]
    edges += [np.nextafter(v, d) for v in (pi, -pi, 3 * pi, -3 * pi) for d in (-np.inf, np.inf)]
    edges += [1e10, -1e10, np.inf, -np.inf, np.nan, 7.0, -7.0]
    parts = [
        np.array(edges),
        rng.uniform(-two, two, 4000),  # differences of two wrapped angles: the shifted range
        rng.uniform(-30.0, 30.0, 4000),  # partly beyond it: np.mod
        pi + rng.normal(size=2000) * 1e-9,
        -pi + rng.normal(size=2000) * 1e-9,
        3 * pi + rng.normal(size=2000) * 1e-12,
        -3 * pi + rng.normal(size=2000) * 1e-12,
    ]
    theta = np.concatenate(parts)
    assert theta.size >= geo.WRAP_BY_SHIFT_SIZE
    with np.errstate(invalid="ignore"):
        expected = np.mod(theta + np.pi, 2.0 * np.pi) - np.pi
        got = geo.wrap_angle(theta)
        even = theta.size // 4 * 4
        got_2d = geo.wrap_angle(theta[:even].reshape(-1, 4))
    assert got.dtype == np.float64 and got.shape == theta.shape
    assert got.tobytes() == expected.tobytes()  # NaN payloads, -0.0 and every last bit
    assert got_2d.tobytes() == expected[:even].tobytes()


def test_heading_difference_wraps_across_pi():
    np.testing.assert_allclose(geo.heading_difference(np.pi - 0.05, -np.pi + 0.05), 0.1, atol=1e-12)
    np.testing.assert_allclose(geo.heading_difference(0.0, np.pi), np.pi, atol=1e-12)


def test_polyline_headings_duplicates_last_and_single_point_zero():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(geo.polyline_headings(xy), [0.0, np.pi / 2, -np.pi, -np.pi])
    np.testing.assert_array_equal(geo.polyline_headings(np.array([[3.0, 4.0]])), [0.0])


def test_densify_polygon_counts_and_closure():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    out = geo.densify_polygon(square)
    assert out.shape == (4 * (2 * 2 + 1), 3)  # each 2-m edge → 2·ceil(2)+1 = 5 points
    np.testing.assert_allclose(out[:5, :2], [[0, 0], [0.4, 0], [0.8, 0], [1.2, 0], [1.6, 0]], atol=1e-12)
    np.testing.assert_allclose(out[-1, :2], [0.0, 0.4], atol=1e-12)  # closing edge, end vertex dropped
    np.testing.assert_allclose(out[:4, 2], 0.0, atol=1e-12)


def test_resample_indices_rule():
    np.testing.assert_array_equal(geo.resample_indices(300, 100), np.arange(0, 300, 3))
    np.testing.assert_array_equal(geo.resample_indices(50, 100), np.repeat(np.arange(50), 2))
    idx = geo.resample_indices(7, 100)
    assert idx[0] == 0 and idx[-1] == 6 and np.all(np.diff(idx) >= 0) and len(idx) == 100
    np.testing.assert_array_equal(geo.resample_indices(0, 100), np.zeros(100, dtype=int))


def test_normalise_denormalise_round_trip():
    rng = np.random.default_rng(0)
    center, angle = np.array([1234.5, -987.25]), 2.7
    poses = np.column_stack([rng.uniform(-50, 50, (30, 2)) + center, rng.uniform(-np.pi, np.pi, 30)])
    states = np.column_stack([poses, rng.normal(size=(30, 2)), np.ones((30, 3))])
    local = geo.normalise_agents(states, center, angle)
    np.testing.assert_allclose(
        geo.denormalise_poses(local[:, :3], center, angle)[:, :2], poses[:, :2], atol=1e-9
    )
    np.testing.assert_allclose(
        geo.wrap_angle(geo.denormalise_poses(local[:, :3], center, angle)[:, 2] - poses[:, 2]),
        0.0,
        atol=1e-12,
    )
    np.testing.assert_allclose(np.linalg.norm(local[:, 3:5], axis=1), np.linalg.norm(states[:, 3:5], axis=1))
    np.testing.assert_array_equal(local[:, 5:], states[:, 5:])


def test_normalise_known_answer_and_zero_mask():
    center, angle = np.array([10.0, 5.0]), np.pi / 2
    rows = np.array([[10.0, 7.0, np.pi / 2, 1.0, 3.0], [0.0, 0.0, 0.0, 0.0, 0.0], [12.0, 0.0, 0.0, 0.0, 2.0]])
    out = geo.normalise_agents(rows, center, angle)
    np.testing.assert_allclose(out[0], [2.0, 0.0, 0.0, 3.0, -1.0], atol=1e-12)  # ahead of the ego, heading 0
    np.testing.assert_array_equal(out[1], 0.0)  # padding stays zero
    # DIPP's per-coordinate rule: a raw 0 stays 0 after the transform (y, heading, vx here)
    np.testing.assert_allclose(out[2], [-5.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_normalise_polylines_only_present_and_boundary_mask():
    lanes = np.zeros((2, 3, 17))
    lanes[0, :, 0:3] = [[11.0, 5.0, 0.0], [12.0, 5.0, 0.0], [13.0, 5.0, 0.0]]
    lanes[0, :2, 3:6] = [[11.0, 6.0, 0.0], [12.0, 6.0, 0.1]]  # left boundary only on two points
    lanes[0, :, 9] = 13.4
    out = geo.normalise_polylines(lanes, np.array([10.0, 5.0]), 0.0)
    np.testing.assert_allclose(out[0, :, 0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(out[0, :2, 3:5], [[1.0, 1.0], [2.0, 1.0]])
    np.testing.assert_array_equal(out[0, 2, 3:6], 0.0)
    np.testing.assert_array_equal(out[0, :, 9], 13.4)
    np.testing.assert_array_equal(out[1], 0.0)


def test_points_in_polygon_and_polygon_intersection():
    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    inside = geo.points_in_polygon(np.array([[1.0, 1.0], [5.0, 1.0], [2.0, -0.1], [3.9, 3.9]]), square)
    np.testing.assert_array_equal(inside, [True, False, False, True])
    assert geo.polygons_intersect(square, square + [3.0, 3.0])  # corner overlap
    assert geo.polygons_intersect(square, np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]]))  # containment
    assert geo.polygons_intersect(
        square, np.array([[-1.0, 2.0], [5.0, 2.0], [5.0, 2.5], [-1.0, 2.5]])
    )  # strip
    assert not geo.polygons_intersect(square, square + [4.5, 0.0])


def test_detection_fan_corners():
    fan = geo.detection_fan(100.0, 50.0, np.pi / 2, 50.0)
    np.testing.assert_allclose(fan, [[105.0, 50.0], [120.0, 100.0], [80.0, 100.0], [95.0, 50.0]], atol=1e-9)


def test_many_with_headings_equals_with_headings_per_line():
    from dipp_til.data.frames.geometry import many_with_headings, with_headings

    rng = np.random.default_rng(0)
    lines = [rng.normal(size=(n, 2)) for n in (5, 0, 1, 2, 7, 1, 0, 3)]
    for got, xy in zip(many_with_headings(lines), lines, strict=True):
        np.testing.assert_array_equal(got, with_headings(xy))
    assert [len(x) for x in many_with_headings([np.zeros((0, 2))])] == [0]
