"""The runtime: one loop from events to velocity commands (shared/DESIGN.md "Data flow").

    source --events--> tracker --lines--> virtual plane --> gaps vs goal --> TauServo --> vehicle

The loop runs in its own thread and never waits on a consumer: it publishes a :class:`Snapshot`
into a latest-wins slot that the dashboard reads at its own pace. Operator intents (goal, launch,
abort, vehicle actions) are queued as closures and executed by the loop thread between packets, so
all runtime state is touched by one thread only.

Safety (DESIGN.md): every command is saturated by the servo; a maneuver launches only when every
preflight check passes; abort, done, tracker loss (< 3 healthy lines), an event stall longer than
``limits.watchdog_s``, a vehicle state older than ``limits.telemetry_timeout_s`` or link loss
set the command to zero and ask the vehicle to hold. An
exception in one step is reported to the operator and the loop goes on with a zero command.
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import itertools
import json
import math
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, replace
from typing import Any, NamedTuple, Protocol

import numpy as np

from evtau.config import Config, ConfigError, GuidanceConfig
from evtau.events.dtype import EVENT_DTYPE, copy_events, copy_events_into, time_packets
from evtau.geometry.camera import Camera
from evtau.geometry.frames import rot_z, transform_from, virtual_from_camera_rotation
from evtau.geometry.lines import (
    hough_from_normalized,
    line_through_rotation,
)
from evtau.guidance.compensation import VelocityCompensator
from evtau.guidance.feasibility import predict_approach, shortest_reaching_tg
from evtau.guidance.goal import lines_from_segments, planes_in_camera
from evtau.guidance.ibvs import ServoError, saturate
from evtau.guidance.kernels import virtual_lines
from evtau.guidance.servo import TauServo
from evtau.guidance.tau import peak_speed
from evtau.guidance.tilt import TiltBias, level_plane_coordinates
from evtau.guidance.visual_velocity import VelocityBias, VisualVelocity
from evtau.tracking.tracker import LineTracker, TrackerOutput
from groundstation.commander import Commander
from groundstation.maneuver import (
    Action,
    Facts,
    Maneuver,
    ManeuverState,
    preflight_checks,
    stale_state,
)
from groundstation.priority import raise_this_thread
from groundstation.recorder import Recorder, gap_rows, line_rows, segment_rows, step_row
from groundstation.snapshots import GapSample, Latest, LineView, Rates, Snapshot
from groundstation.vehicles.base import MessageLog, Vehicle, VehicleState

__all__ = ["EventSource", "Goal", "Runtime"]

GROUND_PLANE_NED = np.array([0.0, 0.0, 1.0, 0.0])
_FIT_MIN_SUPPORT = 0.4
"""The fraction of the events a pattern fit must put on its strokes to be used (set_reference)."""
_FIT_WINDOW_US = 100_000
"""The pattern is fitted to the newest 0.1 s of events (Runtime._locate_pattern)."""
_RETAIN_MAX_EVENTS = 4_000_000
_RETAIN_MAX_S = 5.0
"""At most this many events (64 MB), or seconds of them, are kept for a fit's catch-up."""
_INTENT_WAIT_S = 10.0
"""How long set_reference waits for the loop to start keeping events for the fit."""


def _done(result: Any) -> Future:
    fut: Future = Future()
    fut.set_result(result)
    return fut


class EventSource(Protocol):
    """Where events come from: the simulator, a file replay or a camera."""

    camera: Camera

    def read(self, t_until_s: float) -> np.ndarray:
        """Events with time < ``t_until_s`` not returned before (EVENT_DTYPE, time-ordered)."""
        ...

    def now(self) -> float:
        """The source's clock, s (sim time, or monotonic time for live sources)."""
        ...


def is_live(source: EventSource) -> bool:
    """Whether the source's clock is the world's (a camera, or a camera riding a vehicle outside
    this process): a loop that falls behind it acts on old events. A simulation's clock advances
    with the loop, so a slow loop only slows the simulated world. Sources say so by a ``live``
    attribute (default False)."""
    return bool(getattr(source, "live", False))


@dataclass(frozen=True)
class Goal:
    """A goal: the reference lines in 3-D and the vehicle pose that should see them as goal lines."""

    segments_world: np.ndarray
    """(N, 2, 3) world NED segments of the reference lines (tracked in this order)."""
    planes_world: np.ndarray
    """(N, 4) the plane of each segment, n·X + d = 0 in world NED."""
    position_ned_m: np.ndarray
    """(3,) the vehicle position at the goal."""
    yaw: float
    """The vehicle yaw at the goal, rad."""
    description: str = ""


def _percentile(values: collections.deque, q: float) -> float:
    return float(np.percentile(np.fromiter(values, float), q)) if values else float("nan")


class _ArrivalPrediction(NamedTuple):
    """The last arrival prediction and what it was made for (Runtime._predicted_arrival)."""

    key: tuple
    displacement_m: np.ndarray
    error_m: float
    reaching_tg_s: float
    wall_s: float


