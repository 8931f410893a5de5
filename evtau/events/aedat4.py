"""AEDAT4 (iniVation DV) recordings, decoded by dv-processing (optional extra ``aedat4``).

The decoder is iniVation's own ``dv-processing`` (``pip install "evtau[aedat4]"``); evtau does not
parse AEDAT4 itself. Events, IMU (converted to m/s² and rad/s by the decoder) and APS frames of the
first camera in the file are read. Decoder failures (a file it cannot verify, a truncated packet)
become :class:`~evtau.events.errors.EventFileError`; the position is the event index at which
reading stopped. AEDAT4 has no calibration of its own (it lives in a separate XML file).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence

import numpy as np

from evtau.events.errors import EventFileError
from evtau.events.source import Chunk, EventSource, Frame, imu_from_rows

__all__ = ["Aedat4Source", "decoder_available"]

_INSTALL = 'AEDAT4 needs the dv-processing package: pip install "evtau[aedat4]"'


def _dv():
    try:
        import dv_processing
    except ImportError:
        return None
    return dv_processing


def decoder_available() -> bool:
    """Whether dv-processing can be imported."""
    return _dv() is not None


def _short(exc: BaseException) -> str:
    """dv-processing's messages carry a C++ stack trace; keep the informative line."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if "Error" in ln or "could not" in ln or "Failed" in ln:
            return ln[:300]
    return (lines[0] if lines else type(exc).__name__)[:300]


class Aedat4Source(EventSource):
    """An AEDAT4 recording.

    Args:
        path: the ``.aedat4`` file.
        sensor_size: (width, height); None → the event stream's resolution from the file.
        **kwargs: ``chunk_events``, ``reorder_window_us``, ``reorder_max_events``.
    """

    def __init__(self, path, *, sensor_size=None, **kwargs) -> None:
        super().__init__(path, **kwargs)
        dv = _dv()
        if dv is None:
            raise EventFileError(self.path, "", _INSTALL)
        if not os.path.isfile(self.path):
            raise EventFileError(self.path, "", "no such file")
        self._dv = dv
        rec = self._open()
        try:
            if not rec.isEventStreamAvailable():
                raise EventFileError(self.path, "", "the recording has no event stream")
            res = rec.getEventResolution()
            self._t_all = tuple(int(v) for v in rec.getTimeRange())
            self._t_range = None
            self._has_imu = bool(rec.isImuStreamAvailable())
            self._has_frames = bool(rec.isFrameStreamAvailable())
            self.camera_name = str(rec.getCameraName())
        except EventFileError:
            raise
        except (RuntimeError, ValueError, TypeError, OSError) as exc:
            raise EventFileError(
                self.path, "", f"cannot read the recording: {_short(exc)}"
            ) from exc
        if res is None and sensor_size is None:
            raise EventFileError(
                self.path, "", "the event stream has no resolution; pass sensor_size"
            )
        self.sensor_size = tuple(int(v) for v in (sensor_size or res))
        self._imu = self._frames = None

    def _open(self):
        try:
            return self._dv.io.MonoCameraRecording(self.path)
        except (RuntimeError, ValueError, TypeError, OSError) as exc:
            raise EventFileError(
                self.path, "", f"not a readable AEDAT4 file: {_short(exc)}"
            ) from exc

    @property
    def t_range_us(self) -> tuple[int, int]:
        if self._t_range is None:
            rec = self._open()
            first = next((int(a["timestamp"][0]) for a in self._batches(rec) if len(a)), None)
            if first is None:
                raise EventFileError(self.path, "", "the file holds no events")
            a, b = self._t_all  # the last second of the recording holds the last event
            try:
                tail = rec.getEventsTimeRange(max(first, b - 1_000_000), b + 1)
            except (RuntimeError, ValueError, TypeError, OSError) as exc:
                raise EventFileError(
                    self.path, "end of file", f"decoder stopped: {_short(exc)}"
                ) from exc
            last = int(tail.getHighestTime()) if tail is not None and tail.size() else b
            self._t_range = (first, last)
        return self._t_range

    def _batches(self, rec) -> Iterator[np.ndarray]:
        n = 0
        while True:
            try:
                if not rec.isRunning():
                    return
                batch = rec.getNextEventBatch()
            except (RuntimeError, ValueError, TypeError, OSError) as exc:
                raise EventFileError(
                    self.path, f"event {n}", f"decoder stopped: {_short(exc)}"
                ) from exc
            if batch is None:
                return
            arr = batch.numpy()
            n += len(arr)
            yield arr

    def _chunks(self, start_t_us: int | None) -> Iterator[Chunk]:
        rec = self._open()
        first = 0
        lo = None if start_t_us is None else start_t_us - self.reorder_window_us
        for arr in self._batches(rec):
            if lo is not None and len(arr) and arr["timestamp"][-1] < lo:
                first += len(arr)
                continue  # before the seek target: decoded and dropped
            for i in range(0, len(arr), self.chunk_events):
                part = arr[i : i + self.chunk_events]
                base = first + i
                yield Chunk(
                    part["timestamp"].astype(np.int64),
                    part["x"],
                    part["y"],
                    part["polarity"],
                    lambda k, base=base: f"event {base + k}",
                )
            first += len(arr)

    @property
    def imu(self) -> np.ndarray | None:
        if self._imu is None and self._has_imu:
            rec, rows = self._open(), []
            try:
                while rec.isRunning() and (batch := rec.getNextImuBatch()) is not None:
                    rows.extend(
                        (m.timestamp, *m.getAccelerations(), *m.getAngularVelocities())
                        for m in batch
                    )
            except (RuntimeError, ValueError, TypeError, OSError) as exc:
                raise EventFileError(
                    self.path, f"imu sample {len(rows)}", f"decoder stopped: {_short(exc)}"
                ) from exc
            self._imu = imu_from_rows(rows)
        return self._imu

    @property
    def frames(self) -> Sequence[Frame] | None:
        """APS frames, decoded into memory on first use (frames are small next to events)."""
        if self._frames is None and self._has_frames:
            rec, frames = self._open(), []
            try:
                while rec.isRunning() and (f := rec.getNextFrame()) is not None:
                    frames.append(Frame(int(f.timestamp), np.array(f.image)))
            except (RuntimeError, ValueError, TypeError, OSError) as exc:
                raise EventFileError(
                    self.path, f"frame {len(frames)}", f"decoder stopped: {_short(exc)}"
                ) from exc
            self._frames = frames
        return self._frames
