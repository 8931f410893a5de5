"""The MAVSDK link through the real mavsdk 4.x library, against a PX4-like MAVLink peer.

Every wait has a timeout, so a hang fails the test instead of blocking CI.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from px4_peer import PX4_MODES, Px4Peer, Px4PeerProcess, free_udp_port
from pymavlink.dialects.v20 import common as mavlink

from groundstation.vehicles.base import Message, Vehicle, VehicleError
from groundstation.vehicles.mavsdk_link import MavsdkVehicle

TIMEOUT_S = 5.0
LINK_TIMEOUT_S = 0.5


def wait_for(predicate: Callable[[], bool], what: str, timeout_s: float = TIMEOUT_S) -> float:
    """Poll until ``predicate()``; return the seconds it took, fail after ``timeout_s``."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.01)
    return time.monotonic() - t0


def wait_for_message(vehicle: MavsdkVehicle, text: str, timeout_s: float = 2.0) -> list[Message]:
    """Drain the vehicle's messages until one contains ``text``; return all drained."""
    seen: list[Message] = []

    def found() -> bool:
        seen.extend(vehicle.messages())
        return any(text in m.text for m in seen)

    wait_for(found, f"a message containing {text!r}", timeout_s)
    return seen


@pytest.fixture
def link() -> Iterator[tuple[MavsdkVehicle, Px4PeerProcess]]:
    port = free_udp_port()
    vehicle = MavsdkVehicle(
        f"udpin://127.0.0.1:{port}", connect_timeout_s=TIMEOUT_S, link_timeout_s=LINK_TIMEOUT_S
    )
    peer = Px4PeerProcess(port).start()
    try:
        vehicle.connected.result(timeout=TIMEOUT_S + 1)
        wait_for(lambda: vehicle.state().link_ok, "telemetry")
        wait_for(lambda: np.all(np.isfinite(vehicle.state().position_ned_m)), "home position")
        yield vehicle, peer
    finally:
        vehicle.close()
        peer.stop()


@pytest.fixture
def airborne(link) -> tuple[MavsdkVehicle, Px4PeerProcess]:
    vehicle, peer = link
    vehicle.arm().result(timeout=TIMEOUT_S)
    vehicle.takeoff(3.0).result(timeout=TIMEOUT_S)
    wait_for(lambda: peer.snapshot()["mode"] == "AUTO.LOITER", "takeoff to finish")
    wait_for(lambda: vehicle.state().flight_mode == "HOLD", "Hold after takeoff")
    return vehicle, peer


def mode_commands(peer: Px4PeerProcess, mode: str, after_s: float = -math.inf):
    main, sub = PX4_MODES[mode]
    return [
        c
        for c in peer.commands()
        if c.command == mavlink.MAV_CMD_DO_SET_MODE
        and (c.params[1], c.params[2]) == (main, sub)
        and c.t_s >= after_s
    ]


def test_connect_sees_telemetry(link):
    vehicle, peer = link
    assert isinstance(vehicle, Vehicle)
    wait_for(lambda: vehicle.state().flight_mode == "POSCTL", "flight mode from the heartbeat")
    wait_for(lambda: np.all(np.isfinite(vehicle.state().position_ned_m)), "home position")
    s = vehicle.state()
    assert s.link_ok and s.health_ok and not s.armed and not s.in_air and not s.offboard
    assert s.telemetry_age_s < LINK_TIMEOUT_S
    # on the ground at home, though the peer's local origin is 1.2 m up (as PX4's often is)
    np.testing.assert_allclose(s.position_ned_m, 0.0, atol=1e-3)
    assert s.battery_percent == pytest.approx(80.0)
    assert any("connected" in m.text for m in vehicle.messages())


def test_arm_and_takeoff_update_telemetry(airborne):
    vehicle, peer = airborne
    assert peer.param("MIS_TAKEOFF_ALT") == pytest.approx(3.0)  # set_takeoff_altitude reached it
    s = vehicle.state()
    assert s.armed and s.in_air
    assert s.position_ned_m[2] == pytest.approx(-3.0, abs=0.5)  # the peer overshoots a little
    assert s.height_above_ground_m == pytest.approx(-s.position_ned_m[2], abs=0.1)
    assert s.velocity_ned_m_s.shape == (3,)


