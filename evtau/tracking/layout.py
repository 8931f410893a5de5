"""The tracker kernel's parameter vector, laid out from the configuration dataclasses.

The numba kernels (packet.py: the event step and the frame step) read their parameters from one
float64 vector, indexed by the members of :data:`Param` (``prm[Param.GATE]``), which numba folds
into constants. The layout is not written by hand: every field of :class:`TrackerConfig` and
:class:`EkfConfig` declared with ``param(…, kernel="NAME")`` gets the slot ``Param.NAME``, in
declaration order, after the principal point (``Param.CX``, ``Param.CY``). Its value is
converted to the kernel's units by its declared unit (ms → µs, deg → rad, deg/s → rad/s) and
squared when the field says ``squared=True`` (a standard deviation the kernel reads as a
variance). Adding a parameter to the kernel is one ``kernel=`` in params.py; a slot the kernels
read that no field declares fails at their compilation (``Param`` has no such member).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import typing
from collections.abc import Iterable

import numpy as np

from evtau.tracking.params import EkfConfig, TrackerConfig

__all__ = ["N_PARAMS", "Param", "kernel_fields", "kernel_params", "param_names"]

_TO_KERNEL_UNITS = {
    "": lambda v: float(v),
    "px": lambda v: float(v),
    "px/s": lambda v: float(v),
    "px/rad": lambda v: float(v),
    "ms": lambda v: v * 1000.0,  # the kernel's clock is the events' µs
    "deg": math.radians,
    "deg/s": math.radians,
}


def kernel_fields() -> list[tuple[str, tuple[str, ...], dataclasses.Field]]:
    """(slot name, path, field) of every configuration field the kernel reads; the path from
    the (tracker, ekf) pair: ("tracker", "algorithm1") for ``tracker.algorithm1.aging_ms``."""
    out = []

    def walk(section: type, path: tuple[str, ...]) -> None:
        hints = typing.get_type_hints(section)
        for f in dataclasses.fields(section):
            if dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name], (*path, f.name))
            elif f.metadata.get("kernel"):
                if f.metadata.get("unit", "") not in _TO_KERNEL_UNITS:
                    raise TypeError(
                        f"{'.'.join(path)}.{f.name}: no kernel conversion for its unit "
                        f"{f.metadata['unit']!r} (evtau/tracking/layout.py)"
                    )
                out.append((f.metadata["kernel"], path, f))

    walk(TrackerConfig, ("tracker",))
    walk(EkfConfig, ("ekf",))
    return out


Param = enum.IntEnum("Param", ["CX", "CY", *(name for name, _, _ in kernel_fields())], start=0)
"""The kernel's parameter slots: ``Param.CX``, ``Param.CY`` (the principal point, px), then one per
configuration field declared with ``kernel=`` (params.py), in that order."""
N_PARAMS = len(Param)


def _kernel_value(tracker: TrackerConfig, section, f: dataclasses.Field) -> float:
    value = getattr(section, f.name)
    if f.name == "frame_stride" and value == 0:  # 0: a new frame every frame_events events
        value = tracker.frame_events
    v = _TO_KERNEL_UNITS[f.metadata.get("unit", "")](value)
    return v * v if f.metadata.get("squared") else v


def kernel_params(tracker: TrackerConfig, ekf: EkfConfig, cx: float, cy: float) -> np.ndarray:
    """The kernel's parameter vector (N_PARAMS,) for these configurations and principal point."""
    p = np.empty(N_PARAMS)
    p[Param.CX], p[Param.CY] = cx, cy
    roots = {"tracker": tracker, "ekf": ekf}
    for name, path, f in kernel_fields():
        section = roots[path[0]]
        for key in path[1:]:
            section = getattr(section, key)
        p[Param[name]] = _kernel_value(tracker, section, f)
    if not np.all(np.isfinite(p)):
        bad = ", ".join(param_names(np.flatnonzero(~np.isfinite(p))))
        raise ValueError(f"tracker parameters not finite: {bad}")
    return p


def param_names(slots: Iterable[int]) -> list[str]:
    """The names (Param.*) of parameter vector slots, for messages."""
    return [
        f"Param.{Param(int(i)).name}" if 0 <= int(i) < N_PARAMS else f"slot {int(i)}" for i in slots
    ]
