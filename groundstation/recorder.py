"""Flight recorder: every event, loop step, tracked line, gap and message of a run, to one HDF5 file.

The control loop never waits on the disk. It hands plain numpy records to :meth:`Recorder.add_*`
(a copy and a queue put); a writer thread appends them to resizable datasets and flushes the
file every ``flush_s`` so that a crash loses at most that much. If the disk cannot keep up, the
pending events are bounded (``max_pending_events``): beyond it new packets are dropped and
counted — never silently — and the loop goes on. A write error (disk full, file removed) stops
the recording, is reported once through ``on_error`` and leaves what was written readable.

Layout (every time in seconds on the runtime clock unless said otherwise)::

    /t, /x, /y, /p            the events, as evtau's HDF5 reader reads them (t in µs); attrs
                              width, height, calibration — `evtau track FILE` replays them
    /flight/steps             one row per loop step: t, position_ned[3], velocity_ned[3],
                              attitude[3] (roll, pitch, yaw) as the station flew them (the
                              vehicle's estimate), command[4] (F, R, D m/s, yaw °/s), state
                              (index into attrs maneuver_states), t_maneuver, and the truth
                              where the vehicle has one (the simulator, PX4 SITL's SIH; NaN on
                              hardware): true_position_ned[3], true_velocity_ned[3],
                              true_attitude[3]; the estimate's biases the station measured in
                              the lines and took out: velocity_bias[3] (level frame: forward,
                              right, down, m/s), tilt_bias[2] (roll, pitch, rad)
    /flight/lines             one row per line per step with a tracker output: t, line, theta,
                              rho (pixel-centred Hough), tracked
    /flight/gaps              one row per gap component per command: t_maneuver, index
                              (θ₁, ρ₁, θ₂, …), gap, ref (normalized / rad)
    /flight/segments          one row per line whenever the tracker starts (and when the
                              recording does): t, line, endpoints[2, 2] (image px; NaN: the
                              line has no known segment) — the segments its Hough votes along
    /flight/messages          wall time, text (operator messages and PX4 status texts)
    attrs                     config (TOML text), started (ISO wall time), software

Read it back with :func:`read_recording`.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np

from evtau.events.dtype import EVENT_DTYPE, copy_events
from groundstation.maneuver import ManeuverState

__all__ = [
    "GAP_DTYPE",
    "LINE_DTYPE",
    "MANEUVER_STATES",
    "Recorder",
    "Recording",
    "SEGMENT_DTYPE",
    "STEP_DTYPE",
    "gap_rows",
    "line_rows",
    "read_recording",
    "segment_rows",
    "step_row",
]

MANEUVER_STATES = tuple(s.value for s in ManeuverState)

STEP_DTYPE = np.dtype(
    [
        ("t", "<f8"),
        ("position_ned", "<f4", (3,)),
        ("velocity_ned", "<f4", (3,)),
        ("attitude", "<f4", (3,)),
        ("command", "<f4", (4,)),
        ("state", "i1"),
        ("t_maneuver", "<f4"),
        ("true_position_ned", "<f4", (3,)),
        ("true_velocity_ned", "<f4", (3,)),
        ("true_attitude", "<f4", (3,)),
        ("velocity_bias", "<f4", (3,)),
        ("tilt_bias", "<f4", (2,)),
    ]
)
LINE_DTYPE = np.dtype(
    [("t", "<f8"), ("line", "<i2"), ("theta", "<f4"), ("rho", "<f4"), ("tracked", "?")]
)
GAP_DTYPE = np.dtype([("t_maneuver", "<f4"), ("index", "<i2"), ("gap", "<f4"), ("ref", "<f4")])
SEGMENT_DTYPE = np.dtype([("t", "<f8"), ("line", "<i2"), ("endpoints", "<f4", (2, 2))])


@dataclass(frozen=True)
class Recording:
    """A recording read back into memory (see the module docstring for the fields)."""

    events: np.ndarray
    steps: np.ndarray
    lines: np.ndarray
    gaps: np.ndarray
    segments: np.ndarray
    messages: list[tuple[float, str]]
    attrs: dict[str, object]


class Recorder:
    """Writes one run to ``path`` (.h5) from its own thread; see the module docstring."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        sensor_size: tuple[int, int],
        *,
        calibration: np.ndarray | None = None,
        config_text: str = "",
        flush_s: float = 0.5,
        max_pending_events: int = 4_000_000,
        on_error: Callable[[str], None] | None = None,
    ) -> None:
        import h5py

        self.path = os.fspath(path)
        if not self.path.lower().endswith((".h5", ".hdf5")):
            raise ValueError(f"recording: expected a path ending .h5 or .hdf5, got {self.path!r}")
        parent = os.path.dirname(os.path.abspath(self.path))
        try:
            os.makedirs(parent, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"recording: cannot create the folder {parent!r}: {exc}") from None
        if os.path.exists(self.path):
            raise ValueError(f"recording: {self.path!r} exists; choose another name")
        try:
            self._f = h5py.File(self.path, "w")
        except OSError as exc:
            raise ValueError(f"recording: cannot create {self.path!r}: {exc}") from None
        f = self._f
        f.attrs["width"], f.attrs["height"] = int(sensor_size[0]), int(sensor_size[1])
        if calibration is not None:
            f.attrs["calibration"] = np.asarray(calibration, dtype=np.float64)
        f.attrs["config"] = config_text
        f.attrs["started"] = datetime.now(UTC).isoformat(timespec="seconds")
        f.attrs["software"] = "evtau ground station"
        self._ev = {
            name: f.create_dataset(
                name, shape=(0,), maxshape=(None,), dtype=EVENT_DTYPE[name], chunks=(1 << 16,)
            )
            for name in EVENT_DTYPE.names
        }
        g = f.create_group("flight")
        g.attrs["maneuver_states"] = json.dumps(MANEUVER_STATES)
        self._tables = {
            name: g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(4096,))
            for name, dt in (
                ("steps", STEP_DTYPE),
                ("lines", LINE_DTYPE),
                ("gaps", GAP_DTYPE),
                ("segments", SEGMENT_DTYPE),
            )
        }
        self._msg = g.create_dataset(
            "messages",
            shape=(0,),
            maxshape=(None,),
            dtype=np.dtype([("wall_time", "<f8"), ("text", h5py.string_dtype())]),
            chunks=(256,),
        )
        self.flush_s = float(flush_s)
        self.max_pending_events = int(max_pending_events)
        self.on_error = on_error
        self.events_written = 0
        self.steps_written = 0
        self.dropped_events = 0
        self.error: str | None = None
        self._queued_events = 0
        self._q: queue.SimpleQueue[tuple[str, object] | None] = queue.SimpleQueue()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------- the loop's side (cheap)
    def add_events(self, events: np.ndarray) -> None:
        """Queue one packet of EVENT_DTYPE events (copied); dropped and counted if behind."""
        if self._closed or self.error is not None or len(events) == 0:
            return
        # queued minus written: each counter has one writer thread, so no lock is needed
        if self._queued_events - self.events_written + len(events) > self.max_pending_events:
            self.dropped_events += len(events)
            return
        self._queued_events += len(events)
        self._q.put(("events", copy_events(events)))  # as bytes: 20× faster

    def add_step(self, step: np.ndarray, lines: np.ndarray | None = None) -> None:
        """Queue one STEP_DTYPE row and, optionally, its LINE_DTYPE rows."""
        if self._closed or self.error is not None:
            return
        self._q.put(("steps", step))
        if lines is not None and len(lines):
            self._q.put(("lines", lines))

    def add_segments(self, rows: np.ndarray) -> None:
        """Queue the tracker's segments (SEGMENT_DTYPE rows, see :func:`segment_rows`)."""
        if self._closed or self.error is not None or len(rows) == 0:
            return
        self._q.put(("segments", np.array(rows, dtype=SEGMENT_DTYPE)))

    def add_gaps(self, rows: np.ndarray) -> None:
        """Queue GAP_DTYPE rows."""
        if not (self._closed or self.error is not None) and len(rows):
            self._q.put(("gaps", rows))

    def add_messages(self, texts: list[str], wall_time: float | None = None) -> None:
        if texts and not (self._closed or self.error is not None):
            w = time.time() if wall_time is None else wall_time
            self._q.put(("messages", [(w, str(s)) for s in texts]))

    def close(self, timeout: float = 30.0) -> None:
        """Write everything queued, then close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._thread.join(timeout)

    @property
    def status(self) -> str:
        """One line for the operator."""
        mb = os.path.getsize(self.path) / 1e6 if os.path.exists(self.path) else 0.0
        s = (
            f"recording {os.path.basename(self.path)}: {self.events_written:,} events, "
            f"{self.steps_written:,} steps, {mb:.1f} MB"
        )
        if self.dropped_events:
            s += f", {self.dropped_events:,} events DROPPED (disk too slow)"
        if self.error:
            s += f" — STOPPED: {self.error}"
        return s

    # ----------------------------------------------------------- the writer thread
    def _run(self) -> None:
        batch: dict[str, list] = {
            "events": [],
            "steps": [],
            "lines": [],
            "gaps": [],
            "segments": [],
            "messages": [],
        }
        last_flush = time.monotonic()
        done = False
        while not done:
            try:
                item = self._q.get(timeout=0.05)
            except queue.Empty:
                item = ("", None)
            if item is None:
                done = True
            elif item[0]:
                batch[item[0]].append(item[1])
            now = time.monotonic()
            if done or now - last_flush >= self.flush_s:
                last_flush = now
                if self.error is None:
                    try:
                        self._write(batch)
                    except Exception as exc:  # noqa: BLE001 - reported, the loop goes on
                        self._fail(f"{type(exc).__name__}: {exc}")
                for v in batch.values():
                    v.clear()
        try:
            self._f.close()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"closing: {exc}")

    def _fail(self, why: str) -> None:
        if self.error is None:
            self.error = why
            if self.on_error is not None:
                self.on_error(f"recorder stopped ({self.path}): {why}")

    def _write(self, batch: dict[str, list]) -> None:
        if batch["events"]:
            ev = np.concatenate(batch["events"])  # time-ordered packets (the source contract)
            n0 = self.events_written
            for name, ds in self._ev.items():
                ds.resize((n0 + len(ev),))
                ds[n0:] = ev[name]
            self.events_written += len(ev)
        for name in ("steps", "lines", "gaps", "segments"):
            if batch[name]:
                rows = np.concatenate([np.atleast_1d(r) for r in batch[name]])
                ds = self._tables[name]
                n0 = ds.shape[0]
                ds.resize((n0 + len(rows),))
                ds[n0:] = rows
                if name == "steps":
                    self.steps_written += len(rows)
        if batch["messages"]:
            rows = [m for ms in batch["messages"] for m in ms]
            n0 = self._msg.shape[0]
            self._msg.resize((n0 + len(rows),))
            for k, (w, text) in enumerate(rows):
                self._msg[n0 + k] = (w, text)
        self._f.flush()


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Load a recording written by :class:`Recorder` (events included: mind the size)."""
    import h5py

    p = os.fspath(path)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise ValueError(f"{p}: not a readable recording: {exc}") from None
    with f:
        if "flight" not in f:
            raise ValueError(f"{p}: no /flight group: not a ground-station recording")
        n = f["t"].shape[0]
        ev = np.empty(n, dtype=EVENT_DTYPE)
        for name in EVENT_DTYPE.names:
            ev[name] = f[name][:]
        g = f["flight"]
        msgs = [
            (float(w), t.decode() if isinstance(t, bytes) else str(t)) for w, t in g["messages"][:]
        ]
        return Recording(
            events=ev,
            steps=_steps_as_current(g["steps"][:]),
            lines=g["lines"][:],
            gaps=g["gaps"][:],
            segments=g["segments"][:] if "segments" in g else np.zeros(0, SEGMENT_DTYPE),
            messages=msgs,
            attrs={k: f.attrs[k] for k in f.attrs} | {"maneuver_states": MANEUVER_STATES},
        )


