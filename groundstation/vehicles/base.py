"""The vehicle interface the runtime and the dashboard talk to.

Two implementations: :mod:`groundstation.vehicles.sim` (the in-process simulated quadrotor) and
:mod:`groundstation.vehicles.mavsdk_link` (PX4 SITL or hardware through the mavsdk 4.x binding).

Rules every implementation keeps:

- :meth:`Vehicle.state` and :meth:`Vehicle.set_velocity_body` never block the caller (the control
  loop): state is the newest telemetry sample, a velocity command replaces the previous one (newest
  wins) and is streamed by the vehicle at its own fixed rate while offboard is active.
- Actions (arm, takeoff, offboard start/stop, hold, land, return, kill) return a
  ``concurrent.futures.Future`` resolving to ``None`` or raising :class:`VehicleError` with the
  autopilot's reason; they are also reported as messages. A refused action leaves the vehicle safe.
- Status texts and errors are queued (bounded) and drained with :meth:`Vehicle.messages`.
"""

from __future__ import annotations

import collections
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Message",
    "MessageLog",
    "Vehicle",
    "VehicleError",
    "VehicleState",
    "done_future",
    "failed_future",
]


class VehicleError(RuntimeError):
    """A vehicle refused or failed a command; the message says which and why."""


@dataclass(frozen=True)
class VehicleState:
    """The newest telemetry of a vehicle (world NED, body FRD, SI units)."""

    t_s: float = 0.0
    """Time of the sample on the vehicle's clock (sim time, or monotonic time for a link)."""
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    """Attitude, PX4 ZYX Euler angles, rad."""
    angular_velocity_body: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Body rates p, q, r in rad/s."""
    height_above_ground_m: float = float("nan")
    armed: bool = False
    in_air: bool = False
    flight_mode: str = "UNKNOWN"
    battery_percent: float = float("nan")
    health_ok: bool = False
    link_ok: bool = False
    offboard: bool = False
    """Whether offboard velocity control is active."""
    telemetry_age_s: float = float("inf")
    """Wall-clock seconds since the vehicle's state last arrived: the older of the newest
    position/velocity and the newest attitude sample (the control loop uses both)."""


@dataclass(frozen=True)
class Message:
    """One line for the operator: a vehicle status text or a command outcome."""

    wall_time: float
    severity: str  # "info", "warning", "error"
    text: str


class MessageLog:
    """A bounded, thread-safe queue of operator messages (oldest dropped first)."""

    def __init__(self, maxlen: int = 500) -> None:
        self._q: collections.deque[Message] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, severity: str, text: str) -> None:
        with self._lock:
            self._q.append(Message(time.time(), severity, text))

    def drain(self) -> list[Message]:
        with self._lock:
            out = list(self._q)
            self._q.clear()
        return out


def done_future() -> Future:
    f: Future = Future()
    f.set_result(None)
    return f


def failed_future(error: Exception) -> Future:
    f: Future = Future()
    f.set_exception(error)
    return f


@runtime_checkable
class Vehicle(Protocol):
    """What the runtime needs from a vehicle (see the module docstring for the rules)."""

    name: str

    def state(self) -> VehicleState: ...

    def set_velocity_body(
        self, forward_m_s: float, right_m_s: float, down_m_s: float, yawspeed_deg_s: float
    ) -> None: ...

    def start_offboard(self) -> Future: ...

    def stop_offboard(self) -> Future: ...

    def arm(self) -> Future: ...

    def disarm(self) -> Future: ...

    def takeoff(self, altitude_m: float) -> Future: ...

    def hold(self) -> Future: ...

    def land(self) -> Future: ...

    def return_to_launch(self) -> Future: ...

    def kill(self) -> Future: ...

    def messages(self) -> list[Message]: ...

    def close(self) -> None: ...
