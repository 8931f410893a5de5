"""Replaying an event file in the dashboard as if live: tracking only, no vehicle.

:class:`FileReplaySource` streams any file evtau reads, paced to the wall clock times a speed
factor (bounded memory: the reader's packets are pulled as the clock reaches them).
:class:`ReplayVehicle` stands in for the vehicle: it commands nothing (every action is refused by
name, the link is down, so no maneuver can launch) and reports the recorded vehicle state when the
file is a ground-station recording (``/flight/steps``), else a level hover at
``sim.start_position_m`` — what picked lines are back-projected from.
"""

from __future__ import annotations

import dataclasses
import os
import time
from concurrent.futures import Future

import numpy as np

from evtau.config import Config
from evtau.events import open_source
from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.camera import Camera
from groundstation.vehicles.base import Message, MessageLog, VehicleError, VehicleState
from groundstation.vehicles.base import failed_future as _failed

__all__ = ["FileReplaySource", "ReplayVehicle"]


class FileReplaySource:
    """Events of a file, on a clock that starts at the file's first event when created."""

    def __init__(self, path: str | os.PathLike[str], config: Config, *, speed: float = 1.0) -> None:
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"--speed: expected a positive factor, got {speed}")
        self.path = os.fspath(path)
        self.speed = float(speed)
        self._src = open_source(self.path)
        w, h = self._src.sensor_size
        c = config.camera
        cal = getattr(self._src, "calibration", None)
        if cal is not None:
            self.camera = Camera(w, h, cal.fx, cal.fy, cal.cx, cal.cy, tuple(cal.distortion))
        elif (w, h) == (c.width, c.height):
            self.camera = Camera.from_config(c)
        else:
            raise ValueError(
                f"{self.path}: the sensor is {w}×{h} and the file has no calibration; give one "
                f"with --set camera.width=… (the configured camera is {c.width}×{c.height})"
            )
        self._it = iter(self._src)
        self._buf = np.zeros(0, dtype=EVENT_DTYPE)
        first = self._pull()
        if first is None:
            raise ValueError(f"{self.path}: the file holds no events")
        self.t_first_s = float(self._buf["t"][0]) * 1e-6
        self._wall0 = time.monotonic()
        self.finished = False

    def _pull(self) -> np.ndarray | None:
        try:
            p = next(self._it)
        except StopIteration:
            return None
        self._buf = np.concatenate([self._buf, p]) if len(self._buf) else p
        return p

    def now(self) -> float:
        return self.t_first_s + (time.monotonic() - self._wall0) * self.speed

    def read(self, t_until_s: float) -> np.ndarray:
        t_us = int(np.floor(t_until_s * 1e6))
        while not self.finished and (len(self._buf) == 0 or self._buf["t"][-1] < t_us):
            if self._pull() is None:
                self.finished = True
        k = int(np.searchsorted(self._buf["t"], t_us, side="left"))
        out, self._buf = self._buf[:k], self._buf[k:]
        return out

    def close(self) -> None:
        close = getattr(self._src, "close", None)
        if close is not None:
            close()


class ReplayVehicle:
    """No vehicle: the recorded state (or a level hover) and every command refused."""

    def __init__(self, source: FileReplaySource, config: Config) -> None:
        self.source = source
        self._log = MessageLog()
        self._steps = _recorded_steps(source.path)
        p = np.asarray(config.sim.start_position_m, dtype=float)
        self._hover = VehicleState(
            position_ned_m=p,
            yaw=float(np.radians(config.sim.start_yaw_deg)),
            height_above_ground_m=float(-p[2]),
            flight_mode="REPLAY",
            link_ok=False,
        )
        what = "the recorded vehicle state" if self._steps is not None else "a level hover"
        self._log.add("info", f"replaying {os.path.basename(source.path)}: tracking only, {what}")

    def state(self) -> VehicleState:
        s = self._steps
        if s is None:
            return dataclasses.replace(self._hover, t_s=self.source.now())
        t = self.source.now()
        i = int(np.clip(np.searchsorted(s["t"], t), 0, len(s) - 1))
        r = s[i]
        return VehicleState(
            t_s=t,
            position_ned_m=np.asarray(r["position_ned"], dtype=float),
            velocity_ned_m_s=np.asarray(r["velocity_ned"], dtype=float),
            roll=float(r["attitude"][0]),
            pitch=float(r["attitude"][1]),
            yaw=float(r["attitude"][2]),
            height_above_ground_m=float(-r["position_ned"][2]),
            flight_mode="REPLAY",
            link_ok=False,
        )

    def set_velocity_body(self, forward, right, down, yawspeed_deg_s) -> None:
        return None  # nothing to fly; the runtime only ever sends zeros (no launch without link)

    def _refuse(self, what: str) -> Future:
        err = VehicleError(f"{what}: replaying a file, there is no vehicle to command")
        self._log.add("error", str(err))
        return _failed(err)

    def start_offboard(self) -> Future:
        return self._refuse("offboard")

    def stop_offboard(self) -> Future:
        return self._refuse("offboard stop")

    def arm(self) -> Future:
        return self._refuse("arm")

    def disarm(self) -> Future:
        return self._refuse("disarm")

    def takeoff(self, altitude_m: float) -> Future:
        return self._refuse("takeoff")

    def hold(self) -> Future:
        f: Future = Future()
        f.set_result(None)  # an abort asks for hold: nothing moves, so it holds
        return f

    def land(self) -> Future:
        return self._refuse("land")

    def return_to_launch(self) -> Future:
        return self._refuse("return")

    def kill(self) -> Future:
        return self._refuse("kill")

    def messages(self) -> list[Message]:
        return self._log.drain()

    def close(self) -> None:
        self.source.close()


def _recorded_steps(path: str) -> np.ndarray | None:
    """``/flight/steps`` of a ground-station recording, or None."""
    if os.path.splitext(path)[1].lower() not in (".h5", ".hdf5"):
        return None
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f["flight/steps"][:] if "flight/steps" in f else None
    except OSError:
        return None