class _RateMeter:
    """Counts per second over a sliding 1 s wall-clock window."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()
        self._counts: dict[str, float] = collections.defaultdict(float)
        self.rates: dict[str, float] = {}

    def add(self, key: str, n: float = 1.0) -> None:
        self._counts[key] += n

    def tick(self) -> bool:
        now = time.monotonic()
        dt = now - self._t0
        if dt < 1.0:
            return False
        self.rates = {k: v / dt for k, v in self._counts.items()}
        self._counts.clear()
        self._t0 = now
        return True


class Runtime:
    """Wires a source, the tracker, guidance and a vehicle; runs them in one thread."""

    def __init__(
        self,
        config: Config,
        source: EventSource,
        vehicle: Vehicle,
        *,
        paced: bool = True,
        packet_s: float | None = None,
        snapshot_hz: float = 30.0,
        recent_events: int = 30_000,
    ) -> None:
        self.config = config
        self.source = source
        self.vehicle = vehicle
        self.camera = source.camera
        self.paced = paced
        self.packet_s = packet_s if packet_s is not None else config.loop.packet_ms * 1e-3
        self.snapshot_period = 1.0 / snapshot_hz
        self.R_body_cam = np.asarray(config.mounting.R_body_cam, dtype=float)
        self.guidance: GuidanceConfig = config.guidance
        self.maneuver = Maneuver(self.guidance)
        self.latest: Latest[Snapshot] = Latest()
        self.log = MessageLog()
        self.commander = Commander(vehicle, self.maneuver, self.log, config.limits.watchdog_s)
        """Safety actions and the command path, apart from the loop (commander.py)."""
        self.tracker: LineTracker | None = None
        self.output: TrackerOutput | None = None
        self.goal: Goal | None = None
        self.goal_lines: np.ndarray | None = None  # normalized, virtual plane
        self.reference_segments: np.ndarray | None = None
        self.reference_planes: np.ndarray | None = None
        self.visual_velocity = VisualVelocity(self.R_body_cam)
        self._vv_tilt: np.ndarray | None = None  # the tilt correction the window started with
        self.velocity_bias = VelocityBias(
            self.guidance.velocity_bias_tau_s,
            vertical_max_m_s=self.guidance.velocity_bias_vertical_max_m_s,
        )
        self.tilt_bias = TiltBias(
            self.guidance.tilt_bias_tau_s,
            math.radians(self.guidance.tilt_bias_limit_deg),
            step_rad=math.radians(self.guidance.tilt_bias_step_deg),
        )
        """The attitude estimate's roll/pitch bias seen in the lines (evtau/guidance/tilt.py):
        :meth:`vehicle_state` takes it out; a reference that is not a level pattern resets it."""
        self._level_xy: np.ndarray | None = None  # the reference's plane coordinates, if level
        self.reference_fit = None
        """Where the pattern was found against the estimate (evtau/tracking/locate.py), or None."""
        self.servo: TauServo | None = None
        self.candidates_px = np.zeros((0, 2))
        self._intents: queue.Queue[tuple[Callable[[], Any], Future]] = queue.Queue()
        self._reference_lock = threading.Lock()
        """Held while a reference is being fitted and queued (set_reference), so that a goal
        asked for meanwhile (from another dashboard callback) is queued after it."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._recent = np.zeros(recent_events, dtype=EVENT_DTYPE)
        self._recent_n = 0
        self._recent_head = 0
        self._retained: list[np.ndarray] | None = None
        """While a pattern is being fitted: the events since the fitted snapshot's newest, which the
        new tracker catches up on (set_reference); None when nothing is kept."""
        self._retained_n = 0
        self._retained_since = 0
        self._retain_why = ""
        self._gaps: collections.deque[GapSample] = collections.deque(maxlen=4000)
        self._trail: collections.deque[np.ndarray] = collections.deque(maxlen=2000)
        self.step_times_s: collections.deque[float] = collections.deque(maxlen=20000)
        """Wall seconds of each loop step, newest last (bench link: what the link adds to one)."""
        self._latency_ms: collections.deque[float] = collections.deque(maxlen=2000)
        self._meter = _RateMeter()
        self._rates = Rates()
        self._last_event_t = float("nan")
        self._last_estimate_t = float("nan")
        self._short_of_lines_since = float("nan")
        self._lost_since: np.ndarray | None = None  # when each line was lost (s), NaN: tracked
        self.lateness_s: collections.deque[float] = collections.deque(maxlen=20_000)
        """Paced: how late each recent step finished against its schedule, s (see bench ui)."""
        self.recorder: Recorder | None = None
        """Set to record the run (every event, step, line, gap and message); see recorder.py."""
        self._messages: collections.deque[str] = collections.deque(maxlen=100)
        self._messages_total = 0
        self._next_snapshot = 0.0  # on the wall clock paced, on the source's lockstep
        self._last_gap_t = -1.0
        self._seq = 0
        self.steps = 0
        """Loop iterations so far."""
        self._wall0 = 0.0
        self._step_t = float("nan")  # the last step's t
        self._behind_warned = -1e9
        self._t0 = 0.0
        self._pending_start: Future | None = None
        self._launch_aborts = 0
        """commander.aborts when the pending launch was asked (a later abort cancels it)."""
        self._arrival: _ArrivalPrediction | None = None
        self.summary: dict[str, Any] = {}
        self.on_command: Callable[[float, np.ndarray], None] | None = None

    # ---------------------------------------------------------------- thread
    def warm_up(self) -> float:
        """Run every compiled kernel once (tracker, virtual plane, servo) on a synthetic square,
        before the loop starts; returns the seconds it took.

        numba compiles a kernel at its first call (about a minute on a fresh install, a second
        from its cache): in a loop paced by the wall clock that first packet or first command
        would stall the loop mid-flight. Touches no state of this runtime."""
        from evtau.tracking.synthetic import MovingSegments, square_pattern

        t0 = time.perf_counter()
        square = square_pattern(50.0)
        scene = MovingSegments(square, camera=self.camera)
        lines = scene.lines_at(0.0)
        events = scene.events(0.05, rate_per_line_hz=20_000.0, noise_rate_hz=2_000.0)
        segments_px = scene.segments_at(0.0) + np.array([self.camera.cx, self.camera.cy])
        for segments in (None, segments_px):  # picked lines; a pattern's strokes
            LineTracker.from_config(self.config, lines, segments_px=segments).process(events)
        state = VehicleState(
            position_ned_m=np.array([0.0, 0.0, -2.0]), link_ok=True, telemetry_age_s=0.0
        )
        virtual = self.virtual_lines(lines, state)
        servo = TauServo(virtual, virtual, self.guidance, self.config.limits, self.R_body_cam)
        planes = planes_in_camera(
            np.tile(GROUND_PLANE_NED, (len(lines), 1)), self.T_world_virtual(state)
        )
        servo.command(0.1, virtual, planes)
        return time.perf_counter() - t0

    def start(self) -> None:
        # The loop shares the interpreter with the dashboard and viser's server: a short GIL
        # switch interval bounds how long it can wait for the GIL behind them (default 5 ms).
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        self._thread = threading.Thread(target=self._run, name="evtau-runtime", daemon=True)
        self._thread.start()
        if self.paced and is_live(self.source):  # a simulated world stops with the loop
            self.commander.where = self._loop_frames
            self.commander.start_watchdog()

    def _loop_frames(self) -> str:
        """The loop thread's three innermost frames (file:line function), innermost last."""
        frame = sys._current_frames().get(self._thread.ident) if self._thread else None
        if frame is None:
            return "no frame"
        stack = traceback.extract_stack(frame)[-3:]
        return " → ".join(f"{f.filename.rsplit('/', 1)[-1]}:{f.lineno} {f.name}" for f in stack)

    @property
    def command(self) -> np.ndarray:
        """The last velocity command sent (vx, vy, vz m/s body, yaw rate deg/s): the commander's,
        so zero from the moment any thread (an abort, the watchdog, a safety check) zeroed it."""
        return self.commander.sent

    def stop(self, timeout: float = 5.0) -> None:
        if self.maneuver.commanding:  # the link must not go on streaming the last command
            try:
                self.commander.abort("ground station stopped").result(timeout)
            except Exception as exc:  # noqa: BLE001 - stopping goes on; it is said
                self.log.add("error", f"hold on stop failed: {exc}")
        self.commander.stop_watchdog()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._close_recorder(wait=True)

    # ---------------------------------------------------------------- recording
    def start_recording(self, path: str) -> Future:
        """Record from now on to ``path`` (.h5): a ValueError names a bad path; see recorder.py."""

        def start() -> str:
            if self.recorder is not None:
                raise ValueError(f"already recording to {self.recorder.path}")
            cam = self.camera
            rec = Recorder(
                path,
                (cam.width, cam.height),
                calibration=np.array([cam.fx, cam.fy, cam.cx, cam.cy, *cam.distortion]),
                config_text=json.dumps(dataclasses.asdict(self.config), default=str),
                on_error=lambda why: self.log.add("error", why),
            )
            self.recorder = rec
            self._record_segments()
            self.log.add("info", f"recording to {rec.path}")
            return rec.path

        return self.call(start)

    def stop_recording(self, *, wait: bool = False) -> Future:
        """Stop recording (the Future's result: the path). With ``wait`` the file is complete
        when the Future is done — the loop then waits for the disk; without, it never does."""
        return self.call(lambda: self._close_recorder(wait=wait))

    def _take_messages(self) -> list[str]:
        """Drain the loop's and the vehicle's new messages into the snapshots' history (and the
        recording); returns them."""
        new = [f"[{m.severity}] {m.text}" for m in self.log.drain() + self.vehicle.messages()]
        if new:
            self._messages.extend(new)
            self._messages_total += len(new)
            if self.recorder is not None:
                self.recorder.add_messages(new)
        return new

    def _record_segments(self) -> None:
        """Record where the tracker's segments are now (a replay starts from them with the
        lines of the recording's first step)."""
        seg = getattr(self.tracker, "current_segments_px", None)  # (the oracle has none)
        if self.recorder is not None and seg is not None:
            self.recorder.add_segments(segment_rows(self.source.now(), seg))

    def _close_recorder(self, *, wait: bool) -> str | None:
        rec, self.recorder = self.recorder, None
        if rec is None:
            return None
        rec.add_messages(self._take_messages())

        def close() -> None:
            rec.close()
            self.log.add("info", f"recording stopped: {rec.status}")

        if wait:
            close()
        else:  # the loop does not wait for the disk
            threading.Thread(target=close, name="recorder-close", daemon=True).start()
        return rec.path

    def call(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn`` on the loop thread between packets; the Future has its result or error."""
        fut: Future = Future()
        if self._thread is None or not self._thread.is_alive():
            try:
                fut.set_result(fn())
            except Exception as exc:  # noqa: BLE001 - handed to the caller through the future
                fut.set_exception(exc)
            return fut
        self._intents.put((fn, fut))
        return fut

    def _run(self) -> None:
        if is_live(self.source):
            if why := raise_this_thread(self.config.loop.nice):
                self.log.add("warning", f"control loop: {why}")
            # what exists now (the station, its kernels, a test run's heap) is never collected
            # again: a full collection of a large heap holds the GIL for 100+ ms, a loop stall
            gc.collect()
            gc.freeze()
        live = is_live(self.source)
        self._wall0 = time.monotonic()
        self._t0 = self.source.now()
        t = self._t0
        intents_s = step_s = 0.0  # the last iteration's parts (said when it falls behind)
        while not self._stop.is_set():
            w0 = time.monotonic()
            self._drain_intents()
            intents_s = time.monotonic() - w0
            t += self.packet_s
            if self.paced:
                now = self._t0 + (time.monotonic() - self._wall0)  # on the source's clock
                delay = t - now
                if delay > 0:
                    time.sleep(delay)
                elif live:
                    # a live world does not wait: after a step that overran, the next one takes
                    # every event up to now and commands once on the newest, so the loop acts
                    # on events one step old at most, never on a queue of late steps (issue 17:
                    # a 0.5 s queue flew the vehicle on old images and lost the lines)
                    t = now
                    if -delay > 0.5:
                        self._warn_behind(-delay, intents_s, step_s)
                elif delay < -0.5:
                    # a simulated world fell behind by more than 0.5 s: move the schedule to
                    # now rather than catch up in a burst (a shorter lag is caught up)
                    self._t0 += delay
                    self._warn_behind(-delay, intents_s, step_s)
            w0 = time.monotonic()
            try:
                self.step(t)
            except Exception as exc:  # noqa: BLE001 - the loop must go on, safely
                self._fail_safe(f"runtime step failed: {exc!r}")
                traceback.print_exc()
            step_s = time.monotonic() - w0
            self.step_times_s.append(step_s)
            self.commander.beat()
            if self.paced:
                # how far behind its schedule the step finished (the bench reads these)
                self.lateness_s.append((time.monotonic() - self._wall0) - (t - self._t0))

    def _drain_intents(self) -> None:
        while True:
            try:
                fn, fut = self._intents.get_nowait()
            except queue.Empty:
                return
            try:
                fut.set_result(fn())
            except Exception as exc:  # noqa: BLE001 - handed to the caller through the future
                fut.set_exception(exc)

    def _warn_behind(self, lag_s: float, intents_s: float, step_s: float) -> None:
        """Tell the operator (at most once a minute) that the loop cannot keep real time, and
        how long the last step and the operator's requests before it took."""
        now = time.monotonic()
        if now - self._behind_warned < 60.0:
            return
        self._behind_warned = now
        parts = (
            f"its last step took {step_s * 1e3:.0f} ms and the requests before it "
            f"{intents_s * 1e3:.0f} ms"
        )
        if is_live(self.source):
            self.log.add(
                "warning",
                f"the loop stood still for {lag_s:.1f} s behind the wall clock ({parts}): its "
                "next step acted on the events of that time at once; this computer is "
                "overloaded (or the process was stopped)",
            )
            return
        rf = self._rates.realtime_factor
        pace = f" (×{rf:.2f} real time)" if rf > 0 else ""
        self.log.add(
            "warning",
            f"the loop fell {lag_s:.1f} s behind the wall clock{pace}; {parts}: this "
            "computer cannot keep up with the source and the tracker (or stood still); a "
            "simulation just runs slower",
        )

    def _fail_safe(self, reason: str) -> None:
        self.log.add("error", reason)
        with self.commander.lock:
            active = self.maneuver.commanding
            if active:
                self.commander.abort(reason)
            else:
                self.commander.zero()

    # ---------------------------------------------------------------- one step
    def step(self, t: float) -> None:
        """Process the events up to ``t`` and act on them (public for lockstep use)."""
        events = self.source.read(t)
        self.steps += 1
        dt = t - self._step_t if np.isfinite(self._step_t) and t > self._step_t else self.packet_s
        self._step_t = t
        wall_in = time.perf_counter()  # latency: events in hand → command sent
        self._meter.add("loop")
        rec = self.recorder
        if len(events):
            self._meter.add("events", len(events))
            self._remember(events)
            if self._retained is not None:
                self._retain(events)
            self._last_event_t = t
            if rec is not None:
                rec.add_events(events)
        raw = self.vehicle.state()
        if self.tracker is not None and len(events):
            self.output = self.tracker.process(events)
            if self.output.n_estimates:
                self._last_estimate_t = t
                self._meter.add("estimates", self.output.n_estimates)
        if self.guidance.tilt_bias_tau_s > 0 and self.output is not None:
            self._observe_tilt(t, raw)
        state = self._corrected(raw)
        if self.guidance.velocity_bias_tau_s > 0 and self.output is not None:
            self._observe_velocity_bias(t, raw)
        self._maybe_started(t)
        fault = self._fault(t, state)
        with self.commander.lock:  # an abort from another thread is not undone by this step
            action = self.maneuver.advance(t, fault=fault)
            if action == Action.STOP:  # stopped and the command zero, as one (see abort)
                self._finish(t, state)
        # a command at every step, on the newest estimate: the reference moves on between the
        # camera's packets (the loop, not the event source, sets the command rate)
        if action == Action.DONE_COMMAND:
            self.log.add("info", f"maneuver done: {self.maneuver.reason}")
            self.summary["state_end"] = state
            action = Action.COMMAND
        if action == Action.COMMAND and self.output is not None:
            try:
                self._servo(t, state)
            except ServoError as exc:
                self._fail_safe(f"servo stopped: {exc}")
                self.summary["state_end"] = state
            else:
                self._latency_ms.append((time.perf_counter() - wall_in) * 1e3)
        if rec is not None:
            out = self.output if self.tracker is not None and len(events) else None
            true_state = getattr(self.vehicle, "true_state", None)
            rec.add_step(
                step_row(
                    t,
                    state,
                    self.command,
                    self.maneuver.state.value,
                    self.maneuver.elapsed(t),
                    true_state() if true_state is not None else None,
                    (self.velocity_bias.value, self.tilt_bias.value),
                ),
                line_rows(t, out.lines_px, out.tracked) if out is not None else None,
            )
        if len(self._trail) == 0 or t - self._trail[-1][3] > 0.05:
            self._trail.append(np.array([*state.position_ned_m, t]))
        self._meter.add("sim_s", dt)
        if self._meter.tick():
            r = self._meter.rates
            self._rates = Rates(
                events_hz=r.get("events", 0.0),
                estimates_hz=r.get("estimates", 0.0),
                commands_hz=r.get("commands", 0.0),
                loop_hz=r.get("loop", 0.0),
                realtime_factor=r.get("sim_s", 0.0),
                lag_ms=self._recent_lateness() * 1e3 if self.paced else math.nan,
                latency_p99_ms=_percentile(self._latency_ms, 99),
            )
        # paced, snapshots follow the wall clock (a display's rate); lockstep, the source's
        # clock, so that what reads a snapshot (the pattern's fit to its events, the tests) sees
        # the same one whatever the CPU's speed: a headless flight is deterministic given its
        # seed (on the wall clock, the same test gave 0.17 alone and 0.26 after other tests)
        now = time.monotonic() if self.paced else t
        if now >= self._next_snapshot:
            # on a fixed schedule: "period since the last" would round up to whole packets
            # (30 Hz → 29.4 Hz) and beat against a 30 fps display
            self._next_snapshot = max(
                self._next_snapshot + self.snapshot_period, now - self.snapshot_period
            )
            self._publish(t, state)

    def _observe_velocity_bias(self, t: float, raw: VehicleState) -> None:
        """Measure the velocity estimate's bias against the lines' motion
        (evtau/guidance/visual_velocity.py), on the tracked reference lines.

        Both ends of a window are levelled with the tilt correction its start had: the
        correction moving within a window (its first samples, at 2.5 m 0.5° each) turns the
        virtual plane, which the lines' motion would read as the camera's (b̂ 0.1–0.4 m/s off
        before launch on PX4 SITL)."""
        out, vv = self.output, self.visual_velocity
        n = 0 if self.reference_planes is None else len(self.reference_planes)
        yaw_rate = float(raw.angular_velocity_body[2])
        if (
            len(out.lines_px) != n
            or n < 3
            or not np.all(np.isfinite(raw.velocity_ned_m_s))
            or not math.isfinite(yaw_rate + raw.yaw + raw.roll + raw.pitch)
        ):
            vv.reset()  # a missing stream (or no reference) measures nothing
            self._vv_tilt = None
            return
        v_level = rot_z(raw.yaw).T @ raw.velocity_ned_m_s
        if not vv.due(t):
            vv.add(v_level)
            return
        now = self.tilt_bias.value.copy()
        held = self._vv_tilt if self._vv_tilt is not None else now
        state = self._corrected(raw, held)
        nxt = None
        if not np.array_equal(held, now):
            nxt = self.virtual_lines(out.lines_px, self._corrected(raw, now))
        self._vv_tilt = now
        seen = vv.update(
            t,
            self.virtual_lines(out.lines_px, state),
            out.tracked,
            self.planes(state),
            yaw_rate,
            v_level,
            next_lines=nxt,
        )
        if seen is not None:
            v_visual, v_estimate = seen
            self.velocity_bias.update(t, v_estimate, v_visual)
        self.velocity_bias.tau_s = self.guidance.velocity_bias_tau_s
        self.velocity_bias.vertical_max_m_s = self.guidance.velocity_bias_vertical_max_m_s

    def _observe_tilt(self, t: float, raw: VehicleState) -> None:
        """Measure the attitude estimate's tilt against the level reference pattern seen in the
        tracked lines (evtau/guidance/tilt.py), on the uncorrected attitude."""
        tb, out, xy = self.tilt_bias, self.output, self._level_xy
        if xy is None or len(out.lines_px) != len(xy) or not tb.due(t):
            return
        tb.tau_s = self.guidance.tilt_bias_tau_s
        tb.limit_rad = math.radians(self.guidance.tilt_bias_limit_deg)
        tb.step_rad = math.radians(self.guidance.tilt_bias_step_deg)
        # tracked and fed within one sample period: a line that left the image keeps its last
        # estimate, tracked, until it is lost (300 ms), and would tilt the plane it reads (on PX4
        # SITL one frozen 25 px off its stroke held the samples 2–9° off)
        seen = np.asarray(out.tracked, dtype=bool) & (out.age_us <= tb.period_s * 1e6)
        if np.count_nonzero(seen) < 4:
            return
        tb.update(
            t,
            self.virtual_lines(out.lines_px[seen], raw),
            xy[seen],
            raw.roll,
            raw.pitch,
            float(np.hypot(*raw.angular_velocity_body[:2])),
            self.R_body_cam,
        )

    def vehicle_state(self) -> VehicleState:
        """The vehicle's state with its attitude's tilt bias taken out (:attr:`tilt_bias`): the
        one attitude that the virtual plane, the pattern's fit, the goal and the servo use."""
        return self._corrected(self.vehicle.state())

    def _corrected(self, state: VehicleState, b: np.ndarray | None = None) -> VehicleState:
        """``state`` with the tilt bias (or ``b``, rad) taken out of its roll and pitch."""
        b = self.tilt_bias.value if b is None else b
        if self.guidance.tilt_bias_tau_s <= 0 or not np.any(b):
            return state
        return replace(state, roll=state.roll + b[0], pitch=state.pitch + b[1])

    def _fault(self, t: float, state: VehicleState) -> str:
        if not self.maneuver.commanding:
            return ""
        wd = self.config.limits.watchdog_s
        if not state.link_ok:
            return "vehicle link lost"
        if why := stale_state(state.telemetry_age_s, self.config.limits.telemetry_timeout_s):
            return why
        if not t - self._last_event_t <= wd:
            return f"event stream stalled for more than {wd * 1e3:.0f} ms"
        if not t - self._last_estimate_t <= wd:
            return f"tracker produced no estimate for more than {wd * 1e3:.0f} ms"
        n = int(self.output.tracked.sum()) if self.output is not None else 3
        if n >= 3:
            self._short_of_lines_since = float("nan")
        else:
            # a line dropped and re-acquired within a few event frames is not a lost tracker
            if not np.isfinite(self._short_of_lines_since):
                self._short_of_lines_since = t
            grace = self.config.limits.tracker_loss_s
            if t - self._short_of_lines_since >= grace:
                lost = np.flatnonzero(~self.output.tracked) if self.output is not None else []
                return (
                    f"tracker lost: {n} healthy lines (need ≥ 3) for "
                    f"{(t - self._short_of_lines_since) * 1e3:.0f} ms (lost: "
                    f"{'line' if len(lost) == 1 else 'lines'} {', '.join(map(str, lost))})"
                )
        return ""

    # ---------------------------------------------------------------- geometry
    def T_world_virtual(self, state: VehicleState) -> np.ndarray:
        """The virtual (level, same yaw) camera pose from the vehicle state."""
        R = rot_z(state.yaw) @ self.R_body_cam
        t = state.position_ned_m + rot_z(state.yaw) @ np.asarray(self.config.mounting.t_body_cam_m)
        return transform_from(R, t)

    def virtual_lines(self, lines_px: np.ndarray, state: VehicleState) -> np.ndarray:
        """Tracked pixel lines → normalized lines on the virtual image plane (Eq. 6–7)."""
        R_vc = virtual_from_camera_rotation(state.roll, state.pitch, self.R_body_cam)
        return virtual_lines(lines_px, self.camera.fx, self.camera.fy, R_vc)

    def pixel_lines_from_virtual(self, lines: np.ndarray, state: VehicleState) -> np.ndarray:
        """Virtual-plane normalized lines → pixel-centred Hough lines of the real camera."""
        R_vc = virtual_from_camera_rotation(state.roll, state.pitch, self.R_body_cam)
        return hough_from_normalized(
            line_through_rotation(lines, R_vc.T), self.camera.fx, self.camera.fy
        )

    def pixel_segments(self, segments_world: np.ndarray, state: VehicleState) -> np.ndarray:
        """World segments (N, 2, 3) → their endpoints in the real camera's pixels (N, 2, 2),
        undistorted like the tracked lines; a row of NaN for a segment behind the camera."""
        T = self.T_world_virtual(state)
        R_vc = virtual_from_camera_rotation(state.roll, state.pitch, self.R_body_cam)
        T[:3, :3] = T[:3, :3] @ R_vc  # R_world_cam = R_world_virtual R_virtual_cam
        xy, front = self.camera.project_segments(segments_world, T)
        uv = self.camera.pixel_from_normalized(xy, distort=False)
        uv[~front] = np.nan
        return uv

    def _depths(self, segments_world: np.ndarray, state: VehicleState) -> np.ndarray:
        """Depth along the real camera's axis of each segment's midpoint, m (NaN: behind)."""
        T = self.T_world_virtual(state)
        R_vc = virtual_from_camera_rotation(state.roll, state.pitch, self.R_body_cam)
        R_wc = T[:3, :3] @ R_vc
        mid = np.asarray(segments_world, dtype=float).mean(axis=1)
        z = (mid - T[:3, 3]) @ R_wc[:, 2]
        return np.where(z > 1e-3, z, np.nan)

    def planes(self, state: VehicleState) -> np.ndarray:
        """Planes of the reference lines in the virtual camera frame, (N, 4)."""
        T = self.T_world_virtual(state)
        if self.reference_planes is not None:
            return planes_in_camera(self.reference_planes, T)
        return planes_in_camera(GROUND_PLANE_NED, T)

    # ---------------------------------------------------------------- maneuver
    def _facts(self, state: VehicleState) -> Facts:
        healthy = np.zeros((0, 2))
        goal = None
        planes = np.array([0.0, 0.0, 1.0, -1.0])
        tracked = 0 if self.output is None else int(np.count_nonzero(self.output.tracked))
        if self.output is not None:  # with or without a goal (issue 19: "0 healthy" with four)
            # healthy for launch: tracked and supported by events within launch_line_age_s (a
            # hovering camera leaves a line that moves only along itself silent — "stale" after
            # 100 ms — while its estimate still holds; a line silent for longer is not trusted)
            max_age_us = self.config.limits.launch_line_age_s * 1e6
            mask = self.output.tracked & (np.asarray(self.output.age_us) <= max_age_us)
            lines = self.virtual_lines(self.output.lines_px, state)
            healthy = lines[mask]
            if self.goal_lines is not None and len(self.goal_lines) == len(mask):
                goal = self.goal_lines[mask]
            planes = self.planes(state)
            planes = planes[mask] if planes.ndim == 2 else np.tile(planes, (len(healthy), 1))
        dist, rot = float("nan"), float("nan")
        arrival, reaching = float("nan"), float("nan")
        if self.goal is not None:
            dist = float(np.linalg.norm(self.goal.position_ned_m - state.position_ned_m))
            rot = float((self.goal.yaw - state.yaw + np.pi) % (2 * np.pi) - np.pi)
            d_level = rot_z(state.yaw).T @ (self.goal.position_ned_m - state.position_ned_m)
            # only for a maneuver the other vehicle checks would launch (the prediction costs)
            peak = peak_speed(dist, self.guidance.Tg_s, self.guidance.k)
            flyable = state.link_ok and state.armed and state.in_air
            if flyable and peak <= self.config.limits.max_speed_m_s and np.isfinite(peak):
                arrival, reaching = self._predicted_arrival(d_level)
        return Facts(
            link_ok=state.link_ok,
            armed=state.armed,
            in_air=state.in_air,
            healthy_lines=healthy,
            tracked_lines=tracked if self.tracker is not None else -1,
            planes=planes,
            goal_lines=goal,
            distance_to_goal_m=dist,
            rotation_to_goal_rad=rot,
            arrival_error_m=arrival,
            reaching_tg_s=reaching,
            R_body_cam=self.R_body_cam,
            telemetry_age_s=state.telemetry_age_s,
            # real time matters where the world does not wait for the loop (maneuver.py)
            loop_pace=(
                self._rates.loop_hz * self.packet_s
                if self.paced and is_live(self.source)
                else math.nan
            ),
            step_late_s=self._recent_lateness(),
            velocity_bias_s=self.velocity_bias.measured_s,
            tilt_bias_s=self.tilt_bias.measured_s if self._level_xy is not None else math.inf,
        )

    def _recent_lateness(self) -> float:
        """How late the latest of the last second's steps finished, s (0 before any): on a live
        source, the age of the newest events the step acted on, at its end."""
        n = min(len(self.lateness_s), int(round(1.0 / self.packet_s)))
        if n == 0:
            return 0.0
        return max(0.0, max(itertools.islice(reversed(self.lateness_s), n)))

    def _predicted_arrival(self, d_level: np.ndarray) -> tuple[float, float]:
        """The vehicle model's largest distance from the goal at Tg and while it settles after
        it and, if beyond the tolerance, the shortest Tg within it
        (evtau/guidance/feasibility.py), computed in the loop.

        A prediction costs 50–190 ms on a slow core (Tg 2–10 s), the search for a shorter Tg
        several of them. So a prediction is kept until the guidance, the bounds or the goal
        change; a vehicle that moved more than 10 cm from where it was predicted (a climb, a
        drift) is predicted again at most once a second."""
        lim = self.config.limits
        if lim.max_arrival_error_m <= 0.0:
            return float("nan"), float("nan")
        goal = tuple(np.round(self.goal.position_ned_m, 6)) if self.goal is not None else None
        key = (self.guidance, lim.max_speed_m_s, lim.max_arrival_error_m, goal)
        cached = self._arrival
        if cached is not None and cached.key == key:
            moved = np.linalg.norm(cached.displacement_m - d_level) >= 0.1
            if not moved or time.monotonic() - cached.wall_s < 1.0:
                return cached.error_m, cached.reaching_tg_s
        vehicle = self.config.sim.vehicle
        err = predict_approach(vehicle, d_level, self.guidance, lim.max_speed_m_s).miss_m
        reaching = float("nan")
        if err > lim.max_arrival_error_m:
            reaching = shortest_reaching_tg(
                vehicle, d_level, self.guidance, lim.max_speed_m_s, lim.max_arrival_error_m
            )
        self._arrival = _ArrivalPrediction(key, d_level.copy(), err, reaching, time.monotonic())
        return err, reaching

    def _evaluate(self, state: VehicleState) -> None:
        if self.maneuver.state in (ManeuverState.IDLE, ManeuverState.READY):
            checks = preflight_checks(self._facts(state), self.guidance, self.config.limits)
            with self.commander.lock:
                self.maneuver.evaluate(checks)

    def _maybe_started(self, t: float) -> None:
        fut = self._pending_start
        if fut is None or not fut.done():
            return
        self._pending_start = None
        if self.commander.aborts != self._launch_aborts:
            return  # aborted while offboard was starting: the abort stands
        exc = fut.exception()
        if exc is not None:
            self.log.add("error", f"offboard start refused: {exc}")
            self.maneuver.reason = f"offboard start refused: {exc}"
            self.commander.zero()
            return
        state = self.vehicle_state()
        self._evaluate(state)
        if self.maneuver.state != ManeuverState.READY:
            self.log.add("error", f"launch cancelled: {self.maneuver.reason}")
            return
        lines0 = self.virtual_lines(self.output.lines_px, state)
        self.servo = TauServo(
            self.goal_lines, lines0, self.guidance, self.config.limits, self.R_body_cam
        )
        with self.commander.lock:
            if self.commander.aborts != self._launch_aborts:
                return
            self.maneuver.launch(t)
        self._lost_since = None
        self.compensator = VelocityCompensator(self.guidance.velocity_kp, self.guidance.velocity_ki)
        self._gaps.clear()
        self._last_estimate_t = t
        self.summary = {
            "t0": t,
            "position0": state.position_ned_m.copy(),
            "predicted_arrival_m": self._arrival.error_m if self._arrival else float("nan"),
        }
        self.log.add("info", f"maneuver launched: Tg = {self.guidance.Tg_s:g} s")

    def _servo(self, t: float, state: VehicleState) -> None:
        lines = self.virtual_lines(self.output.lines_px, state)
        tm = self.maneuver.elapsed(t)
        cmd = self.servo.command(tm, lines, self.planes(state), weights=self._steering_weights(t))
        v = cmd.v_body
        # the vehicle flies its velocity estimate: its bias, seen in the lines, is flown out
        bias = self.velocity_bias.value if self.guidance.velocity_bias_tau_s > 0 else None
        if self.guidance.velocity_kp > 0 or self.guidance.velocity_ki > 0:
            v_level = rot_z(state.yaw).T @ state.velocity_ned_m_s
            v = self.compensator.update(t, v, v_level if bias is None else v_level - bias)
            v = saturate(v, 0.0, self.config.limits.max_speed_m_s, 1.0).v_body
        elif bias is not None:
            v = saturate(v + bias, 0.0, self.config.limits.max_speed_m_s, 1.0).v_body
        command = np.array([*v, cmd.yawspeed_deg_s])
        sent = self.commander.command(*command)  # `self.command` is what it sent
        if not sent:  # aborted meanwhile, from elsewhere
            return
        self._meter.add("commands")
        if self.on_command is not None:
            self.on_command(t, self.command)
        if self.recorder is not None:
            self.recorder.add_gaps(gap_rows(tm, cmd.gaps, cmd.ref_gaps))
        if tm - self._last_gap_t >= 0.01 or tm < self._last_gap_t:
            self._last_gap_t = tm
            self._gaps.append(GapSample(tm, cmd.gaps, cmd.ref_gaps))
        if tm <= self.guidance.Tg_s:
            self.summary["gaps_at_tg"] = cmd.gaps
            self.summary["state_at_tg"] = state
        self.summary["peak_speed"] = max(
            self.summary.get("peak_speed", 0.0), float(np.linalg.norm(cmd.v_body))
        )

    def _steering_weights(self, t: float) -> np.ndarray | None:
        """How much each line steers: 1 while tracked; a lost line keeps 1 for
        ``guidance.lost_line_hold_s``, then fades to 0 over ``lost_line_fade_s`` (its held
        estimate must not steer the vehicle onto a wrong pose). None (all steer) while fewer
        than three would."""
        tracked = np.asarray(self.output.tracked, dtype=bool)
        if tracked.all():  # the common case, at every command: every line steers fully
            if self._lost_since is not None:
                self._lost_since[:] = np.nan
            return None
        since = self._lost_since
        if since is None or since.shape != tracked.shape:
            since = self._lost_since = np.full(tracked.shape, np.nan)
        since[tracked] = np.nan
        since[~tracked & np.isnan(since)] = t
        g = self.guidance
        lost_for = np.where(tracked, 0.0, t - since)
        w = np.clip(1.0 - (lost_for - g.lost_line_hold_s) / max(g.lost_line_fade_s, 1e-9), 0, 1)
        return w if int(np.count_nonzero(w)) >= 3 else None

    def _finish(self, t: float, state: VehicleState) -> None:
        self.commander.zero()
        if self.maneuver.state != ManeuverState.DONE:
            self.log.add("error", f"maneuver aborted: {self.maneuver.reason}")
            self.summary["state_end"] = state
        elif self.maneuver.line_hold_end:  # its figures were taken at done
            self.log.add("info", f"line hold ended: {self.maneuver.line_hold_end}: holding")
        else:
            self.log.add("info", "maneuver done: holding")
            self.summary["state_end"] = state
        self._fut_report(self.vehicle.hold(), "hold")

    def _reset_maneuver(self, why: str) -> None:
        """Back to idle; a line hold in progress ends first, with zero velocity and Hold (the
        link would otherwise go on streaming its last setpoint)."""
        with self.commander.lock:
            if self.maneuver.end_line_hold(why):
                self._finish(self._step_t, self.vehicle_state())
            self.maneuver.reset()

    def _fut_report(self, fut: Future, what: str) -> Future:
        def done(f: Future) -> None:
            exc = f.exception()
            if exc is not None:
                self.log.add("error", f"{what} failed: {exc}")

        fut.add_done_callback(done)
        return fut

    # ---------------------------------------------------------------- snapshots
    def _remember(self, events: np.ndarray) -> None:
        n, cap = len(events), len(self._recent)
        if n >= cap:
            copy_events_into(self._recent, events[-cap:])
            self._recent_head, self._recent_n = 0, cap
            return
        end = self._recent_head + n
        if end <= cap:
            copy_events_into(self._recent[self._recent_head : end], events)
        else:
            k = cap - self._recent_head
            copy_events_into(self._recent[self._recent_head :], events[:k])
            copy_events_into(self._recent[: n - k], events[k:])
        self._recent_head = end % cap
        self._recent_n = min(cap, self._recent_n + n)

    def recent_events(self) -> np.ndarray:
        """The newest events (up to the ring size), oldest first (a copy).

        The loop's own (its snapshots); another thread reads a snapshot's. Called from one
        anyway (before the first snapshot), it reads the ring's head once, so the copy is whole,
        though events the loop writes meanwhile may replace its oldest: reading it twice, a
        step in between made the two halves' sizes disagree and the copy raise (a CI run)."""
        head, n = self._recent_head, self._recent_n
        ring = self._recent
        if n < len(ring):
            return copy_events(ring[:n])
        out = np.empty_like(ring)
        k = len(ring) - head
        copy_events_into(out[:k], ring[head:])
        copy_events_into(out[k:], ring[:head])
        return out

    def _publish(self, t: float, state: VehicleState) -> None:
        self._evaluate(state)
        out = self.output
        if out is not None:
            view = LineView(
                out.lines_px.copy(),
                out.tracked.copy(),
                out.support_rate_hz.copy(),
                tuple(range(len(out.lines_px))),
            )
        else:
            view = LineView(np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0))
        goal_px = None
        if self.goal_lines is not None:
            goal_px = self.pixel_lines_from_virtual(self.goal_lines, state)
        self._take_messages()
        self._seq += 1
        goal_pose = None
        if self.goal is not None:
            goal_pose = np.array([*self.goal.position_ned_m, self.goal.yaw])
        snap = Snapshot(
            seq=self._seq,
            t=t,
            recent_events=self.recent_events(),
            lines=view,
            goal_lines_px=goal_px,
            vehicle=state,
            maneuver_state=self.maneuver.state.value,
            maneuver_reason=self.maneuver.reason,
            checks=tuple(self.maneuver.checks),
            t_maneuver=self.maneuver.elapsed(t),
            main_gap=self.servo.main_gap if self.servo is not None else -1,
            gap_history=tuple(self._gaps),
            command=self.command.copy(),
            rates=self._rates,
            messages=tuple(self._messages),
            messages_total=self._messages_total,
            candidates_px=self.candidates_px.copy(),
            goal_pose=goal_pose,
            trail=np.array([p[:3] for p in self._trail]) if self._trail else np.zeros((0, 3)),
            velocity_bias=self.velocity_bias.value.copy(),
            tilt_bias_deg=np.degrees(self.tilt_bias.value),
        )
        self.latest.put(snap)

    # ---------------------------------------------------------------- intents
    def set_guidance(self, **values: Any) -> Future:
        """Validate new guidance values now (raises ConfigError naming the key), apply on the loop."""
        try:
            new = replace(self.guidance, **values)
        except ConfigError as exc:
            raise ConfigError(f"guidance.{exc}") from None
        except TypeError as exc:
            raise ConfigError(str(exc)) from None

        def apply() -> GuidanceConfig:
            if self.maneuver.state in (ManeuverState.RUNNING, ManeuverState.SETTLING):
                raise ValueError("cannot change guidance during a maneuver")
            self.guidance = new
            self.maneuver.guidance = new
            return new

        return self.call(apply)

    def set_reference(
        self,
        segments_world: np.ndarray,
        planes_world: np.ndarray,
        *,
        stroke_width_m: float | None = None,
    ) -> Future:
        """Track these 3-D reference lines: the tracker starts from their projection now.

        With ``stroke_width_m`` the lines are the strokes of a ground pattern (planes z = 0), and
        the pattern is first found in the newest snapshot's events (evtau/tracking/locate.py):
        where the vehicle's estimate is off (PX4: degrees of yaw, decimetres of position and
        height), the strokes are tracked, and the goal is set, where the camera sees them. The
        fit (about 0.5 s, more on a loaded machine) runs in the caller's thread on a copy of the
        events, not in the loop. Meanwhile the loop keeps the events it reads; the tracker then
        starts from the fit projected through the snapshot's own state, at the snapshot's time,
        and catches up on those events. Projected through the state at the end of the fit
        instead, it missed the strokes by 10–20 px on PX4 SITL (issue 17): in the fit's half
        second the camera moved by as much while PX4's estimate said it stood still.
        """
        segments_world = np.asarray(segments_world, dtype=float)
        with self._reference_lock:  # a goal asked for meanwhile is queued after this reference
            if stroke_width_m is None:
                return self._queue_reference(segments_world, planes_world, None)
            _, snap = self.latest.get()
            if snap is None or not len(snap.recent_events):
                return self._queue_reference(segments_world, planes_world, None, stroke_width_m)
            self._start_retaining(int(snap.recent_events["t"][-1])).result(_INTENT_WAIT_S)
            try:
                fit = self._locate_pattern(segments_world, stroke_width_m, snap)
            except BaseException:
                self.call(self._stop_retaining)
                raise
            if fit is not None:
                segments_world = fit.apply(segments_world)
                planes_world = np.tile([0.0, 0.0, 1.0, -fit.plane_down_m], (len(segments_world), 1))
            return self._queue_reference(
                segments_world, planes_world, fit, stroke_width_m, seen=snap.vehicle
            )

    def _queue_reference(
        self, segments_world, planes_world, fit, stroke_width_m=None, *, seen=None
    ) -> Future:
        """Queue tracking ``segments_world`` on the loop (``fit``: where they were found).

        ``seen``: the state of the snapshot the pattern was found in; the lines are projected
        through it and the tracker catches up on the events kept since (see set_reference).
        Without it, or when the loop could not keep those events, they are projected through
        the state now."""

        def apply() -> int:
            self._require_not_flying()
            retained = self._stop_retaining()
            state = seen if seen is not None and retained is not None else self.vehicle_state()
            lines_v = lines_from_segments(segments_world, self.T_world_virtual(state))
            hw = None
            if stroke_width_m is not None:
                hw = 0.5 * stroke_width_m * self.camera.fx / self._depths(segments_world, state)
            n = self._set_reference_now(
                segments_world,
                planes_world,
                self.pixel_lines_from_virtual(lines_v, state),
                self.pixel_segments(segments_world, state),
                half_width_px=hw,
            )
            self.reference_fit = fit
            if retained is not None:
                self._catch_up(retained)
            elif seen is not None:
                self.log.add(
                    "warning",
                    "the pattern's lines start from the state after the fit, not the one it was "
                    f"found in, and may miss the strokes: the loop could not keep the events "
                    f"since ({self._retain_why})",
                )
            return n

        fut = self.call(apply)
        if seen is not None:  # refused (flying) or failed: the loop keeps no events for it
            fut.add_done_callback(lambda f: f.exception() and self.call(self._stop_retaining))
        return fut

    def _start_retaining(self, since_us: int) -> Future:
        """Keep, from now on, the events the loop reads that are newer than ``since_us`` (the
        ring's newer ones first): the tracker of a pattern being fitted catches up on them."""

        def start() -> None:
            ev = self.recent_events()
            self._retained_since = since_us
            if not len(ev) or ev["t"][0] > since_us:
                self._retained, self._retained_n = None, 0
                self._retain_why = f"the newest {len(ev)} events no longer reach back to them"
                return
            newer = ev[ev["t"] > since_us]
            self._retained, self._retained_n, self._retain_why = [newer], len(newer), ""

        return self.call(start)

    def _retain(self, events: np.ndarray) -> None:
        n = self._retained_n + len(events)
        if n > _RETAIN_MAX_EVENTS or events["t"][-1] - self._retained_since > _RETAIN_MAX_S * 1e6:
            # too many for memory: the fit's lines start from the state now, the loop goes on
            self._retained, self._retained_n = None, 0
            self._retain_why = (
                f"more than {_RETAIN_MAX_EVENTS} events or {_RETAIN_MAX_S:g} s of them came"
            )
            return
        self._retained.append(copy_events(events))
        self._retained_n = n

    def _stop_retaining(self) -> np.ndarray | None:
        """The events kept (oldest first), or None when none were being kept or too many came."""
        kept, self._retained, self._retained_n = self._retained, None, 0
        if kept is None:
            return None
        return np.concatenate(kept) if len(kept) > 1 else kept[0]

    def _catch_up(self, events: np.ndarray) -> None:
        """Run the new tracker over ``events`` (stream order) in packets of the loop's length,
        as the loop would have given them to it."""
        for packet in time_packets(events, max(1, int(round(self.packet_s * 1e6)))):
            self.output = self.tracker.process(packet)

    def _locate_pattern(self, segments_world: np.ndarray, stroke_width_m: float, snap):
        """The pattern's fit to the newest events of ``snap`` (a snapshot), from the state it
        holds, or None: too few events, no usable state, or a fit no better than the pattern
        where the estimate puts it."""
        from evtau.tracking.locate import locate_ground_pattern

        state = snap.vehicle
        if not np.all(np.isfinite(state.position_ned_m)):
            return None
        ev = snap.recent_events
        if len(ev):
            # the newest 0.1 s (at least 3000 events): over 0.3 s a hovering PX4 SITL camera
            # moved 5 px and the fit's lines scored 0.26–0.6 of the newest events against
            # 0.5–0.8 (issue 17)
            t_from = min(ev["t"][-1] - _FIT_WINDOW_US, ev["t"][max(0, len(ev) - 3000)])
            ev = ev[ev["t"] >= t_from]
        T = self.T_world_virtual(state)
        R_vc = virtual_from_camera_rotation(state.roll, state.pitch, self.R_body_cam)
        if not T[2, 3] < -0.2:
            return None
        fit = locate_ground_pattern(
            ev, self.camera, T[:3, :3] @ R_vc, T[:3, 3], segments_world, stroke_width_m
        )
        # a fit is taken when most events lie on the fitted strokes (62–77 % seen on PX4 SITL at
        # 2.5 m) and clearly more than where the estimate puts them; otherwise the estimate is kept
        if fit is None or fit.support < max(_FIT_MIN_SUPPORT, 1.5 * fit.support_nominal):
            # said, not silent: the operator then sees lines beside the strokes (PX4 SITL: an
            # estimate 0.75 m too high was beyond the fit's range, and no message said why)
            why = (
                f"{len(ev)} events, too few met the ground"
                if fit is None
                else f"at best {fit.support:.0%} of the newest events on its strokes, "
                f"{fit.support_nominal:.0%} where the estimate puts it (need "
                f"{_FIT_MIN_SUPPORT:.0%} and 1.5 times that)"
            )
            self.log.add(
                "warning",
                f"the pattern was not found in the events ({why}): its lines start where the "
                "vehicle's estimate puts it and may miss the strokes; check them in the event "
                "view before launch",
            )
            return None
        self.log.add(
            "info",
            f"pattern found {np.degrees(fit.yaw_rad):+.1f}° in yaw, {np.round(fit.shift_m, 2)} m "
            f"north/east and {-fit.plane_down_m:+.2f} m in height from where the vehicle's "
            f"estimate puts it (events on its strokes {fit.support:.0%}, "
            f"{fit.support_nominal:.0%} there): tracking it where it is seen",
        )
        return fit

    def _set_reference_now(
        self, segments_world, planes_world, lines_px, segments_px=None, half_width_px=None
    ) -> int:
        """Track ``lines_px``; ``segments_px`` their segments in the image when known (a
        pattern's strokes; the lines picked on the image are edges of unknown extent), and
        ``half_width_px`` their strokes' half widths when known."""
        self.reference_segments = np.asarray(segments_world, dtype=float)
        self.reference_planes = np.asarray(planes_world, dtype=float)
        self._level_xy = level_plane_coordinates(self.reference_segments)
        if self._level_xy is None:
            self.tilt_bias.reset()  # nothing reads it any more: not kept stale
        self.visual_velocity.reset()
        self._vv_tilt = None
        self.velocity_bias.reset()
        self.tracker = LineTracker.from_config(
            self.config, lines_px, segments_px=segments_px, half_width_px=half_width_px
        )
        self.reference_fit = None
        self._record_segments()
        self.output = None
        self.goal = None
        self.goal_lines = None
        self.servo = None
        self._reset_maneuver("new reference lines")
        return len(lines_px)

    def set_goal(self, position_ned_m: np.ndarray, yaw: float, description: str = "") -> Future:
        """Set the goal pose; the goal lines are the reference lines seen from there."""
        pos = np.asarray(position_ned_m, dtype=float)
        with self._reference_lock:
            return self.call(lambda: self._set_goal_now(pos, float(yaw), description))

    def _set_goal_now(self, pos: np.ndarray, yaw: float, description: str) -> np.ndarray:
        self._require_not_flying()
        if self.reference_segments is None:
            raise ValueError("no reference lines: choose a pattern or pick lines first")
        T = transform_from(rot_z(yaw) @ self.R_body_cam, pos)
        self.goal_lines = lines_from_segments(self.reference_segments, T)
        self.goal = Goal(self.reference_segments, self.reference_planes, pos, yaw, description)
        self._reset_maneuver("new goal")
        self.log.add(
            "info",
            f"goal set ({description}): NED {np.round(pos, 2)} m, yaw {np.degrees(yaw):.1f}°",
        )
        return self.goal_lines

    def detect_candidates(self, n_events: int | None = None) -> np.ndarray:
        """Lines the detector proposes on the newest event frame (pixel-centred Hough, (M, 2)).

        Safe to call from any thread: it reads a copy of the newest events.
        """
        from evtau.tracking.detector import detect_lines, merge_stroke_edges

        n = n_events or max(self.config.tracker.frame_events, 4000)
        _, snap = self.latest.get()
        ev = snap.recent_events[-n:] if snap is not None else self.recent_events()[-n:]
        if len(ev) < 50:
            return np.zeros((0, 2))
        d = self.config.tracker.detector
        lines, _votes = detect_lines(
            ev, self.camera, max_lines=d.detect_max_lines, min_votes=d.detect_min_votes
        )
        lines = merge_stroke_edges(lines)
        self.candidates_px = lines
        return lines

    def set_reference_from_picked(
        self, lines_px: list[np.ndarray], segments_px: np.ndarray | None = None
    ) -> Future:
        """Track lines picked on the image: back-projected onto the ground at the current pose.

        ``segments_px`` (N, 2, 2), when the lines' segments are known (a recording's own lines).
        """
        from groundstation.dashboard.picking import ground_segment_from_line

        picked = np.array(lines_px, dtype=float).reshape(-1, 2)
        if len(picked) < 3:
            raise ValueError(f"pick at least 3 lines, got {len(picked)}")

        def apply() -> int:
            self._require_not_flying()
            state = self.vehicle_state()
            T = self.T_world_virtual(state)
            virtual = self.virtual_lines(picked, state)
            seg = np.array([ground_segment_from_line(v, T) for v in virtual])
            return self._set_reference_now(
                seg, np.tile(GROUND_PLANE_NED, (len(seg), 1)), picked, segments_px
            )

        return self.call(apply)

    def set_goal_spec(self, mode: str, offset_m: np.ndarray, yaw: float) -> Future:
        """Goal from the dashboard: ``above pattern`` (F/R offsets from the pattern centre in the
        current heading, D the height offset, negative up; ``yaw`` absolute, rad) or
        ``relative to now`` (F/R/D from the current pose, ``yaw`` added to the current yaw)."""
        offset = np.asarray(offset_m, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)) or not np.isfinite(yaw):
            raise ValueError(f"goal offset: expected 3 finite numbers, got {offset_m}")

        def compute() -> tuple[np.ndarray, float]:
            state = self.vehicle_state()
            R = rot_z(state.yaw)
            if mode == "above pattern":
                if self.reference_segments is None:
                    raise ValueError("no reference lines: choose a pattern or pick lines first")
                if offset[2] >= 0:
                    raise ValueError(
                        f"goal height: D must be negative (above the pattern), got {offset[2]:g} m"
                    )
                center = self.reference_segments.reshape(-1, 3).mean(axis=0)
                return center + R @ offset, float(yaw)
            if mode == "relative to now":
                return state.position_ned_m + R @ offset, float(state.yaw + yaw)
            raise ValueError(
                f"goal mode must be 'above pattern' or 'relative to now', got {mode!r}"
            )

        def apply() -> np.ndarray:
            pos, goal_yaw = compute()
            if pos[2] > -0.2:
                where = (
                    f"{-pos[2]:.2f} m above the ground"
                    if pos[2] <= 0
                    else f"{pos[2]:.2f} m below the ground"
                )
                up = -self.vehicle.state().position_ned_m[2]
                hint = (
                    f" (the vehicle is {up:.2f} m up: D = {offset[2]:g} m goes down by that much)"
                    if mode == "relative to now"
                    else ""
                )
                raise ValueError(f"the goal would be {where}{hint}; it must be at least 0.2 m up")
            return self._set_goal_now(pos, goal_yaw, mode)

        with self._reference_lock:
            return self.call(apply)

    def _require_not_flying(self) -> None:
        if (
            self.maneuver.state in (ManeuverState.RUNNING, ManeuverState.SETTLING)
            or self._pending_start
        ):
            raise ValueError("not allowed during a maneuver: abort first")

    def launch(self) -> Future:
        """Start the maneuver if every check passes (raises ValueError naming the failing ones)."""

        aborts = self.commander.aborts  # an abort after this press cancels it

        def apply() -> None:
            if self.commander.aborts != aborts:
                raise ValueError("launch cancelled: aborted after Launch was pressed")
            state = self.vehicle_state()
            if self.maneuver.state in (ManeuverState.DONE, ManeuverState.ABORTED):
                self._reset_maneuver("launch")
            self._evaluate(state)
            if self.maneuver.state != ManeuverState.READY:
                names = ", ".join(f"{c.name} ({c.detail})" for c in self.maneuver.failing)
                raise ValueError(f"cannot launch, failing checks: {names}")
            if self._pending_start is None:
                self.commander.zero()
                self._launch_aborts = aborts
                self._pending_start = self.vehicle.start_offboard()

        return self.call(apply)

    def abort(self, reason: str = "operator abort") -> Future:
        """Zero velocity, then hold — from any state, at once on the caller's thread (the loop
        may be busy or hung: commander.py). The Future is done at once; its result is Hold's
        Future on the link (a refusal is also logged)."""
        self.log.add("warning", reason)
        hold = self.commander.abort(reason)  # aborted and the command zero, as one
        self.call(lambda: setattr(self, "_pending_start", None))  # the loop learns of it
        return _done(hold)

    def vehicle_action(self, name: str, *args: float) -> Future:
        """arm, disarm, takeoff(alt), land, hold, return_to_launch, kill — on the vehicle."""
        allowed = {"arm", "disarm", "takeoff", "land", "hold", "return_to_launch", "kill"}
        if name not in allowed:
            raise ValueError(f"unknown vehicle action {name!r}; allowed {sorted(allowed)}")

        if name in ("land", "hold", "return_to_launch", "kill", "disarm"):
            # safety actions act now, whatever the loop is doing (commander.py)
            fut = self.commander.abort(f"operator {name}", action=name)
            self.call(lambda: setattr(self, "_pending_start", None))
            return _done(fut)

        def apply() -> Future:
            with self.commander.lock:  # it takes the vehicle over: a line hold ends (zero)
                if self.maneuver.end_line_hold(f"operator {name}"):
                    self.commander.zero()
            return self._fut_report(getattr(self.vehicle, name)(*args), name)

        return self.call(apply)
