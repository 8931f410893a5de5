"""Typed snapshots the runtime publishes and consumers (dashboard, recorder) read at their pace.

The control loop never waits for a consumer: :class:`Latest` keeps only the newest value (the
dashboard).
Snapshots are plain records of numpy arrays and scalars, so they can later travel between an
onboard and a ground computer.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from groundstation.maneuver import Check
from groundstation.vehicles.base import VehicleState

__all__ = ["GapSample", "Latest", "LineView", "Rates", "Snapshot"]

T = TypeVar("T")


@dataclass(frozen=True)
class LineView:
    """Tracked lines for display, in pixel-centred Hough form (θ, ρ px) and health."""

    lines_px: np.ndarray
    """(N, 2) pixel-centred Hough lines (ρ about the principal point)."""
    healthy: np.ndarray
    """(N,) bool."""
    support_hz: np.ndarray
    """(N,) events per second supporting each line."""
    ids: tuple[int, ...] = ()


@dataclass(frozen=True)
class GapSample:
    """Gaps at one instant of a maneuver (stacked [θ₁, ρ₁, …], normalized / rad)."""

    t: float
    gaps: np.ndarray
    ref_gaps: np.ndarray


@dataclass(frozen=True)
class Rates:
    """Measured rates, Hz, over the last second."""

    events_hz: float = 0.0
    estimates_hz: float = 0.0
    commands_hz: float = 0.0
    loop_hz: float = 0.0
    realtime_factor: float = 0.0
    """Stream seconds per wall second: a simulated world runs slower on a slow machine; a live
    one is 1 by construction (its loop steps to now, runtime.py), which ``lag_ms`` measures."""
    lag_ms: float = float("nan")
    """Paced: the oldest the newest events were when a step ended, over the last second, ms."""
    latency_p99_ms: float = float("nan")


@dataclass(frozen=True)
class Snapshot:
    """Everything a dashboard shows, at one instant."""

    seq: int
    t: float
    """Runtime clock, s (sim time on the simulated vehicle)."""
    recent_events: np.ndarray
    """The newest events (EVENT_DTYPE, oldest first) from which views build their event image."""
    lines: LineView
    goal_lines_px: np.ndarray | None
    vehicle: VehicleState
    maneuver_state: str
    maneuver_reason: str
    checks: tuple[Check, ...]
    t_maneuver: float
    """Seconds since launch (NaN before)."""
    main_gap: int
    gap_history: tuple[GapSample, ...]
    command: np.ndarray
    """Last command (forward, right, down m/s, yawspeed deg/s)."""
    rates: Rates
    messages: tuple[str, ...] = ()
    """The newest operator messages (up to 100), oldest first."""
    messages_total: int = 0
    """How many messages there have been so far: a reader that saw ``k`` shows the last
    ``messages_total − k`` of :attr:`messages` (none are lost between snapshots)."""
    candidates_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """Lines the detector proposes for picking (pixel-centred Hough)."""
    goal_pose: np.ndarray | None = None
    """Goal vehicle position NED (3,) and yaw, as (4,), when known."""
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    velocity_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """The velocity estimate's bias seen in the lines (forward, right, down; m/s), flown out."""
    tilt_bias_deg: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """The attitude estimate's roll/pitch bias seen in the level pattern's lines (deg), taken
    out of the attitude the station uses."""
    onboard_link: str = ""
    """A dashboard on the ground (groundstation/link): why the link to the onboard loop is not
    up ("" while it is, and always in one process)."""


class Latest(Generic[T]):
    """A single slot: writers replace, readers get the newest and its sequence number."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: T | None = None
        self._seq = 0
        self._cond = threading.Condition(self._lock)

    def put(self, value: T) -> None:
        with self._cond:
            self._value = value
            self._seq += 1
            self._cond.notify_all()

    def get(self) -> tuple[int, T | None]:
        with self._lock:
            return self._seq, self._value

    def wait_newer(self, seq: int, timeout: float) -> tuple[int, T | None]:
        """Block the *reader* until a value newer than ``seq`` arrives (or timeout)."""
        with self._cond:
            self._cond.wait_for(lambda: self._seq > seq, timeout=timeout)
            return self._seq, self._value
