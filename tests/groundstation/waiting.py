"""Helpers the link tests share: a free loopback port, and waiting on a condition (not a time)."""

from __future__ import annotations

import socket
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout=30.0, what="condition", explain=None):
    """``pred()``'s first truthy value, polled every 20 ms; AssertionError naming ``what`` (and
    ``explain()``) after ``timeout`` s."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    extra = f" ({explain()})" if explain else ""
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}{extra}")
