"""Kinematic closed loop: an ideal camera (velocity integrated exactly) flown by the tau servo."""

import numpy as np
import pytest

from evtau.config import load_config
from evtau.geometry.frames import rot_z, transform_from
from evtau.guidance import TauServo, lines_from_segments, planes_in_camera

CFG = load_config()
R_BODY_CAM = np.asarray(CFG.mounting.R_body_cam)
GROUND = np.array([0.0, 0.0, 1.0, 0.0])  # NED z = 0


def square_pad(side=1.0):
    h = side / 2
    c = [(-h, -h), (h, -h), (h, h), (-h, h)]
    return np.array([[[*c[i], 0.0], [*c[(i + 1) % 4], 0.0]] for i in range(4)])


def T_world_cam(p, yaw):
    return transform_from(rot_z(yaw) @ R_BODY_CAM, p)


def integrate(p, yaw, v_body, yaw_rate, dt):
    """Exact pose after dt with a constant body velocity in the yaw-aligned frame and yaw rate."""
    vx, vy, vz = v_body
    if abs(yaw_rate) < 1e-12:
        dxy = rot_z(yaw)[:2, :2] @ np.array([vx, vy]) * dt
    else:
        # ∫ Rz(yaw + r s) ds = (1/r) [[sin, cos-1], [1-cos, sin]] evaluated from yaw
        a0, a1 = yaw, yaw + yaw_rate * dt
        Ix = (
            np.array(
                [
                    [np.sin(a1) - np.sin(a0), np.cos(a1) - np.cos(a0)],
                    [-(np.cos(a1) - np.cos(a0)), np.sin(a1) - np.sin(a0)],
                ]
            )
            / yaw_rate
        )
        dxy = Ix @ np.array([vx, vy])
    return p + np.array([dxy[0], dxy[1], vz * dt]), yaw + yaw_rate * dt


@pytest.mark.parametrize("Tg", [2.0, 5.0, 10.0])
def test_gaps_follow_tau_and_camera_reaches_goal(Tg):
    seg = square_pad()
    goal_p, goal_yaw = np.array([0.05, -0.03, -1.0]), 0.1
    p, yaw = np.array([0.25, 0.15, -2.5]), goal_yaw + np.radians(30.0)  # 1.5 m above the goal
    goal = lines_from_segments(seg, T_world_cam(goal_p, goal_yaw))
    lines0 = lines_from_segments(seg, T_world_cam(p, yaw))
    # an ideal camera flies its command at once: nothing to lead
    guidance = CFG.guidance.__class__(Tg_s=Tg, velocity_lead_s=0.0)
    servo = TauServo(goal, lines0, guidance, CFG.limits, R_BODY_CAM)
    dt = 1e-3
    max_dev = np.zeros(8)
    gaps0 = None
    for i in range(int(round(Tg / dt))):
        t = i * dt
        T = T_world_cam(p, yaw)
        cmd = servo.command(t, lines_from_segments(seg, T), planes_in_camera(GROUND, T)[0])
        if gaps0 is None:
            gaps0 = cmd.gaps.copy()
        max_dev = np.maximum(max_dev, np.abs(cmd.gaps - cmd.ref_gaps))
        p, yaw = integrate(p, yaw, cmd.v_body, cmd.yaw_rate, dt)
    rel = max_dev / np.maximum(np.abs(gaps0), 1e-9)
    big = np.abs(gaps0) > 1e-3  # relative deviation of a gap that barely moves is meaningless
    assert np.all(rel[big] < 0.02), rel
    assert np.all(max_dev[~big] < 2e-5)
    assert np.linalg.norm(p - goal_p) < 0.01
    assert abs(np.degrees(yaw - goal_yaw)) < 0.5


