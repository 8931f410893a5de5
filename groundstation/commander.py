"""The station's safety side, apart from the control loop: PX4's split of commander and failsafe
from the controllers.

:class:`Commander` is the only path a velocity command takes to the vehicle, and it owns the
transitions a safety action makes:

- **Abort, hold, land, kill act at once, from the caller's thread** (the dashboard's, a test's):
  zero velocity, the maneuver marked aborted, Hold (or the action asked) sent on the link. The
  loop only learns of it at its next step. Before, an abort was queued through the loop
  (issue 19): a busy or hung loop delayed it, and the link streamed zero velocity but never
  switched to Hold.
- **A velocity command is sent only while a maneuver commands** (runs, or holds its lines after
  done: ``Maneuver.commanding``), checked under the same lock the abort takes, so a command the
  loop computed before an abort can never follow the abort's zero.
- **A wall-clock watchdog** on its own thread aborts a running maneuver whose loop has not
  finished a step for ``limits.watchdog_s``. The loop's own checks (events, tracker, telemetry)
  cannot run while the loop itself is stalled, and after a stall the backlog is read in one go and
  its clocks compare equal; this one compares the wall clock with the loop's last heartbeat.
  It watches only a loop paced by a live world (a simulated one stops with the loop).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future

import numpy as np

from groundstation.maneuver import Maneuver
from groundstation.vehicles.base import MessageLog, Vehicle

__all__ = ["Commander"]


class Commander:
    """Safety actions and the command path for one vehicle and its maneuver (thread-safe)."""

    def __init__(
        self,
        vehicle: Vehicle,
        maneuver: Maneuver,
        log: MessageLog,
        watchdog_s: float,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.vehicle = vehicle
        self.maneuver = maneuver
        self.log = log
        self.watchdog_s = float(watchdog_s)
        self.lock = threading.RLock()
        """Held for every maneuver transition and every command sent (the loop takes it too)."""
        self.aborts = 0
        """Safety actions so far: a launch asked before one of them is not started after it."""
        self.sent = np.zeros(4)
        """The last velocity command sent (vx, vy, vz m/s body, yaw rate deg/s), zero after a
        zero or a safety action: what the vehicle was told, whichever thread told it (the
        watchdog's abort included), for the display and the recorder."""
        self.watchdog_trips = 0
        self._clock = clock
        self._beat = clock()
        self.where: Callable[[], str] | None = None
        """Where the loop is now (its thread's innermost frames), said when the watchdog trips."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ---------------------------------------------------------------- the command path
    def command(self, vx: float, vy: float, vz: float, yawspeed_deg_s: float) -> bool:
        """Send a velocity command if the maneuver commands; returns whether it was sent."""
        with self.lock:
            if not self.maneuver.commanding:
                return False
            self.vehicle.set_velocity_body(vx, vy, vz, yawspeed_deg_s)
            self.sent = np.array([vx, vy, vz, yawspeed_deg_s], dtype=float)
            return True

    def zero(self) -> None:
        """Zero velocity (always allowed)."""
        with self.lock:
            self.vehicle.set_velocity_body(0.0, 0.0, 0.0, 0.0)
            self.sent = np.zeros(4)

    # ---------------------------------------------------------------- safety actions
    def abort(self, reason: str, *, action: str = "hold") -> Future:
        """Zero velocity, the maneuver aborted, then ``action`` (hold, land, return_to_launch,
        kill, disarm) on the link — now, on the caller's thread. Returns the action's Future."""
        with self.lock:
            self.aborts += 1
            self.vehicle.set_velocity_body(0.0, 0.0, 0.0, 0.0)
            self.sent = np.zeros(4)
            self.maneuver.abort(reason)
            fut = getattr(self.vehicle, action)()

        def report(f: Future) -> None:
            if (exc := f.exception()) is not None:
                self.log.add("error", f"{action} failed: {exc}")

        fut.add_done_callback(report)
        return fut

    # ---------------------------------------------------------------- the watchdog
    def beat(self) -> None:
        """The loop finished a step (called by the loop thread)."""
        self._beat = self._clock()

    def start_watchdog(self) -> None:
        self._beat = self._clock()
        self._stop.clear()
        self._thread = threading.Thread(target=self._watch, name="evtau-watchdog", daemon=True)
        self._thread.start()

    def stop_watchdog(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def _watch(self) -> None:
        period = min(0.01, self.watchdog_s / 10)
        while not self._stop.wait(period):
            silent = self._clock() - self._beat
            if silent > self.watchdog_s and self.maneuver.commanding:
                reason = (
                    f"control loop stalled: no step for {silent * 1e3:.0f} ms "
                    f"(watchdog {self.watchdog_s * 1e3:.0f} ms)"
                )
                self.watchdog_trips += 1
                self.abort(reason)
                at = f"; the loop was in {self.where()}" if self.where is not None else ""
                self.log.add("error", f"maneuver aborted: {reason}{at}")
