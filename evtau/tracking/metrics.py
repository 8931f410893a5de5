"""Accuracy and lifetime of tracked lines against ground truth (paper Section V-A, Table I).

All lines are in the tracker's Hough space (centred pixels, ρ = x cos θ + y sin θ); segments and
images in sensor pixels (u right, v down, origin at the centre of the top-left pixel).

- :func:`segment_distance_px`: the tracking error of one estimate — the mean distance from points
  along the visible part of each true segment to its tracked line.
- :func:`canny_errors_px`: the paper's measure on an APS frame — the Canny edge pixels that
  belong to a true line (within its stroke's half width plus ``near_px`` of it, along its
  segment, away from the other lines) and their mean distance to the tracked line; also the line
  fitted to those pixels (the "Canny line") and its segment distance to the tracked line. For a
  stroke of half width w both edges are Canny edges, so the edge-pixel distance of a perfectly
  centred line is w, not 0: read it together with the stroke width.
- :func:`lifetime`: per line, the fraction of samples in which the line is reported tracked *and*
  lies within a correctness gate of its truth (a line reported healthy but wrong counts as lost,
  and is counted separately as ``false_tracked``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evtau.geometry.camera import Camera
from evtau.geometry.undistort import undistort_map

__all__ = ["CannyErrors", "canny_errors_px", "lifetime", "segment_distance_px"]


def _check_lines_segments(lines_px: np.ndarray, segments_px: np.ndarray) -> tuple:
    lines = np.asarray(lines_px, dtype=float)
    seg = np.asarray(segments_px, dtype=float)
    if lines.ndim != 2 or lines.shape[1] != 2:
        raise ValueError(f"lines_px: expected shape (N, 2), got {lines.shape}")
    if seg.shape != (lines.shape[0], 2, 2):
        raise ValueError(f"segments_px: expected shape ({lines.shape[0]}, 2, 2), got {seg.shape}")
    return lines, seg


def _line_distance(lines: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """|x cos θ + y sin θ − ρ| of points (N, M) (centred px) to lines (N, 2)."""
    return np.abs(x * np.cos(lines[:, None, 0]) + y * np.sin(lines[:, None, 0]) - lines[:, None, 1])


def segment_distance_px(
    lines_px: np.ndarray, segments_px: np.ndarray, camera: Camera, n_samples: int = 64
) -> np.ndarray:
    """Mean distance (N,) from points along each segment (N, 2, 2) (sensor px) to its line (N, 2).

    Pixels are undistorted (the tracker's); only the part of a segment the lens puts on the
    sensor counts; NaN for a segment wholly outside.
    """
    lines, seg = _check_lines_segments(lines_px, segments_px)
    s = np.linspace(0.0, 1.0, n_samples)
    pts = seg[:, None, 0] + s[None, :, None] * (seg[:, None, 1] - seg[:, None, 0])  # (N, M, 2)
    inside = camera.in_view(pts)
    d = _line_distance(lines, pts[..., 0] - camera.cx, pts[..., 1] - camera.cy)
    d = np.where(inside, d, np.nan)
    out = np.full(len(lines), np.nan)
    ok = inside.any(axis=1)
    out[ok] = np.nanmean(d[ok], axis=1)
    return out


@dataclass(frozen=True)
class CannyErrors:
    """Per-line results on one APS frame; NaN where a line has fewer than ``min_pixels``."""

    edge_px: np.ndarray
    """Mean distance (N,) of the line's Canny edge pixels to the tracked line."""
    line_px: np.ndarray
    """Segment distance (N,) between the line fitted to those pixels and the tracked line."""
    n_pixels: np.ndarray
    """Canny pixels attributed to each line (N,)."""


def canny_errors_px(
    image: np.ndarray,
    lines_px: np.ndarray,
    truth_px: np.ndarray,
    segments_px: np.ndarray,
    half_width_px: np.ndarray,
    camera: Camera,
    *,
    near_px: float = 2.0,
    min_pixels: int = 20,
    canny_low: int = 50,
    canny_high: int = 150,
) -> CannyErrors:
    """Canny edges of ``image`` (H, W) uint8 that belong to the true lines, vs the tracked lines.

    ``lines_px`` (N, 2) tracked, ``truth_px`` (N, 2) analytic lines, ``segments_px`` (N, 2, 2)
    their segments, ``half_width_px`` (N,) their strokes' half widths. A pixel belongs to true
    line l when it lies within ``half_width_px[l] + near_px`` of it, between its endpoints, and
    not within that band of another true line (the corners where strokes meet are ambiguous).
    """
    import cv2  # optional at import time: only the metrics need it

    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W) uint8, got {img.shape} {img.dtype}")
    lines, seg = _check_lines_segments(lines_px, segments_px)
    truth = np.asarray(truth_px, dtype=float)
    hw = np.broadcast_to(np.asarray(half_width_px, dtype=float), (len(lines),))
    n = len(lines)
    edge = np.full(n, np.nan)
    fitted = np.full(n, np.nan)
    count = np.zeros(n, dtype=int)
    # the frame's contrast stretched to 0-255 and smoothed (5x5, sigma 1.4) before Canny, so one
    # pair of thresholds finds the strokes' edges in good light and in the dark: a dark DAVIS frame
    # spans ~3-60 grey levels and raw Canny at 50/150 finds no edge in it; stretched but unsmoothed,
    # its noise marks a third of the pixels. In good light the result is unchanged (2.27 vs 2.25 px).
    prepared = cv2.GaussianBlur(cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX), (5, 5), 1.4)
    v, u = np.nonzero(cv2.Canny(prepared, canny_low, canny_high))
    if len(u) == 0:
        return CannyErrors(edge, fitted, count)
    if camera.has_distortion:  # the frame is the sensor's; the lines are undistorted
        u, v = undistort_map(camera).apply(u, v).T
    x = u - camera.cx
    y = v - camera.cy
    band = hw + near_px
    d_true = _line_distance(truth, x[None, :], y[None, :])  # (N, P)
    a = seg[:, 0, :]
    b = seg[:, 1, :]
    ab = b - a
    t = (
        (u[None, :] - a[:, None, 0]) * ab[:, None, 0]
        + (v[None, :] - a[:, None, 1]) * ab[:, None, 1]
    ) / (np.einsum("ij,ij->i", ab, ab)[:, None] + 1e-12)
    member = (d_true <= band[:, None]) & (t >= 0.0) & (t <= 1.0)
    shared = member.sum(axis=0) > 1
    near_other = np.zeros_like(member)
    for l in range(n):
        others = np.delete(np.arange(n), l)
        if len(others):
            near_other[l] = (d_true[others] <= band[others, None]).any(axis=0)
    member &= ~shared[None, :] & ~near_other
    d_track = _line_distance(lines, x[None, :], y[None, :])
    for l in range(n):
        m = member[l]
        count[l] = int(m.sum())
        if count[l] < min_pixels:
            continue
        edge[l] = float(d_track[l, m].mean())
        # the Canny line: total least squares through the pixels (both edges of a stroke)
        px, py = x[m], y[m]
        mx, my = px.mean(), py.mean()
        cov = np.cov(np.stack([px - mx, py - my]))
        w, vec = np.linalg.eigh(cov)
        nx, ny = vec[:, 0]  # normal: smallest spread
        th = float(np.arctan2(ny, nx))
        canny_line = np.array([[th, mx * nx + my * ny]])
        # distance between the two lines along the true segment: compare at the sample points
        s = np.linspace(0.0, 1.0, 64)
        pts = seg[l, 0] + s[:, None] * (seg[l, 1] - seg[l, 0])
        pts = pts[
            (pts[:, 0] >= 0)
            & (pts[:, 0] <= camera.width - 1)
            & (pts[:, 1] >= 0)
            & (pts[:, 1] <= camera.height - 1)
        ]
        if len(pts) == 0:
            continue
        # foot points on the Canny line, then their distance to the tracked line
        px2 = pts[:, 0] - camera.cx
        py2 = pts[:, 1] - camera.cy
        off = px2 * nx + py2 * ny - canny_line[0, 1]
        fx, fy = px2 - off * nx, py2 - off * ny
        fitted[l] = float(_line_distance(lines[l : l + 1], fx[None, :], fy[None, :]).mean())
    return CannyErrors(edge, fitted, count)


