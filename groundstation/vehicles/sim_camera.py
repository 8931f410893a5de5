"""The simulated event camera riding a real (or SITL) vehicle: poses from its telemetry.

PX4 SITL has no event camera; this source renders the configured pattern from the pose that the
vehicle reports (local NED position and attitude, the pattern at the local origin on the ground
z = 0), so the whole pipeline — tracker, guidance, offboard commands — runs against PX4.
"""

from __future__ import annotations

import time

import numpy as np

from evtau.config import Config
from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.frames import matrix_from_euler, transform_from
from evtau.sim.simulation import Simulation
from groundstation.vehicles.base import Vehicle

__all__ = ["SimCameraSource"]


class SimCameraSource:
    """An event source (see :class:`groundstation.runtime.EventSource`) on a vehicle's telemetry."""

    def __init__(self, config: Config, vehicle: Vehicle, *, pattern=None) -> None:
        self.sim = Simulation(config, pattern=pattern, aps=False)
        self.camera = self.sim.camera
        self.pattern = self.sim.pattern
        self.vehicle = vehicle
        self.T_body_cam = transform_from(
            np.asarray(config.mounting.R_body_cam, dtype=float),
            np.asarray(config.mounting.t_body_cam_m, dtype=float),
        )
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def ground_truth(self):
        """The analytic image lines at the newest rendered pose."""
        _, T = self.sim._last
        return self.sim.lines_from_pose(T, self.sim.t_s)

    def read(self, t_until_s: float) -> np.ndarray:
        s = self.vehicle.state()
        if not s.link_ok:  # no pose, no image: the runtime's stall watchdog takes over
            return np.empty(0, dtype=EVENT_DTYPE)
        T = (
            transform_from(matrix_from_euler(s.roll, s.pitch, s.yaw), s.position_ned_m)
            @ self.T_body_cam
        )
        return self.sim.camera_events_to(T, t_until_s).events
