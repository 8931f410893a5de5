"""The line interaction matrix against finite differences of projected 3-D lines; the servo checks."""

import numpy as np
import pytest

from evtau.config import load_config
from evtau.geometry.frames import matrix_from_axis_angle
from evtau.geometry.lines import closest_representation, line_from_homogeneous
from evtau.guidance.ibvs import (
    ServoError,
    check_servo_lines,
    interaction_matrix,
    reduced_interaction_matrix,
    saturate,
    servo_velocity,
)


def image_line(p1_cam, p2_cam):
    return line_from_homogeneous(np.cross(p1_cam, p2_cam))


def moved(points, v, w, dt):
    """Static points seen from a camera that moved with twist (v, w) for dt (camera frame)."""
    R = matrix_from_axis_angle(w * dt)
    return (points - v * dt) @ R  # Rᵀ (X − v dt), row-wise


def random_line_and_plane(rng):
    """A random plane in front of the camera and a random 3-D line on it."""
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    depth = rng.uniform(0.8, 6.0)
    point = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), depth])
    d = -n @ point
    if abs(d) < 0.2:  # the plane through (almost) the camera centre has no finite line depth
        d = np.sign(d or 1.0) * 0.2
        point = point - n * (n @ point + d)
    t1 = np.cross(n, rng.normal(size=3))
    t1 /= np.linalg.norm(t1)
    p1 = point + rng.uniform(0.1, 1.0) * t1
    p2 = point - rng.uniform(0.1, 1.0) * t1
    return np.stack([p1, p2]), np.array([*n, d])


def test_interaction_matrix_matches_finite_differences():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(300):
        pts, plane = random_line_and_plane(rng)
        if np.any(pts[:, 2] < 0.3):
            continue
        line = image_line(*pts)
        J = interaction_matrix(line, plane)
        for _ in range(3):
            nu = rng.normal(size=6)
            v, w = nu[:3], nu[3:]
            h = 1e-6
            lp = closest_representation(image_line(*moved(pts, v, w, h)), line)
            lm = closest_representation(image_line(*moved(pts, v, w, -h)), line)
            fd = (lp - lm) / (2 * h)
            pred = J @ nu
            err = np.linalg.norm(pred - fd) / max(np.linalg.norm(fd), 1e-3)
            assert err < 1e-6, (line, plane, nu, pred, fd)
            checked += 1
    assert checked > 500


def test_interaction_matrix_level_ground_form():
    """Level ground at height h: A = B = 0, C = 1, D = −h (DESIGN.md)."""
    J = interaction_matrix(np.array([[0.3, 0.2]]), np.array([0.0, 0.0, 1.0, -2.0]))
    np.testing.assert_allclose(J[0, :3], 0.0)
    np.testing.assert_allclose(J[1, :3], -0.5 * np.array([np.cos(0.3), np.sin(0.3), -0.2]))


def test_reduced_matrix_takes_yaw_column_for_downward_camera():
    R_body_cam = np.asarray(load_config().mounting.R_body_cam)
    J = interaction_matrix(np.array([[0.3, 0.2], [1.9, -0.4]]), np.array([0.0, 0.0, 1.0, -2.0]))
    J4 = reduced_interaction_matrix(J, R_body_cam)
    np.testing.assert_allclose(J4, J[:, [0, 1, 2, 5]])


def test_refuses_too_few_lines():
    with pytest.raises(ServoError, match="at least 3 lines"):
        check_servo_lines(np.array([[0.1, 0.2], [1.2, 0.3]]))


@pytest.mark.parametrize(
    "lines",
    [
        np.array([[0.3, 0.1], [0.3, -0.2], [0.3, 0.5]]),  # parallel
        np.array([[0.1, 0.0], [1.0, 0.0], [2.0, 0.0]]),  # concurrent at the centre
    ],
)
def test_refuses_degenerate_lines(lines):
    with pytest.raises(ServoError, match="degenerate"):
        check_servo_lines(lines)


def test_refuses_ill_conditioned_jacobian():
    # three lines nearly through one point
    lines = np.array([[0.1, 0.3], [1.0, 0.3 * np.cos(0.9) + 1e-3], [2.0, 0.3 * np.cos(1.9)]])
    J = interaction_matrix(lines, np.array([0.0, 0.0, 1.0, -1.5]))
    with pytest.raises(ServoError, match="ill-conditioned|degenerate"):
        check_servo_lines(lines, J[:, [0, 1, 2, 5]], max_condition=200.0)


def test_servo_velocity_solves_least_squares():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(8, 4))
    nu_true = rng.normal(size=4)
    sd = J @ nu_true
    np.testing.assert_allclose(servo_velocity(J, np.zeros(8), sd, 0.2), nu_true, atol=1e-12)
    e = rng.normal(size=8)
    np.testing.assert_allclose(
        servo_velocity(J, e, sd, 0.2), np.linalg.lstsq(J, sd - 0.2 * e, rcond=None)[0], atol=1e-12
    )


def test_saturation_keeps_direction():
    s = saturate(np.array([3.0, 4.0, 0.0]), 0.1, max_speed=2.0, max_yaw_rate=1.0)
    assert np.linalg.norm(s.v_body) == pytest.approx(2.0)
    np.testing.assert_allclose(s.v_body / np.linalg.norm(s.v_body), [0.6, 0.8, 0.0])
    assert s.yaw_rate == pytest.approx(0.1 * 0.4)
    s = saturate(np.array([0.1, 0.0, 0.0]), 2.0, max_speed=2.0, max_yaw_rate=1.0)
    assert s.yaw_rate == pytest.approx(1.0) and s.v_body[0] == pytest.approx(0.05)
    s = saturate(np.array([np.nan, 0.0, 0.0]), 0.0, max_speed=2.0, max_yaw_rate=1.0)
    assert np.all(s.v_body == 0.0) and s.scale == 0.0