def test_offboard_streams_newest_command_in_the_yaw_aligned_body_frame(airborne):
    vehicle, peer = airborne
    peer.set_yaw(math.pi / 2)  # facing east: forward is +E, right is -N
    wait_for(lambda: abs(vehicle.state().yaw - math.pi / 2) < 0.01, "yaw telemetry")
    t_start = time.monotonic()
    vehicle.set_velocity_body(5.0, 0.0, 0.0, 0.0)  # stale: start_offboard must not fly it
    vehicle.start_offboard().result(timeout=TIMEOUT_S)
    assert vehicle.state().offboard

    # The zero setpoint went out before the mode switch, which the peer (like PX4) requires.
    switch = mode_commands(peer, "OFFBOARD", t_start)
    assert [c.result for c in switch] == [mavlink.MAV_RESULT_ACCEPTED]
    before = [sp for sp in peer.setpoints() if t_start <= sp.t_s < switch[0].t_s]
    assert before and all(sp.velocity == (0.0, 0.0, 0.0) for sp in before)
    assert all(sp.frame == mavlink.MAV_FRAME_BODY_NED for sp in before)

    p0 = vehicle.state().position_ned_m
    for _ in range(15):  # the control loop replacing its command; the newest one wins
        vehicle.set_velocity_body(1.0, 0.5, 0.0, 0.0)
        time.sleep(0.1)
    v = vehicle.state().velocity_ned_m_s
    np.testing.assert_allclose(v, [-0.5, 1.0, 0.0], atol=0.1)
    d = vehicle.state().position_ned_m - p0
    assert d[1] > 0.8 and d[0] < -0.4 and abs(d[2]) < 0.1

    yaw0 = vehicle.state().yaw
    for _ in range(10):  # refreshed like the loop does: a command older than 0.2 s stops
        vehicle.set_velocity_body(0.0, 0.0, 0.0, 45.0)
        time.sleep(0.1)
    assert (vehicle.state().yaw - yaw0) == pytest.approx(math.radians(45.0), abs=0.15)
    t_end = time.monotonic()

    t = np.array([sp.t_s for sp in peer.setpoints() if switch[0].t_s <= sp.t_s <= t_end])
    duration = t_end - switch[0].t_s
    assert duration >= 2.0
    # The stream runs on an absolute 50 Hz schedule; the mean interval measures its rate (the
    # 1 % allows for scheduling jitter of the first and last tick, ~0.1 % over 2.5 s).
    rate_hz = (len(t) - 1) / (t[-1] - t[0])
    assert rate_hz >= 50.0 * 0.99, f"{rate_hz:.1f} Hz"
    assert np.diff(t).max() <= 0.1, f"gap of {np.diff(t).max() * 1e3:.0f} ms"
    assert peer.snapshot()["mode"] == "OFFBOARD"
    assert not [sp for sp in peer.setpoints() if sp.velocity[0] == 5.0]  # the stale command


def test_a_command_the_loop_stops_refreshing_becomes_zero(airborne):
    """The runtime's watchdog runs in its loop; if the loop itself stalls, the link must not
    stream its last command on (MAVSDK and PX4 would fly it until the link drops)."""
    vehicle, peer = airborne
    vehicle.start_offboard().result(timeout=TIMEOUT_S)
    for _ in range(5):
        vehicle.set_velocity_body(1.0, 0.0, 0.0, 0.0)
        time.sleep(0.05)
    t_last = time.monotonic()  # the loop "stalls" here
    messages = wait_for_message(vehicle, "the control loop stalled", timeout_s=2.0)
    time.sleep(0.3)
    sent = [sp for sp in peer.setpoints() if sp.t_s >= t_last + 0.3]
    assert sent and all(sp.velocity == (0.0, 0.0, 0.0) for sp in sent)
    early = [sp for sp in peer.setpoints() if t_last + 0.05 <= sp.t_s < t_last + 0.15]
    assert early and all(sp.velocity[0] == 1.0 for sp in early)  # not before the timeout
    wait_for(lambda: np.linalg.norm(vehicle.state().velocity_ned_m_s) < 0.1, "the vehicle to stop")
    vehicle.set_velocity_body(0.5, 0.0, 0.0, 0.0)  # the loop is back: its command flies
    wait_for(lambda: peer.setpoints()[-1].velocity[0] == 0.5, "the fresh command")
    assert any("resumed" in m.text for m in messages + vehicle.messages())


