"""The event view: an event image with tracked lines, goal lines and gaps drawn on it.

Drawing happens on the server (OpenCV) into one RGB image, so every browser gets the same
picture for the cost of one JPEG. Colours follow the common event viewers (RPG/ESIM style):
white background, ON events blue, OFF events red.
"""

from __future__ import annotations

import cv2
import numpy as np

from evtau.geometry.camera import Camera
from evtau.geometry.undistort import undistort_map

__all__ = [
    "SCALE",
    "clip_line",
    "display_table",
    "draw_event_view",
    "event_counts",
    "event_keys",
    "event_rgb",
    "noise_filter",
    "pixel_from_view",
]

SCALE = 2
"""The view is the sensor image upscaled by this factor (so labels are legible)."""

TRACKED = (40, 170, 40)
LOST = (150, 150, 150)
GOAL = (200, 0, 200)
GAP = (230, 160, 0)
CANDIDATE = (120, 120, 120)
PICKED = (0, 170, 220)  # drawn per browser, over the image (dashboard/app.py)


def display_table(camera: Camera) -> np.ndarray | None:
    """The undistortion table the event view places events with, or None without distortion."""
    return undistort_map(camera).table if camera.has_distortion else None


def event_counts(
    events: np.ndarray,
    width: int,
    height: int,
    mode: str = "count",
    value: int = 2000,
    undistort: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W, 2) OFF/ON counts of the newest events (EVENT_DTYPE, oldest first): the last
    ``value`` events (``mode`` "count") or those of the last ``value`` ms ("time").

    With ``undistort`` (:func:`display_table`), each event is counted at its undistorted pixel,
    rounded: the view shows the tracker's pixels, where edges are straight under the tracked
    lines (what the lens puts beyond the sensor's rectangle, e.g. at a barrel lens's corners, is
    cut off)."""
    idx = event_keys(events, width, height, mode, value, undistort)
    counts = np.bincount(idx, minlength=width * height * 2)
    return counts.reshape(height, width, 2).astype(np.uint16)


def event_keys(
    events: np.ndarray,
    width: int,
    height: int,
    mode: str = "count",
    value: int = 2000,
    undistort: np.ndarray | None = None,
) -> np.ndarray:
    """The events :func:`event_counts` counts, each as its flat index into the (H, W, 2) image:
    ``(v · W + u) · 2 + (ON)`` (int64, one per event, repeats kept)."""
    ev = events
    if len(ev) and mode == "count":
        ev = ev[-max(1, int(value)) :]
    elif len(ev):
        ev = ev[ev["t"] > ev["t"][-1] - int(value) * 1000]
    if undistort is None:
        return (ev["y"].astype(np.int64) * width + ev["x"]) * 2 + (ev["p"] > 0)
    uv = np.floor(undistort[ev["y"].astype(np.int64) * width + ev["x"]] + 0.5).astype(np.int64)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    return (uv[ok, 1] * width + uv[ok, 0]) * 2 + (ev["p"][ok] > 0)


def noise_filter(counts: np.ndarray) -> np.ndarray:
    """Drop isolated events: keep a pixel only if one of its 8 neighbours also fired."""
    total = counts.sum(axis=2).astype(np.float32)
    active = (total > 0).astype(np.float32)
    neighbours = cv2.boxFilter(active, -1, (3, 3), normalize=False) - active
    keep = neighbours > 0
    return counts * keep[..., None]


def event_rgb(counts: np.ndarray) -> np.ndarray:
    """(H, W, 2) OFF/ON counts → (H, W, 3) uint8: white, ON blue, OFF red, saturating at 3."""
    off = np.minimum(counts[..., 0], 3).astype(np.float32) / 3.0
    on = np.minimum(counts[..., 1], 3).astype(np.float32) / 3.0
    img = np.full((*counts.shape[:2], 3), 255.0, dtype=np.float32)
    img[..., 0] -= 255.0 * on  # ON: blue (remove red and green)
    img[..., 1] -= 255.0 * np.maximum(on, off)
    img[..., 2] -= 255.0 * off  # OFF: red (remove green and blue)
    return np.clip(img, 0, 255).astype(np.uint8)


def clip_line(line_px: np.ndarray, cx: float, cy: float, width: int, height: int):
    """The visible segment of a pixel-centred Hough line, as two pixel points, or None."""
    theta, rho = float(line_px[0]), float(line_px[1])
    c, s = np.cos(theta), np.sin(theta)
    # points on the line: (cx, cy) + ρ n + λ d with d ⟂ n
    p0 = np.array([cx + rho * c, cy + rho * s])
    d = np.array([-s, c])
    lo, hi = -np.inf, np.inf
    for k, (a, b) in enumerate(((-0.5, width - 0.5), (-0.5, height - 0.5))):
        if abs(d[k]) < 1e-12:
            if not a <= p0[k] <= b:
                return None
            continue
        t1, t2 = (a - p0[k]) / d[k], (b - p0[k]) / d[k]
        lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
    if lo >= hi:
        return None
    return p0 + lo * d, p0 + hi * d


def _view(p: np.ndarray) -> tuple[int, int]:
    """Sensor pixel → view pixel (integer, for OpenCV with 4 bits of subpixel precision)."""
    q = (np.asarray(p) * SCALE + (SCALE - 1) / 2.0) * 16.0
    return int(round(q[0])), int(round(q[1]))


def pixel_from_view(uv_view: np.ndarray) -> np.ndarray:
    """View pixel → sensor pixel (inverse of the drawing transform)."""
    return (np.asarray(uv_view, dtype=float) - (SCALE - 1) / 2.0) / SCALE


def _draw_line(img, line_px, cx, cy, w, h, color, thickness, label=None):
    seg = clip_line(line_px, cx, cy, w, h)
    if seg is None:
        return None
    a, b = seg
    cv2.line(img, _view(a), _view(b), color, thickness, cv2.LINE_AA, shift=4)
    if label:
        m = (a + b) / 2.0
        x, y = _view(m)
        cv2.putText(
            img,
            label,
            (x // 16 + 4, y // 16 - 4),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            color,
            1,
            cv2.LINE_AA,
        )
    return seg


def draw_event_view(
    counts: np.ndarray | None,
    *,
    cx: float,
    cy: float,
    width: int,
    height: int,
    tracked: np.ndarray | None = None,
    healthy: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    candidates: np.ndarray | None = None,
    denoise: bool = False,
) -> np.ndarray:
    """The event view as (SCALE·H, SCALE·W, 3) uint8 RGB.

    Lines are pixel-centred Hough (θ, ρ px) arrays (N, 2); ``goal`` rows pair with ``tracked``
    rows, and the gap between each pair is drawn from the tracked segment's middle to the goal line.
    """
    if counts is None:
        counts = np.zeros((height, width, 2), dtype=np.uint16)
    if denoise:
        counts = noise_filter(counts)
    base = event_rgb(counts)
    img = cv2.resize(base, (width * SCALE, height * SCALE), interpolation=cv2.INTER_NEAREST)
    for line in [] if candidates is None else candidates:
        _draw_line(img, line, cx, cy, width, height, CANDIDATE, 1)
    goal_segs = []
    for i, line in enumerate([] if goal is None else goal):
        goal_segs.append(_draw_line(img, line, cx, cy, width, height, GOAL, 2, f"g{i}"))
    for i, line in enumerate([] if tracked is None else tracked):
        ok = True if healthy is None else bool(healthy[i])
        seg = _draw_line(img, line, cx, cy, width, height, TRACKED if ok else LOST, 2, f"{i}")
        if seg is not None and goal is not None and i < len(goal):
            m = (seg[0] + seg[1]) / 2.0
            th, rho = goal[i]
            n = np.array([np.cos(th), np.sin(th)])
            dist = (m[0] - cx) * n[0] + (m[1] - cy) * n[1] - rho
            q = m - dist * n
            cv2.arrowedLine(img, _view(m), _view(q), GAP, 1, cv2.LINE_AA, shift=4, tipLength=0.15)
    return img
