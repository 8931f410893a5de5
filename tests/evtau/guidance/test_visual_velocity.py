"""The camera's velocity from the tracked lines' motion, and the velocity estimate's bias."""

import numpy as np
import pytest

from evtau.config import load_config
from evtau.geometry.frames import rot_z, transform_from
from evtau.guidance import lines_from_segments, planes_in_camera
from evtau.guidance.visual_velocity import VelocityBias, VisualVelocity

R_BODY_CAM = np.asarray(load_config().mounting.R_body_cam)
GROUND = np.array([0.0, 0.0, 1.0, 0.0])
PAD = np.array(
    [
        [[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0]],
        [[0.5, -0.5, 0.0], [0.5, 0.5, 0.0]],
        [[0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]],
        [[-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0]],
    ]
)


def virtual_camera(p, yaw):
    return transform_from(rot_z(yaw) @ R_BODY_CAM, p)


@pytest.mark.parametrize("v_level", [(0.3, -0.2, 0.8), (0.0, 0.4, -0.3)])
def test_the_lines_motion_gives_the_camera_velocity(v_level):
    """A camera at 2 m, yawed 30° and turning at 10°/s, moving at v (forward, right, down)."""
    v_level = np.array(v_level)
    yaw0, yaw_rate = np.radians(30.0), np.radians(10.0)
    vv = VisualVelocity(R_BODY_CAM, window_s=0.05)
    p = np.array([0.1, -0.2, -2.0])
    out = None
    for k in range(30):  # 2 ms steps
        t = 0.002 * k
        yaw = yaw0 + yaw_rate * t
        pos = p + rot_z(yaw0) @ v_level * t  # straight line (the yaw turns slowly)
        T = virtual_camera(pos, yaw)
        lines = lines_from_segments(PAD, T)
        if vv.due(t):
            got = vv.update(
                t, lines, np.ones(4, bool), planes_in_camera(GROUND, T), yaw_rate, v_level
            )
            out = got if got is not None else out
        else:
            vv.add(v_level)
    assert out is not None
    v_visual, v_mean = out
    np.testing.assert_allclose(v_visual, v_level, atol=0.01)  # yaw turns 0.5° in the window
    np.testing.assert_allclose(v_mean, v_level)


def test_fewer_than_three_lines_through_a_window_give_nothing():
    vv = VisualVelocity(R_BODY_CAM, window_s=0.01)
    T = virtual_camera(np.array([0.0, 0.0, -2.0]), 0.0)
    lines, planes = lines_from_segments(PAD, T), planes_in_camera(GROUND, T)
    assert vv.update(0.0, lines, np.ones(4, bool), planes, 0.0, np.zeros(3)) is None  # starts
    two = np.array([True, True, False, False])
    assert vv.update(0.02, lines, two, planes, 0.0, np.zeros(3)) is None


def test_the_bias_follows_a_constant_offset_horizontally_only():
    bias = VelocityBias(tau_s=0.25)
    for k in range(200):  # 2 s at 20 Hz
        b = bias.update(0.05 * k, np.array([0.25, -0.1, 0.3]), np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(b, [0.15, -0.1, 0.0], atol=1e-3)
    for k in range(200, 400):  # a bias beyond the clamp stays at it
        b = bias.update(0.05 * k, np.array([2.0, 0.0, 0.0]), np.zeros(3))
    assert b[0] == pytest.approx(bias.limit_m_s)


def test_the_vertical_bias_is_measured_only_while_the_vertical_speed_is_small():
    bias = VelocityBias(tau_s=0.25, vertical_max_m_s=0.2)
    for k in range(100):  # hovering: the vertical bias is seen
        b = bias.update(0.05 * k, np.array([0.0, 0.0, 0.15]), np.array([0.0, 0.0, 0.01]))
    assert b[2] == pytest.approx(0.14, abs=1e-3)
    for k in range(100, 200):  # descending at 0.8 m/s: held, whatever the difference
        b = bias.update(0.05 * k, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.8]))
    assert b[2] == pytest.approx(0.14, abs=1e-3)


def test_a_missing_measurement_never_reaches_the_bias():
    bias = VelocityBias(tau_s=0.25)
    bias.update(0.0, np.array([0.2, 0.0, 0.0]), np.zeros(3))
    b = bias.update(0.05, np.array([0.2, 0.0, 0.0]), np.zeros(3)).copy()
    assert np.all(np.isfinite(bias.update(0.1, np.array([np.nan, 0.0, 0.0]), np.zeros(3))))
    np.testing.assert_array_equal(bias.value, b)


def test_how_long_the_bias_was_measured_counts_measurements_not_gaps():
    bias = VelocityBias(tau_s=0.25)
    for k in range(10):  # 0.45 s of 50 ms windows
        bias.update(0.05 * k, np.array([0.3, 0.0, 0.0]), np.zeros(3))
    assert bias.measured_s == pytest.approx(0.45)
    assert bias.value[0] == pytest.approx(0.3)  # the mean of the first samples: no slow climb
    bias.update(3.0, np.array([0.3, 0.0, 0.0]), np.zeros(3))  # after 2.5 s without lines
    assert bias.measured_s == pytest.approx(0.55)  # one sample, not the gap's worth
    bias.reset()
    assert bias.measured_s == 0.0 and not bias.value.any()


def test_a_visual_velocity_far_from_the_bias_is_refused_until_it_persists():
    """PX4 SITL, a descent at 1.1 m/s with the pad half out of view: the lines gave a visual
    vertical speed near 0, and b̂ reached its 0.5 m/s clamp in 0.15 s. The vertical axis is
    measured only when the estimate also says the camera holds its height; a horizontal
    measurement 0.3 m/s or more from b̂ is refused, until 20 in a row say the bias moved."""
    bias = VelocityBias(tau_s=0.25, vertical_max_m_s=0.2)
    t = 0.0
    for _ in range(20):  # hovering: a bias of (0.1, -0.05, 0.02) measured
        bias.update(t, np.array([0.1, -0.05, 0.02]), np.zeros(3))
        t += 0.05
    settled = bias.value.copy()
    np.testing.assert_allclose(settled, [0.1, -0.05, 0.02], atol=1e-9)
    # descending: the estimate at 1.1 m/s, the lines (wrongly) near 0 and 0.6 m/s aside
    for _ in range(5):
        bias.update(t, np.array([0.1, -0.05, 1.1]), np.array([0.0, 0.0, 0.05]))
        t += 0.05
    np.testing.assert_array_equal(bias.value, settled)  # vertical held, nothing else changed
    for _ in range(5):
        bias.update(t, np.array([0.1, -0.05, 0.0]), np.array([-0.6, 0.0, 0.0]))
        t += 0.05
    np.testing.assert_array_equal(bias.value, settled)  # refused
    for _ in range(30):  # 1.5 s of it: the bias truly is 0.7 m/s (the clamp: 0.5)
        bias.update(t, np.array([0.1, -0.05, 0.0]), np.array([-0.6, 0.0, 0.0]))
        t += 0.05
    assert bias.value[0] == pytest.approx(0.5) and bias.refused == 0
