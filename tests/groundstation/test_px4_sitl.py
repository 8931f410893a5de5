"""The ground station against PX4 itself: v1.15.4 SITL, SIH quadrotor (../shared/px4-sitl).

What the home-made peer cannot show: PX4's local origin off the ground, its estimator's errors,
its own velocity response and failsafes, its log of the setpoints it received, and the real-time
budget of the loop with PX4 and the simulated camera on the same two cores. The maneuver flies the
real tracker on the simulated camera that renders SIH's truth.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time

import numpy as np
import px4_sitl
import pytest
from px4_sitl import URL

from evtau.config import config_dir, load_config
from groundstation.cli import PX4_PROFILE
from groundstation.headless import ManeuverSpec, fly_mavsdk
from groundstation.vehicles.base import VehicleError
from groundstation.vehicles.mavsdk_link import MavsdkVehicle

TIMEOUT_S = 60.0


def wait_for(pred, what, timeout_s=TIMEOUT_S):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


ATTEMPTS = 4
"""Flights of the default maneuver before giving up on one that is done (see flights())."""


@pytest.fixture(scope="module")
def flights(px4):
    """The default maneuver (Tg = 3 s, 1.5 m descent, 20° yaw) flown headless on PX4 with the
    real tracker, with the PX4 profile `--connect` brings: the JSON summaries of up to ATTEMPTS
    flights, until one is done. On this build 18 of 19 were done (2026-12-23, the tilt read from
    the lines; the other stopped safely, "tracker lost" early in the descent); on 2026-12-18,
    with the profile's settle_K = 3, 6 of 6 (with settle_K = 5, 6 of 9: the others stopped
    safely with "tracker lost" while settling at 1 m, where the pad's sides lie 20 px inside the
    image)."""
    config = load_config(config_dir() / PX4_PROFILE)
    out = []
    for _ in range(ATTEMPTS):
        out.append(
            fly_mavsdk(config, ManeuverSpec(), URL, takeoff_m=2.5, px4_log_dir=str(px4 / "run"))
        )
        print(json.dumps({k: v for k, v in out[-1].items() if k != "messages"}))
        if out[-1]["state"] == "done":
            break
    return out


def launched(flights):
    """The flights the preflight let go (a refused one has no figures); the last is done."""
    return [f for f in flights if "loop_rate_hz" in f]


def test_the_world_frame_is_on_the_ground_under_home(flights):
    """PX4's local origin is 0–2.6 m above the ground; positions are from home on the ground, so
    the camera saw the pattern below it, and the estimate, through the pattern found in the
    events, put the vehicle within 0.5 m of SIH's truth at launch (with the origin in the air,
    1–2.6 m off)."""
    for f in launched(flights):
        assert any("home at PX4 local NED" in m for m in f["messages"]), f["messages"]
        assert f["camera_truth"], "the camera renders SIH's truth on SITL"
        assert f["launch_position_error_m"] <= 0.5, f


def test_the_loop_keeps_real_time_beside_px4(flights):
    """Measured on the wall clock over each maneuver, PX4 and the camera on the same cores: the
    loop acts on fresh events (a step that overran is followed by one that steps to now: 8–14 ms
    old at p99 where a fixed schedule fell 300–490 ms behind), and makes at least the quarter of
    its 500 steps a second that the preflight's real_time check asks (300–415 measured, 242
    beside two busy loops)."""
    for f in launched(flights):
        figures = {k: f[k] for k in ("event_age_p99_ms", "loop_rate_hz", "command_rate_hz")}
        assert f["event_age_p99_ms"] <= 50.0, figures
        assert f["loop_rate_hz"] >= 125.0 and f["command_rate_hz"] >= 125.0, figures


def test_px4_received_the_setpoints_without_gaps(px4, flights):
    """From PX4's own ULog (its newest offboard window: the last flight), the setpoints as its
    MAVLink receiver took them."""
    f = launched(flights)[-1]  # the newest offboard window is the last launched flight's
    assert px4_sitl.logs_our_topics(px4), "PX4's logger did not take logger_topics.txt"
    assert "px4_log_error" not in f, f.get("px4_log_error")
    assert f["setpoint_gap_max_ms"] < 100.0, f
    assert f["px4_setpoint_rate_hz"] >= 40.0, f


def test_the_maneuver_reaches_the_goal_on_px4(flights):
    """Done in one of ATTEMPTS flights, the vehicle truly (SIH's truth, relative to the pattern)
    near the goal; a flight that is not done was stopped by a safety check, with its reason.
    The bounds are 1.5–2× the worst done flight measured, not the paper's figures."""
    done = [f for f in flights if f["state"] == "done"]
    keys = ("state", "reason", "gap_error_rho_px", "true_pose_error_tg_m", "event_age_p99_ms")
    assert done, [{k: f.get(k) for k in keys} for f in flights]
    for f in flights:  # aborted by a safety check, or refused by the preflight, both named
        assert f["state"] in ("done", "aborted") or f.get("error", "").startswith(
            "cannot launch"
        ), f
    # measured on this build, 18 done flights (2026-12-23): 2.2–19 cm at Tg, 1.4–9.8 cm settled
    # (before the tilt was read from the lines and the vertical bias measured: 2.9–15 and
    # 5–15 cm; before the bias was flown out: 6–28 cm and 10–41 cm; with the pattern in the air
    # (the local origin) or the camera on the loop's thread it was 0.9–1.9 m, or never launched)
    f = done[0]
    assert f["true_pose_error_tg_m"] <= 0.3, f
    assert f["true_pose_error_settled_m"] <= 0.2, f
    # the summary says when it ended and why, in the messages too (the ending thread's)
    assert f["t_end_s"] >= f["Tg_s"], f
    assert any("maneuver done" in m for m in f["messages"]), f["messages"]
    # the attitude flown, over the maneuver: 14 done flights (2026-12-25), PX4's roll/pitch
    # 0.52–2.28° off SIH's truth (median of each flight), the one used 0.21–0.38° (p90 0.39–0.75°;
    # at Tg 0.09–0.61°). Before one sample's pull was limited and stale lines left out (14
    # flights): 0.16–1.40° (p90 0.37–2.27°; at Tg 0.03–1.99°, and 3.54° in a CI run)
    assert f["tilt_error_p50_deg"] <= 0.75 and f["tilt_error_p90_deg"] <= 1.5, f


def test_abort_gives_zero_velocity_then_hold(px4, flights):
    vehicle = MavsdkVehicle(URL, command_timeout_s=0.5)
    try:
        vehicle.connected.result(timeout=TIMEOUT_S)
        wait_for(lambda: vehicle.state().in_air, "airborne (after the maneuver)")
        vehicle.start_offboard().result(timeout=20)
        wait_for(lambda: vehicle.state().flight_mode == "OFFBOARD", "OFFBOARD")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            vehicle.set_velocity_body(0.0, 0.0, -0.3, 0.0)  # climbing
            time.sleep(0.02)
        t_abort = time.monotonic()
        vehicle.hold().result(timeout=20)
        wait_for(lambda: vehicle.state().flight_mode == "HOLD", "HOLD", timeout_s=3.0)
        assert time.monotonic() - t_abort < 3.0
        assert not vehicle.state().offboard
        wait_for(lambda: abs(vehicle.state().velocity_ned_m_s[2]) < 0.15, "stopped", 5.0)
    finally:
        vehicle.close()


def test_a_second_connect_is_refused_clearly(px4, flights):
    first = MavsdkVehicle(URL)
    try:
        first.connected.result(timeout=TIMEOUT_S)
        second = MavsdkVehicle(URL, connect_timeout_s=10.0)
        try:
            with pytest.raises(VehicleError, match="cannot open udpin://0.0.0.0:14540"):
                second.connected.result(timeout=20)
        finally:
            second.close()
    finally:
        first.close()


def test_a_link_lost_for_a_second_stops_the_maneuver_and_holds(px4, flights):
    """MAVLink dropped both ways for 1 s mid-maneuver (a relay between PX4 and the station):
    the station stops commanding and says why, and once the link is back the vehicle holds.
    Analytic lines: this is about the link, not the tracker."""
    from px4_peer import free_udp_port

    from groundstation.app import build_station
    from groundstation.maneuver import ManeuverState
    from groundstation.oracle import OracleTracker

    port = free_udp_port()
    relay = px4_sitl.LinkCutter(port)
    config = load_config(config_dir() / PX4_PROFILE)
    rt, source = build_station(config, f"udpin://127.0.0.1:{port}")
    vehicle = rt.vehicle
    try:
        rt.warm_up()
        vehicle.connected.result(timeout=TIMEOUT_S)
        wait_for(lambda: np.isfinite(vehicle.state().position_ned_m).all(), "home")
        start = np.array([0.0, 0.0, -2.5])
        vehicle.goto(start, vehicle.state().yaw).result(timeout=20)
        wait_for(lambda: np.linalg.norm(vehicle.state().position_ned_m - start) < 0.2, "start")
        rt.start()
        seg = source.pattern.tracked_segments_m
        rt.set_reference(seg, np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1))).result(10)
        rt.call(lambda: setattr(rt, "tracker", OracleTracker(source))).result(10)
        s = vehicle.state()
        rt.set_goal(s.position_ned_m + np.array([0.0, 0.0, 1.0]), s.yaw + 0.2, "link").result(10)
        wait_for(lambda: rt.maneuver.state == ManeuverState.READY, f"ready ({rt.maneuver.reason})")
        rt.launch().result(10)
        wait_for(lambda: rt.maneuver.state == ManeuverState.RUNNING, "running")
        time.sleep(0.5)
        relay.cut(1.0)
        t_cut = time.monotonic()
        wait_for(lambda: rt.maneuver.state == ManeuverState.ABORTED, "the abort", 2.0)
        assert time.monotonic() - t_cut < 1.0  # the state went stale: 0.3 s, not the whole cut
        assert "vehicle state" in rt.maneuver.reason or "link" in rt.maneuver.reason
        assert not rt.command.any()
        wait_for(lambda: vehicle.state().flight_mode == "HOLD", "HOLD after the link is back", 10)
        wait_for(lambda: not vehicle.state().offboard, "the link to see offboard ended", 5)
        assert relay.dropped > 0
    finally:
        rt.stop()
        source.close()
        vehicle.close()
        relay.close()


