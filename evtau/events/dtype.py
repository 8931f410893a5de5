"""The events data model of shared/DESIGN.md: one structured numpy array per packet."""

from __future__ import annotations

import numpy as np

__all__ = [
    "EVENT_DTYPE",
    "copy_events",
    "copy_events_into",
    "empty_events",
    "make_events",
    "time_packets",
]

#: Fields: ``t`` µs (int64), ``x``/``y`` pixel column/row (uint16), ``p`` polarity (int8: 1 brighter,
#: 0 darker, as in the paper).
EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])


def empty_events(n: int = 0) -> np.ndarray:
    """An uninitialised events array of length ``n``."""
    return np.empty(n, dtype=EVENT_DTYPE)


def make_events(t_us, x, y, p) -> np.ndarray:
    """Build an events array from columns (broadcast to one length)."""
    t_us, x, y, p = np.broadcast_arrays(
        np.asarray(t_us), np.asarray(x), np.asarray(y), np.asarray(p)
    )
    ev = np.empty(t_us.shape[0] if t_us.ndim else 1, dtype=EVENT_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["p"] = t_us, x, y, p
    return ev


def _as_bytes(events: np.ndarray) -> np.ndarray | None:
    """The events' memory as bytes, or None unless they are contiguous EVENT_DTYPE."""
    if events.dtype == EVENT_DTYPE and events.flags.c_contiguous:
        return events.view(np.uint8)
    return None


def copy_events_into(dst: np.ndarray, src: np.ndarray) -> None:
    """``dst[:] = src`` for event arrays, as bytes where both are contiguous EVENT_DTYPE.

    numpy copies this packed (13-byte) structured dtype field by field: 24 µs for a packet of
    1500 events against 3 µs as bytes, 0.56 ms against 0.017 ms for 30 000 (2026-12-23)."""
    d, s = _as_bytes(dst), _as_bytes(src)
    if d is not None and s is not None and len(dst) == len(src):
        d[:] = s
    else:
        dst[:] = src


def copy_events(events: np.ndarray) -> np.ndarray:
    """A copy of the events as EVENT_DTYPE (as bytes when they are contiguous EVENT_DTYPE,
    see :func:`copy_events_into`; another layout is converted)."""
    if _as_bytes(events) is None:
        return np.array(events, dtype=EVENT_DTYPE, copy=True)
    out = np.empty(len(events), EVENT_DTYPE)
    copy_events_into(out, events)
    return out


def time_packets(events: np.ndarray, packet_us: int, *, keep_empty: bool = False) -> list:
    """``events`` (time-ordered) cut into consecutive packets of ``packet_us`` µs of stream time
    from the first event's, as views; the empty ones too with ``keep_empty``."""
    if not len(events):
        return []
    t = events["t"]
    edges = np.arange(int(t[0]), int(t[-1]) + packet_us + 1, packet_us)
    idx = np.searchsorted(t, edges)
    return [events[a:b] for a, b in zip(idx[:-1], idx[1:], strict=True) if keep_empty or b > a]
