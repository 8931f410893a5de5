"""Line forms: canonical, closest representation, through points, Hough ↔ normalized, rotations."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from evtau.geometry.lines import (
    canonical,
    closest_representation,
    hough_from_normalized,
    line_from_points,
    line_through_rotation,
    normalized_from_hough,
    point_line_distance,
    theta_difference,
)

angles = st.floats(-20.0, 20.0, allow_nan=False)
offsets = st.floats(-5.0, 5.0, allow_nan=False)


def same_line(a, b, tol=1e-9):
    a, b = canonical(a), canonical(b)
    d = theta_difference(a, b)
    c = closest_representation(a, b)
    return abs(d) < tol and abs(c[1] - b[1]) < tol


@given(angles, offsets)
def test_canonical_is_same_line_in_range(theta, rho):
    c = canonical(np.array([theta, rho]))
    assert 0.0 <= c[0] < np.pi
    # a point on the original line lies on the canonical one
    p = np.array([rho * np.cos(theta), rho * np.sin(theta)]) + 3.0 * np.array(
        [-np.sin(theta), np.cos(theta)]
    )
    assert abs(point_line_distance(p, c)) < 1e-9


@given(angles, offsets, angles)
def test_closest_representation_is_within_half_pi(theta, rho, ref_theta):
    c = closest_representation(np.array([theta, rho]), np.array([ref_theta, 0.0]))
    assert -np.pi / 2 - 1e-12 <= c[0] - ref_theta < np.pi / 2 + 1e-12
    p = np.array([rho * np.cos(theta), rho * np.sin(theta)])
    assert abs(point_line_distance(p, c)) < 1e-9


def test_theta_difference_is_circular_across_zero():
    a = np.array([np.pi - 0.01, 0.5])
    b = np.array([0.01, -0.5])  # the same family near θ = 0 ≡ π with ρ flipped
    assert theta_difference(a, b) == pytest.approx(-0.02)
    assert closest_representation(a, b)[1] == pytest.approx(-0.5)


def test_line_from_points():
    l = line_from_points(np.array([1.0, 0.0]), np.array([1.0, 5.0]))
    np.testing.assert_allclose(l, [0.0, 1.0], atol=1e-12)
    l = line_from_points(np.array([0.0, 2.0]), np.array([3.0, 2.0]))
    np.testing.assert_allclose(l, [np.pi / 2, 2.0], atol=1e-12)
    with pytest.raises(ValueError, match="coincide"):
        line_from_points(np.zeros(2), np.zeros(2))


@given(
    st.floats(0.0, np.pi - 1e-6), st.floats(-200.0, 200.0), st.floats(50, 500), st.floats(50, 500)
)
def test_hough_normalized_round_trip(theta, rho_px, fx, fy):
    l = np.array([theta, rho_px])
    n = normalized_from_hough(l, fx, fy)
    assert same_line(hough_from_normalized(n, fx, fy), l, tol=1e-7)


def test_hough_normalized_maps_points():
    fx, fy = 220.0, 250.0
    l_px = np.array([0.7, 40.0])
    # a pixel-centred point on the line, and the same point normalized
    p = l_px[1] * np.array([np.cos(0.7), np.sin(0.7)]) + 17.0 * np.array(
        [-np.sin(0.7), np.cos(0.7)]
    )
    x = p / np.array([fx, fy])
    assert abs(point_line_distance(x, normalized_from_hough(l_px, fx, fy))) < 1e-12


def test_line_through_rotation_maps_points():
    rng = np.random.default_rng(0)
    from evtau.geometry.frames import matrix_from_axis_angle

    for _ in range(50):
        R = matrix_from_axis_angle(rng.normal(size=3) * 0.3)
        l = np.array([rng.uniform(0, np.pi), rng.uniform(-1, 1)])
        p = l[1] * np.array([np.cos(l[0]), np.sin(l[0])]) + rng.uniform(-1, 1) * np.array(
            [-np.sin(l[0]), np.cos(l[0])]
        )
        q = R @ np.array([*p, 1.0])
        assert abs(point_line_distance(q[:2] / q[2], line_through_rotation(l, R))) < 1e-12


def test_bad_shapes_and_nan_are_refused():
    with pytest.raises(ValueError, match=r"expected shape \(N, 2\)"):
        canonical(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        canonical(np.array([np.nan, 0.0]))
