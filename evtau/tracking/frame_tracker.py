"""Event-frame line tracker (paper Section III-B), as numba kernels.

The event frame is the image of the last N events of the event-frame stream (a count window, so
faster scenes give more frames). Its Hough transform is taken in a window around each tracked line
(the association gate, widened for lost lines): every pixel of the frame with at least one event
votes once per θ column. The candidates are the local maxima of the window with enough votes,
each represented by the centroid of the votes of its 3 × 3 neighbourhood (the paper's "centroids in
the Hough space"). A tracked line is associated with the candidate at minimum Manhattan Hough
distance |Δθ|·s + |Δρ| among the strong ones (at least half the votes of the window's peak), and a
candidate serves one line only (the nearer one when two tracked lines claim the same cluster).
Beyond the paper, the associated candidate is refitted to the pixels of its edges: a peak is
quantised to its bins.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from evtau.tracking.records import Frames, Peaks, Window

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
def frame_pixels(fr, t_min, undistort, cx, cy):
    """Binary event image of the ring's events (records.Frames) from ``t_min`` on, into
    ``fr.pix_*``: the distinct sensor pixels,
    at their undistorted positions (``undistort``, :func:`evtau.geometry.undistort.kernel_table`;
    empty: the sensor pixel itself), centred, with the polarity of each pixel's first event in
    ``pix_p`` (+1 ON, −1 OFF).

    Returns their count.
    """
    ring_u, ring_v, ring_t, ring_p, image = fr.ring_u, fr.ring_v, fr.ring_t, fr.ring_p, fr.image
    pix_x, pix_y, pix_p = fr.pix_x, fr.pix_y, fr.pix_p
    fill = fr.fcount[1]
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
_FIT_MIN_PIXELS = 8
"""A refitted edge (:func:`_edge_fit`) needs this many pixels in its band."""
_FIT_MIN_ALONG2 = 9.0
"""Their variance along the edge (px², std 3 px) that fixes its angle (less: only ρ is fitted)."""
_FIT_MAX_ACROSS2 = 0.16
"""Their largest variance across the fitted edge (px², std 0.4 px; a rasterised edge: 0.29 px):
more is clutter in the band (a ball's or a strand's edge), and the peak is kept."""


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
def frame_candidates(fr, n_pix, lines, lost, hw_lines, width_known, hp):
    """Windowed Hough of the frame around each tracked line; the associated candidate per line.

    ``fr`` is records.Frames (its first ``n_pix`` frame pixels, the Hough window ``acc``, the
    voting segments ``seg``; the result in ``cand``), ``hp`` records.HoughParams.
    ``cand[l]`` = (θ, ρ, votes, distance, half width, kind, extent); votes = 0 when no candidate
    passed the gate, NO_STRUCTURE when the window holds no cluster of ``min_votes`` at all (no
    evidence), AMBIGUOUS when only a lone edge the line's stroke explains was found. θ is in the
    representation of ``lines[l]``.

    Per line: the window's votes (:func:`_vote`), its peaks (:func:`_peaks`), the peaks paired
    into strokes and gated (:func:`_choose`), the chosen candidate refitted to its edges'
    pixels (:func:`_refine`), and the extent of the chosen candidate's pixels
    along the line (:func:`_extent`).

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
    pk = Peaks(
        np.empty(_MAX_PEAKS), np.empty(_MAX_PEAKS), np.empty(_MAX_PEAKS), np.empty(_MAX_PEAKS)
    )
    cand = fr.cand
    for l in range(lines.shape[0]):
        cand[l, 2] = 0.0
        cand[l, 5] = CAND_DIRECT
        cand[l, 6] = 0.0
        win = _window(lines[l, 0], lines[l, 1], lost[l], fr.seg[l, 0], fr.seg[l, 1], hp)
        _vote(fr, n_pix, win, hp.d_theta, hp.d_rho)
        n_pk = _peaks(fr.acc, win, hp, pk)
        if n_pk < 0:
            cand[l, 2] = NO_STRUCTURE
            continue
        ambiguous, m, q = _choose(
            l, fr, n_pix, win, hw_lines[l], width_known[l], lost[l], hp, pk, n_pk
        )
        if cand[l, 2] <= 0.0:
            if ambiguous:
                cand[l, 2] = AMBIGUOUS
            continue
        _refine(l, fr, n_pix, win, hp, pk, m, q)
        cand[l, 6] = _extent(fr, n_pix, win, cand[l, 0], cand[l, 1], cand[l, 4] + 1.5 * hp.d_rho)


