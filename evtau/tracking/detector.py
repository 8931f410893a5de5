"""Candidate lines on an event frame, for an operator to pick the lines to track.

The full Hough transform of the binary image of the last N events (every distinct pixel votes
once per θ column, θ ∈ [0, π)), then the strongest peaks one by one, each refined to the centroid
of its 3 × 3 neighbourhood (as the event-frame tracker does, paper Section III-B) and suppressing
its neighbourhood (θ wraps at π with ρ → −ρ) before the next.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.camera import Camera
from evtau.geometry.lines import canonical, closest_representation

__all__ = ["detect_lines", "detect_near", "refine_line"]


@njit(cache=True, nogil=True)
def _hough_peaks(xs, ys, n_theta, d_rho, rho_max, max_lines, min_votes, sup_t, sup_r):
    n_rho = 2 * int(math.ceil(rho_max / d_rho)) + 1
    h = n_rho // 2
    acc = np.zeros((n_theta, n_rho), dtype=np.int32)
    cos_t = np.cos(np.arange(n_theta) * (math.pi / n_theta))
    sin_t = np.sin(np.arange(n_theta) * (math.pi / n_theta))
    for i in range(xs.shape[0]):
        for j in range(n_theta):
            k = int(math.floor((xs[i] * cos_t[j] + ys[i] * sin_t[j]) / d_rho + 0.5)) + h
            if 0 <= k < n_rho:
                acc[j, k] += 1
    out = np.zeros((max_lines, 3))
    n_out = 0
    while n_out < max_lines:
        best = 0
        bj = 0
        bk = 0
        for j in range(n_theta):
            for k in range(n_rho):
                if acc[j, k] > best:
                    best = acc[j, k]
                    bj = j
                    bk = k
        if best < min_votes:
            break
        w = 0.0
        sj = 0.0
        sk = 0.0
        for dj in range(-1, 2):
            for dk in range(-1, 2):
                jj = bj + dj
                kk = bk + dk
                if jj < 0 or jj >= n_theta:  # wrap: (θ ± π, −ρ)
                    jj = jj % n_theta
                    kk = n_rho - 1 - kk
                if 0 <= kk < n_rho:
                    b = float(acc[jj, kk])
                    w += b
                    sj += b * dj
                    sk += b * dk
        out[n_out, 0] = (bj + sj / w) * (math.pi / n_theta)
        out[n_out, 1] = (bk + sk / w - h) * d_rho
        out[n_out, 2] = best
        n_out += 1
        for dj in range(-sup_t, sup_t + 1):
            for dk in range(-sup_r, sup_r + 1):
                jj = bj + dj
                kk = bk + dk
                if jj < 0 or jj >= n_theta:
                    jj = jj % n_theta
                    kk = n_rho - 1 - kk
                if 0 <= kk < n_rho:
                    acc[jj, kk] = 0
    return out[:n_out]


def detect_lines(
    events: np.ndarray,
    camera: Camera,
    *,
    max_lines: int = 16,
    min_votes: int = 30,
    theta_res_deg: float = 1.0,
    rho_res_px: float = 1.0,
    suppress_deg: float = 5.0,
    suppress_px: float = 8.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Propose lines seen in the event frame ``events`` (EVENT_DTYPE, e.g. the last 2000 events).

    Returns (lines, votes): lines shape (M, 2) canonical [θ, ρ] in centred pixels, strongest
    first, and their votes (M,). Pixels outside the sensor are ignored.
    """
    if not isinstance(events, np.ndarray) or events.dtype != EVENT_DTYPE:
        raise TypeError("events: expected a numpy array of EVENT_DTYPE")
    if max_lines < 1 or min_votes < 1 or theta_res_deg <= 0 or rho_res_px <= 0:
        raise ValueError(
            "expected max_lines ≥ 1, min_votes ≥ 1, theta_res_deg > 0, rho_res_px > 0, got "
            f"{max_lines}, {min_votes}, {theta_res_deg}, {rho_res_px}"
        )
    inside = (events["x"] < camera.width) & (events["y"] < camera.height)
    pix = np.unique(events["y"][inside].astype(np.int64) * camera.width + events["x"][inside])
    xs = (pix % camera.width) - camera.cx
    ys = (pix // camera.width) - camera.cy
    rho_max = math.hypot(
        max(camera.cx, camera.width - camera.cx), max(camera.cy, camera.height - camera.cy)
    )
    n_theta = max(2, round(180.0 / theta_res_deg))
    peaks = _hough_peaks(
        xs.astype(float),
        ys.astype(float),
        n_theta,
        rho_res_px,
        rho_max,
        max_lines,
        min_votes,
        max(1, round(suppress_deg / theta_res_deg)),
        max(1, round(suppress_px / rho_res_px)),
    )
    if len(peaks) == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    return canonical(peaks[:, :2]), peaks[:, 2].astype(np.int64)


def refine_line(
    events: np.ndarray,
    line_px: np.ndarray,
    camera: Camera,
    *,
    band_px: float = 5.0,
    iterations: int = 3,
    min_events: int = 20,
) -> np.ndarray:
    """Snap a rough line (pixel-centred Hough [θ, ρ]) onto the events along it.

    Total-least-squares fit of the distinct event pixels within ``band_px`` of the line, repeated
    ``iterations`` times as the band follows the fit. Both edges of a painted stroke fall in the
    band, so the fit lands on the stroke's centre. Returns the line unchanged when fewer than
    ``min_events`` pixels support it.
    """
    if events.dtype != EVENT_DTYPE:
        raise TypeError(f"events: expected EVENT_DTYPE, got {events.dtype}")
    line = canonical(np.asarray(line_px, dtype=float))
    if len(events) == 0:
        return line
    pix = np.unique(events["y"].astype(np.int64) * camera.width + events["x"])
    pts = np.column_stack([pix % camera.width - camera.cx, pix // camera.width - camera.cy]).astype(
        float
    )
    for _ in range(iterations):
        n = np.array([np.cos(line[0]), np.sin(line[0])])
        near = pts[np.abs(pts @ n - line[1]) <= band_px]
        if len(near) < min_events:
            break
        mean = near.mean(axis=0)
        # the normal is the direction of least spread
        _, _, vt = np.linalg.svd(near - mean, full_matrices=False)
        normal = vt[-1]
        fit = canonical(np.array([np.arctan2(normal[1], normal[0]), float(mean @ normal)]))
        line = fit
    return line


def detect_near(
    events: np.ndarray,
    uv: np.ndarray,
    camera: Camera,
    *,
    radius_px: float = 30.0,
    min_events: int = 15,
    min_elongation: float = 4.0,
) -> np.ndarray | None:
    """The line through the events around pixel ``uv`` (pixel-centred Hough [θ, ρ]), or None.

    For picking by clicking: when no detected line passes near the click, the distinct event
    pixels within ``radius_px`` are fitted by total least squares; the fit counts as a line only
    if their spread along it is ``min_elongation`` times the spread across. Then
    :func:`refine_line` follows the line over the whole image.
    """
    if events.dtype != EVENT_DTYPE:
        raise TypeError(f"events: expected EVENT_DTYPE, got {events.dtype}")
    u, v = float(uv[0]), float(uv[1])
    pix = np.unique(events["y"].astype(np.int64) * camera.width + events["x"])
    pts = np.column_stack([pix % camera.width, pix // camera.width]).astype(float)
    near = pts[np.hypot(pts[:, 0] - u, pts[:, 1] - v) <= radius_px]
    if len(near) < min_events:
        return None
    inliers = near
    for _ in range(4):  # fit, keep the pixels near the fit, fit again (noise falls away)
        if len(inliers) < min_events:
            return None
        mean = inliers.mean(axis=0)
        _, sv, vt = np.linalg.svd(inliers - mean, full_matrices=False)
        normal = vt[-1]
        inliers = near[np.abs((near - mean) @ normal) <= 4.0]
    if len(inliers) < min_events or sv[1] <= 0 or sv[0] / sv[1] < min_elongation:
        return None
    c = mean - np.array([camera.cx, camera.cy])
    line = canonical(np.array([np.arctan2(normal[1], normal[0]), float(c @ normal)]))
    # follow the line over the whole image, unless that walks it off the click (texture
    # elsewhere along it): then the local fit stands
    refined = refine_line(events, line, camera, band_px=4.0, iterations=3)
    d = refined - closest_representation(line, refined)
    off = abs(
        (u - camera.cx) * np.cos(refined[0]) + (v - camera.cy) * np.sin(refined[0]) - refined[1]
    )
    return refined if abs(d[0]) < np.radians(3.0) and off < 3.0 else line
