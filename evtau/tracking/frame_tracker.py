"""Event-frame line tracker (paper Section III-B), as numba kernels.

The event frame is the image of the last N events of the event-frame stream (a count window, so
faster scenes give more frames). Its Hough transform is taken in a window around each tracked line
(the association gate, widened for lost lines): every pixel of the frame with at least one event
votes once per θ column. The candidates are the local maxima of the window with enough votes,
each represented by the centroid of the votes of its 3 × 3 neighbourhood (the paper's "centroids in
the Hough space"). A tracked line is associated with the candidate at minimum Manhattan Hough
distance |Δθ|·s + |Δρ| among the strong ones (at least half the votes of the window's peak), and a
candidate serves one line only (the nearer one when two tracked lines claim the same cluster).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["FrameTrackerState", "frame_pixels", "frame_candidates", "resolve_shared"]


class FrameTrackerState:
    """Ring of the last N event-frame events, scratch image and Hough window."""

    def __init__(self, n_lines: int, frame_events: int, width: int, height: int, acc_shape) -> None:
        self.ring_u = np.zeros(frame_events, dtype=np.int64)
        self.ring_v = np.zeros(frame_events, dtype=np.int64)
        # [write position, fill, events since the last frame, frames made]
        self.counters = np.zeros(4, dtype=np.int64)
        self.image = np.zeros((height, width), dtype=np.uint8)
        self.pix_x = np.zeros(frame_events, dtype=np.float64)
        self.pix_y = np.zeros(frame_events, dtype=np.float64)
        self.acc = np.zeros(acc_shape, dtype=np.int32)
        self.cand = np.zeros((n_lines, 4), dtype=np.float64)  # θ, ρ, votes, distance

    def clear(self) -> None:
        self.counters[:] = 0

    def arrays(self) -> tuple[np.ndarray, ...]:
        return (
            self.ring_u,
            self.ring_v,
            self.counters,
            self.image,
            self.pix_x,
            self.pix_y,
            self.acc,
            self.cand,
        )


@njit(cache=True, nogil=True)
def frame_pixels(ring_u, ring_v, fill, image, cx, cy, pix_x, pix_y):
    """Binary event image of the ring: the distinct pixels, centred; returns their count."""
    n = 0
    h, w = image.shape
    for i in range(fill):
        u = ring_u[i]
        v = ring_v[i]
        if 0 <= u < w and 0 <= v < h and image[v, u] == 0:
            image[v, u] = 1
            pix_x[n] = u - cx
            pix_y[n] = v - cy
            n += 1
    for i in range(n):  # clear the scratch image for the next frame
        image[int(pix_y[i] + cy + 0.5), int(pix_x[i] + cx + 0.5)] = 0
    return n


@njit(cache=True, nogil=True)
def frame_candidates(
    pix_x,
    pix_y,
    n_pix,
    lines,
    lost,
    gate_theta,
    gate_rho,
    widen,
    d_theta,
    d_rho,
    scale,
    min_votes,
    acc,
    cand,
):
    """Windowed Hough of the frame around each tracked line; the associated candidate per line.

    ``cand[l]`` = (θ, ρ, votes, distance); votes = 0 when no candidate passed the gate. θ is in
    the representation of ``lines[l]``.
    """
    n_lines = lines.shape[0]
    for l in range(n_lines):
        cand[l, 2] = 0.0
        g_t = gate_theta * (widen if lost[l] else 1.0)
        g_r = gate_rho * (widen if lost[l] else 1.0)
        ht = int(math.ceil(g_t / d_theta))
        hr = int(math.ceil(g_r / d_rho))
        nt = 2 * ht + 1
        nr = 2 * hr + 1
        th_l = lines[l, 0]
        rh_l = lines[l, 1]
        c_l = math.cos(th_l)
        s_l = math.sin(th_l)
        sin_g = math.sin(g_t) + d_theta
        for j in range(nt):
            for k in range(nr):
                acc[j, k] = 0
        cos_j = np.empty(nt)
        sin_j = np.empty(nt)
        for j in range(nt):
            a = th_l + (j - ht) * d_theta
            cos_j[j] = math.cos(a)
            sin_j[j] = math.sin(a)
        reach = g_r + d_rho
        for i in range(n_pix):
            x = pix_x[i]
            y = pix_y[i]
            d = x * c_l + y * s_l - rh_l
            along = -x * s_l + y * c_l
            if abs(d) > reach + abs(along) * sin_g:
                continue
            for j in range(nt):
                r = (x * cos_j[j] + y * sin_j[j] - rh_l) / d_rho
                k = int(math.floor(r + 0.5)) + hr
                if 0 <= k < nr:
                    acc[j, k] += 1
        peak = 0
        for j in range(nt):
            for k in range(nr):
                if acc[j, k] > peak:
                    peak = acc[j, k]
        floor_votes = max(min_votes, (peak + 1) // 2)
        best_d = 1e300
        for j in range(nt):
            for k in range(nr):
                a = acc[j, k]
                if a < floor_votes:
                    continue
                # local maximum (ties broken towards the later bin)
                is_max = True
                for dj in range(-1, 2):
                    for dk in range(-1, 2):
                        jj = j + dj
                        kk = k + dk
                        if (dj == 0 and dk == 0) or jj < 0 or kk < 0 or jj >= nt or kk >= nr:
                            continue
                        b = acc[jj, kk]
                        if b > a or (b == a and (dj > 0 or (dj == 0 and dk > 0))):
                            is_max = False
                if not is_max:
                    continue
                w = 0.0
                sj = 0.0
                sk = 0.0
                for dj in range(-1, 2):
                    for dk in range(-1, 2):
                        jj = j + dj
                        kk = k + dk
                        if 0 <= jj < nt and 0 <= kk < nr:
                            b = float(acc[jj, kk])
                            w += b
                            sj += b * jj
                            sk += b * kk
                th = th_l + (sj / w - ht) * d_theta
                rh = rh_l + (sk / w - hr) * d_rho
                if abs(th - th_l) > g_t or abs(rh - rh_l) > g_r:
                    continue
                dist = abs(th - th_l) * scale + abs(rh - rh_l)  # Manhattan Hough distance
                if dist < best_d:
                    best_d = dist
                    cand[l, 0] = th
                    cand[l, 1] = rh
                    cand[l, 2] = a
                    cand[l, 3] = dist


@njit(cache=True, nogil=True)
def resolve_shared(cand, d_theta, d_rho):
    """A candidate serves one line: when two lines took the same cluster, the nearer keeps it."""
    n = cand.shape[0]
    for a in range(n):
        if cand[a, 2] <= 0.0:
            continue
        for b in range(a + 1, n):
            if cand[b, 2] <= 0.0:
                continue
            dt = cand[a, 0] - cand[b, 0]
            # same line in the other representation?
            m = math.floor(dt / math.pi + 0.5)
            dt -= m * math.pi
            rb = cand[b, 1] if (int(m) % 2) == 0 else -cand[b, 1]
            if abs(dt) <= 1.5 * d_theta and abs(cand[a, 1] - rb) <= 1.5 * d_rho:
                if cand[a, 3] <= cand[b, 3]:
                    cand[b, 2] = 0.0
                else:
                    cand[a, 2] = 0.0
                    break
