"""Camera model, distortion, projection and the virtual image plane (Eq. 6–7)."""

import numpy as np
import pytest

from evtau.config import load_config
from evtau.geometry.camera import Camera
from evtau.geometry.frames import (
    euler_from_matrix,
    matrix_from_euler,
    transform_from,
    virtual_from_camera_rotation,
)
from evtau.geometry.lines import line_through_rotation
from evtau.guidance.goal import lines_from_segments

CFG = load_config()
R_BODY_CAM = np.asarray(CFG.mounting.R_body_cam)


def test_default_camera_is_davis346_centred():
    cam = Camera.from_config(CFG.camera)
    assert (cam.width, cam.height) == (346, 260)
    np.testing.assert_allclose(cam.normalized_from_pixel(np.array([172.5, 129.5])), [0.0, 0.0])
    np.testing.assert_allclose(cam.pixel_from_normalized(np.array([0.1, -0.2])), [194.5, 85.5])


def test_distortion_round_trip():
    cam = Camera(346, 260, 220.0, 221.0, 170.0, 131.0, (-0.3, 0.1, 1e-3, -5e-4, 0.0))
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, 345, 200), rng.uniform(0, 259, 200)])
    back = cam.pixel_from_normalized(cam.normalized_from_pixel(uv))
    np.testing.assert_allclose(back, uv, atol=1e-6)


def test_projection_of_points_matches_pinhole():
    cam = Camera.from_config(CFG.camera)
    T = transform_from(matrix_from_euler(0.0, 0.0, 0.0) @ R_BODY_CAM, np.array([0.0, 0.0, -2.0]))
    # a point 0.5 m forward on the ground, 2 m below: image top (v < cy) since image top = forward
    uv, front = cam.project(np.array([[0.5, 0.0, 0.0]]), T)
    assert front[0]
    np.testing.assert_allclose(uv[0], [172.5, 129.5 - 220.0 * 0.25])
    uv, front = cam.project(np.array([[0.0, 0.0, -3.0]]), T)  # above the camera
    assert not front[0]


def test_euler_round_trip():
    R = matrix_from_euler(0.1, -0.2, 2.5)
    np.testing.assert_allclose(euler_from_matrix(R), [0.1, -0.2, 2.5])


def test_virtual_plane_reprojection_equals_level_camera():
    """Eq. 6–7: a tilted camera's lines, reprojected, equal a level camera's at the same position."""
    rng = np.random.default_rng(3)
    seg = np.array(
        [
            [[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0]],
            [[0.5, -0.5, 0.0], [0.5, 0.5, 0.0]],
            [[0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]],
            [[-0.2, 0.4, 0.0], [0.3, -0.1, 0.0]],
        ]
    )
    worst = 0.0
    for _ in range(100):
        roll, pitch, yaw = rng.uniform(-0.35, 0.35), rng.uniform(-0.35, 0.35), rng.uniform(-3, 3)
        p = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.5, 4.0)])
        tilted = lines_from_segments(
            seg, transform_from(matrix_from_euler(roll, pitch, yaw) @ R_BODY_CAM, p)
        )
        level = lines_from_segments(
            seg, transform_from(matrix_from_euler(0.0, 0.0, yaw) @ R_BODY_CAM, p)
        )
        R_vc = virtual_from_camera_rotation(roll, pitch, R_BODY_CAM)
        virtual = line_through_rotation(tilted, R_vc)
        d = np.abs(virtual - level)
        d[:, 0] = np.minimum(d[:, 0], np.pi - d[:, 0])
        worst = max(worst, float(d.max()))
        assert not np.allclose(tilted, level, atol=1e-3) or abs(roll) + abs(pitch) < 0.01
    assert worst < 1e-9


def test_shape_errors_say_expected_and_got():
    cam = Camera.from_config(CFG.camera)
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 2\), got \(3, 3\)"):
        cam.normalized_from_pixel(np.zeros((3, 3)))
