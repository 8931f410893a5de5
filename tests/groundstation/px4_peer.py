"""A MAVLink peer that answers like PX4 for what the MAVSDK link uses, for tests without SITL.

It is built from pymavlink (MAVLink 2, common dialect) and runs on a background thread
(:class:`Px4Peer`) or in its own process (:class:`Px4PeerProcess`, which the link tests use: no
shared GIL, and :meth:`Px4PeerProcess.kill` is a real process death). It sends to
``127.0.0.1:port`` (the link listens there with ``udpin://127.0.0.1:port``) and reads replies on the
same socket, as PX4 SITL does towards MAVSDK. MAVSDK's own server plugins (``action_server``,
``telemetry_server``) were not used: their mode gate is a static allow-list
(``set_allowable_flight_modes``), so refusing OFFBOARD until setpoints stream, and integrating
SET_POSITION_TARGET_LOCAL_NED, would need ``mavlink_direct_server`` glue around a second MAVSDK
instance that itself shapes the answers; plain pymavlink keeps every byte under the test's control.

What it emulates (PX4 v1.15 behaviour, simplified):

- HEARTBEAT with ``MAV_AUTOPILOT_PX4``, ``MAV_TYPE_QUADROTOR`` and PX4 custom modes
  (``custom_mode = sub_mode << 24 | main_mode << 16``): POSCTL, AUTO.TAKEOFF, AUTO.LOITER (Hold),
  AUTO.LAND, AUTO.RTL, OFFBOARD.
- Streams SYS_STATUS (all sensors and the pre-arm check healthy), EXTENDED_SYS_STATE (landed state),
  ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION, BATTERY_STATUS,
  ALTITUDE and HIGHRES_IMU; MAV_CMD_SET_MESSAGE_INTERVAL changes their rates and
  MAV_CMD_REQUEST_MESSAGE sends one (AUTOPILOT_VERSION included); both are acknowledged.
- Parameters: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET on a small table
  (MIS_TAKEOFF_ALT is what MAVSDK's ``set_takeoff_altitude`` writes).
- COMMAND_LONG / COMMAND_INT: arm/disarm (disarm refused in the air unless forced with
  param2 = 21196, which is MAVSDK's ``kill``), NAV_TAKEOFF (refused when disarmed), NAV_LAND,
  NAV_RETURN_TO_LAUNCH, DO_SET_MODE. Switching to OFFBOARD is refused with
  MAV_RESULT_TEMPORARILY_REJECTED unless a SET_POSITION_TARGET_LOCAL_NED arrived within
  ``offboard_available_s``, as PX4 does; in OFFBOARD, no setpoint for ``offboard_loss_s``
  (COM_OF_LOSS_T) switches to Hold with a status text. Unknown commands get MAV_RESULT_UNSUPPORTED.
- SET_POSITION_TARGET_LOCAL_NED velocity setpoints in MAV_FRAME_BODY_NED (rotated by the current
  yaw only, the yaw-aligned frame PX4 uses) or MAV_FRAME_LOCAL_NED, with yaw rate, drive a kinematic
  vehicle (first-order velocity response, time constant ``velocity_tau_s``). Every setpoint is
  recorded with its receive time (:meth:`Px4Peer.setpoints`).
- :meth:`Px4Peer.refuse` makes it refuse a command (or a DO_SET_MODE to a given mode) with a result
  and a STATUSTEXT reason, the way PX4 reports a failed pre-flight check.

What it does NOT emulate: PX4's controllers and their slow horizontal velocity integral and drag
(it follows commands faster than PX4, see DESIGN.md), position/attitude setpoints, acceleration
setpoints and the type_mask beyond "velocity fields used", missions, geofence, RC and RC-loss,
battery drain and failsafes other than offboard loss, auto-disarm before takeoff
(COM_DISARM_PRFLT), estimator start-up time (it is ready at once), TIMESYNC, the event (events.json)
and component-metadata protocols, parameter types other than float/int32, MAVLink signing, and more
than one GCS (it talks to the address it was given and to whoever last wrote to it).
"""

from __future__ import annotations

import math
import multiprocessing
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "PX4_MODES",
    "Px4Peer",
    "Px4PeerProcess",
    "ReceivedCommand",
    "ReceivedSetpoint",
    "free_udp_port",
]

