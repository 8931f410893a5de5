"""The event-source interface every reader, the live camera and replay share.

An :class:`EventSource` is an iterable of *packets*: structured arrays in
:data:`~evtau.events.dtype.EVENT_DTYPE`, each time-ordered and each following the last (time never
runs backwards across the whole stream, shared/DESIGN.md). Alongside the events it carries what the
recording has: ``sensor_size`` (width, height) always, ``calibration``, ``imu`` samples and APS
``frames`` when present.

Readers only produce raw column chunks (:class:`Chunk`); the checks that make the guarantees hold are
done once, here, by :class:`StreamChecks`:

- polarity: 0/1, −1/+1 and booleans are normalised to 0/1; any other value, or a stream mixing
  0 with −1, is rejected;
- pixels: non-integral, negative or outside ``sensor_size`` are rejected;
- time: disorder up to ``reorder_window_us`` (and at most ``reorder_max_events`` held back) is
  sorted; anything further back is rejected. ``reorder_window_us=0`` rejects any disorder.

Every rejection is an :class:`~evtau.events.errors.EventFileError` naming the file and the position
(the reader's ``where`` for the offending event: a line and byte for text, an event index for binary).

Memory: a reader holds one chunk (``chunk_events`` events, default 2**20) plus the events held back
for reordering, independent of the file's size.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from evtau.events.dtype import EVENT_DTYPE
from evtau.events.errors import EventFileError

__all__ = [
    "DEFAULT_CHUNK_EVENTS",
    "IMU_DTYPE",
    "imu_from_rows",
    "Calibration",
    "Chunk",
    "EventSource",
    "Frame",
    "StreamChecks",
]

#: Events per chunk a reader decodes at a time (≈ 13 MB of EVENT_DTYPE).
DEFAULT_CHUNK_EVENTS = 1 << 20

#: IMU samples: ``t`` µs, ``acc`` m/s² (3,), ``gyro`` rad/s (3,), in the sensor's own axes.
IMU_DTYPE = np.dtype([("t", "<i8"), ("acc", "<f8", (3,)), ("gyro", "<f8", (3,))])

_T_LIMIT_US = 2**62  # any |t| above this is corrupt, not a date


def imu_from_rows(rows) -> np.ndarray:
    """IMU_DTYPE samples from rows (t µs, ax, ay, az, gx, gy, gz) as decoders yield them."""
    imu = np.empty(len(rows), IMU_DTYPE)
    if len(rows):
        v = np.asarray(rows, dtype=np.float64)
        imu["t"], imu["acc"], imu["gyro"] = v[:, 0].astype(np.int64), v[:, 1:4], v[:, 4:7]
    return imu


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics of the event sensor, in pixels."""

    fx: float
    """Focal length along u, px."""
    fy: float
    """Focal length along v, px."""
    cx: float
    """Principal point u, px (origin at the centre of the top-left pixel)."""
    cy: float
    """Principal point v, px."""
    distortion: tuple[float, ...] = ()
    """OpenCV radial-tangential coefficients (k1, k2, p1, p2[, k3]); empty if none."""


@dataclass(frozen=True)
class Frame:
    """One intensity (APS) frame."""

    t_us: int
    """Exposure timestamp, µs, on the events' clock."""
    image: np.ndarray
    """Shape (H, W) grey or (H, W, 3), uint8 or uint16."""


