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

from evtau.tracking.records import Frames

__all__ = ["FrameTrackerState", "frame_pixels", "frame_candidates", "resolve_shared"]

# cand[l, 2] codes when no candidate is associated
NO_STRUCTURE = -1.0  # the window holds no cluster of min_votes: no evidence either way
AMBIGUOUS = -2.0  # only a lone edge the line's stroke explains (or may explain): support, no update
# cand[l, 5]: how the candidate observes the line
CAND_DIRECT = 0.0  # a paired stroke (its midpoint) or a thin line / step edge (the peak)
CAND_EDGE = 1.0  # one edge of a stroke of known half width, shifted by it towards the line
# width knowledge of a line (``width_known`` argument of frame_candidates)
WIDTH_UNKNOWN, WIDTH_STROKE, WIDTH_THIN = 0, 1, 2


class FrameTrackerState:
    """Ring of the last N event-frame events, scratch image and Hough window."""

    def __init__(self, n_lines: int, frame_events: int, width: int, height: int, acc_shape) -> None:
        self.ring_u = np.zeros(frame_events, dtype=np.int64)
        self.ring_v = np.zeros(frame_events, dtype=np.int64)
        self.ring_t = np.zeros(frame_events, dtype=np.int64)
        self.ring_p = np.zeros(frame_events, dtype=np.int8)
        # [write position, fill, events since the last frame, frames made, time of the last frame]
        self.counters = np.zeros(5, dtype=np.int64)
        self.image = np.zeros((height, width), dtype=np.uint8)
        self.pix_x = np.zeros(frame_events, dtype=np.float64)
        self.pix_y = np.zeros(frame_events, dtype=np.float64)
        self.pix_p = np.zeros(frame_events, dtype=np.float64)  # +1 ON, −1 OFF (first event)
        self.acc = np.zeros(acc_shape, dtype=np.int32)
        # θ, ρ, votes, distance, half width, kind (CAND_*), along-line extent (std, px)
        self.cand = np.zeros((n_lines, 7), dtype=np.float64)
        # the along-line interval [lo, hi] (px) whose pixels vote for line l; lo ≥ hi: all
        self.seg = np.zeros((n_lines, 2), dtype=np.float64)

    def clear(self) -> None:
        self.counters[:] = 0

    def record(self) -> Frames:
        """These arrays as the kernels take them (records.Frames)."""
        return Frames(
            self.ring_u,
            self.ring_v,
            self.ring_t,
            self.ring_p,
            self.counters,
            self.image,
            self.pix_x,
            self.pix_y,
            self.pix_p,
            self.acc,
            self.cand,
            self.seg,
        )


@njit(cache=True, nogil=True)
def frame_pixels(
    ring_u, ring_v, ring_t, ring_p, fill, t_min, image, undistort, cx, cy, pix_x, pix_y, pix_p
):
    """Binary event image of the ring's events from ``t_min`` on: the distinct sensor pixels,
    at their undistorted positions (``undistort``, :func:`evtau.geometry.undistort.kernel_table`;
    empty: the sensor pixel itself), centred, with the polarity of each pixel's first event in
    ``pix_p`` (+1 ON, −1 OFF).

    Returns their count.
    """
    n = 0
    h, w = image.shape
    has_lens = undistort.shape[0] > 0
    for i in range(fill):
        if ring_t[i] < t_min:
            continue
        u = ring_u[i]
        v = ring_v[i]
        if 0 <= u < w and 0 <= v < h and image[v, u] == 0:
            image[v, u] = 1
            if has_lens:
                k = v * w + u
                pix_x[n] = undistort[k, 0] - cx
                pix_y[n] = undistort[k, 1] - cy
            else:
                pix_x[n] = u - cx
                pix_y[n] = v - cy
            pix_p[n] = 1.0 if ring_p[i] > 0 else -1.0
            n += 1
    for i in range(fill):  # clear the scratch image for the next frame
        u = ring_u[i]
        v = ring_v[i]
        if 0 <= u < w and 0 <= v < h:
            image[v, u] = 0
    return n


_MAX_PEAKS = 64


@njit(cache=True, nogil=True, inline="always")
def _peak_polarity(pix_x, pix_y, pix_p, n_pix, theta, rho, d_rho):
    """Mean polarity (+1 all ON, −1 all OFF) of the frame pixels on the line (θ, ρ) (± d_rho/2)."""
    c = math.cos(theta)
    s = math.sin(theta)
    half = 0.5 * d_rho
    n = 0
    acc = 0.0
    for i in range(n_pix):
        if abs(pix_x[i] * c + pix_y[i] * s - rho) <= half:
            acc += pix_p[i]
            n += 1
    return acc / n if n > 0 else 0.0