def lifetime(
    tracked: np.ndarray, error_px: np.ndarray, visible: np.ndarray, gate_px: float = 3.0
) -> tuple[np.ndarray, np.ndarray]:
    """Lifetime and false-tracked fraction per line from samples (T, N).

    ``tracked`` the tracker's flags, ``error_px`` the segment distances (NaN: not measurable),
    ``visible`` whether the true line is in view. A sample counts when the line is visible;
    the line is alive in it when tracked and its error is at most ``gate_px``. Returns
    (lifetime (N,), false_tracked (N,)): the fractions of visible samples alive, and reported
    tracked while outside the gate. NaN for a line never visible.
    """
    tr = np.asarray(tracked, dtype=bool)
    err = np.asarray(error_px, dtype=float)
    vis = np.asarray(visible, dtype=bool) & np.isfinite(err)
    if tr.shape != err.shape or tr.shape != vis.shape or tr.ndim != 2:
        raise ValueError(
            f"tracked, error_px, visible: expected equal shapes (T, N), got {tr.shape}, "
            f"{err.shape}, {np.shape(visible)}"
        )
    n_vis = vis.sum(axis=0)
    good = tr & (np.nan_to_num(err, nan=np.inf) <= gate_px) & vis
    bad = tr & (np.nan_to_num(err, nan=np.inf) > gate_px) & vis
    with np.errstate(invalid="ignore", divide="ignore"):
        life = np.where(n_vis > 0, good.sum(axis=0) / n_vis, np.nan)
        false = np.where(n_vis > 0, bad.sum(axis=0) / n_vis, np.nan)
    return life, false
