"""The simulated event camera riding a real (or SITL) vehicle: poses from its telemetry.

PX4 SITL has no event camera; this source renders the configured pattern from the vehicle's pose,
so the whole pipeline — tracker, guidance, offboard commands — runs against PX4.

Decisions written down here:

- **Where the pattern is.** On the ground at the origin of the station's world frame, which a
  MAVSDK vehicle puts on the ground at its home (groundstation/vehicles/mavsdk_link.py): a vehicle
  that took off to 2.5 m sees the pattern 2.5 m below, wherever PX4's local origin is.
- **Which pose.** The camera sees what is really there: the vehicle's ``true_state()`` where it
  has one (PX4 SITL: SIH's truth), else its reported state. The tracker, the virtual plane and the
  servo use the reported state, as onboard: PX4's estimation error (degrees of yaw, decimetres of
  height) is theirs to live with, as on hardware (the runtime finds the pattern in the events
  before tracking it: evtau/tracking/locate.py).
- **Its own process, like a camera.** A real camera delivers events whatever the control loop
  does. Rendering costs about 3 ms a frame, more than the loop's whole 2 ms step: on the loop's
  thread it made the loop fall behind the wall clock (issue 17: 79 Hz, then 1.8 Hz), and on a
  thread of its own the two fought for the GIL (30 ms renders). So the camera renders in a child
  process on the other core. A publisher thread here sends it the newest pose sample every
  ``loop.packet_ms``; the child renders from it and sends the events back; :meth:`read` hands the
  loop those up to its time. Events the loop does not collect within 2 s are dropped, and counted.
- **Between samples.** Telemetry comes at 50–100 Hz, the camera renders every 2 ms: the pose is
  moved on from the sample by its velocity and body rates over its age (at most 0.1 s), and the
  position goes through a first-order filter (``_SMOOTH_S``) on top of the velocity. SIH's truth
  comes in ``HIL_STATE_QUATERNION``, in 1e-7° of latitude and longitude: 1.1 cm steps, 1 px at
  2.5 m, which would otherwise make the strokes jump (and fire) at every sample.
- **A render budget.** Rendering as densely as ``sim.event_camera.max_motion_px`` asks can take
  more than a core at the maneuver's fastest image motion. The child spends at most
  ``_RENDER_BUDGET`` of its core: it measures its cost per render and renders the motion since its
  last step in at most as many frames as fit (the events are then timed more coarsely);
  ``renders_capped`` counts the steps where that happened.
- **Jumps are not rendered.** The first pose, and the first after the pose was lost (link down,
  or older than ``limits.telemetry_timeout_s``), is taken as it is (:meth:`Simulation.place_camera`),
  not rendered as one burst of events from wherever the camera was.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from multiprocessing.connection import Client, Listener

import numpy as np

from evtau.config import Config
from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.frames import matrix_from_axis_angle, matrix_from_euler, transform_from
from evtau.sim.simulation import Simulation
from groundstation.priority import raise_this_thread
from groundstation.vehicles.base import Vehicle, VehicleState

__all__ = ["SimCameraSource", "body_pose_now"]

_MAX_EXTRAPOLATION_S = 0.1
"""Never extrapolate a sample further than this (a late sample is held, not flown on)."""
_KEEP_S = 2.0
"""Events older than this that the loop has not collected are dropped (a stalled loop)."""
_RENDER_BUDGET = 0.5
"""The fraction of a core the camera process may spend rendering."""
_SMOOTH_S = 0.05
"""Time constant of the filter on the camera's position (quantized truth), s."""


def body_pose_now(state: VehicleState) -> np.ndarray:
    """T_world_body (4, 4) now, from a telemetry sample ``telemetry_age_s`` old: its position
    moved on by its velocity, its attitude by its body rates (at most 0.1 s ahead)."""
    age = min(max(0.0, state.telemetry_age_s), _MAX_EXTRAPOLATION_S)
    R = matrix_from_euler(state.roll, state.pitch, state.yaw)
    p = np.asarray(state.position_ned_m, dtype=float)
    v = np.asarray(state.velocity_ned_m_s, dtype=float)
    w = np.asarray(state.angular_velocity_body, dtype=float)
    if np.all(np.isfinite(v)):
        p = p + v * age
    if np.all(np.isfinite(w)):
        R = R @ matrix_from_axis_angle(w * age)
    return transform_from(R, p)


