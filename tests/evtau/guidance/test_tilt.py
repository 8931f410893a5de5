"""The attitude estimate's tilt, read from the lines of a level ground pattern (guidance/tilt.py)."""

import math

import numpy as np
import pytest

from evtau.config import load_config
from evtau.geometry.frames import rot_x, rot_y, rot_z, transform_from, virtual_from_camera_rotation
from evtau.geometry.lines import line_through_rotation
from evtau.guidance import lines_from_segments
from evtau.guidance.tilt import (
    TiltBias,
    corrected_roll_pitch,
    ground_normal_from_lines,
    level_plane_coordinates,
)

R_BODY_CAM = np.asarray(load_config().mounting.R_body_cam)
PAD = np.array(  # the landing pad's four 1 m sides, off the origin
    [
        [[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0]],
        [[0.5, -0.5, 0.0], [0.5, 0.5, 0.0]],
        [[0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]],
        [[-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0]],
    ]
) + [0.3, -0.2, 0.0]
FX = 220.0  # px, the DAVIS346's default focal length


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def _seen(rng, height_m, roll, pitch, yaw, bias, noise_px=0.0, noise_deg=0.0):
    """The pad's lines seen by a camera at (roll, pitch, yaw), put on the virtual plane of an
    estimate off by ``bias`` (roll, pitch) rad, with line noise (ρ px, θ deg)."""
    p = np.array([rng.normal(0, 0.2), rng.normal(0, 0.2), -height_m])
    T = transform_from(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll) @ R_BODY_CAM, p)
    lines = lines_from_segments(PAD, T)
    n = len(lines)
    lines = (
        lines
        + np.c_[
            rng.normal(0, math.radians(noise_deg), n) if noise_deg else np.zeros(n),
            rng.normal(0, noise_px / FX, n) if noise_px else np.zeros(n),
        ]
    )
    est = (roll + bias[0], pitch + bias[1])
    return line_through_rotation(lines, virtual_from_camera_rotation(*est, R_BODY_CAM)), est


@pytest.mark.parametrize("seed", range(5))
def test_exact_lines_give_the_true_roll_and_pitch_whatever_the_pose(seed):
    rng = np.random.default_rng(seed)
    roll, pitch = rng.normal(0, 0.08, 2)
    bias = rng.normal(0, 0.05, 2)  # ~3° off
    lines_v, (r_est, p_est) = _seen(
        rng, rng.uniform(0.8, 3.0), roll, pitch, rng.uniform(-3, 3), bias
    )
    n, conditioning = ground_normal_from_lines(lines_v, level_plane_coordinates(PAD))
    assert conditioning > 1e-2
    r, p = corrected_roll_pitch(r_est, p_est, R_BODY_CAM, n)
    assert abs(r - roll) < 1e-9 and abs(p - pitch) < 1e-9, np.degrees([r - roll, p - pitch])


@pytest.mark.parametrize(("height_m", "std_deg"), [(1.0, 0.35), (2.5, 0.8)])
def test_noisy_lines_give_an_unbiased_tilt_with_the_stated_spread(rng, height_m, std_deg):
    """Module docstring: 0.2° at 1 m, 0.5° at 2.5 m for 0.3 px / 0.15° of line noise."""
    xy = level_plane_coordinates(PAD)
    err = []
    for _ in range(300):
        roll, pitch = rng.normal(0, 0.03, 2)
        bias = np.radians([-1.5, 3.0])
        lines_v, est = _seen(rng, height_m, roll, pitch, rng.uniform(-1, 1), bias, 0.3, 0.15)
        r, p = corrected_roll_pitch(*est, R_BODY_CAM, ground_normal_from_lines(lines_v, xy)[0])
        err.append(np.degrees([r - roll, p - pitch]))
    err = np.array(err)
    assert np.all(np.abs(err.mean(axis=0)) < 0.1), err.mean(axis=0)
    assert np.all(err.std(axis=0) < std_deg), err.std(axis=0)