_STREAMER = textwrap.dedent(
    f"""
    import sys, time
    from groundstation.vehicles.mavsdk_link import MavsdkVehicle
    v = MavsdkVehicle({URL!r}, command_timeout_s=5.0)
    v.connected.result(60)
    v.start_offboard().result(20)
    t0 = time.monotonic()
    while v.state().flight_mode != "OFFBOARD" and time.monotonic() - t0 < 20:
        v.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        time.sleep(0.02)
    print("OFFBOARD", flush=True)
    while True:
        v.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        time.sleep(0.02)
    """
)


def test_px4_leaves_offboard_when_the_station_is_killed(px4, flights):
    """Killed mid-offboard (no hold, no close): PX4's own failsafe ends offboard after
    COM_OF_LOSS_T (2 s in ../shared/px4-sitl's parameters)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _STREAMER], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL
    )
    try:
        line = proc.stdout.readline().decode()
        assert line.strip() == "OFFBOARD", f"the streaming station did not get offboard: {line!r}"
    finally:
        proc.kill()
        proc.wait(10)
    t_kill = time.monotonic()
    watcher = MavsdkVehicle(URL)
    try:
        watcher.connected.result(timeout=TIMEOUT_S)
        wait_for(lambda: watcher.state().flight_mode not in ("UNKNOWN", "OFFBOARD"), "failsafe", 15)
        assert time.monotonic() - t_kill < 15.0
        assert np.isfinite(watcher.state().position_ned_m).all()
    finally:
        watcher.close()