def test_tau_gain_schedule_rises_from_k_to_the_settling_gain_at_tg():
    seg = square_pad()
    goal = lines_from_segments(seg, T_world_cam(np.array([0.0, 0.0, -1.0]), 0.0))
    lines0 = lines_from_segments(seg, T_world_cam(np.array([0.1, 0.0, -2.5]), 0.2))
    g = CFG.guidance.__class__(Tg_s=4.0, K=0.2, settle_K=1.5, K_schedule="tau")
    servo = TauServo(goal, lines0, g, CFG.limits, R_BODY_CAM)
    t = np.linspace(0.0, 4.0, 401)
    K = np.array([servo.gain(x) for x in t])
    assert K[0] == 0.2 and np.all(np.diff(K) >= 0.0)
    # 1/τ = 2t / (k (Tg² − t²)) where it lies between the two gains
    mid = (K > 0.2) & (K < 1.5)
    np.testing.assert_allclose(K[mid], 2 * t[mid] / (0.5 * (16.0 - t[mid] ** 2)))
    assert servo.gain(4.0) == 1.5 == servo.gain(4.5)  # continuous into settling
    const = TauServo(
        goal,
        lines0,
        CFG.guidance.__class__(Tg_s=4.0, K_schedule="constant"),
        CFG.limits,
        R_BODY_CAM,
    )
    assert {const.gain(x) for x in t} == {0.2} and const.gain(4.5) == const.guidance.settle_K


def test_a_lost_line_held_somewhere_else_does_not_steer():
    # the tracker holds a lost line where it last saw it (or where its pattern puts it): at weight
    # 0 the command comes from the other lines only, whatever that estimate is
    seg = square_pad()
    goal = lines_from_segments(seg, T_world_cam(np.array([0.0, 0.0, -1.0]), 0.0))
    T = T_world_cam(np.array([0.2, -0.1, -2.0]), 0.3)
    lines = lines_from_segments(seg, T)
    servo = TauServo(goal, lines, CFG.guidance.__class__(Tg_s=4.0), CFG.limits, R_BODY_CAM)
    planes = planes_in_camera(GROUND, T)[0]
    w = np.array([1.0, 1.0, 1.0, 0.0])
    held = lines.copy()
    held[3, 1] += 20.0 / CFG.camera.fx  # 20 px off (lines in normalised units): a stale estimate
    exact = servo.command(1.0, lines, planes, weights=w)
    steered = servo.command(1.0, held, planes, weights=w)
    np.testing.assert_allclose(steered.v_body, exact.v_body, atol=1e-12)
    assert steered.yaw_rate == pytest.approx(exact.yaw_rate, abs=1e-12)
    assert steered.gaps[7] == pytest.approx(exact.gaps[7] + 20.0 / CFG.camera.fx)  # reported
    # at full weight the stale line pulls the command away; half weight, part of the way
    pulled = servo.command(1.0, held, planes)
    half = servo.command(1.0, held, planes, weights=[1.0, 1.0, 1.0, 0.5])
    d_full = np.linalg.norm(pulled.v_body - exact.v_body)
    assert d_full > 0.05
    assert 0.1 * d_full < np.linalg.norm(half.v_body - exact.v_body) < d_full
    with pytest.raises(ValueError, match="weights"):
        servo.command(1.0, lines, planes, weights=w[:3])