@dataclass
class Chunk:
    """Raw columns from a reader, before the checks. All four have one length N.

    ``t`` must already be int64 µs; ``x``, ``y``, ``p`` may be any numeric or boolean dtype.
    ``where(i)`` names the position of the chunk's i-th event in the file.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    where: Callable[[int], str]


class StreamChecks:
    """Turn a reader's raw chunks into checked, ordered packets (one per iteration of a source).

    Args:
        path: the file, for error messages.
        sensor_size: (width, height) in pixels.
        reorder_window_us: disorder up to this many µs is sorted; more is rejected (0: reject all).
        reorder_max_events: most events held back for sorting before the stream is rejected.
        start_t_us: drop events before this time (after a seek).
    """

    def __init__(
        self,
        path: str,
        sensor_size: tuple[int, int],
        reorder_window_us: int = 10_000,
        reorder_max_events: int = 100_000,
        start_t_us: int | None = None,
    ) -> None:
        if reorder_window_us < 0 or reorder_max_events < 0:
            raise ValueError(
                f"expected reorder_window_us, reorder_max_events ≥ 0, got {reorder_window_us}, {reorder_max_events}"
            )
        self.path = path
        self.width, self.height = int(sensor_size[0]), int(sensor_size[1])
        self.window = int(reorder_window_us)
        self.max_held = int(reorder_max_events)
        self.start = start_t_us
        self._carry = np.empty(0, EVENT_DTYPE)
        self._polarity: str | None = None  # "01" once a 0 was seen, "pm1" once a -1 was seen
        self._polarity_where = ""
        self.n_in = 0

    # -- the three checks ------------------------------------------------------------------
    def _fail(self, chunk: Chunk, i: int, reason: str) -> EventFileError:
        return EventFileError(self.path, chunk.where(int(i)), reason)

    def _polarity_from(self, chunk: Chunk) -> np.ndarray:
        p = np.asarray(chunk.p)
        if p.dtype == np.bool_:
            return p.view(np.int8)
        if p.dtype.kind == "f":
            bad = ~np.isfinite(p) | (p != np.round(p))
            if bad.any():
                i = np.flatnonzero(bad)[0]
                raise self._fail(
                    chunk, i, f"polarity {p[i].item()!r} is not 0/1, -1/+1 or a boolean"
                )
        elif p.dtype.kind not in "iu":
            raise self._fail(
                chunk, 0, f"polarity column has type {p.dtype}, expected numbers or booleans"
            )
        lo, hi = p.min(), p.max()
        if lo < -1 or hi > 1:
            i = np.flatnonzero((p < -1) | (p > 1))[0]
            raise self._fail(chunk, i, f"polarity {p[i].item()!r} is not 0/1, -1/+1 or a boolean")
        if lo < 0:  # -1 present: the ±1 encoding; then 0 has no meaning
            zero = p == 0
            if zero.any() or self._polarity == "01":
                first_neg = int(np.flatnonzero(p < 0)[0])
                i = (
                    first_neg
                    if self._polarity == "01"
                    else max(first_neg, int(np.flatnonzero(zero)[0]))
                )
                raise self._fail(
                    chunk,
                    i,
                    "polarity mixes 0 and -1 (encodings 0/1 and -1/+1 in one stream)"
                    + (
                        f"; the first 0 was at {self._polarity_where}"
                        if self._polarity == "01"
                        else ""
                    ),
                )
            if self._polarity is None:
                self._polarity, self._polarity_where = (
                    "pm1",
                    chunk.where(int(np.flatnonzero(p < 0)[0])),
                )
            return (p > 0).view(np.int8)
        if self._polarity == "pm1" and lo == 0:
            i = np.flatnonzero(p == 0)[0]
            raise self._fail(
                chunk,
                i,
                f"polarity 0 in a -1/+1 stream (the first -1 was at {self._polarity_where})",
            )
        if self._polarity is None and lo == 0:
            self._polarity, self._polarity_where = "01", chunk.where(int(np.flatnonzero(p == 0)[0]))
        return p

    def _pixels_from(self, chunk: Chunk, v: np.ndarray, name: str, size: int) -> np.ndarray:
        v = np.asarray(v)
        if v.dtype.kind == "f":
            bad = ~np.isfinite(v) | (v != np.floor(v))
            if bad.any():
                i = np.flatnonzero(bad)[0]
                raise self._fail(chunk, i, f"pixel {name}={v[i].item()!r} is not an integer")
        elif v.dtype.kind not in "iub":
            raise self._fail(chunk, 0, f"pixel column {name} has type {v.dtype}, expected integers")
        if (v.dtype.kind != "u" and v.min() < 0) or v.max() >= size:
            i = np.flatnonzero((v < 0) | (v >= size))[0]
            raise self._fail(
                chunk,
                i,
                f"pixel {name}={v[i].item()} is outside the {self.width}x{self.height} sensor "
                f"(expected 0 ≤ {name} < {size}; pass sensor_size=... if the sensor is larger)",
            )
        return v

    def feed(self, chunk: Chunk) -> Iterator[np.ndarray]:
        """Check one chunk; yield the packet(s) that are now final (possibly none)."""
        n = len(chunk.t)
        if not (len(chunk.x) == len(chunk.y) == len(chunk.p) == n):
            raise self._fail(chunk, 0, "columns t, x, y, p have different lengths")
        if n == 0:
            return
        t = np.asarray(chunk.t)
        if t.dtype != np.int64:
            raise TypeError(f"reader bug: expected int64 µs timestamps, got {t.dtype}")
        p = self._polarity_from(chunk)
        x = self._pixels_from(chunk, chunk.x, "x", self.width)
        y = self._pixels_from(chunk, chunk.y, "y", self.height)
        if t.min() < -_T_LIMIT_US or t.max() > _T_LIMIT_US:
            i = np.flatnonzero(np.abs(t) > _T_LIMIT_US)[0]
            raise self._fail(chunk, i, f"timestamp {t[i]} µs is out of range")

        held = len(self._carry)
        out = np.empty(held + n, EVENT_DTYPE)
        out[:held] = self._carry
        new = out[held:]
        new["t"], new["x"], new["y"], new["p"] = t, x, y, p
        self.n_in += n
        # order checks on the contiguous input column; the packed (strided) copy only when sorting
        ordered = not bool((t[1:] < t[:-1]).any()) and (held == 0 or t[0] >= self._carry["t"][-1])
        if not ordered:
            out, ot = self._sort(chunk, out, held)
        # everything older than (newest - window) is final: later events may not go further back
        newest = int(out["t"][-1]) if not ordered else int(t[-1])
        cutoff = newest - self.window
        if not ordered:
            k = int(np.searchsorted(ot, cutoff, side="right"))
        elif held and cutoff < t[0]:
            k = int(np.searchsorted(self._carry["t"], cutoff, side="right"))
        else:
            k = held + int(np.searchsorted(t, cutoff, side="right"))
        self._carry = out[k:].copy()
        if len(self._carry) > self.max_held:
            raise self._fail(
                chunk,
                n - 1,
                f"more than {self.max_held} events fall within the {self.window} µs reorder window; "
                "raise reorder_max_events or reduce the window",
            )
        yield from self._emit(out[:k])

    def _sort(self, chunk: Chunk, out: np.ndarray, held: int) -> tuple[np.ndarray, np.ndarray]:
        ot = out["t"]
        running = np.maximum.accumulate(ot)
        lag = running[held:] - ot[held:]
        if lag.max() > self.window:
            i = int(np.flatnonzero(lag > self.window)[0])
            if self.window == 0:
                raise self._fail(
                    chunk,
                    i,
                    f"timestamp {ot[held + i]} µs goes back {lag[i]} µs (time must not run backwards; "
                    "set reorder_window_us > 0 to sort small disorder)",
                )
            raise self._fail(
                chunk,
                i,
                f"timestamp {ot[held + i]} µs is {lag[i]} µs before an earlier event, more than the "
                f"{self.window} µs reorder window",
            )
        out = out[np.argsort(ot, kind="stable")]
        return out, out["t"]

    def _emit(self, packet: np.ndarray) -> Iterator[np.ndarray]:
        if self.start is not None and len(packet):
            if packet["t"][-1] < self.start:
                return
            if packet["t"][0] < self.start:
                packet = packet[np.searchsorted(packet["t"], self.start) :]
        if len(packet):
            yield packet

    def flush(self) -> Iterator[np.ndarray]:
        """Yield the events still held back for reordering (at the end of the stream)."""
        carry, self._carry = self._carry, np.empty(0, EVENT_DTYPE)
        yield from self._emit(carry)


class EventSource(abc.ABC):
    """A stream of time-ordered EVENT_DTYPE packets plus what the recording carries alongside.

    Iterating yields packets from the current start (the beginning, or the time given to
    :meth:`seek`); each iteration starts afresh. Sources are context managers; :meth:`close`
    releases the file.

    Attributes:
        path: the file or device.
        sensor_size: (width, height) in pixels.
        calibration: intrinsics if the recording has them, else None.
        chunk_events: events decoded per chunk (the memory bound).
        reorder_window_us, reorder_max_events: see :class:`StreamChecks`.
    """

    path: str
    sensor_size: tuple[int, int]
    calibration: Calibration | None = None

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_events: int = DEFAULT_CHUNK_EVENTS,
        reorder_window_us: int = 10_000,
        reorder_max_events: int = 100_000,
    ) -> None:
        if chunk_events < 1:
            raise ValueError(f"expected chunk_events ≥ 1, got {chunk_events}")
        self.path = os.fspath(path)
        self.chunk_events = int(chunk_events)
        self.reorder_window_us = int(reorder_window_us)
        self.reorder_max_events = int(reorder_max_events)
        self._start_t_us: int | None = None

    # -- what a reader implements ----------------------------------------------------------
    @abc.abstractmethod
    def _chunks(self, start_t_us: int | None) -> Iterator[Chunk]:
        """Raw chunks from ``start_t_us`` (or a little before it) to the end."""

    @property
    @abc.abstractmethod
    def t_range_us(self) -> tuple[int, int]:
        """(first, last) event timestamp in µs."""

    @property
    def count(self) -> int | None:
        """Number of events, if known without reading them all (None otherwise)."""
        return None

    @property
    def imu(self) -> np.ndarray | None:
        """IMU samples in :data:`IMU_DTYPE`, shape (M,), or None if the recording has none."""
        return None

    @property
    def frames(self) -> Sequence[Frame] | None:
        """Intensity frames in time order, or None if the recording has none."""
        return None

    @property
    def seekable(self) -> bool:
        return True

    def close(self) -> None:  # noqa: B027 - optional hook, most readers hold nothing open
        """Release the file."""

    # -- shared behaviour -------------------------------------------------------------------
    @property
    def duration(self) -> float:
        """Time from the first to the last event, s."""
        t0, t1 = self.t_range_us
        return (t1 - t0) * 1e-6

    def seek(self, t_us: int) -> None:
        """Start the next iteration at the first event with ``t >= t_us``."""
        if not self.seekable:
            raise EventFileError(self.path, "", "this source cannot seek (it is live)")
        self._start_t_us = int(t_us)

    def __iter__(self) -> Iterator[np.ndarray]:
        checks = StreamChecks(
            self.path,
            self.sensor_size,
            self.reorder_window_us,
            self.reorder_max_events,
            self._start_t_us,
        )
        try:
            for chunk in self._chunks(self._start_t_us):
                yield from checks.feed(chunk)
        except EventFileError:
            # the events before the damage are good: deliver those held back for reordering
            yield from checks.flush()
            raise
        yield from checks.flush()
        if checks.n_in == 0 and self._start_t_us is None and self.seekable:
            raise EventFileError(self.path, "", "the file holds no events")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        w, h = self.sensor_size
        return f"{type(self).__name__}({self.path!r}, {w}x{h})"
