"""The events data model of shared/DESIGN.md: one structured numpy array per packet."""

from __future__ import annotations

import numpy as np

__all__ = ["EVENT_DTYPE", "empty_events", "make_events"]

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
