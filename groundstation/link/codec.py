"""Wire encodings of what crosses the onboard ↔ ground link (msgpack; numpy arrays as bytes).

The onboard side publishes, per snapshot, only what a dashboard shows and only what is new:

- ``image``: the event image's OFF/ON counts, saturated at 3 (all the view draws, overlay.py),
  as the pixels that fired and their counts, zlib-compressed: lossless, and an event image is
  mostly empty, so a 346 × 260 frame of 2000 events is about 2 kB (JPEG of the drawn view is
  lossy on one-pixel events and larger);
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
import zlib
from typing import Any

import msgpack
import numpy as np

from groundstation.maneuver import Check
from groundstation.snapshots import GapSample, LineView, Rates
from groundstation.vehicles.base import VehicleState

__all__ = [
    "LinkError",
    "array_from_wire",
    "counts_from_image",
    "decode",
    "encode",
    "events_from_counts",
    "image_from_keys",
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


IMAGE_KEY_BYTES = 4
"""Each fired (pixel, polarity) of the event image: one little-endian uint32 before zlib."""


def image_from_keys(keys: np.ndarray, shape: tuple[int, int]) -> bytes:
    """The event image the view draws (overlay.py: OFF/ON counts saturated at 3), from the
    events' flat (H, W, 2) indices (overlay.event_keys): each (pixel, polarity) that fired,
    once, in index order, as a uint32 ``gap to the previous index << 2 | count``, zlib level 1.

    Lossless, and the work and the bytes follow the events (a few thousand), not the sensor's
    90 k pixels. Measured on 2000 events on four lines: 0.054 ms and 1.9 kB, where the PNG of
    the packed counts image (the format before) took 0.14 ms and 1.4 kB, and in a busy onboard
    process the PNG was ~60 % of the link's Python time per snapshot."""
    if not len(keys):
        return zlib.compress(b"", 1)
    key, n = np.unique(keys, return_counts=True)  # sorted: its ends bound every index
    if key[0] < 0 or key[-1] >= 2 * shape[0] * shape[1]:
        raise ValueError(f"image: an event index outside the {shape[0]}×{shape[1]} image")
    gap = np.diff(key, prepend=-1).astype(np.uint32)
    return zlib.compress(((gap << 2) | np.minimum(n, 3).astype(np.uint32)).astype("<u4"), 1)


def counts_from_image(data: Any, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`image_from_keys`: the (H, W, 2) counts, saturated at 3; LinkError
    unless ``data`` is such an image of ``shape`` (H, W) (what is wrong, and never more memory
    than the image's own size to find out)."""
    if not isinstance(data, bytes):
        raise LinkError(f"image: expected the counts as bytes, got {type(data).__name__}")
    size = 2 * shape[0] * shape[1]
    limit = IMAGE_KEY_BYTES * size
    z = zlib.decompressobj()
    try:
        raw = z.decompress(data, limit)
    except zlib.error as exc:
        raise LinkError(f"image: not a zlib-compressed event image ({exc})") from None
    if z.unconsumed_tail or not z.eof:
        why = "more pixels than the image has" if z.unconsumed_tail else "cut short"
        raise LinkError(f"image: {why} (a {shape[0]}×{shape[1]} image)")
    if len(raw) % IMAGE_KEY_BYTES:
        raise LinkError(f"image: {len(raw)} bytes is not a whole number of pixels")
    v = np.frombuffer(raw, "<u4")
    count, gap = (v & 3).astype(np.uint16), (v >> 2).astype(np.int64)
    key = np.cumsum(gap) - 1
    if len(v) and (gap.min() < 1 or count.min() < 1 or key[-1] >= size):
        raise LinkError(
            f"image: a pixel repeated, without a count or outside the {shape[0]}×{shape[1]} image"
        )
    counts = np.zeros(size, np.uint16)
    counts[key] = count
    return counts.reshape(shape[0], shape[1], 2)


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
