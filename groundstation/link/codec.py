"""Wire encodings of what crosses the onboard ↔ ground link (msgpack; numpy arrays as bytes).

The onboard side publishes, per snapshot, only what a dashboard shows and only what is new:

- ``image``: the event image's OFF/ON counts, saturated at 3 (all the view draws, overlay.py),
  packed two bits each into one byte per pixel and PNG-compressed: lossless, and an event image is
  mostly empty, so a 346 × 260 frame of 2000 events is a few kB (JPEG of the drawn view is lossy
  on one-pixel events and larger);
- ``lines``: tracked lines, goal lines and candidates (pixel-centred Hough);
- ``gaps``: the gap samples since the last message, at most 100 per second of maneuver (float32);
- ``messages``: the operator messages since the last one;
- ``state``: vehicle, maneuver, checks, rates, command and the trail's new points; sent last, so
  that a reader that assembles a snapshot on ``state`` has the others of the same instant.

Every decoder raises :class:`LinkError` saying which message and which field is wrong: a bad
message is refused, never half-applied.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import cv2
import msgpack
import numpy as np

from groundstation.maneuver import Check
from groundstation.snapshots import GapSample, LineView, Rates
from groundstation.vehicles.base import VehicleState

__all__ = [
    "LinkError",
    "array_from_wire",
    "counts_from_png",
    "decode",
    "encode",
    "events_from_counts",
    "png_from_keys",
    "rates_from_wire",
    "state_from_wire",
    "wire_from_array",
    "wire_from_rates",
    "wire_from_state",
]

GAP_SAMPLE_S = 0.01
"""The gap plots' resolution over the link: one sample each 10 ms (the loop makes 500/s)."""


class LinkError(ValueError):
    """A message from the other side that cannot be decoded (what and where in its text)."""


def encode(obj: dict[str, Any]) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def decode(payload: bytes, what: str) -> dict[str, Any]:
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except (ValueError, msgpack.UnpackException) as exc:
        raise LinkError(f"{what}: not a msgpack message ({exc})") from None
    if not isinstance(obj, dict):
        raise LinkError(f"{what}: expected a map, got {type(obj).__name__}")
    return obj


def wire_from_array(a: np.ndarray | None, dtype: str = "<f8") -> dict[str, Any] | None:
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype=dtype)
    return {"d": dtype, "s": list(a.shape), "b": a.tobytes()}


def array_from_wire(w: Any, where: str) -> np.ndarray | None:
    if w is None:
        return None
    try:
        a = np.frombuffer(w["b"], dtype=np.dtype(w["d"])).reshape(w["s"])
    except (KeyError, TypeError, ValueError) as exc:
        raise LinkError(f"{where}: not an array ({exc!r})") from None
    return a.astype(np.float64) if a.dtype.kind == "f" else a.copy()


# The event image is mostly zeros with runs of a few values along the strokes: no row filter
# (libpng's adaptive choice tries all five per row, the bulk of the encoding's time) and zlib's
# run-length strategy. Measured on a 346 × 260 image of 2570 event pixels: 0.31 ms and 3.3 kB,
# where the defaults at level 1 took 0.88 ms and 5.5 kB (the link's CPU; the same PNG decoder)
_PNG_PARAMS = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_FILTER,
    cv2.IMWRITE_PNG_FILTER_NONE,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_RLE,
]


def png_from_keys(keys: np.ndarray, shape: tuple[int, int]) -> bytes:
    """The event image as PNG, one byte per pixel (OFF + 4·ON, each saturated at 3), from the
    events' flat (H, W, 2) indices (overlay.event_keys). The work is in the events (a few
    thousand), not in a 180 k-entry count image, so the link's thread holds the GIL ~20 µs here
    where the count image's passes held it ~0.3 ms a snapshot (the loop's steps wait for the
    GIL); OpenCV encodes with the GIL released."""
    packed = np.zeros(shape[0] * shape[1], np.uint8)
    if len(keys):
        key, n = np.unique(keys, return_counts=True)
        sat = np.minimum(n, 3).astype(np.uint8)
        on = (key & 1).astype(bool)
        packed[key[~on] >> 1] = sat[~on]  # each pixel once per polarity: plain assignment
        pix = key[on] >> 1
        packed[pix] |= sat[on] << 2
    ok, buf = cv2.imencode(".png", packed.reshape(shape), _PNG_PARAMS)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise RuntimeError("PNG encoding of the event image failed")
    return buf.tobytes()


