"""Replay: pace any source to the wall clock, or at a speed factor.

:class:`Replay` wraps a source and yields its events in time slices (``slice_us`` of event time
each), releasing each slice once its last event's time has come on the wall clock
(``t_wall = t0_wall + (t_event - t0_event) / speed``). It sleeps until then instead of polling, so
the dashboard can show a recording as if it were live. ``speed=float("inf")`` releases slices as
fast as the source reads. If the consumer falls behind, slices are released at once (never
dropped) and :attr:`Replay.lag_s` says by how much the stream is late.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import numpy as np

from evtau.events.source import EventSource

__all__ = ["Replay"]


class Replay:
    """Iterate a source's events paced to the wall clock.

    Args:
        source: any :class:`EventSource` (its current seek position is used).
        speed: event seconds per wall second (1 = real time, 2 = twice as fast); > 0.
        slice_us: event time per yielded packet, µs (default 10 ms).
        clock, sleep: monotonic clock (s) and sleep function, replaceable for tests.
    """

    def __init__(
        self,
        source: EventSource,
        speed: float = 1.0,
        slice_us: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"expected speed > 0, got {speed}")
        if slice_us < 1:
            raise ValueError(f"expected slice_us ≥ 1, got {slice_us}")
        self.source, self.speed, self.slice_us = source, float(speed), int(slice_us)
        self._clock, self._sleep = clock, sleep
        self.lag_s = 0.0

    @property
    def sensor_size(self) -> tuple[int, int]:
        return self.source.sensor_size

    def _slices(self) -> Iterator[np.ndarray]:
        for packet in self.source:
            t = packet["t"]
            edges = np.arange((t[0] // self.slice_us + 1) * self.slice_us, t[-1] + 1, self.slice_us)
            cuts = np.searchsorted(t, edges, side="left")
            start = 0
            for c in cuts:
                if c > start:
                    yield packet[start:c]
                    start = c
            if start < len(t):
                yield packet[start:]

    def __iter__(self) -> Iterator[np.ndarray]:
        t0_event = t0_wall = None
        for piece in self._slices():
            if t0_event is None:
                t0_event, t0_wall = int(piece["t"][0]), self._clock()
            if not math.isinf(self.speed):
                due = t0_wall + (int(piece["t"][-1]) - t0_event) * 1e-6 / self.speed
                wait = due - self._clock()
                if wait > 0:
                    self._sleep(wait)
                    self.lag_s = 0.0
                else:
                    self.lag_s = -wait
            yield piece