@njit(cache=True, nogil=True, inline="always")
def _window(th_l, rh_l, lost_l, seg_lo, seg_hi, hp):
    """The Hough window around the line (θ, ρ) (records.Window): the gates, widened for a lost
    line, and the ρ bins beyond them that see a stroke's far edge."""
    g_t = hp.gate_theta * (hp.widen if lost_l else 1.0)
    g_r = hp.gate_rho * (hp.widen if lost_l else 1.0)
    ht = int(math.ceil(g_t / hp.d_theta))
    hr = int(math.ceil((g_r + hp.pair_max) / hp.d_rho))
    return Window(
        th_l,
        rh_l,
        math.cos(th_l),
        math.sin(th_l),
        ht,
        hr,
        2 * ht + 1,
        2 * hr + 1,
        g_t,
        g_r,
        math.sin(g_t) + hp.d_theta,
        seg_lo,
        seg_hi,
        seg_hi > seg_lo,
    )


@njit(cache=True, nogil=True, inline="always")
def _vote(fr, n_pix, win, d_theta, d_rho):
    """The window's Hough votes in ``fr.acc``: every frame pixel near the line (on its segment,
    if known) votes once per θ column."""
    acc, pix_x, pix_y = fr.acc, fr.pix_x, fr.pix_y
    nt, nr, ht, hr = win.nt, win.nr, win.ht, win.hr
    for j in range(nt):
        for k in range(nr):
            acc[j, k] = 0
    cos_j = np.empty(nt)
    sin_j = np.empty(nt)
    for j in range(nt):
        a = win.th + (j - ht) * d_theta
        cos_j[j] = math.cos(a)
        sin_j[j] = math.sin(a)
    reach = hr * d_rho + d_rho
    c_l, s_l, rh_l = win.c, win.s, win.rh
    for i in range(n_pix):
        x = pix_x[i]
        y = pix_y[i]
        d = x * c_l + y * s_l - rh_l
        along = -x * s_l + y * c_l
        if abs(d) > reach + abs(along) * win.sin_g:
            continue
        if win.seg_on and (along < win.seg_lo or along > win.seg_hi):
            continue
        for j in range(nt):
            r = (x * cos_j[j] + y * sin_j[j] - rh_l) / d_rho
            k = int(math.floor(r + 0.5)) + hr
            if 0 <= k < nr:
                acc[j, k] += 1


@njit(cache=True, nogil=True, inline="always")
def _peaks(acc, win, hp, pk):
    """The window's strong local maxima, each at the centroid of its 3 × 3 votes, into ``pk``
    (records.Peaks); their number, or −1 when no cluster has enough votes (no structure)."""
    nt, nr = win.nt, win.nr
    peak = 0
    for j in range(nt):
        for k in range(nr):
            if acc[j, k] > peak:
                peak = acc[j, k]
    mv = hp.seg_min_votes if win.seg_on else hp.min_votes
    if peak < mv:
        return -1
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
            pk.theta[n_pk] = win.th + (sj / w - win.ht) * hp.d_theta
            pk.rho[n_pk] = win.rh + (sk / w - win.hr) * hp.d_rho
            pk.votes[n_pk] = a
            n_pk += 1
    for m in range(n_pk):
        pk.polarity[m] = math.nan  # mean polarity of the peak's pixels, computed when needed
    return n_pk


@njit(cache=True, nogil=True, inline="always")
def _partner(m, fr, n_pix, hp, pk, n_pk):
    """The strongest peak that pairs with peak m into a stroke (−1: none): parallel, 2w apart,
    and of opposite pure polarities or both mixed."""
    pk_t, pk_r, pk_v, pk_p = pk.theta, pk.rho, pk.votes, pk.polarity
    pair_th = 3.0 * hp.d_theta + 1e-12
    pair_min = 1.5 * hp.d_rho
    pol_min = hp.pol_min
    partner = -1
    for q in range(n_pk):
        if q == m:
            continue
        dr = abs(pk_r[q] - pk_r[m])
        if abs(pk_t[q] - pk_t[m]) <= pair_th and pair_min <= dr <= hp.pair_max:
            if pol_min <= 1.0:
                if pk_p[m] != pk_p[m]:
                    pk_p[m] = _peak_polarity(
                        fr.pix_x, fr.pix_y, fr.pix_p, n_pix, pk_t[m], pk_r[m], hp.d_rho
                    )
                if pk_p[q] != pk_p[q]:
                    pk_p[q] = _peak_polarity(
                        fr.pix_x, fr.pix_y, fr.pix_p, n_pix, pk_t[q], pk_r[q], hp.d_rho
                    )
                pure_m = abs(pk_p[m]) >= pol_min
                pure_q = abs(pk_p[q]) >= pol_min
                if pure_m != pure_q or (pure_m and pk_p[m] * pk_p[q] > 0.0):
                    continue
            if partner < 0 or pk_v[q] > pk_v[partner]:
                partner = q
    return partner


