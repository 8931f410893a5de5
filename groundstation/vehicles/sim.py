"""The simulated vehicle: evtau's quadrotor and event camera, as a Vehicle and an event source.

One :class:`SimWorld` steps the PX4-like quadrotor and the simulated DAVIS346 together (lockstep
in simulated time; the runtime paces it to the wall clock for the dashboard). The flight modes
stand in for PX4's: the vehicle starts hovering (armed, in air) in HOLD at the configured start
pose; OFFBOARD passes velocity commands through; HOLD holds the position where it was entered;
TAKEOFF climbs to an altitude then holds; LAND descends at 0.5 m/s and disarms on the ground;
RTL flies back above the start then lands; KILL disarms and zeroes the command (no fall is
modelled).
Like PX4, offboard can only start after a setpoint has been received.

:meth:`SimWorld.state` is what a ground station hears: the vehicle's estimate of its kinematic
state (position, velocity, attitude, rates; the truth plus the errors of
:mod:`evtau.sim.estimate`, ``sim.estimate``) sampled at ``sim.telemetry_rate_hz`` in simulated
time and delivered ``sim.telemetry_latency_ms`` later, with its age in ``telemetry_age_s`` (the
mode, armed and in-air flags are current). As PX4 does, the vehicle flies its estimate: a body
velocity setpoint is turned into NED by the estimate's yaw and tracked against the estimate's
velocity, HOLD holds the estimate's position and yaw. The camera sees the truth.
:meth:`SimWorld.true_state` is the simulator's truth, for scoring.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
from concurrent.futures import Future

import numpy as np

from evtau.config import Config
from evtau.sim.estimate import EstimateErrors
from evtau.sim.simulation import Simulation
from groundstation.vehicles.base import (
    MessageLog,
    VehicleError,
    VehicleState,
    done_future,
    failed_future,
)

__all__ = ["SimWorld"]

HOLD_GAIN_PER_S = 1.0
HOLD_MAX_M_S = 1.0
LAND_SPEED_M_S = 0.5


class SimWorld:
    """The simulated quadrotor (Vehicle) and its event camera (event source)."""

    name = "simulated quadrotor"

    def __init__(self, config: Config, *, pattern=None) -> None:
        self.config = config
        self.sim = Simulation(
            config, pattern=pattern, aps=False
        )  # no APS frames: nobody reads them
        self.camera = self.sim.camera
        self.pattern = self.sim.pattern
        self._lock = threading.Lock()
        self._log = MessageLog()
        self._mode = "HOLD"
        self._armed = True
        self._setpoint: tuple[float, float, float, float] | None = None
        self._errors = EstimateErrors(config.sim.estimate, config.sim.seed)
        self._hold_p, self._hold_yaw = self._estimated_pose()
        self._target_alt = 0.0
        self._frozen = False
        self._last_packet = None
        self._tele_period_s = 1.0 / config.sim.telemetry_rate_hz
        self._tele_latency_s = config.sim.telemetry_latency_ms * 1e-3
        first = self._estimate()
        # samples not yet due, and one that is: older ones could never be delivered
        due = int(np.ceil(self._tele_latency_s / self._tele_period_s)) + 2
        self._tele_pending: collections.deque[VehicleState] = collections.deque(maxlen=due)
        self._tele_delivered = first  # the state at start is known (the vehicle waited for it)
        self._tele_next_s = first.t_s + self._tele_period_s

    # ------------------------------------------------------------------ event source
    def now(self) -> float:
        return self.sim.t_s

    def read(self, t_until_s: float) -> np.ndarray:
        """Simulate up to ``t_until_s`` and return the events produced on the way."""
        with self._lock:
            self._apply_mode()
            packet = self.sim.step_until(t_until_s, render_at_end=False)
            self._sample_telemetry()
        self._last_packet = packet
        return packet.events

    def _sample_telemetry(self) -> None:
        now = self.sim.t_s
        if now + 1e-9 >= self._tele_next_s:
            self._errors.step(self._tele_period_s)
            self._tele_pending.append(self._estimate())
            # on schedule; a long step (a stall, a big lockstep packet) samples once, not a burst
            self._tele_next_s = max(self._tele_next_s + self._tele_period_s, now)

    def _estimated_pose(self) -> tuple[np.ndarray, float]:
        """The estimate's position and yaw now (what HOLD holds)."""
        s, e = self.sim.state(), self._errors.current
        return s.position_ned_m + e.position_m, float(s.euler_rad[2] + e.attitude_rad[2])

    def _estimate(self) -> VehicleState:
        """The state as the vehicle estimates it now: the truth plus the estimate's errors."""
        true, e = self.true_state(), self._errors.current
        return dataclasses.replace(
            true,
            position_ned_m=true.position_ned_m + e.position_m,
            velocity_ned_m_s=true.velocity_ned_m_s + e.velocity_m_s,
            roll=true.roll + float(e.attitude_rad[0]),
            pitch=true.pitch + float(e.attitude_rad[1]),
            yaw=float((true.yaw + e.attitude_rad[2] + np.pi) % (2 * np.pi) - np.pi),
        )

    def _apply_mode(self) -> None:
        s = self.sim.state()
        p, yaw = self._estimated_pose()
        if self._mode == "OFFBOARD":
            fwd, right, down, yawspeed = self._setpoint or (0.0, 0.0, 0.0, 0.0)
            c, s_ = np.cos(yaw), np.sin(yaw)  # PX4 turns body setpoints by its own yaw
            v_ned = np.array([c * fwd - s_ * right, s_ * fwd + c * right, down])
        elif self._mode in ("HOLD", "TAKEOFF", "RTL_FLY"):
            target = self._hold_p.copy()
            if self._mode == "TAKEOFF":
                target[2] = -self._target_alt
                if abs(p[2] - target[2]) < 0.05:
                    self._mode, self._hold_p = "HOLD", target
            if self._mode == "RTL_FLY" and np.linalg.norm((p - target)[:2]) < 0.1:
                self._mode = "LAND"
            v_ned = np.clip(HOLD_GAIN_PER_S * (target - p), -HOLD_MAX_M_S, HOLD_MAX_M_S)
            dyaw = (self._hold_yaw - yaw + np.pi) % (2 * np.pi) - np.pi
            yawspeed = np.degrees(np.clip(dyaw, -0.5, 0.5))
        elif self._mode == "LAND":
            v_ned, yawspeed = np.array([0.0, 0.0, LAND_SPEED_M_S]), 0.0
            if s.height_m < 0.05:
                self._mode, self._armed, self._frozen = "LANDED", False, True
                self._log.add("info", "landed, disarmed")
        else:  # LANDED, KILLED
            self.sim.set_velocity_body(0.0, 0.0, 0.0, 0.0)
            return
        # the velocity loop drives the estimate's velocity to v_ned: the truth's goes to v_ned − e
        v_true = v_ned - self._errors.current.velocity_m_s
        c, s_ = np.cos(s.euler_rad[2]), np.sin(s.euler_rad[2])
        fwd, right = c * v_true[0] + s_ * v_true[1], -s_ * v_true[0] + c * v_true[1]
        self.sim.set_velocity_body(float(fwd), float(right), float(v_true[2]), float(yawspeed))

    def ground_truth(self):
        """The analytic image lines now (:class:`evtau.sim.simulation.LineTruth`)."""
        return self.sim.ground_truth()

    # ------------------------------------------------------------------ vehicle
    def state(self) -> VehicleState:
        """The state as telemetry brings it: the newest sample at least the latency old."""
        now = self.sim.t_s
        pending = self._tele_pending
        while pending and pending[0].t_s <= now - self._tele_latency_s + 1e-9:
            self._tele_delivered = pending.popleft()
        heard = self._tele_delivered
        flags = self.true_state()
        return dataclasses.replace(
            flags,
            t_s=heard.t_s,
            position_ned_m=heard.position_ned_m,
            velocity_ned_m_s=heard.velocity_ned_m_s,
            roll=heard.roll,
            pitch=heard.pitch,
            yaw=heard.yaw,
            angular_velocity_body=heard.angular_velocity_body,
            height_above_ground_m=heard.height_above_ground_m,
            telemetry_age_s=max(0.0, now - heard.t_s),
        )

    def true_state(self) -> VehicleState:
        """The simulator's state now (no telemetry sampling or latency)."""
        s = self.sim.state()
        roll, pitch, yaw = (float(a) for a in s.euler_rad)
        return VehicleState(
            t_s=s.t_s,
            position_ned_m=s.position_ned_m.copy(),
            velocity_ned_m_s=s.velocity_ned_m_s.copy(),
            roll=roll,
            pitch=pitch,
            yaw=yaw,
            angular_velocity_body=s.body_rates_rad_s.copy(),
            height_above_ground_m=float(s.height_m),
            armed=self._armed,
            in_air=not self._frozen and s.height_m > 0.05,
            flight_mode=self._mode if self._mode != "RTL_FLY" else "RTL",
            battery_percent=100.0,
            health_ok=True,
            link_ok=True,
            offboard=self._mode == "OFFBOARD",
            telemetry_age_s=0.0,
        )

    def set_velocity_body(
        self, forward_m_s: float, right_m_s: float, down_m_s: float, yawspeed_deg_s: float
    ) -> None:
        self._setpoint = (
            float(forward_m_s),
            float(right_m_s),
            float(down_m_s),
            float(yawspeed_deg_s),
        )

    def _enter_hold(self) -> None:
        self._hold_p, self._hold_yaw = self._estimated_pose()
        self._mode = "HOLD"

    def start_offboard(self) -> Future:
        with self._lock:
            if self._setpoint is None:
                return self._refuse("offboard start refused: no setpoint received yet (as PX4)")
            if not self._armed or self._frozen:
                return self._refuse("offboard start refused: vehicle not armed and flying")
            self._mode = "OFFBOARD"
        self._log.add("info", "offboard started")
        return done_future()

    def stop_offboard(self) -> Future:
        with self._lock:
            if self._mode == "OFFBOARD":
                self._enter_hold()
        return done_future()

    def arm(self) -> Future:
        with self._lock:
            self._armed = True
            if self._frozen and self._mode in ("LANDED", "KILLED"):
                self._mode = "LANDED"
        self._log.add("info", "armed")
        return done_future()

    def disarm(self) -> Future:
        with self._lock:
            if self.sim.state().height_m > 0.1 and not self._frozen:
                return self._refuse("disarm refused: vehicle in air (land first, or kill)")
            self._armed = False
        return done_future()

    def takeoff(self, altitude_m: float) -> Future:
        with self._lock:
            if not self._armed:
                return self._refuse("takeoff refused: not armed")
            self._frozen = False
            self._target_alt = float(altitude_m)
            self._hold_p = self._estimated_pose()[0]
            self._mode = "TAKEOFF"
        return done_future()

    def hold(self) -> Future:
        with self._lock:
            if not self._frozen:
                self._enter_hold()
        return done_future()

    def land(self) -> Future:
        with self._lock:
            if not self._frozen:
                self._mode = "LAND"
        return done_future()

    def return_to_launch(self) -> Future:
        with self._lock:
            if not self._frozen:
                start = np.asarray(self.config.sim.start_position_m, dtype=float)
                self._hold_p = start
                self._mode = "RTL_FLY"
        return done_future()

    def kill(self) -> Future:
        with self._lock:
            self._mode, self._armed, self._frozen = "KILLED", False, True
            self.sim.set_velocity_body(0.0, 0.0, 0.0, 0.0)
        self._log.add("warning", "motors killed")
        return done_future()

    def _refuse(self, reason: str) -> Future:
        self._log.add("error", reason)
        return failed_future(VehicleError(reason))

    def messages(self):
        return self._log.drain()

    def close(self) -> None:
        pass
