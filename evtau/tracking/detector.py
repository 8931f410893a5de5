"""Candidate lines on an event frame, for an operator to pick the lines to track.

The full Hough transform of the binary image of the last N events (every distinct pixel votes
once per θ column, θ ∈ [0, π)), then the strongest peaks one by one, each refined to the centroid
of its 3 × 3 neighbourhood (as the event-frame tracker does, paper Section III-B) and suppressing
its neighbourhood (θ wraps at π with ρ → −ρ) before the next.

Pixels are undistorted, as the tracker's: each distinct sensor pixel is placed through the
camera's undistortion table (:mod:`evtau.geometry.undistort`) when its lens has distortion.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.camera import Camera
from evtau.geometry.lines import canonical, closest_representation, point_line_distance
from evtau.geometry.undistort import undistort_map

__all__ = [
    "detect_initial_lines",
    "detect_lines",
    "detect_near",
    "merge_stroke_edges",
    "refine_line",
    "stroke_centre",
]


def _pixels_px(pix: np.ndarray, camera: Camera) -> np.ndarray:
    """Undistorted pixels (M, 2) of the sensor pixels ``pix`` (flat indices y·W + x)."""
    x, y = pix % camera.width, pix // camera.width
    if camera.has_distortion:
        return undistort_map(camera).apply(x, y)
    return np.column_stack([x, y]).astype(float)


def _events_px(events: np.ndarray, camera: Camera) -> np.ndarray:
    """Undistorted pixels (M, 2) of events inside the sensor."""
    if camera.has_distortion:
        return undistort_map(camera).apply(events["x"], events["y"])
    return np.column_stack([events["x"], events["y"]]).astype(float)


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
    uv = _pixels_px(pix, camera)
    xs = uv[:, 0] - camera.cx
    ys = uv[:, 1] - camera.cy
    corners = _pixels_px(
        np.array(
            [
                0,
                camera.width - 1,
                camera.width * (camera.height - 1),
                camera.width * camera.height - 1,
            ]
        ),
        camera,
    )
    rho_max = float(np.max(np.hypot(corners[:, 0] - camera.cx, corners[:, 1] - camera.cy))) + 1.0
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


def merge_stroke_edges(
    lines_px: np.ndarray, max_gap_px: float = 12.0, max_dtheta_deg: float = 3.0
) -> np.ndarray:
    """Merge detected lines that are the two edges of one painted stroke into its centre line.

    A stroke of width w gives ON events on one edge and OFF events on the other: the detector sees
    two parallel lines a few pixels apart, and the operator means the stroke between them.
    """
    L = np.atleast_2d(np.asarray(lines_px, dtype=float))
    used = np.zeros(len(L), dtype=bool)
    out = []
    for i in range(len(L)):
        if used[i]:
            continue
        used[i] = True
        near = closest_representation(L[i + 1 :], L[i]) if i + 1 < len(L) else np.zeros((0, 2))
        close = (
            ~used[i + 1 :]
            & (np.abs(near[:, 0] - L[i, 0]) < np.radians(max_dtheta_deg))
            & (np.abs(near[:, 1] - L[i, 1]) < max_gap_px)
        )
        if np.any(close):
            j = int(np.argmax(close))
            used[i + 1 + j] = True
            out.append(canonical((L[i] + near[j]) / 2.0))
        else:
            out.append(L[i])
    return np.array(out).reshape(-1, 2)


def stroke_centre(
    events: np.ndarray, line_px: np.ndarray, camera: Camera, *, max_width_px: float = 12.0
) -> np.ndarray:
    """The centre of the stroke one of whose edges is ``line_px``, or the line refined as it is.

    A stroke moving across the sensor fires ON events on one edge and OFF events on the other;
    the ON edge has more (a lower threshold), so a detector's strongest peak is usually that edge
    and a fit pooling both edges leans towards it. Here each polarity's edge is found on its own
    within ``max_width_px`` of the line (its densest 3 px band of distinct pixels, then a
    total-least-squares fit), and the stroke's line is their midpoint, as the tracker fits a
    stroke (:func:`evtau.tracking.event_tracker.fit_buffer`). With one edge only (a thin line,
    a shadow border), the line is :func:`refine_line`'s.
    """
    line = refine_line(events, line_px, camera)
    key = events["y"].astype(np.int64) * camera.width + events["x"]
    pix, first = np.unique(key, return_index=True)
    xy = _pixels_px(pix, camera) - np.array([camera.cx, camera.cy])
    on = events["p"][first] > 0
    d = np.asarray(point_line_distance(xy, line))
    band = np.abs(d) <= max_width_px
    edges = []
    for pol in (True, False):
        sel = band & (on == pol)
        if sel.sum() < 20:
            return line
        k = np.floor(d[sel] + max_width_px).astype(np.int64)
        hist = np.bincount(k, minlength=int(2 * max_width_px) + 2)
        win = np.convolve(hist, np.ones(3), mode="same")
        mode = float(np.argmax(win)) - max_width_px + 0.5
        pts = xy[sel][np.abs(d[sel] - mode) <= 1.5]
        if len(pts) < 20:
            return line
        mean = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - mean, full_matrices=False)
        edges.append(canonical(np.array([np.arctan2(vt[-1, 1], vt[-1, 0]), float(mean @ vt[-1])])))
    a, b = edges[0], closest_representation(edges[1], edges[0])
    if abs(a[0] - b[0]) > np.radians(3.0) or not 1.5 <= abs(a[1] - b[1]) <= max_width_px:
        return line  # not the two edges of one stroke
    return canonical((a + b) / 2.0)


def detect_initial_lines(
    events: np.ndarray,
    camera: Camera,
    n_lines: int,
    *,
    window: int = 4000,
    max_width_px: float = 12.0,
) -> np.ndarray:
    """The ``n_lines`` strongest lines of the first ``window`` events (M, 2), for a tracker to
    start from: the dashboard's candidates (:func:`detect_lines`, a stroke's two edges merged by
    :func:`merge_stroke_edges`), strongest first, each put on its stroke's centre
    (:func:`stroke_centre`). Raises ValueError naming how many were found when fewer than asked.
    """
    if n_lines < 1:
        raise ValueError(f"--detect: expected ≥ 1 lines, got {n_lines}")
    first = events[:window]
    found = merge_stroke_edges(detect_lines(first, camera, max_lines=max(16, 2 * n_lines))[0])
    if len(found) < n_lines:
        raise ValueError(
            f"--detect {n_lines}: found only {len(found)} lines in the first {len(first)} events"
        )
    return np.array(
        [stroke_centre(first, line, camera, max_width_px=max_width_px) for line in found[:n_lines]]
    )


def refine_line(
    events: np.ndarray,
    line_px: np.ndarray,
    camera: Camera,
    *,
    band_px: float = 5.0,
    iterations: int = 3,
    min_events: int = 20,
    newest: int | None = None,
) -> np.ndarray:
    """Snap a rough line (pixel-centred Hough [θ, ρ]) onto the events along it.

    Total-least-squares fit of the distinct event pixels within ``band_px`` of the line, repeated
    ``iterations`` times as the band follows the fit. Both edges of a painted stroke fall in the
    band, so the fit lands on the stroke's centre. With ``newest``, only the newest that many
    events in the band count (older ones may show where the line was). Returns the line
    unchanged when fewer than ``min_events`` pixels support it.
    """
    if events.dtype != EVENT_DTYPE:
        raise TypeError(f"events: expected EVENT_DTYPE, got {events.dtype}")
    line = canonical(np.asarray(line_px, dtype=float))
    if len(events) == 0:
        return line
    exy = _events_px(events, camera) - np.array([camera.cx, camera.cy])
    for _ in range(iterations):
        band = np.abs(point_line_distance(exy, line)) <= band_px
        idx = np.flatnonzero(band)
        if newest is not None:
            idx = idx[-newest:]
        pix = np.unique(events["y"][idx].astype(np.int64) * camera.width + events["x"][idx])
        if len(pix) < min_events:
            break
        near = _pixels_px(pix, camera) - np.array([camera.cx, camera.cy])
        mean = near.mean(axis=0)
        # the normal is the direction of least spread
        _, _, vt = np.linalg.svd(near - mean, full_matrices=False)
        normal = vt[-1]
        line = canonical(np.array([np.arctan2(normal[1], normal[0]), float(mean @ normal)]))
    return line


def _offset_histogram(d: np.ndarray, w: np.ndarray, lo: int, nb: int) -> np.ndarray:
    """Weighted counts of offsets ``d`` (P, T), weights ``w`` (P,), in 1 px bins centred on
    lo … lo + nb − 1, per column."""
    k = np.floor(d - lo + 0.5).astype(np.int64)
    ok = (k >= 0) & (k < nb)
    hist = np.zeros((d.shape[1], nb), dtype=np.float64)
    cols = np.broadcast_to(np.arange(d.shape[1]), d.shape)
    np.add.at(hist, (cols[ok], k[ok]), np.broadcast_to(w[:, None], d.shape)[ok])
    return hist


def detect_near(
    events: np.ndarray,
    uv: np.ndarray,
    camera: Camera,
    *,
    radius_px: float = 40.0,
    max_offset_px: float = 8.0,
    max_stroke_px: float = 16.0,
    min_events: int = 15,
    min_elongation: float = 4.0,
    local_events: int = 800,
) -> np.ndarray | None:
    """The line (stroke centre) through the events around pixel ``uv`` — Hough [θ, ρ] — or None.

    For picking by clicking. It works on the distinct pixels of the newest ``local_events``
    events within ``radius_px`` of the click — a line that fired long ago has not moved across
    itself since, so its old events still show it — that have an event pixel among their 8
    neighbours (background noise is isolated, edges are not). Newer pixels weigh more (1 for the
    newest down to 1/4), so where a line moved its new place wins.

    1. Direction: over every direction, the pixels' offsets from the click are histogrammed and
       the direction whose offsets pile into the sharpest peaks (Σh² over a stroke-wide window
       centred within ``max_offset_px`` of the click) wins. Both edges of a stroke are sharp
       only when seen along the stroke; a band tilted across them (which holds as many pixels as
       one edge) spreads. Lines passing farther from the click (the other side of a corner) do
       not count. Pixel centres are dithered so the integer lattice does not make blobs sharp
       along 0°, 45°, 90°.
    2. Edges: peaks of the offset histogram. The line is the middle of the pair of edges (alike
       in strength, at most ``max_stroke_px`` apart) that has the click between them — the
       strongest such pair — or else the single edge nearest to the click (a thin cable, a
       shadow border).
    3. Fit: the stroke's pixels are fitted by total least squares; the fit counts as a line only
       if their spread along it is ``min_elongation`` times the spread across. Then
       :func:`refine_line` follows the line over the whole image unless that walks it off the
       click.
    """
    if events.dtype != EVENT_DTYPE:
        raise TypeError(f"events: expected EVENT_DTYPE, got {events.dtype}")
    u, v = float(uv[0]), float(uv[1])
    if not (np.isfinite(u) and np.isfinite(v)):
        raise ValueError(f"uv: expected a finite pixel, got {uv!r}")
    click = np.array([u, v])
    exy = _events_px(events, camera)
    local = events[np.hypot(exy[:, 0] - u, exy[:, 1] - v) <= radius_px][-local_events:]
    if len(local) < min_events:
        return None
    key = local["y"].astype(np.int64) * camera.width + local["x"]
    # distinct pixels, each with the rank of its newest event (np.unique keeps the first of
    # each, so look at the events newest first)
    pix, first = np.unique(key[::-1], return_index=True)
    recency = 1.0 - 0.75 * first / max(len(key) - 1, 1)
    pts = _pixels_px(pix, camera)
    # background-activity filter (neighbours on the sensor)
    occ = np.zeros((camera.height + 2, camera.width + 2), dtype=np.uint8)
    occ[pix // camera.width + 1, pix % camera.width + 1] = 1
    nbr = (
        occ[:-2, :-2]
        + occ[:-2, 1:-1]
        + occ[:-2, 2:]
        + occ[1:-1, :-2]
        + occ[1:-1, 2:]
        + occ[2:, :-2]
        + occ[2:, 1:-1]
        + occ[2:, 2:]
    )
    supported = nbr[pix // camera.width, pix % camera.width] > 0
    if supported.sum() >= 2 * min_events:
        pts, recency = pts[supported], recency[supported]
    if len(pts) < min_events:
        return None
    # 1. the direction
    theta = np.arange(0.0, np.pi, np.radians(0.25))
    normals = np.column_stack([np.cos(theta), np.sin(theta)])
    wide = int(np.ceil(max_offset_px + max_stroke_px)) + 1
    dither = np.random.default_rng(0).uniform(-0.5, 0.5, pts.shape)
    hist = _offset_histogram((pts + dither - click) @ normals.T, recency, -wide, 2 * wide + 1)
    w = int(np.ceil(max_stroke_px / 2))
    c2 = np.cumsum(np.pad(hist**2, ((0, 0), (1, 0))), axis=1)
    window = c2[:, 2 * w + 1 :] - c2[:, : -(2 * w + 1)]  # centred on offsets -wide + w + i
    centres_w = -wide + w + np.arange(window.shape[1])
    window[:, np.abs(centres_w) > max_offset_px] = -1.0
    ti = int(np.argmax(window.max(axis=1)))
    n = normals[ti]
    # 2. the edges
    d = (pts - click) @ n
    h2 = hist[ti, :-1] + hist[ti, 1:]  # 2 px bands centred on half-integer offsets
    offs = -wide + np.arange(len(h2)) + 0.5
    top = h2.max()
    if top < 0.25 * min_events:
        return None
    peaks: list[int] = []  # non-maximum suppression over 2 bins
    for j in np.argsort(-h2, kind="stable"):
        if h2[j] < 0.3 * top:
            break
        if all(abs(int(j) - q) > 2 for q in peaks):
            peaks.append(int(j))
    pairs = [
        (min(h2[a], h2[b]), (offs[a] + offs[b]) / 2.0, (offs[b] - offs[a]) / 2.0)
        for a in peaks
        for b in peaks
        if 2.5 <= offs[b] - offs[a] <= max_stroke_px
        and min(h2[a], h2[b]) >= 0.4 * max(h2[a], h2[b])
        and offs[a] - 1.0 <= 0.0 <= offs[b] + 1.0
    ]
    if pairs:
        _, centre, half = max(pairs)
        half += 1.0
    else:
        j = min(peaks, key=lambda q: (abs(offs[q]), -h2[q]))
        centre, half = offs[j], 1.5
    if abs(centre) > max_offset_px:
        return None
    # 3. fit the stroke
    inliers = pts[np.abs(d - centre) <= half + 0.5]
    mean = click + centre * n
    for _ in range(3):
        if len(inliers) < min_events:
            return None
        mean = inliers.mean(axis=0)
        _, sv, vt = np.linalg.svd(inliers - mean, full_matrices=False)
        n = vt[-1]
        inliers = pts[np.abs((pts - mean) @ n) <= half + 0.5]
    if len(inliers) < min_events or sv[1] <= 0 or sv[0] / sv[1] < min_elongation:
        return None
    c0 = mean - np.array([camera.cx, camera.cy])
    line = canonical(np.array([np.arctan2(n[1], n[0]), float(c0 @ n)]))
    # follow the line over the whole image, unless that walks it off the click (texture
    # elsewhere along it): then the local fit stands
    refined = refine_line(events, line, camera, band_px=half + 1.0, iterations=3, newest=3000)
    dl = refined - closest_representation(line, refined)
    c = click - np.array([camera.cx, camera.cy])
    off_click = abs(float(point_line_distance(c, refined)))
    off_local = abs(float(point_line_distance(c, line)))
    return refined if abs(dl[0]) < np.radians(1.5) and off_click < off_local + 0.75 else line