def test_the_bias_converges_and_skips_what_it_cannot_trust(rng):
    xy = level_plane_coordinates(PAD)
    bias = np.radians([2.0, -3.0])
    tb = TiltBias(tau_s=1.0, limit_rad=math.radians(6.0), max_rate_rad_s=math.radians(15.0))
    t = 0.0
    for _ in range(200):  # 4 s of samples every 20 ms
        roll, pitch = rng.normal(0, 0.03, 2)
        lines_v, est = _seen(rng, 1.0, roll, pitch, 0.3, bias, 0.3, 0.15)
        assert tb.due(t)
        tb.update(t, lines_v, xy, *est, 0.0, R_BODY_CAM)
        assert not tb.due(t + 0.01)
        t += 0.02
    # the correction is minus the estimate's error
    assert np.all(np.abs(np.degrees(tb.value + bias)) < 0.15), np.degrees(tb.value)
    assert tb.measured_s == pytest.approx(199 * 0.02)  # what the launch check reads
    value, n, span = tb.value.copy(), tb.samples, tb.measured_s
    # turning fast: skipped
    lines_v, est = _seen(rng, 1.0, 0.0, 0.0, 0.3, np.radians([5.0, 0.0]))
    tb.update(t, lines_v, xy, *est, math.radians(30.0), R_BODY_CAM)
    # a tilt beyond the limit (a wrong line, a sloping pattern): skipped
    lines_v, est = _seen(rng, 1.0, 0.0, 0.0, 0.3, np.radians([8.0, 0.0]))
    tb.update(t + 0.02, lines_v, xy, *est, 0.0, R_BODY_CAM)
    # three lines do not fix the plane: skipped
    tb.update(t + 0.04, lines_v[:3], xy[:3], *est, 0.0, R_BODY_CAM)
    assert tb.samples == n and np.array_equal(tb.value, value) and tb.measured_s == span
    tb.reset()
    assert tb.samples == 0 and not np.any(tb.value) and tb.measured_s == 0.0


def test_a_pattern_that_is_not_level_gives_no_plane_coordinates_and_bad_shapes_are_named():
    tilted = PAD.copy()
    tilted[1, 1, 2] = 0.05
    assert level_plane_coordinates(tilted) is None
    xy = level_plane_coordinates(PAD)
    assert np.allclose(xy.reshape(-1, 2).mean(axis=0), 0.0)
    with pytest.raises(ValueError, match=r"expected shape \(N, 2, 3\), got \(4, 3\)"):
        level_plane_coordinates(PAD[:, 0])
    with pytest.raises(ValueError, match=r"segments_xy \(N, 2, 2\), got \(4, 2\) and \(3, 2, 2\)"):
        ground_normal_from_lines(np.zeros((4, 2)), xy[:3])


def test_once_measured_one_wrong_line_barely_moves_the_bias(rng):
    """Four lines fix H exactly, so one line off its stroke is not seen in its sample: one of the
    pad's lines 3° off for 200 ms (ten samples; a healthy line was 2–3.4° off for 100–300 ms on
    PX4 SITL)
    gives samples 2.6–3.2° off. Once the bias has been measured for tau_s, their pull is
    limited to step_rad (ten samples × gain 0.04 × 1°); unlimited, they move it by about a degree."""
    xy = level_plane_coordinates(PAD)
    bias = np.radians([2.0, -3.0])
    moved, off = {}, []
    for step_deg in (0.0, 1.0):
        tb = TiltBias(tau_s=0.5, step_rad=math.radians(step_deg))
        t = 0.0
        for _ in range(100):  # 2 s of good samples
            lines_v, est = _seen(rng, 1.0, *rng.normal(0, 0.03, 2), 0.3, bias, 0.3, 0.15)
            tb.update(t, lines_v, xy, *est, 0.0, R_BODY_CAM)
            t += 0.02
        value = tb.value.copy()
        assert np.all(np.abs(np.degrees(value + bias)) < 0.2), np.degrees(value)
        for _ in range(10):
            lines_v, est = _seen(rng, 1.0, *rng.normal(0, 0.03, 2), 0.3, bias, 0.3, 0.15)
            lines_v[0, 0] += math.radians(3.0)
            seen = ground_normal_from_lines(lines_v, xy)[0]
            r, p = corrected_roll_pitch(*est, R_BODY_CAM, seen)
            off.append(np.degrees(np.hypot(r - est[0] + bias[0], p - est[1] + bias[1])))
            tb.update(t, lines_v, xy, *est, 0.0, R_BODY_CAM)
            t += 0.02
        moved[step_deg] = float(np.degrees(np.hypot(*(tb.value - value))))
    assert min(off) > 2.0, off  # each wrong sample is degrees off the truth
    assert moved[0.0] > 0.9 and moved[1.0] < 0.45, moved
