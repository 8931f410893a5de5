"""What PX4 itself logged of our offboard setpoints: their rate and largest gap, from its ULog.

PX4's logger writes a ULog while armed (SITL: ``<run dir>/log/<date>/<time>.ulg``, readable with
pyulog while it is still being written). The MAVLink receiver publishes ``offboard_control_mode``
for every setpoint it takes, so those timestamps are the setpoints as PX4 received them; the
offboard window is where ``vehicle_status.nav_state`` is OFFBOARD (14). The headless maneuver
reports them next to its own count (``--px4-log DIR``), so a stream with gaps shows on PX4's side.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["newest_ulog", "setpoint_timing"]

NAV_STATE_OFFBOARD = 14
_TOPICS = ("offboard_control_mode", "trajectory_setpoint")


def newest_ulog(log_dir: str | Path) -> Path:
    """The newest ``.ulg`` under ``log_dir`` (PX4's run dir or its ``log/``); ValueError if none."""
    files = sorted(Path(log_dir).rglob("*.ulg"), key=lambda p: p.stat().st_mtime)
    if not files:
        raise ValueError(f"{log_dir}: no PX4 log (.ulg) found")
    return files[-1]


def setpoint_timing(log_dir: str | Path) -> dict[str, Any]:
    """The setpoints PX4 received during its newest offboard window: their rate (Hz) and the
    largest gap between two (ms), from the newest ULog under ``log_dir``.

    Returns ``px4_setpoint_rate_hz``, ``setpoint_gap_max_ms``, ``px4_offboard_s`` and
    ``px4_log``; on a log it cannot read, ``px4_log_error`` says why (never raises)."""
    try:
        from pyulog import ULog

        path = newest_ulog(log_dir)
        log = ULog(str(path), [*_TOPICS, "vehicle_status"])
    except Exception as exc:  # noqa: BLE001 - a log problem is reported, the flight is not lost
        return {"px4_log_error": f"{log_dir}: {exc}"}
    data = {d.name: d.data for d in log.data_list}
    status = data.get("vehicle_status")
    topic = next((t for t in _TOPICS if t in data), None)
    if status is None or topic is None:
        return {"px4_log": str(path), "px4_log_error": f"{path}: no {_TOPICS[0]} or vehicle_status"}
    t_status = status["timestamp"].astype(np.int64)
    offboard = status["nav_state"] == NAV_STATE_OFFBOARD
    if not offboard.any():
        return {"px4_log": str(path), "px4_log_error": f"{path}: the vehicle was never offboard"}
    # the newest offboard window: from its first OFFBOARD status to the next other state
    last = int(np.flatnonzero(offboard)[-1])
    first = last
    while first > 0 and offboard[first - 1]:
        first -= 1
    t0 = int(t_status[first])
    t1 = int(t_status[last + 1]) if last + 1 < len(t_status) else int(t_status[last])
    t = data[topic]["timestamp"].astype(np.int64)
    t = t[(t >= t0) & (t <= t1)]
    if len(t) < 2:
        return {"px4_log": str(path), "px4_log_error": f"{path}: fewer than 2 setpoints offboard"}
    span_s = (t[-1] - t[0]) * 1e-6
    return {
        "px4_log": str(path),
        "px4_setpoint_topic": topic,
        "px4_setpoint_rate_hz": float((len(t) - 1) / span_s) if span_s > 0 else 0.0,
        "setpoint_gap_max_ms": float(np.max(np.diff(t)) * 1e-3),
        "px4_offboard_s": float((t1 - t0) * 1e-6),
    }
