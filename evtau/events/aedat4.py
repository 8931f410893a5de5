"""AEDAT4 (iniVation DV) recordings, read by evtau's own bounded parser (aedat4_format.py).

Events, IMU (stored in g and °/s, given in m/s² and rad/s) and APS frames of the file's first event
stream's camera are read; other streams (triggers, poses) are skipped. Every failure — a truncated
packet, a corrupt length, a damaged compressed block — becomes
:class:`~evtau.events.errors.EventFileError` naming the file and the packet (its index and byte
offset) or the event. AEDAT4 has no calibration of its own (it lives in a separate XML file).

iniVation's dv-processing is not needed to read: issue 22 found its decoder hanging forever on a
copy of a real recording with 5 changed bytes, inside its constructor, where no caller can
interrupt it. The tests check this reader against dv-processing's own writer and reader (same
events, IMU and frames), and ``evtau bench formats`` times the two side by side.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence

import numpy as np

from evtau.events import aedat4_format as fmt
from evtau.events.errors import EventFileError
from evtau.events.source import Chunk, EventSource, Frame, imu_from_rows

__all__ = ["Aedat4Source", "decoder_available"]


def decoder_available() -> bool:
    """Always True: the reader is evtau's own (kept for callers that asked)."""
    return True


class Aedat4Source(EventSource):
    """An AEDAT4 recording.

    Args:
        path: the ``.aedat4`` file.
        sensor_size: (width, height); None → the event stream's resolution from the file.
        **kwargs: ``chunk_events``, ``reorder_window_us``, ``reorder_max_events``.
    """

    def __init__(self, path, *, sensor_size=None, **kwargs) -> None:
        super().__init__(path, **kwargs)
        if not os.path.isfile(self.path):
            raise EventFileError(self.path, "", "no such file")
        with self._open() as f:
            try:
                self._header = fmt.read_header(f, os.path.getsize(self.path))
            except fmt.Corrupt as exc:
                raise self._error(exc) from None
        streams = self._header.streams.values()
        events = next((s for s in streams if s.type == "EVTS"), None)
        if events is None:
            raise EventFileError(self.path, "", "the recording has no event stream")
        self._events_id = events.id
        self.camera_name = events.source
        same = [s for s in streams if s.source == events.source or not s.source]
        self._imu_ids = {s.id for s in same if s.type == "IMUS"}
        self._frame_ids = {s.id for s in same if s.type == "FRME"}
        if events.size is None and sensor_size is None:
            raise EventFileError(
                self.path, "", "the event stream has no resolution; pass sensor_size"
            )
        self.sensor_size = tuple(int(v) for v in (sensor_size or events.size))
        self._t_range: tuple[int, int] | None = None
        self._imu: np.ndarray | None = None
        self._frames: list[Frame] | None = None

    def _open(self):
        try:
            return open(self.path, "rb")
        except OSError as exc:
            raise EventFileError(self.path, "", f"cannot open: {exc.strerror}") from None

    def _error(self, exc: fmt.Corrupt) -> EventFileError:
        return EventFileError(self.path, exc.where, exc.reason)

    def _packets(self, f, streams: set[int], identifier: bytes):
        """(ref, flatbuffer) of each packet of ``streams``, in file order."""
        try:
            for ref in fmt.walk_packets(f, self._header):
                if ref.stream in streams:
                    yield ref, fmt.read_packet(f, self._header, ref, identifier)
        except fmt.Corrupt as exc:
            raise self._error(exc) from None

    def _event_packets(self, f) -> Iterator[tuple[fmt.PacketRef, np.ndarray]]:
        for ref, fb in self._packets(f, {self._events_id}, b"EVTS"):
            try:
                yield ref, fmt.decode_events(fb)
            except fmt.Corrupt as exc:
                raise self._error(exc) from None

    @property
    def t_range_us(self) -> tuple[int, int]:
        """(first, last) event time: the first and last non-empty event packets' ends."""
        if self._t_range is None:
            first = last = None
            with self._open() as f:
                for _, ev in self._event_packets(f):
                    if len(ev):
                        first = int(ev["t"][0]) if first is None else first
                        last = int(ev["t"][-1])
            if first is None:
                raise EventFileError(self.path, "", "the file holds no events")
            self._t_range = (first, last)
        return self._t_range

    def _chunks(self, start_t_us: int | None) -> Iterator[Chunk]:
        lo = None if start_t_us is None else start_t_us - self.reorder_window_us
        first = 0
        with self._open() as f:
            for ref, ev in self._event_packets(f):
                if lo is not None and len(ev) and ev["t"][-1] < lo:
                    first += len(ev)
                    continue  # before the seek target: decoded and dropped
                for i in range(0, len(ev), self.chunk_events):
                    part = ev[i : i + self.chunk_events]
                    base = first + i
                    yield Chunk(
                        part["t"].astype(np.int64),
                        part["x"],
                        part["y"],
                        part["p"],
                        lambda k, base=base, ref=ref: f"event {base + k} (in {ref.where})",
                    )
                first += len(ev)

    @property
    def imu(self) -> np.ndarray | None:
        if self._imu is None and self._imu_ids:
            rows: list[tuple[float, ...]] = []
            with self._open() as f:
                for _ref, fb in self._packets(f, self._imu_ids, b"IMUS"):
                    try:
                        rows.extend(fmt.decode_imu(fb))
                    except fmt.Corrupt as exc:
                        raise self._error(exc) from None
            self._imu = imu_from_rows(rows)
        return self._imu

    @property
    def frames(self) -> Sequence[Frame] | None:
        """APS frames, decoded into memory on first use (frames are small next to events)."""
        if self._frames is None and self._frame_ids:
            frames = []
            with self._open() as f:
                for _ref, fb in self._packets(f, self._frame_ids, b"FRME"):
                    try:
                        frames.append(Frame(*fmt.decode_frame(fb)))
                    except fmt.Corrupt as exc:
                        raise self._error(exc) from None
            self._frames = frames
        return self._frames