@njit(cache=True, nogil=True, inline="always")
def _choose(l, fr, n_pix, win, hw_l, wk, lost_l, hp, pk, n_pk):
    """Line l's candidate among the peaks, into ``fr.cand[l]``: each peak paired into a stroke
    or taken as a thin line, or as one edge of the line's stroke; gated; the nearest in the
    Manhattan Hough distance. True when a lone edge was ambiguous (support, no observation)."""
    cand = fr.cand
    th_l, rh_l, g_t, g_r = win.th, win.rh, win.g_t, win.g_r
    pk_t, pk_r, pk_v = pk.theta, pk.rho, pk.votes
    ambiguous = False
    best_d = 1e300
    best_m = -1
    best_q = -1
    for m in range(n_pk):
        partner = _partner(m, fr, n_pix, hp, pk, n_pk)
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
            if abs(th - th_l) > g_t or abs(rh - rh_l) > g_r + hw_l:
                continue
            if wk == WIDTH_UNKNOWN and not lost_l:
                # (a lost line's position is itself in doubt: re-acquired on the peak)
                # any centre within unknown_hw of the edge is possible: no observation
                # unless the line is farther than that (then the nearest such centre)
                off = rh - rh_l
                if abs(off) <= hp.unknown_hw:
                    ambiguous = True
                    continue
                rh = rh - hp.unknown_hw if off > 0.0 else rh + hp.unknown_hw
                kind = CAND_EDGE
            if wk == WIDTH_STROKE:
                off = rh - rh_l
                if abs(off) < 0.5 * hw_l:
                    ambiguous = True
                    continue
                rh = rh - hw_l if off > 0.0 else rh + hw_l
                hw = hw_l
                kind = CAND_EDGE
        if abs(th - th_l) > g_t or abs(rh - rh_l) > g_r:
            continue
        if kind == CAND_DIRECT and hw_l >= 1.0 and abs(hw - hw_l) > max(1.0, 0.35 * hw_l):
            continue
        dist = abs(th - th_l) * hp.scale + abs(rh - rh_l)  # Manhattan Hough distance
        if dist < best_d:
            best_d = dist
            cand[l, 0] = th
            cand[l, 1] = rh
            cand[l, 2] = votes
            cand[l, 3] = dist
            cand[l, 4] = hw
            cand[l, 5] = kind
            best_m = m
            best_q = partner
    return ambiguous, best_m, best_q


@njit(cache=True, nogil=True, inline="always")
def _edge_fit(fr, n_pix, win, th, rh, band, pol):
    """The line fitted (total least squares) to the frame pixels within ``band`` of (θ, ρ) (on
    the line's segment, if known; of polarity ``pol`` only, unless 0), in θ's representation:
    (θ, ρ, ok). Where the pixels do not spread along the line enough to fix its angle, θ stays
    and only ρ is fitted. Not ok: too few pixels, or scattered across the fit like clutter."""
    pix_x, pix_y = fr.pix_x, fr.pix_y
    c = math.cos(th)
    s = math.sin(th)
    n = 0
    sx = sy = sxx = syy = sxy = 0.0
    for i in range(n_pix):
        x = pix_x[i]
        y = pix_y[i]
        if abs(x * c + y * s - rh) > band or fr.pix_p[i] * pol < 0.0:
            continue
        if win.seg_on:
            a_l = -x * win.s + y * win.c
            if a_l < win.seg_lo or a_l > win.seg_hi:
                continue
        n += 1
        sx += x
        sy += y
        sxx += x * x
        syy += y * y
        sxy += x * y
    if n < _FIT_MIN_PIXELS:
        return th, rh, False
    mx = sx / n
    my = sy / n
    cxx = sxx / n - mx * mx
    cyy = syy / n - my * my
    cxy = sxy / n - mx * my
    # spread along the line (θ's own direction)
    along2 = cxx * s * s - 2.0 * cxy * s * c + cyy * c * c
    if along2 < _FIT_MIN_ALONG2:
        across2 = cxx * c * c + 2.0 * cxy * s * c + cyy * s * s
        return th, mx * c + my * s, across2 <= _FIT_MAX_ACROSS2
    # the normal of the pixels' principal axis, in θ's representation (within π/2 of it)
    t_fit = 0.5 * math.atan2(2.0 * cxy, cxx - cyy) + 0.5 * math.pi
    t_fit -= math.pi * math.floor((t_fit - th) / math.pi + 0.5)
    c = math.cos(t_fit)
    s = math.sin(t_fit)
    across2 = cxx * c * c + 2.0 * cxy * s * c + cyy * s * s
    return t_fit, mx * c + my * s, across2 <= _FIT_MAX_ACROSS2