def _steps_as_current(steps: np.ndarray) -> np.ndarray:
    """Steps of a recording made before the truth and the biases were recorded, as STEP_DTYPE
    (those columns NaN)."""
    if steps.dtype == STEP_DTYPE:
        return steps
    out = np.zeros(len(steps), dtype=STEP_DTYPE)
    for name in STEP_DTYPE.names:
        if name in (steps.dtype.names or ()):
            out[name] = steps[name]
        else:
            out[name] = np.nan
    return out


def step_row(
    t: float,
    state,
    command: np.ndarray,
    maneuver_state: str,
    t_maneuver: float,
    truth=None,
    biases=None,
):
    """One STEP_DTYPE row from a VehicleState, the command and the maneuver state; ``truth``
    the vehicle's true state (a VehicleState) where it has one, else the truth columns are NaN;
    ``biases`` (velocity (3,), tilt (2,)) the estimate's biases measured, else NaN."""
    row = np.zeros(1, dtype=STEP_DTYPE)
    if biases is None:
        row["velocity_bias"] = row["tilt_bias"] = np.nan
    else:
        row["velocity_bias"], row["tilt_bias"] = biases
    if truth is None:
        row["true_position_ned"] = row["true_velocity_ned"] = row["true_attitude"] = np.nan
    else:
        row["true_position_ned"] = truth.position_ned_m
        row["true_velocity_ned"] = truth.velocity_ned_m_s
        row["true_attitude"] = (truth.roll, truth.pitch, truth.yaw)
    row["t"] = t
    row["position_ned"] = state.position_ned_m
    row["velocity_ned"] = state.velocity_ned_m_s
    row["attitude"] = (state.roll, state.pitch, state.yaw)
    row["command"] = command
    row["state"] = (
        MANEUVER_STATES.index(maneuver_state) if maneuver_state in MANEUVER_STATES else -1
    )
    row["t_maneuver"] = t_maneuver
    return row


def line_rows(t: float, lines_px: np.ndarray, tracked: np.ndarray) -> np.ndarray:
    """LINE_DTYPE rows of one tracker output."""
    rows = np.zeros(len(lines_px), dtype=LINE_DTYPE)
    rows["t"] = t
    rows["line"] = np.arange(len(lines_px))
    rows["theta"] = lines_px[:, 0]
    rows["rho"] = lines_px[:, 1]
    rows["tracked"] = tracked
    return rows


def segment_rows(t: float, segments_px: np.ndarray) -> np.ndarray:
    """/flight/segments rows of the tracker's segments (N, 2, 2) at time ``t``."""
    rows = np.zeros(len(segments_px), dtype=SEGMENT_DTYPE)
    rows["t"] = t
    rows["line"] = np.arange(len(segments_px))
    rows["endpoints"] = segments_px
    return rows


def gap_rows(t_maneuver: float, gaps: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """GAP_DTYPE rows of one command's gaps."""
    rows = np.zeros(len(gaps), dtype=GAP_DTYPE)
    rows["t_maneuver"] = t_maneuver
    rows["index"] = np.arange(len(gaps))
    rows["gap"] = gaps
    rows["ref"] = ref
    return rows