def test_hold_from_offboard_is_zero_velocity_then_hold(airborne):
    vehicle, peer = airborne
    vehicle.start_offboard().result(timeout=TIMEOUT_S)

    def forward_fast():  # the command refreshed at every poll, as the loop does (a stale one stops)
        vehicle.set_velocity_body(1.0, 0.0, 0.0, 0.0)
        return vehicle.state().velocity_ned_m_s[0] > 0.8

    wait_for(forward_fast, "moving forward")
    t_abort = time.monotonic()
    vehicle.hold().result(timeout=TIMEOUT_S)

    [hold] = mode_commands(peer, "AUTO.LOITER", t_abort)
    assert hold.result == mavlink.MAV_RESULT_ACCEPTED
    between = [sp for sp in peer.setpoints() if t_abort <= sp.t_s < hold.t_s]
    assert between and between[-1].velocity == (0.0, 0.0, 0.0)
    s = vehicle.state()
    assert not s.offboard
    time.sleep(0.8)  # the stream has stopped: nothing more is commanded
    late = [sp for sp in peer.setpoints() if sp.t_s > hold.t_s]
    # after the switch to Hold only zeros may still arrive (MAVSDK may resend the last, zero,
    # setpoint for a while on a loaded machine; PX4 in Hold ignores them): never a motion
    assert all(sp.velocity == (0.0, 0.0, 0.0) for sp in late)
    wait_for(lambda: vehicle.state().flight_mode == "HOLD", "Hold reported")
    wait_for(lambda: np.linalg.norm(vehicle.state().velocity_ned_m_s) < 0.05, "stopped")


def test_link_loss_mid_offboard_is_detected_and_reported(airborne):
    vehicle, peer = airborne
    port = int(vehicle.url.rsplit(":", 1)[1])
    vehicle.start_offboard().result(timeout=TIMEOUT_S)
    for _ in range(6):  # the control loop commanding 0.5 m/s when the link dies
        vehicle.set_velocity_body(0.5, 0.0, 0.0, 0.0)
        time.sleep(0.05)
    vehicle.messages()
    peer.kill()  # the autopilot (or the radio) dies
    took = wait_for(lambda: not vehicle.state().link_ok, "link_ok to drop", timeout_s=2.0)
    assert took <= LINK_TIMEOUT_S + 0.1  # the newest sample was at most 50 ms old when it died
    seen = wait_for_message(vehicle, "link lost", timeout_s=1.0)  # the operator is told
    [lost] = [m for m in seen if "link lost" in m.text]
    assert lost.severity == "error"
    assert vehicle.state().telemetry_age_s > LINK_TIMEOUT_S

    # The autopilot comes back (a reboot, the radio in range again): the stale 0.5 m/s command
    # is not resumed, the stream carries zero velocity.
    with Px4PeerProcess(port) as again:
        wait_for(lambda: vehicle.state().link_ok, "the link to come back")
        wait_for_message(vehicle, "link up")
        wait_for(lambda: len(again.setpoints()) >= 5, "setpoints at the new peer")
        assert all(sp.velocity == (0.0, 0.0, 0.0) for sp in again.setpoints())