@njit(cache=True, nogil=True)
def frame_candidates(
    pix_x,
    pix_y,
    pix_p,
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
    seg_min_votes,
    pair_max,
    hw_lines,
    width_known,
    unknown_hw,
    pol_min,
    acc,
    cand,
    seg,
):
    """Windowed Hough of the frame around each tracked line; the associated candidate per line.

    ``cand[l]`` = (θ, ρ, votes, distance, half width); votes = 0 when no candidate passed the
    gate, −1 when the window holds no cluster of ``min_votes`` at all (no evidence). θ is in the representation of ``lines[l]``.

    Strokes: a painted or taped line of some width gives two parallel edges, ON events on one
    and OFF on the other, hence two Hough peaks |Δρ| = 2w apart. Two strong maxima with the same
    θ (within 3 bins) and 2 bins ≤ |Δρ| ≤ ``pair_max`` are paired into one stroke candidate at
    their midpoint, with half width w (0 for an unpaired peak). Associating single edges instead
    would lock each line onto the edge nearest to it (a bias of w that grows as the image scale
    grows during a descent). The window extends ``pair_max`` beyond the ρ gate so that the far
    edge of a stroke is seen; the gate applies to the stroke candidate.

    Once a line is known to be a stroke (its running half width ``hw_lines[l]`` ≥ 1 px), only
    paired candidates of a similar half width (within max(1 px, 35 %)) are associated with it: a
    lone edge is ambiguous by 2w, and the edges of clutter crossing the line (a ball flying
    through the view, a texture edge) are not pairs of this width. This is what lets a line that
    has been pulled off its stroke miss its frames and be reported lost.

    Polarity: the two edges of a moving stroke have opposite polarities (the stroke's leading
    edge brightens, its trailing edge darkens, or the reverse). A peak is pure when the mean
    polarity of its pixels (``pix_p``, within half a ρ bin) is at least ``pol_min`` in magnitude,
    mixed otherwise (the motion reversed within the frame: then both edges are mixed). Two peaks
    pair only when both are pure of opposite polarities or both are mixed: two pure peaks of
    the same polarity are one edge split in two, a pure peak with a mixed one is an edge with
    a tilted chord across the stroke (or clutter), and the pair's width would be wrong.
    ``pol_min`` > 1 disables the test.

    Segments: where line l is known to be a segment (a pattern's stroke, not an edge across the
    whole image), only the pixels whose coordinate along the line lies in ``seg[l]`` = [lo, hi]
    vote (lo ≥ hi: every pixel votes). The rest of the infinite line only adds clutter to its
    Hough bins: under a net the pixels of the strands along the whole image width outvote a
    stroke's edges when the vehicle barely moves (the peak is then wherever the clutter is).
    Along-line coordinates are −x sin θ + y cos θ at the line's own θ. A cluster of the segment
    needs ``seg_min_votes`` (fewer than ``min_votes``: a segment gets a fraction of the votes of
    the whole line, and its clutter that fraction too; with the whole line's threshold a stroke
    seen by few events, in the dark, is not found at all).
    """
    n_lines = lines.shape[0]
    pk_t = np.empty(_MAX_PEAKS)
    pk_p = np.empty(_MAX_PEAKS)
    pk_r = np.empty(_MAX_PEAKS)
    pk_v = np.empty(_MAX_PEAKS)
    pair_th = 3.0 * d_theta + 1e-12
    pair_min = 1.5 * d_rho
    for l in range(n_lines):
        cand[l, 2] = 0.0
        cand[l, 5] = CAND_DIRECT
        cand[l, 6] = 0.0
        wk = width_known[l]
        ambiguous = False
        g_t = gate_theta * (widen if lost[l] else 1.0)
        g_r = gate_rho * (widen if lost[l] else 1.0)
        ht = int(math.ceil(g_t / d_theta))
        hr = int(math.ceil((g_r + pair_max) / d_rho))
        nt = 2 * ht + 1
        nr = 2 * hr + 1
        th_l = lines[l, 0]
        rh_l = lines[l, 1]
        c_l = math.cos(th_l)
        s_l = math.sin(th_l)
        sin_g = math.sin(g_t) + d_theta
        seg_lo = seg[l, 0]
        seg_hi = seg[l, 1]
        seg_on = seg_hi > seg_lo
        for j in range(nt):
            for k in range(nr):
                acc[j, k] = 0
        cos_j = np.empty(nt)
        sin_j = np.empty(nt)
        for j in range(nt):
            a = th_l + (j - ht) * d_theta
            cos_j[j] = math.cos(a)
            sin_j[j] = math.sin(a)
        reach = hr * d_rho + d_rho
        for i in range(n_pix):
            x = pix_x[i]
            y = pix_y[i]
            d = x * c_l + y * s_l - rh_l
            along = -x * s_l + y * c_l
            if abs(d) > reach + abs(along) * sin_g:
                continue
            if seg_on and (along < seg_lo or along > seg_hi):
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
        mv = seg_min_votes if seg_on else min_votes
        if peak < mv:
            cand[l, 2] = NO_STRUCTURE
            continue
        floor_votes = max(mv, (peak + 1) // 2)
        n_pk = 0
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
                if not is_max or n_pk >= _MAX_PEAKS:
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
                pk_t[n_pk] = th_l + (sj / w - ht) * d_theta
                pk_r[n_pk] = rh_l + (sk / w - hr) * d_rho
                pk_v[n_pk] = a
                n_pk += 1
        for m in range(n_pk):
            pk_p[m] = math.nan  # mean polarity of the peak's pixels, computed when needed
        best_d = 1e300
        for m in range(n_pk):
            # the strongest partner edge of peak m (not of the same polarity)
            partner = -1
            for q in range(n_pk):
                if q == m:
                    continue
                dr = abs(pk_r[q] - pk_r[m])
                if abs(pk_t[q] - pk_t[m]) <= pair_th and pair_min <= dr <= pair_max:
                    if pol_min <= 1.0:
                        if pk_p[m] != pk_p[m]:
                            pk_p[m] = _peak_polarity(
                                pix_x, pix_y, pix_p, n_pix, pk_t[m], pk_r[m], d_rho
                            )
                        if pk_p[q] != pk_p[q]:
                            pk_p[q] = _peak_polarity(
                                pix_x, pix_y, pix_p, n_pix, pk_t[q], pk_r[q], d_rho
                            )
                        pure_m = abs(pk_p[m]) >= pol_min
                        pure_q = abs(pk_p[q]) >= pol_min
                        if pure_m != pure_q or (pure_m and pk_p[m] * pk_p[q] > 0.0):
                            continue
                    if partner < 0 or pk_v[q] > pk_v[partner]:
                        partner = q
            kind = CAND_DIRECT
            if partner >= 0:
                th = 0.5 * (pk_t[m] + pk_t[partner])
                rh = 0.5 * (pk_r[m] + pk_r[partner])
                hw = 0.5 * abs(pk_r[m] - pk_r[partner])
                votes = pk_v[m] + pk_v[partner]
            else:
                th = pk_t[m]
                rh = pk_r[m]
                hw = 0.0
                votes = pk_v[m]
                if abs(th - th_l) > g_t or abs(rh - rh_l) > g_r + hw_lines[l]:
                    continue
                if wk == WIDTH_UNKNOWN and not lost[l]:
                    # (a lost line's position is itself in doubt: re-acquired on the peak)
                    # any centre within unknown_hw of the edge is possible: no observation
                    # unless the line is farther than that (then the nearest such centre)
                    off = rh - rh_l
                    if abs(off) <= unknown_hw:
                        ambiguous = True
                        continue
                    rh = rh - unknown_hw if off > 0.0 else rh + unknown_hw
                    kind = CAND_EDGE
                if wk == WIDTH_STROKE:
                    off = rh - rh_l
                    if abs(off) < 0.5 * hw_lines[l]:
                        ambiguous = True
                        continue
                    rh = rh - hw_lines[l] if off > 0.0 else rh + hw_lines[l]
                    hw = hw_lines[l]
                    kind = CAND_EDGE
            if abs(th - th_l) > g_t or abs(rh - rh_l) > g_r:
                continue
            if (
                kind == CAND_DIRECT
                and hw_lines[l] >= 1.0
                and abs(hw - hw_lines[l]) > max(1.0, 0.35 * hw_lines[l])
            ):
                continue
            dist = abs(th - th_l) * scale + abs(rh - rh_l)  # Manhattan Hough distance
            if dist < best_d:
                best_d = dist
                cand[l, 0] = th
                cand[l, 1] = rh
                cand[l, 2] = votes
                cand[l, 3] = dist
                cand[l, 4] = hw
                cand[l, 5] = kind
        if cand[l, 2] <= 0.0:
            if ambiguous:
                cand[l, 2] = AMBIGUOUS
            continue
        # extent along the line of the candidate's pixels (both edges of a stroke)
        c_c = math.cos(cand[l, 0])
        s_c = math.sin(cand[l, 0])
        band = cand[l, 4] + 1.5 * d_rho
        n_in = 0
        s1 = 0.0
        s2 = 0.0
        for i in range(n_pix):
            x = pix_x[i]
            y = pix_y[i]
            if abs(x * c_c + y * s_c - cand[l, 1]) <= band:
                if seg_on:  # (the segment is in the line's own along-line coordinates)
                    a_l = -x * s_l + y * c_l
                    if a_l < seg_lo or a_l > seg_hi:
                        continue
                a = -x * s_c + y * c_c
                n_in += 1
                s1 += a
                s2 += a * a
        if n_in > 1:
            mean = s1 / n_in
            cand[l, 6] = math.sqrt(max(s2 / n_in - mean * mean, 0.0))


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