def counts_from_png(data: bytes, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`png_from_keys`: the (H, W, 2) counts, saturated at 3; LinkError unless it is a PNG of ``shape`` (H, W)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None or img.shape != tuple(shape) or img.dtype != np.uint8:
        got = "not a PNG" if img is None else f"{img.shape} {img.dtype}"
        raise LinkError(f"image: expected a {shape[0]}×{shape[1]} uint8 PNG, got {got}")
    return np.stack([img & 3, (img >> 2) & 3], axis=-1).astype(np.uint16)


def events_from_counts(counts: np.ndarray, t_us: int, dtype: np.dtype) -> np.ndarray:
    """Events that give back ``counts``: one per count, at ``t_us`` (what the ground has of the
    onboard events, for the event view and for picking a line by clicking on its events)."""
    y, x, pol = np.nonzero(counts)
    n = counts[y, x, pol].astype(np.int64)
    ev = np.zeros(int(n.sum()), dtype=dtype)
    ev["t"] = t_us
    ev["x"] = np.repeat(x, n)
    ev["y"] = np.repeat(y, n)
    ev["p"] = np.where(np.repeat(pol, n) > 0, 1, -1)
    return ev


def wire_from_state(v: VehicleState) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(v):
        value = getattr(v, f.name)
        out[f.name] = np.asarray(value, float).tolist() if isinstance(value, np.ndarray) else value
    return out


def state_from_wire(w: Any) -> VehicleState:
    if not isinstance(w, dict):
        raise LinkError(f"state.vehicle: expected a map, got {type(w).__name__}")
    kinds = {f.name: f for f in dataclasses.fields(VehicleState)}
    kw: dict[str, Any] = {}
    for key, value in w.items():
        if key not in kinds:
            continue  # a newer onboard side: fields this dashboard does not show
        default = getattr(VehicleState(), key)
        kind = type(default)
        ok = (
            isinstance(value, bool)
            if kind is bool
            else isinstance(value, int | float) and not isinstance(value, bool)
            if kind is float
            else isinstance(value, str)
            if kind is str
            else True
        )
        try:
            if not ok:
                raise TypeError(f"expected {kind.__name__}")
            if isinstance(default, np.ndarray):
                kw[key] = np.asarray(value, float).reshape(default.shape)
            else:
                kw[key] = kind(value)
        except (TypeError, ValueError) as exc:
            raise LinkError(f"state.vehicle.{key}: {value!r} ({exc})") from None
    return VehicleState(**kw)


def wire_from_rates(r: Rates) -> dict[str, float]:
    return {f.name: float(getattr(r, f.name)) for f in dataclasses.fields(r)}


def rates_from_wire(w: Any) -> Rates:
    names = {f.name for f in dataclasses.fields(Rates)}
    try:
        return Rates(**{k: float(v) for k, v in dict(w).items() if k in names})
    except (TypeError, ValueError) as exc:
        raise LinkError(f"state.rates: {exc}") from None


def wire_from_lines(lines: LineView, goal_px, candidates_px) -> dict[str, Any]:
    return {
        "lines": wire_from_array(lines.lines_px),
        "healthy": wire_from_array(lines.healthy, "|b1"),
        "support": wire_from_array(lines.support_hz),
        "ids": list(lines.ids),
        "goal": wire_from_array(goal_px),
        "candidates": wire_from_array(candidates_px),
    }


def lines_from_wire(w: dict[str, Any]) -> tuple[LineView, np.ndarray | None, np.ndarray]:
    try:
        view = LineView(
            array_from_wire(w["lines"], "lines.lines").reshape(-1, 2),
            array_from_wire(w["healthy"], "lines.healthy").astype(bool),
            array_from_wire(w["support"], "lines.support"),
            tuple(int(i) for i in w["ids"]),
        )
        goal = array_from_wire(w["goal"], "lines.goal")
        cands = array_from_wire(w["candidates"], "lines.candidates")
    except (KeyError, TypeError) as exc:
        raise LinkError(f"lines: missing or bad field {exc}") from None
    return view, goal, (np.zeros((0, 2)) if cands is None else cands.reshape(-1, 2))


def wire_from_gaps(samples: list[GapSample], reset: bool) -> dict[str, Any]:
    n = len(samples)
    width = len(samples[0].gaps) if n else 0
    return {
        "reset": reset,
        "t": wire_from_array(np.array([s.t for s in samples]), "<f4"),
        "gaps": wire_from_array(np.array([s.gaps for s in samples]).reshape(n, width), "<f4"),
        "ref": wire_from_array(np.array([s.ref_gaps for s in samples]).reshape(n, width), "<f4"),
    }


def gaps_from_wire(w: dict[str, Any]) -> tuple[bool, list[GapSample]]:
    try:
        t = array_from_wire(w["t"], "gaps.t")
        g = array_from_wire(w["gaps"], "gaps.gaps")
        r = array_from_wire(w["ref"], "gaps.ref")
        reset = bool(w["reset"])
    except (KeyError, TypeError) as exc:
        raise LinkError(f"gaps: missing or bad field {exc}") from None
    if not (len(t) == len(g) == len(r)):
        raise LinkError(f"gaps: {len(t)} times for {len(g)} gaps and {len(r)} references")
    return reset, [GapSample(float(t[i]), g[i], r[i]) for i in range(len(t))]


def wire_from_checks(checks: tuple[Check, ...]) -> list[list[Any]]:
    return [[c.name, bool(c.ok), c.detail] for c in checks]


def checks_from_wire(w: Any) -> tuple[Check, ...]:
    try:
        return tuple(Check(str(n), bool(ok), str(d)) for n, ok, d in w)
    except (TypeError, ValueError) as exc:
        raise LinkError(f"state.checks: {exc}") from None
