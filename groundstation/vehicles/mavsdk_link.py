"""The PX4 vehicle link through MAVSDK 4.x (the native binding, ``mavsdk.asyncio``).

One asyncio loop, on its own daemon thread, owns every MAVSDK call. The public methods only hand
work to it with :func:`asyncio.run_coroutine_threadsafe` (actions, returning a
``concurrent.futures.Future``) or touch a lock-protected value (:meth:`MavsdkVehicle.state`,
:meth:`MavsdkVehicle.set_velocity_body`), so the control loop and the dashboard never block on the
vehicle.

Decisions written down here:

- Telemetry streams are consumed by one task each that keeps only the newest sample, so nothing
  queues up while nobody reads. Angular velocity comes from ATTITUDE (the attitude stream), height
  above ground from ALTITUDE's bottom clearance, else from the altitude above home.
- Positions are reported in the station's world frame: NED with its origin on the ground at the
  vehicle's home (PX4's ``HOME_POSITION``), not PX4's local origin, which EKF2 leaves anywhere
  from 0 to 2.6 m above the ground at each boot. Until home is heard the position is NaN (the
  state is not usable, and the preflight refuses). Home is held while offboard is active: PX4
  re-homes only on arming, and a home that moved mid-maneuver would move the goal with it.
- Ground truth, where the autopilot has it (PX4 SITL: SIH's ``HIL_STATE_QUATERNION``, asked for
  at ``truth_rate_hz``; the ground's altitude is SIH's ``SIH_LOC_H0``): :meth:`true_state` gives
  it in the same world frame (north/east from home, down from the ground), ``None`` elsewhere.
  The simulated camera renders what the vehicle truly sees, and the headless summary measures
  the pose error against the truth as well as against the estimate PX4 reports.
- The link is "up" while any telemetry is younger than ``link_timeout_s``. The state's
  ``telemetry_age_s`` is the age of the older of the newest position/velocity and attitude samples:
  a link that still delivers the battery or the flight mode but no position is up, with a stale
  state (the runtime refuses to launch or fly on one, ``limits.telemetry_timeout_s``).
- When the link goes down the stored velocity command becomes zero (a link that comes back never
  resumes a stale command) and the operator is told; MAVSDK and PX4's own offboard-loss failsafe
  take it from there.
- While offboard is active a task streams the newest command at ``setpoint_rate_hz``; MAVSDK
  additionally re-sends the last setpoint at 20 Hz by itself. A command older than
  ``command_timeout_s`` (the control loop stalled: it cannot zero the command itself) is streamed
  as zero velocity, and the operator is told; a fresh command resumes the stream.
  ``start_offboard`` resets the command to zero and sends it before ``start()``, as PX4 refuses
  offboard without a setpoint stream.
- ``hold()`` while offboard is the abort path: zero velocity, then Hold (MAVSDK's ``Offboard.stop``).
- MAVSDK's ``ActionError`` / ``OffboardError`` become :class:`VehicleError` with a readable reason
  and are logged; the vehicle is left safe (offboard refused → zero setpoint and Hold; offboard
  stop refused → it keeps streaming zero velocity).
- ``close()`` brings an offboard vehicle to Hold (best effort) before tearing the loop down.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import StatusTextType, TelemetryAsync, TelemetryError

from evtau.geometry.frames import euler_from_matrix, matrix_from_quaternion
from groundstation.priority import raise_this_thread
from groundstation.vehicles.base import (
    Message,
    MessageLog,
    VehicleError,
    VehicleState,
    failed_future,
)

__all__ = ["MavsdkVehicle"]

_ZERO = (0.0, 0.0, 0.0, 0.0)

# ActionResult / OffboardResult names, said for an operator.
_REASONS = {
    "NO_SYSTEM": "no vehicle connected",
    "CONNECTION_ERROR": "connection error",
    "BUSY": "the vehicle is busy with another command",
    "COMMAND_DENIED": "denied by the autopilot (its status text says why)",
    "COMMAND_DENIED_LANDED_STATE_UNKNOWN": "denied: the landed state is unknown",
    "COMMAND_DENIED_NOT_LANDED": "denied: the vehicle is not landed",
    "TIMEOUT": "no answer from the vehicle (timeout)",
    "UNSUPPORTED": "not supported by the autopilot",
    "PARAMETER_ERROR": "a parameter could not be set",
    "NO_SETPOINT_SET": "no setpoint was set before starting offboard",
    "FAILED": "failed",
}

# MAVSDK FlightMode names are used as they are (HOLD, OFFBOARD, TAKEOFF, LAND, POSCTL, ...), except
# where the simulated vehicle already names the same mode otherwise.
_MODE_NAMES = {"RETURN_TO_LAUNCH": "RTL"}
_STATE_STREAMS = ("position_velocity_ned", "attitude_euler")
"""The telemetry the vehicle's state is made of (its ``telemetry_age_s`` is theirs)."""

