"""Scheduling priority for the threads that fly a live vehicle (Linux nice, per thread).

The control loop, the vehicle link's setpoint stream and the simulated camera (which stands in for
hardware that takes no CPU) must not wait behind best-effort work on a small companion computer
(or a busy CI host: issue 22 measured the loop at ×0.90 real time beside two busy processes on
two cores). On Linux the nice value is a thread's own (setpriority(2) with its thread id), and
threads a thread starts inherit it: MAVSDK's threads, created from the link's thread, do.

One interpreter's threads share the GIL, so a thread's priority is only as good as that of the
lowest thread that may hold the GIL when it needs it: a holder preempted by other work stalls the
loop as surely as the loop's own preemption (under load the PX4 flight ran at ×0.85 real time with
only the loop's thread raised). A process that flies a live vehicle therefore raises all of its
threads (:func:`raise_process`); those started later inherit it.

Lowering nice below 0 needs root or CAP_SYS_NICE (``sudo setcap cap_sys_nice+ep`` on the Python
binary, or a systemd ``Nice=``); refused, the thread runs at normal priority and the caller says
so. ``loop.nice = 0`` leaves every thread as it is.
"""

from __future__ import annotations

import os
import threading

__all__ = ["raise_process", "raise_this_thread"]


def raise_this_thread(nice: int) -> str | None:
    """Set the calling thread's nice value to ``nice`` (if lower than now); returns why not, or
    None when done (or nothing was asked)."""
    if nice >= 0 or not hasattr(os, "setpriority"):
        return None
    tid = threading.get_native_id()
    try:
        if os.getpriority(os.PRIO_PROCESS, tid) <= nice:
            return None
        os.setpriority(os.PRIO_PROCESS, tid, nice)
    except OSError as exc:
        return (
            f"nice {nice} refused ({exc.strerror}): the thread runs at normal priority "
            "(run as root, or give Python CAP_SYS_NICE; loop.nice = 0 silences this)"
        )
    return None


def raise_process(nice: int) -> str | None:
    """Set every thread of this process (and so those it starts later) to ``nice``; returns why
    not, or None."""
    if nice >= 0 or not hasattr(os, "setpriority"):
        return None
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [threading.get_native_id()]
    for tid in tids:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) > nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            return (
                f"nice {nice} refused ({exc.strerror}): the station runs at normal priority "
                "(run as root, or give Python CAP_SYS_NICE; loop.nice = 0 silences this)"
            )
    return None
