"""The PX4-like vehicle: steps followed as PX4 SITL follows them, limits and time constants held."""

import math
from dataclasses import replace

import numpy as np
import pytest

from evtau.sim.params import VehicleConfig, WindConfig
from evtau.sim.vehicle import Quadrotor, VelocityBodyYawspeed, quaternion_from_matrix


def fly(cmd, seconds, cfg=None, yaw_rad=0.0, wind=None):
    cfg = cfg or VehicleConfig()
    wind = wind or WindConfig(gust_sigma_m_s=0.0)  # still air unless a test asks for wind
    q = Quadrotor(cfg, wind, np.random.default_rng(0), position_ned_m=(0, 0, -50), yaw_rad=yaw_rad)
    q.set_command(cmd)
    rows = []
    for _ in range(int(round(seconds / cfg.dt_s))):
        q.step(cfg.dt_s)
        s = q.state()
        tilt = math.acos(max(-1.0, min(1.0, s.R_world_body[2, 2])))
        rows.append(
            (s.t_s, *s.velocity_ned_m_s, *s.euler_rad, tilt, q.tilt_setpoint_rad, q.yaw_rate)
        )
    return np.array(rows)


def at(log, t_s, col):
    return log[np.searchsorted(log[:, 0], t_s - 1e-9), col]


def test_horizontal_steps_follow_px4_sitl():
    # shared/DESIGN.md: 2 m/s → 1.75 after 6–8 s, 1.93 only after ~20 s; 1.0 right → 0.84
    log = fly(VelocityBodyYawspeed(forward_m_s=2.0), 20.0)
    assert 1.65 <= at(log, 7.0, 1) <= 1.85
    assert 1.88 <= at(log, 20.0, 1) <= 2.0
    right = fly(VelocityBodyYawspeed(right_m_s=1.0), 7.0)
    assert 0.80 <= at(right, 7.0, 2) <= 0.92


def test_descent_follows_px4_sitl():
    """As PX4 SITL's estimate (what its controller tracks) follows a 0.5 m/s descent: 0.38 /
    0.45 / 0.48 m/s after 0.4 / 0.6 / 1 s (2026-12-18, against SIH's truth the vehicle is slower
    by the estimate's bias: sim.estimate)."""
    log = fly(VelocityBodyYawspeed(down_m_s=0.5), 3.0)
    assert 0.33 <= at(log, 0.4, 3) <= 0.42 and 0.41 <= at(log, 0.6, 3) <= 0.48
    assert 0.46 <= at(log, 1.0, 3) <= 0.51 and 0.48 <= at(log, 3.0, 3) <= 0.51


def test_body_command_is_rotated_by_the_heading():
    log = fly(VelocityBodyYawspeed(forward_m_s=1.0), 3.0, yaw_rad=math.pi / 2)
    assert abs(at(log, 3.0, 1)) < 0.02 and at(log, 3.0, 2) > 0.6  # facing east: moves east


def test_speed_and_tilt_limits_hold():
    cfg = VehicleConfig(MPC_XY_VEL_MAX=5.0, MPC_ACC_HOR=20.0, MPC_TILTMAX_AIR=30.0)
    log = fly(VelocityBodyYawspeed(forward_m_s=30.0), 30.0, cfg)
    speed = np.hypot(log[:, 1], log[:, 2])
    assert speed.max() <= 5.0 + 1e-3 and speed[-1] > 4.5
    assert np.degrees(log[:, 7]).max() <= 30.0 + 0.5  # tilt
    down = fly(VelocityBodyYawspeed(down_m_s=9.0), 10.0)
    assert down[:, 3].max() <= 1.5 + 1e-3 and down[-1, 3] > 1.4
    up = fly(VelocityBodyYawspeed(down_m_s=-9.0), 10.0)
    assert up[:, 3].min() >= -3.0 - 1e-3


def test_setpoint_slew_bounds_the_acceleration():
    cfg = VehicleConfig()
    q = Quadrotor(cfg, WindConfig(gust_sigma_m_s=0.0), position_ned_m=(0, 0, -50))
    q.set_command(VelocityBodyYawspeed(forward_m_s=3.0))
    refs = []
    for _ in range(500):
        q.step(cfg.dt_s)
        refs.append(q.v_ref[0])
    slope = np.diff(refs) / cfg.dt_s
    assert slope.max() == pytest.approx(cfg.MPC_ACC_HOR)
    assert refs[-1] == pytest.approx(3.0)


def test_tilt_follows_its_setpoint_with_the_configured_time_constant():
    cfg = VehicleConfig(MPC_ACC_HOR=30.0)
    log = fly(VelocityBodyYawspeed(forward_m_s=0.5), 2.0, cfg)
    tau = 1.0 / cfg.MC_ROLL_P
    model = np.zeros(len(log))
    a = 1.0 - math.exp(-cfg.dt_s / tau)
    for i in range(1, len(log)):
        model[i] = model[i - 1] + a * (log[i - 1, 8] - model[i - 1])
    assert np.max(np.abs(log[:, 7] - model)) < 0.05 * log[:, 8].max()
    # and the translating vehicle pitches nose down (FRD: negative pitch)
    assert np.degrees(log[:, 5]).min() < -2.0


def test_yaw_rate_loop_time_constant():
    cfg = VehicleConfig()
    log = fly(VelocityBodyYawspeed(yawspeed_deg_s=30.0), 1.0, cfg)
    r_tau = math.degrees(at(log, cfg.yaw_rate_tau_s, 9))
    assert r_tau == pytest.approx(30.0 * (1 - math.exp(-1)), rel=0.03)
    yaw = math.degrees(at(log, 1.0, 6))
    assert yaw == pytest.approx(30.0 * (1.0 - cfg.yaw_rate_tau_s), abs=0.5)


def test_gusts_are_seeded():
    wind = WindConfig(gust_sigma_m_s=0.5)
    a = fly(VelocityBodyYawspeed(), 3.0, wind=wind)
    b = fly(VelocityBodyYawspeed(), 3.0, wind=wind)
    assert np.array_equal(a, b) and np.abs(a[:, 1:4]).max() > 0.01
    calm = fly(VelocityBodyYawspeed(), 3.0, wind=replace(wind, gust_sigma_m_s=0.0))
    assert np.abs(calm[:, 1:4]).max() == 0.0


def test_quaternion_matches_rotation():
    from evtau.geometry.frames import matrix_from_euler

    R = matrix_from_euler(0.1, -0.2, 2.5)
    w, x, y, z = quaternion_from_matrix(R)
    Rq = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(Rq, R, atol=1e-12)