_EARTH_RADIUS_M = 6_371_000.0
"""Mean Earth radius: north/east from latitude/longitude differences (metres around home)."""


def _north_east_from_global(lat_deg: float, lon_deg: float, home) -> tuple[float, float]:
    """North/east (m) of a latitude/longitude from home (lat, lon, …), flat Earth around it."""
    north = math.radians(lat_deg - home[0]) * _EARTH_RADIUS_M
    east = math.radians(lon_deg - home[1]) * _EARTH_RADIUS_M * math.cos(math.radians(home[0]))
    return north, east


def _global_from_north_east(north_m: float, east_m: float, home) -> tuple[float, float]:
    """The inverse of :func:`_north_east_from_global`: (lat, lon) in degrees."""
    lat = home[0] + math.degrees(north_m / _EARTH_RADIUS_M)
    lon = home[1] + math.degrees(east_m / (_EARTH_RADIUS_M * math.cos(math.radians(home[0]))))
    return lat, lon


_SEVERITY = {
    StatusTextType.DEBUG: "info",
    StatusTextType.INFO: "info",
    StatusTextType.NOTICE: "info",
    StatusTextType.WARNING: "warning",
}


class _CountingExecutor(ThreadPoolExecutor):
    """The link's pool for MAVSDK's blocking C calls, knowing which are still running."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._running: set[Future] = set()
        self._running_lock = threading.Lock()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        fut = super().submit(fn, *args, **kwargs)
        with self._running_lock:
            self._running.add(fut)
        fut.add_done_callback(self._done)
        return fut

    def _done(self, fut: Future) -> None:
        with self._running_lock:
            self._running.discard(fut)

    def in_flight(self) -> set[Future]:
        with self._running_lock:
            return set(self._running)


def _udp_port_in_use(url: str) -> str:
    """Why a ``udpin://HOST:PORT`` cannot be ours (another process listens there), or "".

    MAVSDK binds its UDP port shared: a second ground station on the same port would connect
    too, and two stations would command one vehicle. So the port is tried alone first."""
    if not url.startswith("udpin://"):
        return ""
    host, _, port = url[len("udpin://") :].rpartition(":")
    try:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind((host or "0.0.0.0", int(port)))
        finally:
            probe.close()
    except ValueError:
        return ""  # not HOST:PORT: MAVSDK says what is wrong with it
    except OSError as exc:
        return (
            f"cannot open {url}: the port is in use ({exc.strerror}): is another ground station "
            "(or QGroundControl on this port) connected to the vehicle? One station commands it."
        )
    return ""


def _reason(error: ActionError | OffboardError) -> str:
    name = error.result.name
    return f"{name}: {_REASONS.get(name, name.lower().replace('_', ' '))}"


class MavsdkVehicle:
    """A PX4 vehicle (SITL or hardware) through MAVSDK; implements :class:`Vehicle`.

    ``url`` is a MAVSDK connection URL: ``udpin://0.0.0.0:14540`` for PX4 SITL,
    ``serial:///dev/ttyACM0:57600`` for a flight controller on USB or a telemetry radio.
    Construction returns at once; :attr:`connected` is a future that resolves when the autopilot
    has been found and telemetry subscribed, or raises :class:`VehicleError` after
    ``connect_timeout_s``. Actions before that fail with a :class:`VehicleError`.
    """

    def __init__(
        self,
        url: str,
        *,
        setpoint_rate_hz: float = 50.0,
        telemetry_rate_hz: float = 20.0,
        connect_timeout_s: float = 30.0,
        link_timeout_s: float = 1.0,
        command_timeout_s: float = 0.2,
        truth_rate_hz: float = 100.0,
        nice: int = 0,
    ) -> None:
        for key, value in (
            ("setpoint_rate_hz", setpoint_rate_hz),
            ("telemetry_rate_hz", telemetry_rate_hz),
            ("connect_timeout_s", connect_timeout_s),
            ("link_timeout_s", link_timeout_s),
            ("command_timeout_s", command_timeout_s),
            ("truth_rate_hz", truth_rate_hz),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"MavsdkVehicle: {key} must be a positive number, got {value!r}")
        self.name = f"mavsdk {url}"
        self.url = url
        self._setpoint_period_s = 1.0 / setpoint_rate_hz
        self._telemetry_rate_hz = telemetry_rate_hz
        self._truth_rate_hz = truth_rate_hz
        self._connect_timeout_s = connect_timeout_s
        self._link_timeout_s = link_timeout_s
        self._command_timeout_s = command_timeout_s
        self._nice = int(nice)
        """The link thread's priority (groundstation/priority.py); MAVSDK's threads inherit it."""
        self._executor: _CountingExecutor | None = None
        self._log = MessageLog()
        self._lock = threading.Lock()
        self._command = _ZERO
        self._command_t = time.monotonic()  # when the stored command was set
        self._samples: dict[str, Any] = {}
        self._last_rx_s: float | None = None
        self._rx_s: dict[str, float] = {}  # when each stream's newest sample arrived
        self._offboard_active = False
        self._offboard_seen = False  # telemetry has shown OFFBOARD since offboard started
        self._home_ned_m = np.full(3, np.nan)  # PX4 local NED of home (held while offboard)
        self._home_global: tuple[float, float, float] | None = None  # lat, lon (deg), AMSL (m)
        self._ground_amsl_m = math.nan  # SIH's ground altitude (truth), m
        self._truth: tuple[float, Any] | None = None  # (arrival, HIL_STATE_QUATERNION fields)
        self._closed = False
        # Owned by the loop thread:
        self._mavsdk: Mavsdk | None = None
        self._telemetry: TelemetryAsync | None = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardAsync | None = None
        self._tasks: list[asyncio.Task] = []
        self._streamer: asyncio.Task | None = None
        self._link_up = False

        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run_loop, name="mavsdk-link", daemon=True)
        self._thread.start()
        self.connected: Future = asyncio.run_coroutine_threadsafe(self._connect(), self._loop)

    # ---- the Vehicle interface (any thread, never blocks) ------------------------------------

    def state(self) -> VehicleState:
        now = time.monotonic()
        with self._lock:
            s, last, offboard = dict(self._samples), self._last_rx_s, self._offboard_active
            state_rx = min(self._rx_s.get(k, -math.inf) for k in _STATE_STREAMS)
            home_ned = self._home_ned_m
        age = now - last if last is not None else math.inf
        pv, euler, rates = s.get("position_velocity_ned"), s.get("attitude_euler"), s.get("rates")
        position = (
            np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m]) - home_ned
            if pv
            else np.full(3, np.nan)
        )
        velocity = (
            np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])
            if pv
            else np.full(3, np.nan)
        )
        height = math.nan
        if (altitude := s.get("altitude")) is not None and math.isfinite(
            altitude.bottom_clearance_m
        ):
            height = altitude.bottom_clearance_m
        elif (gps := s.get("position")) is not None:
            height = gps.relative_altitude_m
        battery = s.get("battery")
        mode = s.get("flight_mode")
        return VehicleState(
            t_s=last if last is not None else 0.0,
            position_ned_m=position,
            velocity_ned_m_s=velocity,
            roll=math.radians(euler.roll_deg) if euler else math.nan,
            pitch=math.radians(euler.pitch_deg) if euler else math.nan,
            yaw=math.radians(euler.yaw_deg) if euler else math.nan,
            angular_velocity_body=(
                np.array([rates.roll_rad_s, rates.pitch_rad_s, rates.yaw_rad_s])
                if rates
                else np.full(3, np.nan)
            ),
            height_above_ground_m=height,
            armed=bool(s.get("armed", False)),
            in_air=bool(s.get("in_air", False)),
            flight_mode=_MODE_NAMES.get(mode.name, mode.name) if mode is not None else "UNKNOWN",
            battery_percent=battery.remaining_percent if battery else math.nan,
            health_ok=bool(s.get("health_all_ok", False)),
            link_ok=age <= self._link_timeout_s,
            offboard=offboard,
            telemetry_age_s=max(0.0, now - state_rx),
        )

    def true_state(self) -> VehicleState | None:
        """The simulator's truth (PX4 SITL, SIH) in the world frame of :meth:`state`, or None
        where the autopilot sends none (hardware) or home or the ground are not known yet.

        Its ``telemetry_age_s`` is the truth sample's age; the flags are the estimate's."""
        with self._lock:
            truth, home, ground = self._truth, self._home_global, self._ground_amsl_m
        if truth is None or home is None or not math.isfinite(ground):
            return None
        rx_s, f = truth
        est = self.state()
        north, east = _north_east_from_global(f["lat"] * 1e-7, f["lon"] * 1e-7, home)
        R = matrix_from_quaternion(f["attitude_quaternion"])
        roll, pitch, yaw = euler_from_matrix(R)
        height = f["alt"] * 1e-3 - ground
        return replace(
            est,
            t_s=rx_s,
            position_ned_m=np.array([north, east, -height]),
            velocity_ned_m_s=np.array([f["vx"], f["vy"], f["vz"]], dtype=float) * 0.01,
            roll=roll,
            pitch=pitch,
            yaw=yaw,
            angular_velocity_body=np.array(
                [f["rollspeed"], f["pitchspeed"], f["yawspeed"]], dtype=float
            ),
            height_above_ground_m=height,
            telemetry_age_s=max(0.0, time.monotonic() - rx_s),
        )

    def set_velocity_body(
        self, forward_m_s: float, right_m_s: float, down_m_s: float, yawspeed_deg_s: float
    ) -> None:
        """Store the newest command (yaw-aligned body frame, yaw rate in deg/s); never blocks.

        A non-finite component makes the command zero and is reported: stop, never drift.
        """
        command = (float(forward_m_s), float(right_m_s), float(down_m_s), float(yawspeed_deg_s))
        if not all(math.isfinite(c) for c in command):
            self._log.add("error", f"non-finite velocity command {command} replaced by zero")
            command = _ZERO
        with self._lock:
            self._command = command
            self._command_t = time.monotonic()

    def start_offboard(self) -> Future:
        return self._submit(self._start_offboard())

    def stop_offboard(self) -> Future:
        return self._submit(self._stop_offboard())

    def arm(self) -> Future:
        return self._submit(self._act("arm", lambda a: a.arm()))

    def disarm(self) -> Future:
        return self._submit(self._act("disarm", lambda a: a.disarm()))

    def takeoff(self, altitude_m: float) -> Future:
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be > 0 m, got {altitude_m!r}")

        async def takeoff(action: ActionAsync) -> None:
            await action.set_takeoff_altitude(float(altitude_m))
            await action.takeoff()

        return self._submit(self._act(f"takeoff to {altitude_m:g} m", takeoff))

    def goto(self, position_ned_m: np.ndarray, yaw: float) -> Future:
        """Fly to a position of the world frame (NED from home, m) and yaw (rad), PX4's own
        position control (MAVSDK ``goto_location``): puts the vehicle back where a maneuver
        starts. Not while offboard."""
        p = np.asarray(position_ned_m, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not math.isfinite(yaw):
            raise ValueError(f"goto: expected a finite position (3,) and yaw, got {p}, {yaw}")

        async def goto(action: ActionAsync) -> None:
            with self._lock:
                home, offboard = self._home_global, self._offboard_active
            if home is None:
                raise self._fail("goto refused: no home position heard yet")
            if offboard:
                raise self._fail("goto refused: offboard is active (abort first)")
            lat, lon = _global_from_north_east(p[0], p[1], home)
            await action.goto_location(lat, lon, home[2] - p[2], math.degrees(yaw))

        return self._submit(self._act(f"go to NED {np.round(p, 2)} m", goto))

    def hold(self) -> Future:
        """Hold position; while offboard this is the abort: zero velocity, then Hold."""
        return self._submit(self._hold())

    def land(self) -> Future:
        return self._submit(self._act("land", lambda a: a.land(), leaves_offboard=True))

    def return_to_launch(self) -> Future:
        return self._submit(
            self._act("return to launch", lambda a: a.return_to_launch(), leaves_offboard=True)
        )

    def kill(self) -> Future:
        """Stop the motors now, in the air too (the vehicle falls)."""
        return self._submit(self._act("kill", lambda a: a.kill(), leaves_offboard=True))

    def messages(self) -> list[Message]:
        return self._log.drain()

    def close(self) -> None:
        """Hold if offboard (best effort), stop every task, destroy MAVSDK and end the loop."""
        if self._closed:
            return
        self._closed = True
        try:
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(timeout=10.0)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10.0)

    def __enter__(self) -> MavsdkVehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- loop thread -------------------------------------------------------------------------

    def _run_loop(self) -> None:
        if why := raise_this_thread(self._nice):
            self._log.add("warning", f"vehicle link: {why}")
        asyncio.set_event_loop(self._loop)
        # MAVSDK's asyncio wrapper runs each (blocking) C call in the default executor; a pool of
        # our own keeps a slow action (waiting for its ack) from starving the setpoint stream.
        executor = _CountingExecutor(8, thread_name_prefix="mavsdk-call")
        self._executor = executor
        self._loop.set_default_executor(executor)
        try:
            self._loop.run_forever()
        finally:
            # A C call waiting for an ack from a dead link (or from the MAVSDK instance just
            # destroyed) may never return. Do not wait for it here, and keep Python's exit hook,
            # which joins every executor thread, from waiting for it either: one stuck call must
            # not keep the ground station (or a test run) from exiting.
            executor.shutdown(wait=False, cancel_futures=True)
            import concurrent.futures.thread as _cft

            for t in list(getattr(executor, "_threads", ())):
                _cft._threads_queues.pop(t, None)  # private, stable since Python 3.9
            self._loop.close()

    def _submit(self, coro) -> Future:
        if self._closed:
            coro.close()
            return failed_future(VehicleError(f"{self.name}: the link is closed"))
        return asyncio.run_coroutine_threadsafe(coro, self._loop)

    def _fail(self, text: str) -> VehicleError:
        self._log.add("error", text)
        return VehicleError(text)

    async def _connect(self) -> None:
        if busy := _udp_port_in_use(self.url):
            raise self._fail(busy)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as e:
            raise self._fail(f"cannot open {self.url}: {e}") from e
        system = await self._mavsdk.first_autopilot(timeout_s=self._connect_timeout_s)
        if system is None:
            raise self._fail(
                f"no autopilot heard on {self.url} within {self._connect_timeout_s:g} s"
            )
        self._telemetry = telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        rate = self._telemetry_rate_hz
        for name, set_rate in (
            ("position/velocity NED", telemetry.set_rate_position_velocity_ned),
            ("attitude", telemetry.set_rate_attitude_euler),
            ("global position", telemetry.set_rate_position),
            ("altitude", telemetry.set_rate_altitude),
            ("home", lambda _rate: telemetry.set_rate_home(1.0)),
        ):
            try:
                await set_rate(rate)
            except TelemetryError as e:
                self._log.add("warning", f"telemetry rate {rate:g} Hz for {name} refused: {e}")
        streams = {
            "position_velocity_ned": telemetry.subscribe_position_velocity_ned,
            "attitude_euler": telemetry.subscribe_attitude_euler,
            "rates": telemetry.subscribe_attitude_angular_velocity_body,
            "position": telemetry.subscribe_position,
            "altitude": telemetry.subscribe_altitude,
            "armed": telemetry.subscribe_armed,
            "in_air": telemetry.subscribe_in_air,
            "flight_mode": telemetry.subscribe_flight_mode,
            "health_all_ok": telemetry.subscribe_health_all_ok,
            "battery": telemetry.subscribe_battery,
        }
        for key, subscribe in streams.items():
            self._tasks.append(self._loop.create_task(self._keep_newest(key, subscribe())))
        self._tasks.append(self._loop.create_task(self._home(telemetry)))
        self._tasks.append(self._loop.create_task(self._ground_truth(system, telemetry)))
        self._tasks.append(self._loop.create_task(self._status_texts(telemetry)))
        self._tasks.append(self._loop.create_task(self._monitor()))
        self._log.add("info", f"connected to the autopilot on {self.url}")

    async def _keep_newest(self, key: str, stream) -> None:
        async for sample in stream:
            with self._lock:
                self._samples[key] = sample
                self._last_rx_s = self._rx_s[key] = time.monotonic()

    async def _ground_truth(self, system, telemetry: TelemetryAsync) -> None:
        """SIH's truth, where there is one: the ground's altitude once, then every sample."""
        try:
            ground = await ParamAsync(system).get_param_float("SIH_LOC_H0")
            await telemetry.set_rate_ground_truth(self._truth_rate_hz)
        except (ParamError, TelemetryError):
            return  # not a simulator: no truth
        with self._lock:
            self._ground_amsl_m = float(ground)
        self._log.add("info", f"simulator truth: ground at {ground:.2f} m AMSL (SIH_LOC_H0)")
        async for msg in MavlinkDirectAsync(system).subscribe_message("HIL_STATE_QUATERNION"):
            fields = json.loads(msg.fields_json)
            with self._lock:
                self._truth = (time.monotonic(), fields)

    async def _home(self, telemetry: TelemetryAsync) -> None:
        """PX4's home in its local NED frame: the origin of the positions this link reports."""
        async for home in telemetry.subscribe_home():
            ned = np.array([home.local_north_m, home.local_east_m, home.local_down_m], float)
            if not np.all(np.isfinite(ned)):
                continue
            with self._lock:
                if self._offboard_active:
                    continue
                moved = float(np.linalg.norm(ned - self._home_ned_m))
                self._home_ned_m = ned
                self._home_global = (
                    home.latitude_deg,
                    home.longitude_deg,
                    home.absolute_altitude_m,
                )
            if not moved < 0.01:  # NaN the first time
                self._log.add(
                    "info",
                    f"home at PX4 local NED {np.round(ned, 2)} m: positions are relative to it",
                )

    async def _status_texts(self, telemetry: TelemetryAsync) -> None:
        async for status in telemetry.subscribe_status_text():
            self._log.add(_SEVERITY.get(status.type, "error"), f"vehicle: {status.text}")

    async def _monitor(self) -> None:
        """Link loss from telemetry age; offboard ended by the vehicle (failsafe, RC, mode)."""
        while True:
            with self._lock:
                last = self._last_rx_s
                mode = self._samples.get("flight_mode")
            age = time.monotonic() - last if last is not None else math.inf
            up = age <= self._link_timeout_s
            if self._link_up and not up:
                with self._lock:
                    self._command = _ZERO
                self._log.add(
                    "error",
                    f"vehicle link lost: no telemetry for {age:.1f} s; velocity command set to zero",
                )
            elif up and not self._link_up:
                self._log.add("info", "vehicle link up")
            self._link_up = up
            if self._offboard_active and mode is not None:
                if mode.name == "OFFBOARD":
                    self._offboard_seen = True
                elif self._offboard_seen:
                    self._end_offboard()
                    now_in = _MODE_NAMES.get(mode.name, mode.name)
                    self._log.add("warning", f"vehicle left offboard (now {now_in})")
            await asyncio.sleep(min(0.05, self._link_timeout_s / 4))

    async def _stream_setpoints(self) -> None:
        """Send the newest command at a fixed rate.

        Ticks run on an absolute schedule, so the mean rate is the configured one; a lag of more
        than 0.1 s (a stalled machine) restarts the schedule instead of sending a burst.
        """
        assert self._offboard is not None
        next_t = self._loop.time()
        stale_since: float | None = None
        while True:
            with self._lock:
                command, age = self._command, time.monotonic() - self._command_t
            if age > self._command_timeout_s and command != _ZERO:
                # the control loop stopped refreshing its command: its own watchdog cannot run,
                # so stop here rather than fly the last command on (a stale zero is already safe)
                command = _ZERO
                if stale_since is None:
                    stale_since = time.monotonic()
                    self._log.add(
                        "error",
                        f"no new velocity command for {age:.2f} s (the control loop stalled): "
                        "streaming zero velocity",
                    )
            elif stale_since is not None and age <= self._command_timeout_s:
                self._log.add(
                    "info",
                    f"velocity commands resumed after {time.monotonic() - stale_since:.1f} s",
                )
                stale_since = None
            try:
                await self._offboard.set_velocity_body(VelocityBodyYawspeed(*command))
            except OffboardError as e:
                self._log.add("warning", f"setpoint not sent: {_reason(e)}")
            next_t += self._setpoint_period_s
            now = self._loop.time()
            if next_t < now - 0.1:
                next_t = now
            await asyncio.sleep(max(0.0, next_t - now))

    def _end_offboard(self) -> None:
        with self._lock:
            self._command = _ZERO
            self._offboard_active = False
        self._offboard_seen = False
        if self._streamer is not None:
            self._streamer.cancel()
            self._streamer = None

    def _require(self, what: str) -> None:
        if self._action is None:
            raise self._fail(f"{what} failed: not connected to {self.url} yet")

    async def _act(self, what: str, call, *, leaves_offboard: bool = False) -> None:
        self._require(what)
        try:
            await call(self._action)
        except ActionError as e:
            raise self._fail(f"{what} refused: {_reason(e)}") from e
        if leaves_offboard:
            self._end_offboard()
        self._log.add("info", f"{what}: accepted")

    async def _start_offboard(self) -> None:
        self._require("offboard start")
        assert self._offboard is not None
        with self._lock:
            self._command = _ZERO
        try:
            await self._offboard.set_velocity_body(VelocityBodyYawspeed(*_ZERO))
            if self._streamer is None:
                self._streamer = self._loop.create_task(self._stream_setpoints())
            await self._offboard.start()
        except OffboardError as e:
            self._end_offboard()
            try:
                await self._action.hold()
                safe = "vehicle told to hold"
            except ActionError as hold_error:
                safe = f"hold refused too: {_reason(hold_error)}"
            raise self._fail(f"offboard start refused: {_reason(e)}; {safe}") from e
        with self._lock:
            self._offboard_active = True
        self._log.add("info", "offboard started (velocity, body frame)")

    async def _stop_offboard(self) -> None:
        self._require("offboard stop")
        assert self._offboard is not None
        with self._lock:
            self._command = _ZERO
        try:
            await self._offboard.set_velocity_body(VelocityBodyYawspeed(*_ZERO))
            await self._offboard.stop()  # MAVSDK switches to Hold, then stops sending setpoints
        except OffboardError as e:
            raise self._fail(
                f"offboard stop refused: {_reason(e)}; still offboard, streaming zero velocity"
            ) from e
        self._end_offboard()
        self._log.add("info", "offboard stopped: zero velocity, then hold")

    async def _hold(self) -> None:
        if self._offboard_active:
            await self._stop_offboard()
        else:
            await self._act("hold", lambda a: a.hold())

    async def _shutdown(self) -> None:
        if self._offboard_active and self._link_up:
            try:
                await asyncio.wait_for(self._stop_offboard(), timeout=3.0)
            except (VehicleError, TimeoutError):
                pass  # already reported; PX4's offboard-loss failsafe takes over
        self._end_offboard()
        tasks = [*self._tasks, asyncio.current_task()]
        for task in asyncio.all_tasks(self._loop):
            if task not in tasks:
                task.cancel()  # e.g. a connect or an action still waiting
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        # A cancelled task leaves its C call running in the executor (a setpoint, a parameter
        # read waiting for its retries): destroying MAVSDK under it crashed the process (seen:
        # a segfault in set_velocity_body beside destroy). Let them end first; one that does
        # not (a dead link's ack) keeps the instance alive rather than freed under it.
        deadline = time.monotonic() + 5.0
        while self._executor is not None and self._executor.in_flight():
            if time.monotonic() > deadline:
                break
            await asyncio.sleep(0.02)
        if self._executor is not None and self._executor.in_flight():
            self._log.add(
                "warning",
                "MAVSDK left running at close: a call to it did not return within 5 s",
            )
        elif self._mavsdk is not None:
            self._mavsdk.destroy()