class SimCameraSource:
    """An event source (see :class:`groundstation.runtime.EventSource`) on a vehicle's pose.

    The camera process starts at the first :meth:`read` (or :meth:`start`); :meth:`close` ends it.
    """

    live = True
    """The events are on the wall clock the vehicle flies by (runtime.is_live)."""

    def __init__(self, config: Config, vehicle: Vehicle, *, pattern=None) -> None:
        self.config = config
        self.sim = Simulation(config, pattern=pattern, aps=False)  # geometry here; renders there
        self.camera = self.sim.camera
        self.pattern = self.sim.pattern
        self.vehicle = vehicle
        self.T_body_cam = transform_from(
            np.asarray(config.mounting.R_body_cam, dtype=float),
            np.asarray(config.mounting.t_body_cam_m, dtype=float),
        )
        self._timeout_s = config.limits.telemetry_timeout_s
        self._period_s = config.loop.packet_ms * 1e-3
        self._t0 = time.monotonic()
        self._chunks: collections.deque[np.ndarray] = collections.deque()
        self._conn = None
        self._process = None
        self._publisher: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_T: np.ndarray | None = None
        self.dropped_events = 0
        """Events rendered but never collected by :meth:`read` (older than 2 s)."""
        self.render_s = 0.0
        """CPU seconds the camera process spent rendering."""
        self.renders_capped = 0
        """Camera steps whose motion was rendered in fewer frames than max_motion_px asks."""
        self.truth = False
        """Whether the newest pose sent was the simulator's truth (not the estimate)."""
        self.error = ""
        """Why the camera process stopped, if it did."""

    def now(self) -> float:
        return time.monotonic() - self._t0

    def ground_truth(self):
        """The analytic image lines at the newest pose sent to the camera."""
        T = self._last_T if self._last_T is not None else self.sim.T_world_cam()
        return self.sim.lines_from_pose(T, self.now())

    # ---------------------------------------------------------------- the loop's side
    def read(self, t_until_s: float) -> np.ndarray:
        """The rendered events with time < ``t_until_s`` not returned before (time-ordered)."""
        self.start()
        self._receive()
        t_until_us = int(round(t_until_s * 1e6))
        out = []
        while self._chunks:
            chunk = self._chunks[0]
            if chunk["t"][-1] < t_until_us:
                out.append(self._chunks.popleft())
                continue
            k = int(np.searchsorted(chunk["t"], t_until_us))
            if k:
                out.append(chunk[:k])
                self._chunks[0] = chunk[k:]
            break
        if not out:
            return np.empty(0, dtype=EVENT_DTYPE)
        return out[0] if len(out) == 1 else np.concatenate(out)

    def _receive(self) -> None:
        conn = self._conn
        try:
            while conn is not None and conn.poll():
                kind, payload = conn.recv()
                if kind == "events":
                    self._chunks.append(np.frombuffer(payload, dtype=EVENT_DTYPE))
                elif kind == "stats":
                    self.render_s, self.renders_capped = payload
                elif kind == "error":
                    self.error = payload
        except (EOFError, OSError):
            self.error = self.error or "the simulated camera process ended"
            self._conn = None
        if self._process is not None and self._process.poll() not in (None, 0) and not self.error:
            self.error = f"the simulated camera process exited with code {self._process.poll()}"
        oldest_us = int(round((self.now() - _KEEP_S) * 1e6))
        while len(self._chunks) > 1 and self._chunks[0]["t"][-1] < oldest_us:
            self.dropped_events += len(self._chunks.popleft())

    def start(self) -> None:
        """Start the camera process (``python -m groundstation.vehicles.sim_camera``: not
        multiprocessing's spawn, which would re-run the caller's main script) and the thread
        that connects to it and then publishes the poses."""
        if self._process is not None:
            return
        self._dir = tempfile.mkdtemp(prefix="evtau-camera-")
        address = os.path.join(self._dir, "socket")
        key = secrets.token_bytes(32)
        self._listener = listener = Listener(address, family="AF_UNIX", authkey=key)
        # one thread: a BLAS pool that spins between calls would take the loop's core
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        self._process = subprocess.Popen(
            [sys.executable, "-m", "groundstation.vehicles.sim_camera", address],
            stdin=subprocess.PIPE,
            env=env,
        )
        self._process.stdin.write(key)
        self._process.stdin.close()
        self._publisher = threading.Thread(
            target=self._publish, args=(listener,), name="sim-camera-pose", daemon=True
        )
        self._publisher.start()

    def close(self) -> None:
        self._stop.set()
        if self._process is None:
            return
        if self._conn is None:
            self._listener.close()  # a camera that never connected: unblock the accept
        self._publisher.join(5.0)
        try:
            self._process.wait(5.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait(5.0)
        shutil.rmtree(self._dir, ignore_errors=True)

    def _sample(self) -> VehicleState | None:
        """The newest usable pose sample (the truth where the vehicle has one), or None."""
        true_state = getattr(self.vehicle, "true_state", None)
        s = true_state() if true_state is not None else None
        self.truth = s is not None
        if s is None:
            s = self.vehicle.state()
            if not s.link_ok:
                return None
        usable = (
            s.telemetry_age_s <= self._timeout_s
            and np.all(np.isfinite(s.position_ned_m))
            and np.isfinite(s.yaw)
        )
        return s if usable else None

    def _publish(self, listener: Listener) -> None:
        """Connect the camera process, then send it each new pose sample (checked every
        ``loop.packet_ms``; None when there is no usable pose) until closed. The camera moves
        the sample on to each render's time itself: the samples come at 50–100 Hz, the renders
        at 500 Hz, and this process's cores are the control loop's."""
        try:
            conn = listener.accept()
        except OSError as exc:
            self.error = f"the simulated camera process did not connect: {exc}"
            return
        finally:
            listener.close()
        try:
            conn.send((self.config, self.pattern, self._t0, self._period_s, self.T_body_cam))
            self._conn = conn
            last = None
            while not self._stop.is_set():
                time.sleep(self._period_s)
                s = self._sample()
                if s is None:
                    if last is not None:
                        conn.send(("pose", None))
                    last = None
                    continue
                t_sample = self.now() - s.telemetry_age_s
                if last is not None and abs(t_sample - last) < 1e-6:
                    continue  # not a new sample
                last = t_sample
                self._last_T = body_pose_now(s) @ self.T_body_cam
                conn.send(("pose", (t_sample, s)))
            conn.send(("stop", None))
        except OSError:
            return  # the camera process ended: read() says so


def _camera_process(address: str) -> None:
    """The camera process: connect, then render every ``period_s`` from the newest pose sample
    and send the events."""
    try:
        conn = Client(address, family="AF_UNIX", authkey=sys.stdin.buffer.read(32))
        config, pattern, t0, period_s, T_body_cam = conn.recv()
    except (OSError, EOFError):
        return  # the station closed before the camera connected: nothing to render for
    # a camera is hardware: its stand-in must not queue behind other work either (a refusal is
    # the control loop's to report, which asks the same)
    raise_this_thread(config.loop.nice)
    try:
        _render_poses(
            conn, Simulation(config, pattern=pattern, aps=False), t0, period_s, T_body_cam
        )
    except (EOFError, OSError, KeyboardInterrupt):
        pass  # the station went away
    except Exception:  # noqa: BLE001 - handed to the station, which says so
        conn.send(("error", "simulated camera stopped: " + traceback.format_exc(limit=3)))


def _render_poses(conn, sim: Simulation, t0: float, period_s: float, T_body_cam) -> None:
    sample = None  # (its time on the source clock, the VehicleState)
    placed = False
    p_cam = None  # the filtered camera position
    t_prev = 0.0
    cost_s = 3e-3  # per render, measured as it goes
    render_s, capped, next_stats = 0.0, 0, 0.0
    next_t = time.monotonic() - t0
    while True:
        wait = next_t - (time.monotonic() - t0)
        while conn.poll(max(0.0, wait)):  # take every new sample until the next render is due
            kind, payload = conn.recv()
            if kind == "stop":
                return
            sample = payload
            if sample is None:  # no pose, no image: the runtime's stall watchdog takes over
                placed = False
            wait = next_t - (time.monotonic() - t0)
        t = time.monotonic() - t0
        next_t = max(next_t + period_s, t)  # never a burst after a stall
        if sample is None:
            continue
        budget = int(_RENDER_BUDGET * (t - t_prev) / cost_s)
        if placed and budget < 1:
            continue  # not yet: the renders so far used this core's share
        t_sample, state = sample
        state = dataclasses.replace(state, telemetry_age_s=t - t_sample)
        T = body_pose_now(state) @ T_body_cam
        v = np.asarray(state.velocity_ned_m_s, dtype=float)
        if not placed:
            p_cam = T[:3, 3].copy()
        else:  # predicted by the velocity, pulled towards the (quantized) measurement
            predicted = p_cam + np.where(np.isfinite(v), v, 0.0) * (t - t_prev)
            p_cam = predicted + min(1.0, (t - t_prev) / _SMOOTH_S) * (T[:3, 3] - predicted)
        T[:3, 3] = p_cam
        c0 = time.thread_time()
        if not placed:
            sim.place_camera(T, t)
            placed = True
            events = None
        else:
            r0 = sim.renders
            events = sim.camera_events_to(T, t, max_renders=budget).events
            n = sim.renders - r0
            capped += n >= budget
            cost_s = 0.9 * cost_s + 0.1 * (time.thread_time() - c0) / max(n, 1)
        render_s += time.thread_time() - c0
        t_prev = t
        if events is not None and len(events):
            conn.send(("events", events.tobytes()))
        if t >= next_stats:
            next_stats = t + 0.5
            conn.send(("stats", (render_s, capped)))


if __name__ == "__main__":
    _camera_process(sys.argv[1])