def test_the_feedforward_leads_the_reference_rates_and_the_derivative_law_does_not():
    """With the feedback off (K ≈ 0) the led command at t is the plain command at t + lead; it is
    zero from Tg − lead on; the derivative law ignores the lead."""
    seg = square_pad()
    T0 = T_world_cam(np.array([0.25, 0.15, -2.5]), 0.4)
    goal = lines_from_segments(seg, T_world_cam(np.array([0.0, 0.0, -1.0]), 0.1))
    lines0 = lines_from_segments(seg, T0)
    planes = planes_in_camera(GROUND, T0)[0]
    limits = CFG.limits.__class__(max_speed_m_s=20.0, max_yaw_rate_deg_s=360.0)

    def servo(lead, law="feedforward"):
        g = CFG.guidance.__class__(
            Tg_s=3.0, K=1e-9, K_schedule="constant", velocity_lead_s=lead, law=law, visual_ki=0.0
        )
        return TauServo(goal, lines0, g, limits, R_BODY_CAM)

    led, plain = servo(0.1), servo(0.0)
    for t in (0.0, 0.5, 1.7, 2.5):
        a, b = led.command(t, lines0, planes), plain.command(t + 0.1, lines0, planes)
        np.testing.assert_allclose(a.v_body, b.v_body, atol=1e-9)
        assert a.yaw_rate == pytest.approx(b.yaw_rate, abs=1e-9)
        assert np.linalg.norm(a.v_body) > 0.05
    assert np.linalg.norm(led.command(2.95, lines0, planes).v_body) < 1e-6
    rates = np.full(8, 0.01)
    d_led = servo(0.1, "derivative").command(1.0, lines0, planes, gap_rates=rates)
    d_plain = servo(0.0, "derivative").command(1.0, lines0, planes, gap_rates=rates)
    np.testing.assert_allclose(d_led.v_body, d_plain.v_body, atol=1e-12)


def _fly_with_drift(guidance, drift_body, t_end, dt=2e-3):
    """The ideal camera flying each command plus a constant ``drift_body`` (a velocity
    estimate's bias the servo is left to remove): (final position, the commands)."""
    seg = square_pad()
    goal_p, goal_yaw = np.array([0.0, 0.0, -1.0]), 0.1
    p, yaw = np.array([0.2, -0.1, -2.5]), goal_yaw + np.radians(20.0)
    goal = lines_from_segments(seg, T_world_cam(goal_p, goal_yaw))
    servo = TauServo(
        goal, lines_from_segments(seg, T_world_cam(p, yaw)), guidance, CFG.limits, R_BODY_CAM
    )
    commands = []
    for i in range(int(round(t_end / dt))):
        T = T_world_cam(p, yaw)
        cmd = servo.command(i * dt, lines_from_segments(seg, T), planes_in_camera(GROUND, T)[0])
        commands.append(np.array([*cmd.v_body, cmd.yaw_rate]))
        p, yaw = integrate(p, yaw, cmd.v_body + drift_body, cmd.yaw_rate, dt)
    return p - goal_p, np.array(commands)


def test_the_gap_integral_acts_after_tg_only_and_then_removes_a_steady_drift():
    """visual_ki_settling_only: through the approach the command is the proportional servo's
    exactly (integrated from launch, the error of a vehicle lagging the reference pushed PX4
    SITL past the goal at Tg, θ 1.1° against 0.6°); after Tg the integral removes what a
    constant drift leaves the proportional hold (drift / K of position)."""
    base = dict(Tg_s=3.0, velocity_lead_s=0.0, settle_K=2.0)
    after = CFG.guidance.__class__(**base, visual_ki=0.5, visual_ki_settling_only=True)
    p_only = CFG.guidance.__class__(**base, visual_ki=0.0)
    always = CFG.guidance.__class__(**base, visual_ki=0.5, visual_ki_settling_only=False)
    drift = np.array([0.05, 0.0, 0.0])
    off_after, cmd_after = _fly_with_drift(after, drift, 9.0)
    off_p, cmd_p = _fly_with_drift(p_only, drift, 9.0)
    _, cmd_always = _fly_with_drift(always, drift, 9.0)
    n_tg = int(round(3.0 / 2e-3))
    np.testing.assert_array_equal(cmd_after[:n_tg], cmd_p[:n_tg])
    assert np.abs(cmd_always[:n_tg] - cmd_p[:n_tg]).max() > 1e-3  # the old form differs there
    # 6 s after Tg: the proportional hold sits drift/K = 2.5 cm aside, the integral removes it
    assert np.linalg.norm(off_p[:2]) > 0.015, off_p
    assert np.linalg.norm(off_after[:2]) < 0.3 * np.linalg.norm(off_p[:2]), (off_after, off_p)