def test_a_link_without_position_telemetry_is_up_with_a_stale_state(airborne):
    """PX4 stops LOCAL_POSITION_NED when it has no local position estimate: the link stays up
    (attitude, battery, modes arrive), the state's age grows (the runtime refuses to fly on it)."""
    vehicle, peer = airborne
    assert vehicle.state().telemetry_age_s < 0.2
    peer.stop_stream(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    wait_for(lambda: vehicle.state().telemetry_age_s > 0.4, "the state to age", timeout_s=2.0)
    assert vehicle.state().link_ok


def test_refused_arm_is_a_clear_vehicle_error(link):
    vehicle, peer = link
    peer.refuse(
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_RESULT_DENIED,
        "Arming denied: Resolve system health failures first",
    )
    with pytest.raises(VehicleError, match=r"arm refused: COMMAND_DENIED"):
        vehicle.arm().result(timeout=TIMEOUT_S)
    seen = wait_for_message(vehicle, "Arming denied")  # PX4's own reason, as a status text
    texts = [(m.severity, m.text) for m in seen]
    assert (
        "error",
        "arm refused: COMMAND_DENIED: denied by the autopilot (its status text says why)",
    ) in texts
    assert not vehicle.state().armed and not peer.snapshot()["armed"]


def test_refused_offboard_start_leaves_the_vehicle_holding(airborne):
    vehicle, peer = airborne
    peer.refuse("OFFBOARD", mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Offboard not available")
    t0 = time.monotonic()
    # MAVSDK reports PX4's TEMPORARILY_REJECTED as COMMAND_DENIED.
    with pytest.raises(VehicleError, match="offboard start refused: COMMAND_DENIED.*told to hold"):
        vehicle.start_offboard().result(timeout=TIMEOUT_S)
    assert not vehicle.state().offboard
    [hold] = mode_commands(peer, "AUTO.LOITER", t0)
    assert hold.result == mavlink.MAV_RESULT_ACCEPTED
    assert all(sp.velocity == (0.0, 0.0, 0.0) for sp in peer.setpoints() if sp.t_s >= t0)
    assert peer.snapshot()["mode"] == "AUTO.LOITER"


def test_disarm_in_air_is_refused_and_kill_forces_it(airborne):
    vehicle, peer = airborne
    with pytest.raises(VehicleError, match="disarm refused"):
        vehicle.disarm().result(timeout=TIMEOUT_S)
    assert peer.snapshot()["armed"]
    vehicle.kill().result(timeout=TIMEOUT_S)
    assert not peer.snapshot()["armed"]
    [kill] = [c for c in peer.commands() if c.params[:2] == (0.0, 21196.0)]
    assert kill.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def test_land_and_return_switch_modes(airborne):
    vehicle, peer = airborne
    vehicle.return_to_launch().result(timeout=TIMEOUT_S)
    assert peer.snapshot()["mode"] == "AUTO.RTL"
    wait_for(lambda: vehicle.state().flight_mode == "RTL", "Return reported")
    vehicle.land().result(timeout=TIMEOUT_S)
    wait_for(lambda: vehicle.state().flight_mode == "LAND", "Land reported")
    wait_for(lambda: not vehicle.state().in_air, "landed")
    with pytest.raises(ValueError, match="takeoff altitude"):
        vehicle.takeoff(-1.0)


# ---- the peer itself is faithful to PX4 where the link relies on it ---------------------------


class _RawGcs:
    """A bare pymavlink ground station on its own UDP port."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.peer_addr = None

    def recv(self, kind: str, timeout_s: float = 2.0, where=lambda m: True):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            try:
                data, self.peer_addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == kind and where(msg):
                    return msg
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer_addr)

    def set_mode(self, mode: str) -> int:
        main, sub = PX4_MODES[mode]
        self.send(
            self.mav.command_long_encode(
                1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0
            )
        )
        ack = self.recv("COMMAND_ACK", where=lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
        return ack.result

    def send_setpoint(self) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_BODY_NED, 0b0000_0101_1100_0111,
                0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
            )
        )  # fmt: skip


def test_peer_refuses_offboard_without_a_setpoint_stream_like_px4():
    gcs = _RawGcs()
    with Px4Peer(gcs.port, offboard_loss_s=0.5) as peer:
        hb = gcs.recv("HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert hb.custom_mode == PX4_MODES["POSCTL"][0] << 16
        assert gcs.set_mode("OFFBOARD") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        gcs.recv("STATUSTEXT", where=lambda m: "Offboard" in m.text)
        for _ in range(5):
            gcs.send_setpoint()
            time.sleep(0.05)
        assert gcs.set_mode("OFFBOARD") == mavlink.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        while True:  # keep the stream up until a heartbeat reports OFFBOARD
            gcs.send_setpoint()
            try:
                gcs.recv("HEARTBEAT", 0.05, where=lambda m: m.custom_mode == 6 << 16)
                break
            except AssertionError:
                assert time.monotonic() - t0 < 2.0, "no OFFBOARD heartbeat"
        # The stream stops: after COM_OF_LOSS_T the peer fails safe into Hold, as PX4 does.
        loiter = (PX4_MODES["AUTO.LOITER"][1] << 24) | (PX4_MODES["AUTO.LOITER"][0] << 16)
        gcs.recv("HEARTBEAT", timeout_s=3.0, where=lambda m: m.custom_mode == loiter)
        assert peer.snapshot()["mode"] == "AUTO.LOITER"


# ---- connection errors -----------------------------------------------------------------------


def test_bad_url_and_silent_port_are_clear_errors():
    with MavsdkVehicle("bogus://nowhere", connect_timeout_s=0.5) as vehicle:
        with pytest.raises(VehicleError, match="cannot open bogus://nowhere"):
            vehicle.connected.result(timeout=TIMEOUT_S)
    port = free_udp_port()
    with MavsdkVehicle(f"udpin://127.0.0.1:{port}", connect_timeout_s=0.5) as vehicle:
        with pytest.raises(VehicleError, match="not connected"):
            vehicle.arm().result(timeout=TIMEOUT_S)
        with pytest.raises(VehicleError, match=r"no autopilot heard .* within 0.5 s"):
            vehicle.connected.result(timeout=TIMEOUT_S)
        assert not vehicle.state().link_ok
    with pytest.raises(VehicleError, match="closed"):
        vehicle.arm().result(timeout=TIMEOUT_S)
    with pytest.raises(ValueError, match="setpoint_rate_hz must be a positive number, got 0"):
        MavsdkVehicle("udpin://127.0.0.1:1", setpoint_rate_hz=0)


_CLOSE_WHILE_STREAMING = """
import sys, time
sys.path.insert(0, sys.argv[2])
from px4_peer import Px4PeerProcess, free_udp_port
from groundstation.vehicles.mavsdk_link import MavsdkVehicle

for i in range(int(sys.argv[1])):
    port = free_udp_port()
    peer = Px4PeerProcess(port).start()
    v = MavsdkVehicle(f"udpin://127.0.0.1:{port}", connect_timeout_s=5, link_timeout_s=0.5)
    v.connected.result(6)
    t0 = time.monotonic()
    while not v.state().link_ok and time.monotonic() - t0 < 5:
        time.sleep(0.01)
    v.arm().result(5)
    v.takeoff(2.0).result(5)
    v.start_offboard().result(5)
    v.set_velocity_body(0.1, 0.0, 0.0, 0.0)
    time.sleep(0.05 * (i % 4))  # close at different points of the 50 Hz stream
    v.close()
    peer.stop()
print("closed", sys.argv[1])
"""


def test_closing_while_setpoints_stream_does_not_crash_the_process():
    """close() destroyed MAVSDK under a set_velocity_body still running in the link's pool: a
    segfault (seen once under load). The calls in flight end first now; 4 closes, one at each
    of four points of the 50 Hz stream."""
    import subprocess
    import sys
    from pathlib import Path

    out = subprocess.run(
        [sys.executable, "-c", _CLOSE_WHILE_STREAMING, "4", str(Path(__file__).parent)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert out.returncode == 0 and "closed 4" in out.stdout, (out.returncode, out.stderr[-1500:])