@njit(cache=True, nogil=True, inline="always")
def _edge_refit(fr, n_pix, win, hp, pk, m):
    """Peak m's edge fitted to its pixels within one ρ bin, twice (the second band follows the
    first fit: a peak a bin off in θ holds only the middle of its edge in its band), on the
    pixels of the peak's polarity when it is pure (a crossing ball's or strand's edges are of
    both). (θ, ρ, ok); not ok (the peak stays) when :func:`_edge_fit` is not, or when the fit
    moved more than 4 θ bins or one ρ bin from the peak."""
    th, rh = pk.theta[m], pk.rho[m]
    pol = 0.0
    if hp.pol_min <= 1.0:
        if pk.polarity[m] != pk.polarity[m]:
            pk.polarity[m] = _peak_polarity(fr.pix_x, fr.pix_y, fr.pix_p, n_pix, th, rh, hp.d_rho)
        if abs(pk.polarity[m]) >= hp.pol_min:
            pol = 1.0 if pk.polarity[m] > 0.0 else -1.0
    t1, r1 = th, rh
    for _ in range(2):
        t1, r1, ok = _edge_fit(fr, n_pix, win, t1, r1, hp.d_rho, pol)
        if not ok or abs(t1 - th) > 4.0 * hp.d_theta or abs(r1 - rh) > hp.d_rho:
            return th, rh, False
    return t1, r1, True


@njit(cache=True, nogil=True, inline="always")
def _refine(l, fr, n_pix, win, hp, pk, m, q):
    """Line l's candidate, built from peak m (and its stroke partner q ≥ 0), refitted to the
    pixels of its edges (:func:`_edge_refit`); where an edge's fit is not taken, the peaks'
    candidate stays. A Hough peak is quantised to its bins, even at the centroid of its 3 × 3
    votes: a stroke tilted between the θ bins came out 0.2–0.75° off, and hovering, a lone
    edge's peak a bin off walked its line, each frame's window centred on the last estimate
    (issue 19 item 7)."""
    cand = fr.cand
    t1, r1, ok1 = _edge_refit(fr, n_pix, win, hp, pk, m)
    if not ok1:
        return
    if q < 0:  # one edge (a thin line, or one edge of the stroke shifted by its half width)
        cand[l, 0] += t1 - pk.theta[m]
        cand[l, 1] += r1 - pk.rho[m]
        return
    t2, r2, ok2 = _edge_refit(fr, n_pix, win, hp, pk, q)
    if not ok2:
        return
    cand[l, 0] = 0.5 * (t1 + t2)
    cand[l, 1] = 0.5 * (r1 + r2)
    cand[l, 4] = 0.5 * abs(r1 - r2)


@njit(cache=True, nogil=True, inline="always")
def _extent(fr, n_pix, win, th, rh, band):
    """The spread (std, px) along the line (θ, ρ) of the frame pixels within ``band`` of it (both
    edges of a stroke; on the line's segment, if known): the candidate's extent."""
    pix_x, pix_y = fr.pix_x, fr.pix_y
    c_c = math.cos(th)
    s_c = math.sin(th)
    n_in = 0
    s1 = 0.0
    s2 = 0.0
    for i in range(n_pix):
        x = pix_x[i]
        y = pix_y[i]
        if abs(x * c_c + y * s_c - rh) <= band:
            if win.seg_on:  # (the segment is in the line's own along-line coordinates)
                a_l = -x * win.s + y * win.c
                if a_l < win.seg_lo or a_l > win.seg_hi:
                    continue
            a = -x * s_c + y * c_c
            n_in += 1
            s1 += a
            s2 += a * a
    if n_in > 1:
        mean = s1 / n_in
        return math.sqrt(max(s2 / n_in - mean * mean, 0.0))
    return 0.0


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
