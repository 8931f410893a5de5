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

from evtau.tracking.ekf import ekf_update
from evtau.tracking.event_tracker import (
    ACCEPTED,
    NO_LINE,
    SEVERAL_LINES,
    age_line,
    assign_event,
    consistent_line,
    fit_buffer,
)
from evtau.tracking.frame_tracker import frame_candidates, frame_pixels, resolve_shared

__all__ = ["N_COUNTERS", "N_PARAMS", "process_packet"]

# parameter vector layout
P_CX, P_CY, P_GATE, P_NEAR, P_SPACING, P_BUFSIZE, P_AGING = 0, 1, 2, 3, 4, 5, 6
P_SPREAD2, P_MAXSTEP, P_STRIDE, P_DTH, P_DRH, P_GTH, P_GRH = 7, 8, 9, 10, 11, 12, 13
P_SCALE, P_MINVOTES, P_WIDEN, P_QTH, P_QRH, P_REL, P_RMINTH, P_RMINRH = (
    14,
    15,
    16,
    17,
    18,
    19,
    20,
    21,
)
P_LOSTAGE, P_LOSTVAR, P_MINFIT = 22, 23, 24
P_MARGIN, P_REACH, P_PAIRMAX, P_LOSTMISS, P_HWGAIN = 25, 26, 27, 28, 29
P_FINTERVAL, P_FMAXAGE, P_FMINNEW, P_MAXSTEPRH = 30, 31, 32, 33
N_PARAMS = 34

# counters (per packet)
C_PRED, C_UPD, C_MULTI, C_NONE, C_SPUR, C_FRAMES, C_REACQ, C_EVENT, C_FRAME_EV = range(9)
N_COUNTERS = 9

# per-line integer health columns
H_LAST_T, H_ACCEPTED, H_LAST_UPDATE_T, H_UPDATES, H_PACKET_ACCEPTED, H_LOST_COUNT = range(6)
H_MISSES = 6  # consecutive event frames without an association
N_HEALTH = 7
# per-line float health columns: support rate (Hz), tracked time (µs), age of newest event (µs)
F_SUPPORT, F_TRACKED_US, F_AGE_US = range(3)
N_FHEALTH = 3


# cos/sin of the gate are refreshed when θ moved more than this (0.02 px at 200 px)
_RECACHE = 1e-4


@njit(cache=True, nogil=True, inline="always")
def _cache_line(l, x, theta_t, cos_t, sin_t, rho_t):
    theta_t[l] = x[l, 0]
    cos_t[l] = math.cos(x[l, 0])
    sin_t[l] = math.sin(x[l, 0])
    rho_t[l] = x[l, 1]


