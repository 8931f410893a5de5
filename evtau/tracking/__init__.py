"""Line tracking (paper Section III): event split, Algorithm 1, event frames, one EKF per line.

The public names are imported lazily, so that reading the configuration (which needs only
:mod:`evtau.tracking.params`) does not load numba and compile the kernels.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "EkfConfig",
    "EventSplitter",
    "LineHealth",
    "LineTracker",
    "TrackerConfig",
    "TrackerOutput",
    "detect_lines",
    "split_events",
]

_WHERE = {
    "EkfConfig": "params",
    "TrackerConfig": "params",
    "EventSplitter": "split",
    "split_events": "split",
    "LineHealth": "health",
    "LineTracker": "tracker",
    "TrackerOutput": "tracker",
    "detect_lines": "detector",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"evtau.tracking.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'evtau.tracking' has no attribute {name!r}")
