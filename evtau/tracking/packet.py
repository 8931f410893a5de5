"""The per-packet kernel: split labels → Algorithm 1 + EKF prediction / event frame + EKF update.

One call processes a whole packet in stream order, so the event-by-event predictions and the
event-frame updates interleave as they would event by event (paper Section III: "The line
estimations from the event-by-event processing are used in the EKF Prediction stage and, those
from the event-frame processing are used in the Update stage").

The consistency gate of Algorithm 1 is evaluated against the fused (EKF) line, the tracker's best
belief of (θl, ρl): that way the event-frame corrections also steer which events the
event-by-event tracker accepts. The EKF prediction uses the motion of the event-by-event line
(see :mod:`evtau.tracking.ekf`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from evtau.tracking import ekf as _ekf
from evtau.tracking import event_tracker as _event_tracker
from evtau.tracking import frame_tracker as _frame_tracker
from evtau.tracking import layout as _layout
from evtau.tracking import params as _params
from evtau.tracking._numba_cache import drop_stale_cache
from evtau.tracking.ekf import ekf_update, innovation, innovation_distance2
from evtau.tracking.event_tracker import (
    _MIN_PER_POLARITY,
    ACCEPTED,
    NO_LINE,
    SEVERAL_LINES,
    age_line,
    assign_event,
    buffer_moments,
    consistent_line,
    fit_buffer,
)
from evtau.tracking.frame_tracker import (
    AMBIGUOUS,
    CAND_DIRECT,
    CAND_EDGE,
    WIDTH_STROKE,
    WIDTH_THIN,
    WIDTH_UNKNOWN,
    frame_candidates,
    frame_pixels,
    resolve_shared,
)
from evtau.tracking.layout import Param
from evtau.tracking.records import (
    EventLimits,
    FitLimits,
    HoughParams,
    RateLimits,
    Scratch,
)

# process_packet inlines the kernels of these modules: drop its cache when they change
# (and its parameters' slots, numba constants: when params.py or layout.py change the layout)
drop_stale_cache(
    __file__,
    _ekf.__file__,
    _event_tracker.__file__,
    _frame_tracker.__file__,
    _layout.__file__,
    _params.__file__,
)

__all__ = ["N_COUNTERS", "process_packet"]

# the parameters: prm[Param.<slot>], the layout generated from params.py (layout.py)

# counters (per packet)
C_PRED, C_UPD, C_MULTI, C_NONE, C_SPUR, C_FRAMES, C_REACQ, C_EVENT, C_FRAME_EV = range(9)
N_COUNTERS = 9

# per-line integer health columns
H_LAST_T, H_ACCEPTED, H_LAST_UPDATE_T, H_UPDATES, H_PACKET_ACCEPTED, H_LOST_COUNT = range(6)
H_MISSES = 6  # consecutive event frames without an association
H_PAIRS = 7  # paired-stroke observations (the stroke's width is known from them)
H_SINGLES = 8  # frames with lone-edge support only while the width was unknown
H_LOST_WHY = 9  # why the line was last lost (LOST_*)
H_THIN = 10  # renewed buffers B_l in a row whose ON and OFF edges coincided (a thin line)
H_THIN_READ = 11  # H_ACCEPTED when B_l was last read for that
H_FIT_N = 12  # |B_l| at its last defined fit
N_HEALTH = 13
# per-line float health columns: support rate (Hz), tracked time (µs), age of newest event (µs),
# silence while the scene moves (µs), running extent of its frame candidates (px), the last
# confirmed line (θ, ρ) (the anchor a lost line returns to)
F_SUPPORT, F_TRACKED_US, F_AGE_US, F_SILENT_US, F_EXTENT, F_GOOD_TH, F_GOOD_RH = range(7)
# rate-limited reference of the event-by-event increments (θ rad, ρ px), the time it last moved
# (µs), the motion requested beyond it (Hough px, decaying) and the time of that value (µs)
F_BUD_TH, F_BUD_RH, F_BUD_T, F_EXCESS, F_EXCESS_T = 7, 8, 9, 10, 11
F_THETA0 = 12  # θ of the line at the start (the rigid-pattern reference)
F_RHO0 = 13  # ρ of the line at the start
F_SCALE = 14  # the pattern's scale since the start, last fitted from ≥ 3 tracked lines
# the line's segment at the start (x1, y1, x2, y2, centred px; NaN: not a known segment)
F_SEG = 15
# the rest of the pattern's similarity since the start, with F_SCALE: turn φ (rad), shift (px),
# as fitted at the last event frame (NaN when fewer than three lines determined it)
F_PHI, F_TX, F_TY = 19, 20, 21
F_RESID2 = 22  # the line's usual variance across it in B_l (px², NaN: not seen yet)
F_RESID_US = 23  # stream time over which it was measured (µs)
N_FHEALTH = 24

# reasons of a loss (H_LOST_WHY)
LOST_NONE, LOST_MISSES, LOST_SILENT, LOST_COVARIANCE, LOST_MOTION, LOST_RIGID = 0, 1, 2, 3, 4, 5


# cos/sin of the gate are refreshed when θ moved more than this (0.02 px at 200 px)
_RECACHE = 1e-4


@njit(cache=True, nogil=True, inline="always")
def _cache_line(l, x, theta_t, cos_t, sin_t, rho_t):
    theta_t[l] = x[l, 0]
    cos_t[l] = math.cos(x[l, 0])
    sin_t[l] = math.sin(x[l, 0])
    rho_t[l] = x[l, 1]


@njit(cache=True, nogil=True, inline="always")
def _width_known(l, health, hw, thin_frames, thin_evidence):
    if health[l, H_PAIRS] > 0:
        return WIDTH_STROKE if hw[l] >= 1.0 else WIDTH_THIN
    if health[l, H_THIN] >= thin_evidence or health[l, H_SINGLES] >= thin_frames:
        return WIDTH_THIN
    return WIDTH_UNKNOWN


@njit(cache=True, nogil=True, inline="always")
def _edge_separation(sums_l, cos_l, sin_l):
    """(ρ_ON − ρ_OFF, pooled within-polarity ρ std) of B_l across the line, or (NaN, NaN).

    A painted stroke puts its ON and OFF events on its two edges, 2w apart; a thin line (or a
    step edge moving both ways) puts them on the same edge. Defined when B_l holds at least
    ``_MIN_PER_POLARITY`` events of each polarity.
    """
    n = sums_l[0]
    n0 = sums_l[6]
    n1 = n - n0
    if n0 < _MIN_PER_POLARITY or n1 < _MIN_PER_POLARITY:
        return math.nan, math.nan
    c2 = cos_l * cos_l
    cs2 = 2.0 * cos_l * sin_l
    s2 = sin_l * sin_l
    # Σρ and Σρ² per polarity (ρ = u cos θ + v sin θ in sensor pixels: only differences count)
    r0 = cos_l * sums_l[7] + sin_l * sums_l[8]
    q0 = c2 * sums_l[9] + cs2 * sums_l[10] + s2 * sums_l[11]
    r1 = cos_l * (sums_l[1] - sums_l[7]) + sin_l * (sums_l[2] - sums_l[8])
    q1 = (
        c2 * (sums_l[3] - sums_l[9])
        + cs2 * (sums_l[4] - sums_l[10])
        + s2 * (sums_l[5] - sums_l[11])
    )
    f0 = float(n0)
    f1 = float(n1)
    scatter = (q0 - r0 * r0 / f0) + (q1 - r1 * r1 / f1)
    return r1 / f1 - r0 / f0, math.sqrt(max(scatter, 0.0) / float(n))


@njit(cache=True, nogil=True, inline="always")
def _declare_lost(l, why, x, P, lost, health, fhealth, rmin_th, rmin_rh):
    """Mark line l lost and return it to its last confirmed position (the anchor).

    The events or frames that made a line lost (a ball's rim it followed, a texture it slid onto)
    must not keep carrying it: it waits at the anchor for an event frame to re-acquire it.
    """
    lost[l] = 1
    health[l, H_LOST_COUNT] += 1
    health[l, H_LOST_WHY] = why
    d = fhealth[l, F_GOOD_TH] - x[l, 0]
    n = math.floor((d + 0.5 * math.pi) / math.pi)
    x[l, 0] = fhealth[l, F_GOOD_TH] - n * math.pi
    x[l, 1] = fhealth[l, F_GOOD_RH] if (int(n) % 2) == 0 else -fhealth[l, F_GOOD_RH]
    P[l, 0, 0] = max(P[l, 0, 0], 4.0 * rmin_th)
    P[l, 1, 1] = max(P[l, 1, 1], 4.0 * rmin_rh)
    fhealth[l, F_BUD_TH] = x[l, 0]
    fhealth[l, F_BUD_RH] = x[l, 1]


@njit(cache=True, nogil=True, inline="always")
def _other_lines(l, x, lost, fhealth):
    """The tracked lines other than l, each in the branch of (θ, ρ) ≡ (θ + π, −ρ) next to its
    start, with their starts: (θ (m,), ρ (m,), θ0 (m,), ρ0 (m,), m) in the first m entries."""
    n = x.shape[0]
    th_a = np.empty(n)
    rh_a = np.empty(n)
    th0 = np.empty(n)
    rh0 = np.empty(n)
    m = 0
    for k in range(n):
        if k == l or lost[k]:
            continue
        j = math.floor((x[k, 0] - fhealth[k, F_THETA0]) / math.pi + 0.5)
        th_a[m] = x[k, 0] - j * math.pi
        rh_a[m] = x[k, 1] if (int(j) % 2) == 0 else -x[k, 1]
        th0[m] = fhealth[k, F_THETA0]
        rh0[m] = fhealth[k, F_RHO0]
        m += 1
    return th_a, rh_a, th0, rh0, m


@njit(cache=True, nogil=True)
def rigid_disagreement(l, theta, x, lost, fhealth):
    """How far θ of line l turned from the turn of the other tracked lines (rad), or NaN.

    The tracked lines of one pattern are rigid: seen by a camera above it, they all turn by the
    vehicle's yaw (their θ differ from their starting θ by the same amount, up to the small
    perspective of a tilt). ``theta`` (a candidate, or the line's own state) turned by
    θ − θ0_l; the pattern turned by the median of θ_k − θ0_k over the other tracked lines k
    (defined with at least two: one other line could itself be the wrong one). Turns are taken
    modulo π (the line ≡ its flip).
    """
    th_a, _, th0, _, m = _other_lines(l, x, lost, fhealth)
    if m < 2:
        return math.nan
    med = np.median(th_a[:m] - th0[:m])
    d = theta - fhealth[l, F_THETA0] - med
    return abs(d - math.pi * math.floor(d / math.pi + 0.5))


@njit(cache=True, nogil=True, inline="always")
def _det3(a):
    return (
        a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
        - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
        + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
    )


@njit(cache=True, nogil=True)
def _similarity(th_a, rh_a, rh0, m):
    """Least-squares (s, tx, ty) of rh_a = s ρ0 + tx cos θ + ty sin θ over m ≥ 3 lines, and ok."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for k in range(m):
        r = (rh0[k], math.cos(th_a[k]), math.sin(th_a[k]))
        for i in range(3):
            b[i] += r[i] * rh_a[k]
            for j in range(3):
                a[i, j] += r[i] * r[j]
    det = _det3(a)
    scale = a[0, 0] * a[1, 1] * a[2, 2]
    sol = np.full(3, math.nan)
    if not (abs(det) > 1e-6 * scale) or scale <= 0.0:
        return sol, False
    for c in range(3):  # Cramer's rule (3 × 3; numba's solve needs scipy)
        col = a[:, c].copy()
        a[:, c] = b
        sol[c] = _det3(a) / det
        a[:, c] = col
    return sol, 0.5 < sol[0] < 2.0


@njit(cache=True, nogil=True)
def pattern_similarity(x, lost, fhealth):
    """The similarity that carries the pattern from its start to now: (φ, s, tx, ty, ok).

    φ the median turn of the tracked lines, (s, tx, ty) their least-squares fit (see
    :func:`pattern_line`); a point p0 of the start is at s R(φ) p0 + t now. ok is False unless
    at least three non-parallel lines are tracked.
    """
    th_a, rh_a, th0, rh0, m = _other_lines(-1, x, lost, fhealth)
    if m < 3:
        return math.nan, math.nan, math.nan, math.nan, False
    sol, ok = _similarity(th_a, rh_a, rh0, m)
    if not ok:
        return math.nan, math.nan, math.nan, math.nan, False
    return np.median(th_a[:m] - th0[:m]), sol[0], sol[1], sol[2], True


@njit(cache=True, nogil=True)
def carried_segment(fhealth, l):
    """Where line l's segment at the start (``F_SEG``) is now: (x1, y1, x2, y2), centred px,
    carried by the pattern's similarity (``F_SCALE``, ``F_PHI``, ``F_TX``, ``F_TY``); NaN for a
    line without a known segment or while the similarity is not determined."""
    s = fhealth[l, F_SCALE]
    cp = math.cos(fhealth[l, F_PHI])
    sp = math.sin(fhealth[l, F_PHI])
    x1, y1 = fhealth[l, F_SEG], fhealth[l, F_SEG + 1]
    x2, y2 = fhealth[l, F_SEG + 2], fhealth[l, F_SEG + 3]
    tx, ty = fhealth[l, F_TX], fhealth[l, F_TY]
    return (
        s * (cp * x1 - sp * y1) + tx,
        s * (sp * x1 + cp * y1) + ty,
        s * (cp * x2 - sp * y2) + tx,
        s * (sp * x2 + cp * y2) + ty,
    )


@njit(cache=True, nogil=True)
def segment_intervals(x, fhealth, margin, seg):
    """Where each line's segment is now, along the line: ``seg[l]`` = [lo, hi] (px).

    The segment of line l, where the pattern carried it (:func:`carried_segment`), widened by
    ``margin`` at both ends (perspective, the fit's error); lo = hi = 0 (every pixel votes) for a
    line without a known segment, with ``margin`` ≤ 0, or while the similarity is not determined
    (``F_PHI`` NaN).
    """
    n = x.shape[0]
    for l in range(n):
        seg[l, 0] = 0.0
        seg[l, 1] = 0.0
        x1, y1, x2, y2 = carried_segment(fhealth, l)
        if not (margin > 0.0) or not (x1 == x1 and x2 == x2):
            continue
        c = math.cos(x[l, 0])
        sn = math.sin(x[l, 0])
        a1 = -x1 * sn + y1 * c
        a2 = -x2 * sn + y2 * c
        seg[l, 0] = min(a1, a2) - margin
        seg[l, 1] = max(a1, a2) + margin


_MIN_SIN_TWO_LINES = math.sin(math.radians(30.0))


@njit(cache=True, nogil=True)
def pattern_line(l, x, lost, fhealth):
    """Where the rigid pattern puts line l now, from the other tracked lines: (θ, ρ, ok).

    Seen from a camera above it, the pattern moves in the image by a similarity (the vehicle's
    yaw φ, its height as a scale s, its horizontal motion as a shift t), up to the small
    perspective of a tilt. A line (θ0, ρ0) at the start is then at θ = θ0 + φ,
    ρ = s ρ0 + t · (cos θ, sin θ). φ is the median turn of the other tracked lines (as in
    :func:`rigid_disagreement`); (s, t) their least-squares fit, which needs at least three of
    them with normals not all parallel. With two (two lines of four lost at once, in clutter)
    s is the last one fitted from three (``F_SCALE``: the height changes little while lines are
    lost) and t is solved from the two, if they cross at 30° or more. ``ok`` is False when the
    other lines do not determine it.
    """
    th_a, rh_a, th0, rh0, m = _other_lines(l, x, lost, fhealth)
    if m < 2:
        return math.nan, math.nan, False
    phi = np.median(th_a[:m] - th0[:m])
    th = fhealth[l, F_THETA0] + phi
    if m >= 3:
        sol, ok = _similarity(th_a, rh_a, rh0, m)
        if not ok:
            return math.nan, math.nan, False
        s, tx, ty = sol[0], sol[1], sol[2]
    else:
        s = fhealth[l, F_SCALE]
        c0, s0 = math.cos(th_a[0]), math.sin(th_a[0])
        c1, s1 = math.cos(th_a[1]), math.sin(th_a[1])
        det = c0 * s1 - s0 * c1
        if not (s == s) or abs(det) < _MIN_SIN_TWO_LINES:
            return math.nan, math.nan, False
        r0 = rh_a[0] - s * rh0[0]
        r1 = rh_a[1] - s * rh0[1]
        tx = (r0 * s1 - s0 * r1) / det
        ty = (c0 * r1 - r0 * c1) / det
    rh = s * fhealth[l, F_RHO0] + tx * math.cos(th) + ty * math.sin(th)
    return th, rh, True


@njit(cache=True, nogil=True)
def _held_by_pattern(l, x, lost, fhealth, gate_rho, gate_theta):
    """Whether the other tracked lines put line l where it is (within the pattern gate).

    A line the event frames miss for a few frames in a row, in clutter that buries its edges
    (a net's strands), has not necessarily gone anywhere: while B_l still holds events of it
    (at least min_fit_events of the last aging_ms; the caller checks) and the rest of its rigid
    pattern puts it where it is (ρ within the pattern gate, θ within the rigid tolerance), it
    stays tracked. The misses keep counting: once it disagrees, it is lost at the next miss. A
    line whose B_l emptied is lost on its misses as before (then it rides with the pattern).
    False when the pattern check is disabled (pattern_gate_px or rigid_tolerance_deg 0) or the
    other lines do not determine it.
    """
    if gate_theta <= 0.0 or gate_rho <= 0.0:
        return False
    pth, prh, ok = pattern_line(l, x, lost, fhealth)
    if not ok:
        return False
    d_th, d_rh = innovation(x[l, 0], x[l, 1], pth, prh)
    return abs(d_rh) <= gate_rho and abs(d_th) <= gate_theta


@njit(cache=True, nogil=True, inline="always")
def _lose(l, why, ln, prm):
    _declare_lost(
        l, why, ln.x, ln.P, ln.lost, ln.health, ln.fhealth, prm[Param.RMINTH], prm[Param.RMINRH]
    )


@njit(cache=True, nogil=True, inline="always")
def _recache(l, ln, sc):
    _cache_line(l, ln.x, sc.theta, ln.cos, ln.sin, sc.rho)


@njit(cache=True, nogil=True)
def process_packet(t, u, v, pol, labels, undistort, prm, ln, a1, fr, counters, t_prev, tau_us):
    """Process one packet in place; returns the timestamp of the last event (−1 if none).

    Events labelled 1 go through Algorithm 1 and the EKF prediction (the loop below: Section
    III-A, and the EKF of Section III's opening), those labelled 2 into the event-frame ring,
    which makes a frame every so many events (:func:`frame_step`: candidates, association, the
    EKF update, Section III-B); the packet ends with the lines' loss and health bookkeeping
    (:func:`_packet_end`).

    The state comes as records: records.Lines ``ln``, records.Algorithm1 ``a1``, records.Frames
    ``fr``. The frame step and the packet's start and end (:func:`_packet_start`,
    :func:`_packet_end`) take them whole; the event step, this loop, reads their arrays through
    locals taken out once per packet. A record's array field costs a reference count (an atomic
    increment and decrement) each time it is read, and the event step read through records, or
    moved into a function of its own (inlined or not), ran at 330–560 ns/event where this loop
    runs at 220–260 (`evtau bench tracker`'s 4-line scene, numba 0.68, 2026-12-25, one run
    each side by side). Taking the records here instead of the 43 loose arrays it took before
    cost nothing measurable (255 / 254 / 252 against 257 / 254 / 255 ns/event, three pairs).

    ``ln.hw`` (N,) is each line's stroke half width (px), estimated from the paired edges of the
    event frames (:func:`frame_candidates`); the consistency gate of line l is
    ``consistency_px + hw[l]`` so that Algorithm 1 takes the events of both edges of a stroke
    and its line sits on the stroke's centre, not on one edge. ``t_prev`` is the stream time
    before the packet (for the health bookkeeping of ``ln.fhealth``), ``tau_us`` the time
    constant of the support-rate average.
    """
    sc, lim = _packet_start(prm, ln)
    fit, rate = lim.fit, lim.rate
    margin, near, spacing, reach = lim.assoc
    q_th, q_rh, rmin_th, rmin_rh = lim.ekf
    buffer_size, aging = lim.buffer_size, lim.aging
    # the event step's arrays, out of their records once per packet (see above)
    x, P, Qacc, cos_t, sin_t = ln.x, ln.P, ln.Qacc, ln.cos, ln.sin
    lost, health, fhealth = ln.lost, ln.health, ln.fhealth
    proto_u, proto_v, proto_t = a1.proto_u, a1.proto_v, a1.proto_t
    buf_u, buf_v, buf_t, buf_p = a1.buf_u, a1.buf_v, a1.buf_t, a1.buf_p
    head, count = a1.head, a1.count
    sums, eline, evalid = a1.sums, a1.eline, a1.evalid
    ring_u, ring_v, ring_t, ring_p, fcount = fr.ring_u, fr.ring_v, fr.ring_t, fr.ring_p, fr.fcount
    gates, theta_t, rho_t, resid2 = sc.gates, sc.theta, sc.rho, sc.resid2
    has_lens = undistort.shape[0] > 0
    width = fr.image.shape[1]
    t_last = -1
    for i in range(t.shape[0]):
        lab = labels[i]
        if lab == 0:
            continue
        ti = t[i]
        t_last = ti
        xi = np.int64(u[i])
        yi = np.int64(v[i])
        if lab != 1:  # the event frame (Section III-B)
            if frame_due(xi, yi, ti, pol[i], prm, ring_u, ring_v, ring_t, ring_p, fcount, counters):
                frame_step(ti, prm, ln, a1, fr, sc, counters, undistort)
            continue
        # --- Algorithm 1 (Section III-A) ----------------------------------------------------
        if has_lens:  # the sensor pixel's undistorted position (evtau.geometry.undistort)
            k = yi * width + xi
            ui = np.float64(undistort[k, 0])
            vi = np.float64(undistort[k, 1])
        else:
            ui = np.float64(xi)
            vi = np.float64(yi)
        counters[C_EVENT] += 1
        l = consistent_line(ui - fit.cx, vi - fit.cy, cos_t, sin_t, rho_t, gates, margin)
        if l == NO_LINE:
            counters[C_NONE] += 1
            continue
        if l == SEVERAL_LINES:  # line intersections: discarded
            counters[C_MULTI] += 1
            continue
        res = assign_event(
            l, ui, vi, ti, pol[i], near, spacing, reach, buffer_size, ti - aging,
            proto_u, proto_v, proto_t, buf_u, buf_v, buf_t, buf_p, head, count, sums,
        )  # fmt: skip
        if res != ACCEPTED:
            counters[C_SPUR] += 1
            continue
        health[l, H_LAST_T] = ti
        health[l, H_ACCEPTED] += 1
        health[l, H_PACKET_ACCEPTED] += 1
        dth, drh = _centroid_step(l, fit, x[l, 0], sums, eline, evalid, health, resid2[l])
        if lost[l]:
            # a lost line holds its last estimate until an event frame re-acquires it there
            # (the events that made it lost must not carry it away)
            continue
        dth, drh, ok = _rate_limit(l, ti, dth, drh, rate, x, fhealth)
        if not ok:
            _declare_lost(l, LOST_MOTION, x, P, lost, health, fhealth, rmin_th, rmin_rh)
            fhealth[l, F_BUD_TH] = x[l, 0]
            fhealth[l, F_BUD_RH] = x[l, 1]
            _cache_line(l, x, theta_t, cos_t, sin_t, rho_t)
            continue
        # --- ekfPrediction(l) (Section III, the EKF; ekf.ekf_predict, inlined) ---------------
        x[l, 0] += dth
        x[l, 1] += drh
        P[l, 0, 0] += q_th
        P[l, 1, 1] += q_rh
        Qacc[l, 0] += q_th
        Qacc[l, 1] += q_rh
        rho_t[l] = x[l, 1]
        if abs(x[l, 0] - theta_t[l]) > _RECACHE:
            _cache_line(l, x, theta_t, cos_t, sin_t, rho_t)
        counters[C_PRED] += 1
    if t_last >= 0:
        _packet_end(t_last, t_prev, tau_us, prm, ln, a1, sc)
    return t_last


# ------------------------------------------------------------ the event step (III-A, the EKF)


@njit(cache=True, nogil=True)
def _packet_start(prm, ln):
    """The packet's scratch (records.Scratch: each line's consistency gate, cached θ and ρ, B_l's
    residual gate) and the event step's limits (records.EventLimits), read once per packet."""
    n_lines = ln.x.shape[0]
    # per line: stroke width knowledge (WIDTH_*), a lost line placed by its pattern this frame
    sc = Scratch(
        np.empty(n_lines),
        np.empty(n_lines),
        np.empty(n_lines),
        np.empty(n_lines, np.int64),
        np.zeros(n_lines, np.int8),
        np.empty(n_lines),
    )
    for l in range(n_lines):
        sc.gates[l] = prm[Param.GATE] + ln.hw[l]
        _recache(l, ln, sc)
        ln.health[l, H_PACKET_ACCEPTED] = 0
        sc.resid2[l] = _residual_gate(l, prm, ln.fhealth)
    aging = int(prm[Param.AGING])
    fit = FitLimits(
        prm[Param.CX],
        prm[Param.CY],
        prm[Param.SPREAD2],
        int(prm[Param.MINFIT]),
        prm[Param.MAXRESID] * prm[Param.MAXRESID],
        prm[Param.MAXSTEP],
        prm[Param.MAXSTEPRH],
    )
    rate = RateLimits(
        prm[Param.RATETH],
        prm[Param.RATERH],
        prm[Param.SLACKTH],
        prm[Param.SLACKRH],
        prm[Param.SCALE],
        prm[Param.EXCESS],
        aging,
    )
    assoc = (prm[Param.MARGIN], prm[Param.NEAR], prm[Param.SPACING], prm[Param.REACH])
    ekf = (prm[Param.QTH], prm[Param.QRH], prm[Param.RMINTH], prm[Param.RMINRH])
    return sc, EventLimits(fit, rate, assoc, int(prm[Param.BUFSIZE]), aging, ekf)


@njit(cache=True, nogil=True)
def _packet_end(t_last, t_prev, tau_us, prm, ln, a1, sc):
    """The end of a packet: B_l aged to its last event (Section III-A), the losses (ours: the
    paper does not say when a line is lost), the support rates and B_l's usual scatter."""
    lost, health, fhealth = ln.lost, ln.health, ln.fhealth
    _age_lines(
        t_last - int(prm[Param.AGING]),
        a1.proto_t,
        a1.buf_u,
        a1.buf_v,
        a1.buf_t,
        a1.buf_p,
        a1.head,
        a1.count,
        a1.sums,
        a1.evalid,
    )
    dt_s = float(max(t_last - t_prev, 0))
    _check_losses(dt_s, prm, ln.x, ln.P, lost, health, fhealth, sc.theta, ln.cos, ln.sin, sc.rho)
    _line_health(t_last, t_prev, tau_us, lost, health, fhealth)
    _line_scatter(dt_s, prm, lost, a1.sums, fhealth)


@njit(cache=True, nogil=True, inline="always")
def _centroid_step(l, fit, theta_ref, sums, eline, evalid, health, resid2):
    """The motion (dθ, dρ) of B_l's Hough centroid since its last fit (0 when it re-anchored);
    ``fit`` is records.FitLimits, ``resid2`` the line's own residual gate (:func:`_residual_gate`).

    updateHoughSpace(e) happened in assign_event (the sums); its centroid: B_l must be line-like
    across the line: its scatter within each edge (both polarities) or within its one polarity at
    most max_resid — a stroke's two edges pooled, or an edge and the leak events inside the
    stroke, are not one line."""
    th, rh, ok = fit_buffer(
        sums[l],
        fit.cx,
        fit.cy,
        theta_ref,
        fit.min_spread2,
        fit.min_fit,
        fit.max_resid2,
        resid2,
    )
    dth = 0.0
    drh = 0.0
    # a jump of the centroid is a re-anchoring (B_l's composition changed: a prototype replaced,
    # an edge's polarity class filled up), not a motion of the line; so is any change after B_l
    # shrank since its last fit: aging removed several entries at once (a slow or still camera),
    # and the fit of the survivors differs from the last one by their sampling noise (0.3–0.7°
    # for 10 events), not by a motion
    n_now = sums[l, 0]
    if (
        ok
        and evalid[l]
        and n_now >= health[l, H_FIT_N]
        and abs(th - eline[l, 0]) <= fit.max_step
        and abs(rh - eline[l, 1]) <= fit.max_step_rh
    ):
        dth = th - eline[l, 0]
        drh = rh - eline[l, 1]
    if ok:
        eline[l, 0] = th
        eline[l, 1] = rh
        health[l, H_FIT_N] = n_now
    evalid[l] = 1 if ok else 0
    return dth, drh


@njit(cache=True, nogil=True, inline="always")
def _rate_limit(l, ti, dth, drh, lim, x, fhealth):
    """(dθ, dρ, ok): Algorithm 1's increment as far as a rate-limited reference allows (``lim``:
    records.RateLimits).

    The fused line follows the increments only as far as a reference that moves at most rate ×
    time allows (± slack). A pattern line seen from a vehicle turns and shifts at bounded rates;
    B_l swamped by clutter (a ball's rim, a texture) turns and slides faster. Zero-mean jitter
    of the fit stays inside the slack; the clamped line keeps the consistency gate where the
    line plausibly is, and motion requested beyond the limit (decaying over aging_ms) is
    evidence against the line: past `excess_max` it is to be lost (ok False)."""
    rate_th = lim.rate_th
    rate_rh = lim.rate_rh
    slack_th = lim.slack_th
    slack_rh = lim.slack_rh
    el = float(ti) - fhealth[l, F_BUD_T] if fhealth[l, F_BUD_T] >= 0.0 else 0.0
    fhealth[l, F_BUD_T] = float(ti)
    over = 0.0
    nth = x[l, 0] + dth
    nrh = x[l, 1] + drh
    r_th = fhealth[l, F_BUD_TH]
    r_rh = fhealth[l, F_BUD_RH]
    r_th += max(-rate_th * el * 1e-6, min(rate_th * el * 1e-6, nth - r_th))
    r_rh += max(-rate_rh * el * 1e-6, min(rate_rh * el * 1e-6, nrh - r_rh))
    fhealth[l, F_BUD_TH] = r_th
    fhealth[l, F_BUD_RH] = r_rh
    if abs(nth - r_th) > slack_th:
        c_th = r_th + math.copysign(slack_th, nth - r_th)
        over += abs(nth - c_th) * lim.scale
        dth = c_th - x[l, 0]
    if abs(nrh - r_rh) > slack_rh:
        c_rh = r_rh + math.copysign(slack_rh, nrh - r_rh)
        over += abs(nrh - c_rh)
        drh = c_rh - x[l, 1]
    if over > 0.0:
        # the excess decays with stream time: brought up to date only when it grows (rare on a
        # tracked line), not once per accepted event
        aging = lim.aging
        decay = math.exp((fhealth[l, F_EXCESS_T] - ti) / aging) if aging > 0 else 0.0
        fhealth[l, F_EXCESS] = fhealth[l, F_EXCESS] * decay + over
        fhealth[l, F_EXCESS_T] = float(ti)
        if fhealth[l, F_EXCESS] > lim.excess_max:
            return dth, drh, False
    return dth, drh, True


_SCATTER_WINDOWS = 10.0
"""The line's usual scatter across it is averaged over this many aging windows."""


@njit(cache=True, nogil=True, inline="always")
def _residual_gate(l, prm, fhealth):
    """Line l's gate on B_l's variance across the line (px²): RESIDFACTOR² times its usual
    variance (:func:`_line_scatter`), at least MINRESID; inf until that was measured over a
    whole averaging window (until then only max_fit_residual_px holds). Hovering, a line's B_l
    is tight (0.2 px std on the landing pad), and events off it within the fixed 1 px gate
    turned the line by 2–5° (issue 19 item 7); a line whose events scatter more (a wide or
    blurred edge, noise) keeps a wider gate."""
    usual = fhealth[l, F_RESID2]
    if math.isnan(usual) or fhealth[l, F_RESID_US] < _SCATTER_WINDOWS * prm[Param.AGING]:
        return math.inf
    f = prm[Param.RESIDFACTOR]
    return max(prm[Param.MINRESID], f * f * usual)


@njit(cache=True, nogil=True)
def _line_scatter(dt_us, prm, lost, sums, fhealth):
    """Each tracked line's usual variance across it (px²): B_l's at the packet's end, taken
    only as a fit could take it (full enough, spread along the line, within
    max_fit_residual_px); the mean over the first ``_SCATTER_WINDOWS`` × aging_ms of such
    samples, then a low-pass of that time constant."""
    window = _SCATTER_WINDOWS * prm[Param.AGING]
    mx2 = prm[Param.MAXRESID] * prm[Param.MAXRESID]
    for l in range(lost.shape[0]):
        if lost[l]:
            continue
        ok, lam1, lam2, _, _, _, _ = buffer_moments(
            sums[l], prm[Param.CX], prm[Param.CY], int(prm[Param.MINFIT])
        )
        if not ok or lam1 < prm[Param.SPREAD2] or lam2 > mx2:
            continue
        u = fhealth[l, F_RESID2]
        if math.isnan(u):
            fhealth[l, F_RESID2] = lam2
            fhealth[l, F_RESID_US] = dt_us
            continue
        fhealth[l, F_RESID_US] += dt_us
        a = max(dt_us / max(fhealth[l, F_RESID_US], 1.0), 1.0 - math.exp(-dt_us / window))
        fhealth[l, F_RESID2] = u + a * (lam2 - u)


# ------------------------------------------------------------ the frame step (III-B, the EKF)
@njit(cache=True, nogil=True, inline="always")
def frame_due(xi, yi, ti, p, prm, ring_u, ring_v, ring_t, ring_p, fc, counters):
    """One event into the event-frame ring (records.Frames' ring_* and fcount); True when a
    frame is due.

    A frame every `stride` events once the ring is full (the paper's count window), or, when
    events are sparse, every `interval` µs of stream time: then the frame holds the ring's events
    of the last `max_age` µs only, so it is not smeared by the motion."""
    counters[C_FRAME_EV] += 1
    n_frame = ring_u.shape[0]
    pos = fc[0]
    ring_u[pos] = xi
    ring_v[pos] = yi
    ring_t[pos] = ti
    ring_p[pos] = p
    fc[0] = pos + 1 if pos + 1 < n_frame else 0
    if fc[1] < n_frame:
        fc[1] += 1
    fc[2] += 1
    full = fc[1] == n_frame and fc[2] >= int(prm[Param.STRIDE])
    timed = ti - fc[4] >= prm[Param.FINTERVAL] and fc[2] >= int(prm[Param.FMINNEW])
    if full or timed:
        fc[2] = 0
        fc[3] += 1
        fc[4] = ti
        counters[C_FRAMES] += 1
        return True
    return False


@njit(cache=True, nogil=True)
def frame_step(ti, prm, ln, a1, fr, sc, counters, undistort):
    """One event frame (Section III-B): Hough line candidates near each line in the frame of the
    ring's events, each associated with its line or refused, and the EKF update of the line from
    its candidate (Section III-B, the EKF update) — or the re-acquisition of a lost line."""
    _frame_prepare(prm, ln, a1, fr, sc)
    n_pix = frame_pixels(fr, ti - prm[Param.FMAXAGE], undistort, prm[Param.CX], prm[Param.CY])
    hough = HoughParams(
        prm[Param.GTH],
        prm[Param.GRH],
        prm[Param.WIDEN],
        prm[Param.DTH],
        prm[Param.DRH],
        prm[Param.SCALE],
        int(prm[Param.MINVOTES]),
        int(prm[Param.SEGMINVOTES]),
        prm[Param.PAIRMAX],
        prm[Param.UNKHW],
        prm[Param.PAIRPOL],
    )
    frame_candidates(fr, n_pix, ln.x, ln.lost, ln.hw, sc.wknown, hough)
    resolve_shared(fr.cand, prm[Param.DTH], prm[Param.DRH])
    for l in range(ln.x.shape[0]):
        votes = fr.cand[l, 2]
        if votes == AMBIGUOUS:
            # a lone edge the stroke explains: support, but no observation
            if sc.wknown[l] == WIDTH_UNKNOWN:
                ln.health[l, H_SINGLES] += 1
            continue
        if votes < 0.0:  # no structure near the line: no evidence either way
            continue
        if votes > 0.0:
            votes = _gated_votes(l, ti, votes, prm, ln, fr, sc)
        if votes == 0.0:
            _missed(l, prm, ln, a1, sc)
            continue
        _observe(l, ti, prm, ln, a1, fr, sc, counters)


@njit(cache=True, nogil=True, inline="always")
def _frame_prepare(prm, ln, a1, fr, sc):
    """Before a frame's candidates: the pattern's similarity, the lost lines moved with it, each
    line's stroke-width knowledge, and the segments that vote."""
    x, lost, health, fhealth, sums = ln.x, ln.lost, ln.health, ln.fhealth, a1.sums
    rigid_tol = prm[Param.RIGID]
    n_lines = x.shape[0]
    if rigid_tol > 0.0:
        phi, s_now, tx, ty, sim_ok = pattern_similarity(x, lost, fhealth)
        for l in range(n_lines):
            if sim_ok:
                fhealth[l, F_SCALE] = s_now
            # the segments follow the similarity of this frame only: a stale one (fewer than
            # three lines tracked) would cut the votes of a moved line
            fhealth[l, F_PHI] = phi
            fhealth[l, F_TX] = tx
            fhealth[l, F_TY] = ty
    thin_sep = prm[Param.THINSEP]
    for l in range(n_lines):
        if lost[l] and rigid_tol > 0.0:
            # a lost line rides with its pattern: the frame looks for it where the other lines
            # put it, not where it was lost (the vehicle moved since)
            pth, prh, pok = pattern_line(l, x, lost, fhealth)
            sc.riding[l] = 1 if pok else 0
            if pok:
                x[l, 0] = pth
                x[l, 1] = prh
                _recache(l, ln, sc)
        if (
            health[l, H_PAIRS] == 0
            and not lost[l]
            and health[l, H_ACCEPTED] - health[l, H_THIN_READ] >= sums[l, 0]
        ):
            # thin line or stroke, from B_l's own edges: ON and OFF coincide on a thin line (its
            # lone Hough peak is the line), 2w apart on a stroke. Each reading is of a renewed
            # B_l (independent evidence); a stroke seen by one edge in both polarities (a
            # reversal) is rare, not steady.
            sep, spread = _edge_separation(sums[l], ln.cos[l], ln.sin[l])
            if sep == sep:  # defined (both polarities in B_l)
                health[l, H_THIN_READ] = health[l, H_ACCEPTED]
                if abs(sep) <= thin_sep and spread <= thin_sep:
                    health[l, H_THIN] += 1
                else:
                    health[l, H_THIN] = 0
        sc.wknown[l] = _width_known(
            l, health, ln.hw, int(prm[Param.THINFRAMES]), int(prm[Param.THINEVID])
        )
    if rigid_tol > 0.0:  # (after the lost lines moved with their pattern)
        segment_intervals(x, fhealth, prm[Param.SEGMARGIN], fr.seg)


@njit(cache=True, nogil=True, inline="always")
def _gated_votes(l, ti, votes, prm, ln, fr, sc):
    """The votes of line l's candidate (> 0) once the association's gates passed it, else 0."""
    cand, health, fhealth, lost = fr.cand, ln.health, ln.fhealth, ln.lost
    if fhealth[l, F_EXTENT] > 0.0:
        # a short structure where a long line was (the tangent of a curved contour, a blob) is
        # not this line
        if cand[l, 6] < prm[Param.MINEXTENT] * fhealth[l, F_EXTENT]:
            return 0.0
    if lost[l] and sc.wknown[l] == WIDTH_STROKE:
        # re-acquire a stroke only on a pair of its width (a lone edge is ambiguous by the
        # width; clutter edges are not pairs of this width) ... or, while the pattern holds it
        # and its segment is known, on a lone edge there: only the segment's pixels voted, so a
        # peak of seg_min_votes stands out of the clutter, and the pattern says which edge it is
        on_edge = (
            cand[l, 5] == CAND_EDGE
            and sc.riding[l]
            and fr.seg[l, 1] > fr.seg[l, 0]
            and float(ti - health[l, H_LAST_UPDATE_T]) < prm[Param.RIDEHOLD]
        )
        if (cand[l, 5] != CAND_DIRECT or cand[l, 4] < 1.0) and not on_edge:
            return 0.0
    if not _innovation_ok(l, ti, prm, ln, fr, sc):
        return 0.0
    return votes


@njit(cache=True, nogil=True, inline="always")
def _innovation_ok(l, ti, prm, ln, fr, sc):
    """The innovation gate, and the rigid pattern's.

    A tracked line moves little between two frames (the events carry it); a candidate far
    outside the EKF's uncertainty (plus a floor) is clutter next to the line (a net strand, a
    passing edge). A lost line waits at its anchor, the state of its last update: there the
    uncertainty grows with the motion the pattern can have made since (max_rate × time), so
    re-acquisition does not jump onto the clutter that made it lost."""
    cand, x, lost = fr.cand, ln.x, ln.lost
    extra = prm[Param.EDGEVAR] if cand[l, 5] != CAND_DIRECT else 0.0
    fl = prm[Param.INNOVFLOOR]
    g_th = prm[Param.RMINTH] + (fl / prm[Param.SCALE]) ** 2
    g_rh = prm[Param.RMINRH] + extra + fl * fl
    since_us = max(float(ti - ln.health[l, H_LAST_UPDATE_T]), 0.0)
    ride_rh = prm[Param.RIDERH]
    if lost[l] and sc.riding[l] and ride_rh > 0.0 and since_us < prm[Param.RIDEHOLD]:
        # placed by its pattern: re-acquired only where the pattern puts it, not on the clutter
        # beside it that made it lost; after ride_hold (the pattern's fit may be off:
        # perspective, a dragged line) as below
        d_rh = innovation(x[l, 0], x[l, 1], cand[l, 0], cand[l, 1])[1]
        if abs(d_rh) > ride_rh:
            return False
    elif lost[l]:
        since_s = since_us * 1e-6
        g_th += (prm[Param.RATETH] * since_s) ** 2
        g_rh += (prm[Param.RATERH] * since_s) ** 2
    d2 = innovation_distance2(
        x[l], ln.P[l], ln.Qacc[l], cand[l, 0], cand[l, 1], prm[Param.REL], g_th, g_rh
    )
    if d2 > prm[Param.INNOV2]:
        return False
    rigid_tol = prm[Param.RIGID]
    if rigid_tol > 0.0:
        # rigid pattern: a candidate that turns this line away from the others' turn is clutter
        # crossing it (a ball's trail, a strand). Re-acquisition within rigid_tol; an update of a
        # tracked line within the loss threshold (2 × rigid_tol: the candidates of a line fed by
        # few events jitter by a few degrees), so that steps each inside the innovation gate
        # cannot walk the line onto clutter
        tol = rigid_tol if lost[l] else 2.0 * rigid_tol
        if rigid_disagreement(l, cand[l, 0], x, lost, ln.fhealth) > tol:
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _missed(l, prm, ln, a1, sc):
    """Structure but no association: a line that misses several frames in a row is lost (a line
    the events still feed can run away unnoticed), unless its events still feed it and its
    pattern holds it where it is."""
    ln.health[l, H_MISSES] += 1
    if (
        not ln.lost[l]
        and ln.health[l, H_MISSES] >= int(prm[Param.LOSTMISS])
        and not (
            a1.sums[l, 0] >= int(prm[Param.MINFIT])
            and _held_by_pattern(l, ln.x, ln.lost, ln.fhealth, prm[Param.RIDERH], prm[Param.RIGID])
        )
    ):
        _lose(l, LOST_MISSES, ln, prm)
        _recache(l, ln, sc)


@njit(cache=True, nogil=True, inline="always")
def _observe(l, ti, prm, ln, a1, fr, sc, counters):
    """Line l's associated candidate: the stroke's width and extent, then the EKF update
    (Section III-B, ekf.ekf_update) or, for a lost line, its re-acquisition there."""
    cand, x, hw, health, fhealth = fr.cand, ln.x, ln.hw, ln.health, ln.fhealth
    health[l, H_MISSES] = 0
    if cand[l, 5] == CAND_DIRECT:
        if cand[l, 4] > 0.0:  # a pair: the stroke's width
            hw[l] += prm[Param.HWGAIN] * (cand[l, 4] - hw[l])
            health[l, H_PAIRS] += 1
        elif sc.wknown[l] == WIDTH_UNKNOWN:
            health[l, H_SINGLES] += 1
    sc.gates[l] = prm[Param.GATE] + hw[l]
    if fhealth[l, F_EXTENT] > 0.0:
        fhealth[l, F_EXTENT] += prm[Param.EXTGAIN] * (cand[l, 6] - fhealth[l, F_EXTENT])
    else:
        fhealth[l, F_EXTENT] = cand[l, 6]
    if ln.lost[l]:
        _reacquire(l, ti, prm, ln, a1, cand)
        counters[C_REACQ] += 1
    else:
        # a lone edge shifted by the width observes the centre less precisely
        extra = prm[Param.EDGEVAR] if cand[l, 5] != CAND_DIRECT else 0.0
        ekf_update(
            x[l],
            ln.P[l],
            ln.Qacc[l],
            cand[l, 0],
            cand[l, 1],
            prm[Param.REL],
            prm[Param.RMINTH],
            prm[Param.RMINRH] + extra,
        )
    fhealth[l, F_GOOD_TH] = x[l, 0]
    fhealth[l, F_GOOD_RH] = x[l, 1]
    fhealth[l, F_BUD_TH] = x[l, 0]  # the rate reference follows the frames
    fhealth[l, F_BUD_RH] = x[l, 1]
    _recache(l, ln, sc)
    health[l, H_LAST_UPDATE_T] = ti
    health[l, H_UPDATES] += 1
    counters[C_UPD] += 1


@njit(cache=True, nogil=True, inline="always")
def _reacquire(l, ti, prm, ln, a1, cand):
    """Restart lost line l at its observation, with Algorithm 1's P_l and B_l emptied."""
    x, P = ln.x, ln.P
    x[l, 0] = cand[l, 0]
    x[l, 1] = cand[l, 1]
    P[l, 0, 0] = 4.0 * prm[Param.RMINTH]
    P[l, 0, 1] = 0.0
    P[l, 1, 0] = 0.0
    P[l, 1, 1] = 4.0 * prm[Param.RMINRH]
    ln.Qacc[l, 0] = 0.0
    ln.Qacc[l, 1] = 0.0
    for k in range(a1.proto_t.shape[1]):
        a1.proto_t[l, k] = -1
    for k in range(a1.count.shape[1]):
        a1.count[l, k] = 0
        a1.head[l, k] = 0
    for k in range(a1.sums.shape[1]):
        a1.sums[l, k] = 0
    a1.evalid[l] = 0
    ln.lost[l] = 0
    ln.health[l, H_LAST_T] = ti
    ln.fhealth[l, F_SILENT_US] = 0.0
    ln.fhealth[l, F_EXCESS] = 0.0


# ------------------------------------------------------------------ the end of a packet
@njit(cache=True, nogil=True, inline="always")
def _age_lines(t_old, proto_t, buf_u, buf_v, buf_t, buf_p, head, count, sums, evalid):
    """Age every line's P_l and B_l at the end of a packet (also those that got no event)."""
    for l in range(sums.shape[0]):
        age_line(l, t_old, proto_t, buf_u, buf_v, buf_t, buf_p, head, count, sums)
        if sums[l, 0] < 2:
            evalid[l] = 0


@njit(cache=True, nogil=True, inline="always")
def _check_losses(dt_s, prm, x, P, lost, health, fhealth, theta_t, cos_t, sin_t, rho_t):
    """At the end of a packet, lose a line that stayed silent, turned from its pattern or grew
    too uncertain.

    Silence is normal for an event camera that barely moves: it makes a line stale, not lost.
    Silence while another tracked line accepts events (the camera moves, this line does not
    show: occluded, out of view) counts towards a loss."""
    n_lines = x.shape[0]
    active = 0
    for l in range(n_lines):
        if not lost[l] and health[l, H_PACKET_ACCEPTED] > 0:
            active += 1
    rigid_tol = prm[Param.RIGID]
    for l in range(n_lines):
        if health[l, H_PACKET_ACCEPTED] > 0:
            fhealth[l, F_SILENT_US] = 0.0
        elif active > 0:
            fhealth[l, F_SILENT_US] += dt_s
        if lost[l]:
            continue
        why = LOST_NONE
        if fhealth[l, F_SILENT_US] > prm[Param.LOSTAGE]:
            why = LOST_SILENT
        elif rigid_tol > 0.0 and rigid_disagreement(l, x[l, 0], x, lost, fhealth) > 2.0 * rigid_tol:
            # the line turned away from the rest of its pattern: it follows clutter (twice the
            # re-acquisition tolerance: the turns of lines fed by few events jitter by a few
            # degrees each)
            why = LOST_RIGID
        elif P[l, 1, 1] > prm[Param.LOSTVAR]:
            why = LOST_COVARIANCE
        if why != LOST_NONE:
            _declare_lost(l, why, x, P, lost, health, fhealth, prm[Param.RMINTH], prm[Param.RMINRH])
            if why == LOST_RIGID:
                _cache_line(l, x, theta_t, cos_t, sin_t, rho_t)


@njit(cache=True, nogil=True, inline="always")
def _line_health(t_last, t_prev, tau_us, lost, health, fhealth):
    """Each line's support rate (Hz), tracked time and age of its newest event, per packet."""
    dt = max(t_last - t_prev, 0)
    a = math.exp(-dt / tau_us)
    for l in range(lost.shape[0]):
        fhealth[l, F_SUPPORT] = a * fhealth[l, F_SUPPORT] + health[l, H_PACKET_ACCEPTED] * (
            1e6 / tau_us
        )
        if not lost[l]:
            fhealth[l, F_TRACKED_US] += dt
        fhealth[l, F_AGE_US] = max(t_last - health[l, H_LAST_T], 0)


@njit(cache=True, nogil=True)
def check_packet(t, x, y, t_min, width, height):
    """(code, index) of the first problem: 0 ok, 1 time before t_min, 2 decreasing, 3 off-sensor."""
    n = t.shape[0]
    if n and t[0] < t_min:
        return 1, 0
    for i in range(1, n):
        if t[i] < t[i - 1]:
            return 2, i
    for i in range(n):
        if x[i] >= width or y[i] >= height:
            return 3, i
    return 0, -1