@njit(cache=True, nogil=True)
def process_packet(
    t,
    u,
    v,
    pol,
    labels,
    prm,
    x,
    P,
    Qacc,
    cos_t,
    sin_t,
    lost,
    health,
    hw,
    proto_u,
    proto_v,
    proto_t,
    buf_u,
    buf_v,
    buf_t,
    buf_p,
    head,
    count,
    sums,
    eline,
    evalid,
    ring_u,
    ring_v,
    ring_t,
    fcount,
    image,
    pix_x,
    pix_y,
    acc,
    cand,
    counters,
    t_prev,
    tau_us,
    fhealth,
):
    """Process one packet in place; returns the timestamp of the last event (−1 if none).

    ``hw`` (N,) is each line's stroke half width (px), estimated from the paired edges of the
    event frames (:func:`frame_candidates`); the consistency gate of line l is
    ``consistency_px + hw[l]`` so that Algorithm 1 takes the events of both edges of a stroke
    and its line sits on the stroke's centre, not on one edge.

    ``t_prev`` is the stream time before the packet (for the health bookkeeping of
    ``fhealth``), ``tau_us`` the time constant of the support-rate average.
    """
    n_lines = x.shape[0]
    cx = prm[P_CX]
    cy = prm[P_CY]
    gate = prm[P_GATE]
    near = prm[P_NEAR]
    spacing = prm[P_SPACING]
    buffer_size = int(prm[P_BUFSIZE])
    aging = int(prm[P_AGING])
    spread2 = prm[P_SPREAD2]
    min_fit = int(prm[P_MINFIT])
    max_step = prm[P_MAXSTEP]
    max_step_rh = prm[P_MAXSTEPRH]
    stride = int(prm[P_STRIDE])
    n_frame = ring_u.shape[0]
    q_th = prm[P_QTH]
    q_rh = prm[P_QRH]
    margin = prm[P_MARGIN]
    reach = prm[P_REACH]
    hw_gain = prm[P_HWGAIN]
    lost_miss = int(prm[P_LOSTMISS])
    f_interval = prm[P_FINTERVAL]
    f_max_age = prm[P_FMAXAGE]
    f_min_new = int(prm[P_FMINNEW])
    gates = np.empty(n_lines)
    for l in range(n_lines):
        gates[l] = gate + hw[l]
    theta_t = np.empty(n_lines)
    rho_t = np.empty(n_lines)
    for l in range(n_lines):
        _cache_line(l, x, theta_t, cos_t, sin_t, rho_t)
    t_last = -1
    for l in range(n_lines):
        health[l, H_PACKET_ACCEPTED] = 0
    for i in range(t.shape[0]):
        lab = labels[i]
        if lab == 0:
            continue
        ti = t[i]
        t_last = ti
        ui = np.int64(u[i])
        vi = np.int64(v[i])
        if lab == 1:
            # --- Algorithm 1 -----------------------------------------------------------------
            counters[C_EVENT] += 1
            xe = ui - cx
            ye = vi - cy
            l = consistent_line(xe, ye, cos_t, sin_t, rho_t, gates, margin)
            if l == NO_LINE:
                counters[C_NONE] += 1
                continue
            if l == SEVERAL_LINES:  # line intersections: discarded
                counters[C_MULTI] += 1
                continue
            res = assign_event(
                l,
                ui,
                vi,
                ti,
                pol[i],
                near,
                spacing,
                reach,
                buffer_size,
                ti - aging,
                proto_u,
                proto_v,
                proto_t,
                buf_u,
                buf_v,
                buf_t,
                buf_p,
                head,
                count,
                sums,
            )
            if res != ACCEPTED:
                counters[C_SPUR] += 1
                continue
            health[l, H_LAST_T] = ti
            health[l, H_ACCEPTED] += 1
            health[l, H_PACKET_ACCEPTED] += 1
            # updateHoughSpace(e) happened in assign_event (the sums); its centroid:
            th, rh, ok = fit_buffer(sums[l], cx, cy, x[l, 0], spread2, min_fit)
            dth = 0.0
            drh = 0.0
            # a jump of the centroid is a re-anchoring (B_l's composition changed: a prototype
            # replaced, an edge's polarity class filled up), not a motion of the line
            if (
                ok
                and evalid[l]
                and abs(th - eline[l, 0]) <= max_step
                and abs(rh - eline[l, 1]) <= max_step_rh
            ):
                dth = th - eline[l, 0]
                drh = rh - eline[l, 1]
            if ok:
                eline[l, 0] = th
                eline[l, 1] = rh
            evalid[l] = 1 if ok else 0
            if lost[l]:
                # a lost line holds its last estimate until an event frame re-acquires it there
                # (the events that made it lost must not carry it away)
                continue
            # ekfPrediction(l) (ekf.ekf_predict, inlined on the hot path)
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
        else:
            # --- event-frame stream ------------------------------------------------------------
            counters[C_FRAME_EV] += 1
            pos = fcount[0]
            ring_u[pos] = ui
            ring_v[pos] = vi
            ring_t[pos] = ti
            fcount[0] = pos + 1 if pos + 1 < n_frame else 0
            if fcount[1] < n_frame:
                fcount[1] += 1
            fcount[2] += 1
            # a frame every `stride` events once the ring is full (the paper's count window), or,
            # when events are sparse, every `interval` µs of stream time: then the frame holds the
            # ring's events of the last `max_age` µs only, so it is not smeared by the motion
            full = fcount[1] == n_frame and fcount[2] >= stride
            timed = ti - fcount[4] >= f_interval and fcount[2] >= f_min_new
            if full or timed:
                fcount[2] = 0
                fcount[3] += 1
                fcount[4] = ti
                counters[C_FRAMES] += 1
                n_pix = frame_pixels(
                    ring_u, ring_v, ring_t, fcount[1], ti - f_max_age, image, cx, cy, pix_x, pix_y
                )
                frame_candidates(
                    pix_x,
                    pix_y,
                    n_pix,
                    x,
                    lost,
                    prm[P_GTH],
                    prm[P_GRH],
                    prm[P_WIDEN],
                    prm[P_DTH],
                    prm[P_DRH],
                    prm[P_SCALE],
                    int(prm[P_MINVOTES]),
                    prm[P_PAIRMAX],
                    hw,
                    acc,
                    cand,
                )
                resolve_shared(cand, prm[P_DTH], prm[P_DRH])
                for l in range(n_lines):
                    if cand[l, 2] < 0.0:  # no structure near the line: no evidence either way
                        continue
                    if cand[l, 2] == 0.0:
                        # structure but no association: a line that misses several frames in a row
                        # is lost (a line the events still feed can run away unnoticed)
                        health[l, H_MISSES] += 1
                        if not lost[l] and health[l, H_MISSES] >= lost_miss:
                            lost[l] = 1
                            health[l, H_LOST_COUNT] += 1
                        continue
                    health[l, H_MISSES] = 0
                    hw[l] += hw_gain * (cand[l, 4] - hw[l])
                    gates[l] = gate + hw[l]
                    if lost[l]:
                        # re-acquisition: restart the line at the observation
                        x[l, 0] = cand[l, 0]
                        x[l, 1] = cand[l, 1]
                        P[l, 0, 0] = 4.0 * prm[P_RMINTH]
                        P[l, 0, 1] = 0.0
                        P[l, 1, 0] = 0.0
                        P[l, 1, 1] = 4.0 * prm[P_RMINRH]
                        Qacc[l, 0] = 0.0
                        Qacc[l, 1] = 0.0
                        for k in range(proto_t.shape[1]):
                            proto_t[l, k] = -1
                        for k in range(count.shape[1]):
                            count[l, k] = 0
                            head[l, k] = 0
                        for k in range(sums.shape[1]):
                            sums[l, k] = 0
                        evalid[l] = 0
                        lost[l] = 0
                        health[l, H_LAST_T] = ti
                        counters[C_REACQ] += 1
                    else:
                        ekf_update(
                            x[l],
                            P[l],
                            Qacc[l],
                            cand[l, 0],
                            cand[l, 1],
                            prm[P_REL],
                            prm[P_RMINTH],
                            prm[P_RMINRH],
                        )
                    _cache_line(l, x, theta_t, cos_t, sin_t, rho_t)
                    health[l, H_LAST_UPDATE_T] = ti
                    health[l, H_UPDATES] += 1
                    counters[C_UPD] += 1
    # end of packet: age every line (also those that got no event) and check loss
    if t_last >= 0:
        for l in range(n_lines):
            age_line(l, t_last - aging, proto_t, buf_u, buf_v, buf_t, buf_p, head, count, sums)
            if sums[l, 0] < 2:
                evalid[l] = 0
            if not lost[l]:
                if t_last - health[l, H_LAST_T] > prm[P_LOSTAGE] or P[l, 1, 1] > prm[P_LOSTVAR]:
                    lost[l] = 1
                    health[l, H_LOST_COUNT] += 1
        # health bookkeeping at packet granularity
        dt = max(t_last - t_prev, 0)
        a = math.exp(-dt / tau_us)
        for l in range(n_lines):
            fhealth[l, F_SUPPORT] = a * fhealth[l, F_SUPPORT] + health[l, H_PACKET_ACCEPTED] * (
                1e6 / tau_us
            )
            if not lost[l]:
                fhealth[l, F_TRACKED_US] += dt
            fhealth[l, F_AGE_US] = max(t_last - health[l, H_LAST_T], 0)
    return t_last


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