# PX4 main modes and AUTO sub modes (px4_custom_mode.h).
_MAIN_POSCTL, _MAIN_AUTO, _MAIN_OFFBOARD = 3, 4, 6
_SUB_TAKEOFF, _SUB_LOITER, _SUB_RTL, _SUB_LAND = 2, 3, 5, 6
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (_MAIN_POSCTL, 0),
    "AUTO.TAKEOFF": (_MAIN_AUTO, _SUB_TAKEOFF),
    "AUTO.LOITER": (_MAIN_AUTO, _SUB_LOITER),
    "AUTO.RTL": (_MAIN_AUTO, _SUB_RTL),
    "AUTO.LAND": (_MAIN_AUTO, _SUB_LAND),
    "OFFBOARD": (_MAIN_OFFBOARD, 0),
}
_MODE_NAMES = {v: k for k, v in PX4_MODES.items()}
_FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (MAVSDK kill)
_HOME_LAT_DEG, _HOME_LON_DEG, _HOME_ALT_M = 47.397742, 8.545594, 488.0  # PX4 SITL default
_LOCAL_ORIGIN_M = np.array([0.4, -0.3, -1.2])
"""Where PX4's local NED origin is, from home on the ground: EKF2 leaves it off the ground (1.2 m
up here). LOCAL_POSITION_NED and HOME_POSITION's x, y, z are relative to it, as PX4's are."""
_EARTH_R_M = 6_378_137.0
_G = 9.81

# Default stream intervals (s), roughly PX4's "onboard" MAVLink profile, faster for short tests.
_DEFAULT_INTERVALS_S = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.2,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.05,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.05,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 0.2,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 0.05,
}


@dataclass(frozen=True)
class ReceivedSetpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as received (``t_s`` is time.monotonic())."""

    t_s: float
    frame: int
    type_mask: int
    velocity: tuple[float, float, float]
    yaw_rate: float


@dataclass(frozen=True)
class ReceivedCommand:
    """One COMMAND_LONG / COMMAND_INT and the MAV_RESULT it got (``t_s`` is time.monotonic())."""

    t_s: float
    command: int
    params: tuple[float, ...]
    result: int


def _int(param: float) -> int:
    """A command parameter as an int; MAVSDK sends NaN for the ones it leaves unset."""
    return int(param) if math.isfinite(param) else -1


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Px4Peer:
    """A PX4-like MAVLink autopilot on a background thread (see the module docstring)."""

    def __init__(
        self,
        port: int,
        *,
        host: str = "127.0.0.1",
        system_id: int = 1,
        takeoff_speed_m_s: float = 3.0,
        land_speed_m_s: float = 2.0,
        velocity_tau_s: float = 0.2,
        offboard_available_s: float = 0.5,
        offboard_loss_s: float = 1.0,
    ) -> None:
        self._target = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, 0))
        self._sock.settimeout(0.005)
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self._mav.robust_parsing = True
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self._takeoff_speed = takeoff_speed_m_s
        self._land_speed = land_speed_m_s
        self._tau = velocity_tau_s
        self._offboard_available_s = offboard_available_s
        self._offboard_loss_s = offboard_loss_s
        self._intervals = dict(_DEFAULT_INTERVALS_S)
        self._next_due = dict.fromkeys(self._intervals, 0.0)
        self._refusals: dict[int | str, tuple[int, str]] = {}
        self._setpoints: list[ReceivedSetpoint] = []
        self._commands: list[ReceivedCommand] = []
        self.errors: list[Exception] = []
        self.params: dict[str, float] = {
            "MIS_TAKEOFF_ALT": 2.5,
            "COM_OF_LOSS_T": offboard_loss_s,
            "MPC_LAND_SPEED": land_speed_m_s,
            "RTL_RETURN_ALT": 30.0,
        }
        # Vehicle state (world NED, yaw-aligned body velocities rotate by yaw).
        self.position_ned = np.zeros(3)
        self.velocity_ned = np.zeros(3)
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.armed = False
        self.in_air = False
        self.mode = "POSCTL"
        self._accel_ned = np.zeros(3)
        self._hold_ned = np.zeros(3)
        self._takeoff_alt_m = 0.0
        self._offboard_v_ned = np.zeros(3)
        self._offboard_yaw_rate = 0.0
        self._last_setpoint_t = -math.inf
        self._landed_since = -math.inf

    # ---- control -----------------------------------------------------------------------------

    def start(self) -> Px4Peer:
        self._thread = threading.Thread(target=self._run, name="px4-peer", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop answering and sending, like a PX4 process that died.

        Raises the first error the peer met while handling a message, if any.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._sock.close()
        if self.errors:
            raise RuntimeError(
                f"the PX4 peer failed on {len(self.errors)} message(s)"
            ) from self.errors[0]

    def __enter__(self) -> Px4Peer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def refuse(
        self, command: int | str, result: int = mavlink.MAV_RESULT_DENIED, reason: str = ""
    ) -> None:
        """Refuse a MAV_CMD (int) or a DO_SET_MODE to a PX4 mode (str, e.g. "OFFBOARD")."""
        with self._lock:
            self._refusals[command] = (result, reason)

    def setpoints(self) -> list[ReceivedSetpoint]:
        with self._lock:
            return list(self._setpoints)

    def commands(self) -> list[ReceivedCommand]:
        """Every command answered so far, in order."""
        with self._lock:
            return list(self._commands)

    def snapshot(self) -> dict:
        with self._lock:
            return {
                "position_ned": self.position_ned.copy(),
                "velocity_ned": self.velocity_ned.copy(),
                "yaw": self.yaw,
                "armed": self.armed,
                "in_air": self.in_air,
                "mode": self.mode,
            }

    def set_yaw(self, yaw_rad: float) -> None:
        with self._lock:
            self.yaw = yaw_rad

    def stop_stream(self, msg_id: int) -> None:
        """Stop sending one stream, e.g. LOCAL_POSITION_NED as PX4 does without a local
        position estimate (the other streams go on)."""
        with self._lock:
            self._intervals[msg_id] = 0.0

    def param(self, name: str) -> float:
        with self._lock:
            return self.params[name]

    # ---- main loop ---------------------------------------------------------------------------

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                data = b""
            except OSError:
                if self._stop.is_set():
                    return
                data = b""
            if data:
                self._target = addr  # answer whoever talks to us, as PX4 does
                for msg in self._mav.parse_buffer(data) or []:
                    try:
                        self._handle(msg)
                    except Exception as e:  # kept for stop() to raise: a broken peer fails tests
                        self.errors.append(e)
            now = time.monotonic()
            with self._lock:
                self._step(now, now - last)
            last = now
            self._send_due(now)

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        try:
            self._sock.sendto(msg.pack(self._mav), self._target)
        except OSError:
            pass  # nobody listening yet: PX4 keeps sending too

    def _send_due(self, now: float) -> None:
        for msg_id, interval in list(self._intervals.items()):
            if interval > 0 and now >= self._next_due[msg_id]:
                self._next_due[msg_id] = now + interval
                self._send_stream(msg_id)

    def _status_text(self, severity: int, text: str) -> None:
        self._send(self._mav.statustext_encode(severity, text.encode()[:50]))

    # ---- vehicle model -----------------------------------------------------------------------

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            self._hold_ned = self.position_ned.copy()
        self.mode = mode

    def _step(self, now: float, dt: float) -> None:
        if dt <= 0:
            return
        p, v = self.position_ned, self.velocity_ned
        yaw_rate = 0.0
        if self.mode == "OFFBOARD" and now - self._last_setpoint_t > self._offboard_loss_s:
            self._set_mode("AUTO.LOITER")
            self._status_text(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard lost, Hold")
        if not self.armed:
            target = v + np.array([0.0, 0.0, _G * dt]) if self.in_air else np.zeros(3)
        elif self.mode == "OFFBOARD":
            target, yaw_rate = self._offboard_v_ned.copy(), self._offboard_yaw_rate
        elif self.mode == "AUTO.TAKEOFF":
            target = np.array([0.0, 0.0, -self._takeoff_speed])
            if -p[2] >= self._takeoff_alt_m:
                self._set_mode("AUTO.LOITER")
        elif self.mode == "AUTO.LAND":
            target = np.array([0.0, 0.0, self._land_speed])
        elif self.mode == "AUTO.RTL":
            to_home = -p.copy()
            to_home[2] = 0.0
            dist = np.linalg.norm(to_home)
            target = to_home / dist * min(3.0, dist) if dist > 0.2 else np.zeros(3)
            if dist <= 0.2:
                target[2] = self._land_speed
        else:  # POSCTL without sticks, AUTO.LOITER: hold the position where the mode began
            target = np.clip(self._hold_ned - p, -2.0, 2.0) if self.in_air else np.zeros(3)
        if not self.in_air and self.armed and target[2] >= 0:
            target = np.zeros(3)
        alpha = 1.0 if not self.armed else min(1.0, dt / self._tau)
        v_new = v + alpha * (target - v)
        self._accel_ned = (v_new - v) / dt
        self.velocity_ned = v_new
        self.position_ned = p + v_new * dt
        self.yaw = (self.yaw + yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
        self.yaw_rate = yaw_rate
        if self.position_ned[2] < -0.05:
            self.in_air = True
        elif self.in_air and self.velocity_ned[2] >= 0:
            self.position_ned[2] = 0.0
            self.velocity_ned[:] = 0.0
            self.in_air = False
            self._landed_since = now  # PX4 stays in Land / Return until it disarms
        if self.armed and not self.in_air and now - self._landed_since > 2.0:
            if self._landed_since > -math.inf:  # COM_DISARM_LAND: disarm 2 s after landing
                self.armed = False
                self._landed_since = -math.inf
                self._status_text(mavlink.MAV_SEVERITY_INFO, "Disarmed by landing")

    # ---- incoming messages -------------------------------------------------------------------

    def _handle(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._handle_setpoint(msg)
        elif kind == "PARAM_SET":
            name = msg.param_id.rstrip("\x00")
            with self._lock:
                if name in self.params:
                    self.params[name] = msg.param_value
            self._send_param(name)
        elif kind == "PARAM_REQUEST_READ":
            names = list(self.params)
            name = msg.param_id.rstrip("\x00")
            if msg.param_index >= 0 and msg.param_index < len(names):
                name = names[msg.param_index]
            if name in self.params:
                self._send_param(name)
        elif kind == "PARAM_REQUEST_LIST":
            for name in self.params:
                self._send_param(name)

    def _send_param(self, name: str) -> None:
        names = list(self.params)
        if name not in self.params:
            return
        self._send(
            self._mav.param_value_encode(
                name.encode(),
                float(self.params[name]),
                mavlink.MAV_PARAM_TYPE_REAL32,
                len(names),
                names.index(name),
            )
        )

    def _handle_setpoint(self, msg: mavlink.MAVLink_message) -> None:
        now = time.monotonic()
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        with self._lock:
            self._setpoints.append(
                ReceivedSetpoint(now, msg.coordinate_frame, msg.type_mask, tuple(v), msg.yaw_rate)
            )
            self._last_setpoint_t = now
            if msg.coordinate_frame in (
                mavlink.MAV_FRAME_BODY_NED,
                mavlink.MAV_FRAME_BODY_OFFSET_NED,
            ):
                # PX4 rotates body velocities by the current yaw only (yaw-aligned, level frame).
                c, s = math.cos(self.yaw), math.sin(self.yaw)
                v = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
            self._offboard_v_ned = v
            self._offboard_yaw_rate = float(msg.yaw_rate)

    def _handle_command(self, msg: mavlink.MAVLink_message) -> None:
        cmd = msg.command
        with self._lock:
            result, reason = self._decide(cmd, msg)
            params = tuple(float(getattr(msg, f"param{i}", math.nan)) for i in range(1, 8))
            self._commands.append(ReceivedCommand(time.monotonic(), cmd, params, result))
        self._send(
            self._mav.command_ack_encode(
                cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
        if reason:
            self._status_text(mavlink.MAV_SEVERITY_CRITICAL, reason)
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and result == mavlink.MAV_RESULT_ACCEPTED:
            self._send_stream(_int(msg.param1))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_stream(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)

    def _decide(self, cmd: int, msg: mavlink.MAVLink_message) -> tuple[int, str]:
        """Apply one command under the lock; return (MAV_RESULT, status text or "")."""
        ok, denied, busy = (
            mavlink.MAV_RESULT_ACCEPTED,
            mavlink.MAV_RESULT_DENIED,
            mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
        )
        if cmd in self._refusals:
            return self._refusals[cmd]
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                if self.in_air and not self.armed:
                    return denied, "Arming denied: vehicle not landed"
                self.armed = True
                self._landed_since = -math.inf
                return ok, ""
            if self.in_air and msg.param2 != _FORCE_MAGIC:
                return denied, "Disarming denied: not landed"
            self.armed = False
            return ok, ""
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                return denied, "Takeoff denied: disarmed"
            # param7 is the AMSL altitude (MAVSDK sends home + MIS_TAKEOFF_ALT) or NaN.
            alt = msg.param7 - _HOME_ALT_M if math.isfinite(msg.param7) else math.nan
            self._takeoff_alt_m = alt if alt > 0 else float(self.params["MIS_TAKEOFF_ALT"])
            self._set_mode("AUTO.TAKEOFF")
            return ok, ""
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            self._set_mode("AUTO.LAND")
            return ok, ""
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if not self.in_air:
                return denied, "RTL denied: landed"
            self._set_mode("AUTO.RTL")
            return ok, ""
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            mode = _MODE_NAMES.get((_int(msg.param2), _int(msg.param3)))
            if mode is None:
                return mavlink.MAV_RESULT_UNSUPPORTED, ""
            if mode in self._refusals:
                return self._refusals[mode]
            if mode == "OFFBOARD":
                age = time.monotonic() - self._last_setpoint_t
                if age > self._offboard_available_s:
                    return busy, "Switching to Offboard is currently not available"
            self._set_mode(mode)
            return ok, ""
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = _int(msg.param1), msg.param2
            if msg_id not in self._intervals:
                return mavlink.MAV_RESULT_UNSUPPORTED, ""
            if interval_us == 0:
                self._intervals[msg_id] = _DEFAULT_INTERVALS_S[msg_id]
            else:
                self._intervals[msg_id] = -1.0 if interval_us < 0 else interval_us * 1e-6
            self._next_due[msg_id] = 0.0
            return ok, ""
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            known = set(_DEFAULT_INTERVALS_S) | {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
            return (ok if _int(msg.param1) in known else mavlink.MAV_RESULT_UNSUPPORTED), ""
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return ok, ""
        return mavlink.MAV_RESULT_UNSUPPORTED, ""

    # ---- outgoing telemetry ------------------------------------------------------------------

    def _send_stream(self, msg_id: int) -> None:
        with self._lock:
            msg = self._encode(msg_id)
        if msg is not None:
            self._send(msg)

    def _encode(self, msg_id: int) -> mavlink.MAVLink_message | None:
        m, now = self._mav, time.monotonic()
        t_ms = int((now - self._t0) * 1e3) & 0xFFFFFFFF
        t_us = int((now - self._t0) * 1e6)
        p, v = self.position_ned, self.velocity_ned
        lat = _HOME_LAT_DEG + math.degrees(p[0] / _EARTH_R_M)
        lon = _HOME_LON_DEG + math.degrees(
            p[1] / (_EARTH_R_M * math.cos(math.radians(_HOME_LAT_DEG)))
        )
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            main, sub = PX4_MODES[self.mode]
            base = (
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            return m.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                base,
                (sub << 24) | (main << 16),
                state,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = 0x3FFFFFFF & ~(
                1 << 29
            )  # every onboard sensor/controller bit, incl. PREARM_CHECK
            sensors |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
            return m.sys_status_encode(
                sensors, sensors, sensors, 200, 16200, 500, 80, 0, 0, 0, 0, 0, 0
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if not self.in_air:
                landed = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif self.mode == "AUTO.TAKEOFF":
                landed = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif self.mode == "AUTO.LAND":
                landed = mavlink.MAV_LANDED_STATE_LANDING
            else:
                landed = mavlink.MAV_LANDED_STATE_IN_AIR
            return m.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, landed)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch = self._tilt()
            return m.attitude_encode(t_ms, roll, pitch, self.yaw, 0.0, 0.0, self.yaw_rate)
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return m.local_position_ned_encode(t_ms, *(p - _LOCAL_ORIGIN_M), *v)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            hdg = int(math.degrees(self.yaw) % 360 * 100)
            return m.global_position_int_encode(
                t_ms, int(lat * 1e7), int(lon * 1e7), int((_HOME_ALT_M - p[2]) * 1e3),
                int(-p[2] * 1e3), int(v[0] * 100), int(v[1] * 100), int(v[2] * 100), hdg,
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            return m.gps_raw_int_encode(
                t_us, mavlink.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7),
                int((_HOME_ALT_M - p[2]) * 1e3), 80, 120, int(np.hypot(v[0], v[1]) * 100), 0, 12,
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return m.home_position_encode(
                int(_HOME_LAT_DEG * 1e7), int(_HOME_LON_DEG * 1e7), int(_HOME_ALT_M * 1e3),
                *(-_LOCAL_ORIGIN_M), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us,
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            cells = [4050] * 4 + [65535] * 6
            return m.battery_status_encode(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
                500, 100, -1, 80,
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_ALTITUDE:
            h = -p[2]
            return m.altitude_encode(t_us, h, _HOME_ALT_M + h, h, h, h, h)
        if msg_id == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU:
            roll, pitch = self._tilt()
            f = self._accel_ned - np.array([0.0, 0.0, _G])  # specific force, NED
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            f_body = np.array([c * f[0] + s * f[1], -s * f[0] + c * f[1], f[2]])
            return m.highres_imu_encode(
                t_us, *f_body, 0.0, 0.0, self.yaw_rate, 0.2, 0.0, 0.4, 1013.0, 0.0, -p[2], 25.0,
                0x1FFF, 0,
            )  # fmt: skip
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            )
            version = (
                (1 << 24) | (15 << 16) | (4 << 8) | 255
            )  # v1.15.4, FIRMWARE_VERSION_TYPE_OFFICIAL
            return m.autopilot_version_encode(
                caps, version, version, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5058340000000001
            )
        return None

    def _tilt(self) -> tuple[float, float]:
        """Roll and pitch a multirotor needs for the current horizontal acceleration."""
        a = self._accel_ned
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        a_fwd, a_right = c * a[0] + s * a[1], -s * a[0] + c * a[1]
        return math.atan2(a_right, _G), -math.atan2(a_fwd, _G)


def _serve(conn, port: int, kwargs: dict) -> None:
    """Child process: run a peer and answer method calls from the parent over ``conn``.

    It stands for an autopilot, which has a processor of its own: at the loop's priority
    (loop.nice, where allowed), a busy test host does not starve its telemetry (issue 22)."""
    from evtau.config import LoopConfig
    from groundstation.priority import raise_this_thread

    raise_this_thread(LoopConfig().nice)  # its threads, started next, inherit it
    peer = Px4Peer(port, **kwargs).start()
    while True:
        name, args = conn.recv()
        if name == "stop":
            try:
                peer.stop()
                conn.send(None)
            except RuntimeError as e:  # the peer broke on a message: tell the test
                conn.send(RuntimeError(f"{e}: {e.__cause__!r}"))
            return
        conn.send(getattr(peer, name)(*args))


class Px4PeerProcess:
    """A :class:`Px4Peer` in its own process, so it neither shares the GIL with the link under
    test (its receive times then measure the link, not the test process) nor survives a
    :meth:`kill` (SIGKILL, like a PX4 process or a radio dying). Same query methods as the peer.
    """

    def __init__(self, port: int, **kwargs) -> None:
        ctx = multiprocessing.get_context("spawn")  # never fork a process running MAVSDK threads
        self._conn, child = ctx.Pipe()
        self._lock = threading.Lock()
        self._process = ctx.Process(target=_serve, args=(child, port, kwargs), daemon=True)

    def start(self) -> Px4PeerProcess:
        self._process.start()
        return self

    def _call(self, name: str, *args):
        with self._lock:
            if not self._process.is_alive():
                raise RuntimeError("the PX4 peer process is not running")
            self._conn.send((name, args))
            if not self._conn.poll(5.0):
                raise TimeoutError(f"the PX4 peer did not answer {name}()")
            return self._conn.recv()

    def refuse(self, command: int | str, result: int = mavlink.MAV_RESULT_DENIED, reason: str = ""):
        return self._call("refuse", command, result, reason)

    def setpoints(self) -> list[ReceivedSetpoint]:
        return self._call("setpoints")

    def commands(self) -> list[ReceivedCommand]:
        return self._call("commands")

    def snapshot(self) -> dict:
        return self._call("snapshot")

    def set_yaw(self, yaw_rad: float) -> None:
        self._call("set_yaw", yaw_rad)

    def param(self, name: str) -> float:
        return self._call("param", name)

    def stop_stream(self, msg_id: int) -> None:
        self._call("stop_stream", msg_id)

    def kill(self) -> None:
        """SIGKILL: the peer stops mid-stream without a word."""
        self._process.kill()
        self._process.join(timeout=5.0)

    def stop(self) -> None:
        """Stop the peer; raises if it failed on a message meanwhile."""
        error = self._call("stop") if self._process.is_alive() else None
        self._process.join(timeout=5.0)
        if error is not None:
            raise error

    def __enter__(self) -> Px4PeerProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
