"""Event-by-event line tracker: Algorithm 1 of the paper (Section III-A), as numba kernels.

State of line l (arrays indexed by l, allocated by :class:`EventTrackerState`):

- prototypes P_l: ``proto_u/proto_v`` (pixel) and ``proto_t`` (µs; −1 marks an empty slot);
- buffer B_l: ``buf_u/buf_v/buf_t`` grouped by the prototype each entry came from (FIFOs);
- the event Hough space of B_l, kept as the moment sums ``sums[l, :6]`` = (n, Σu, Σv, Σu², Σuv,
  Σv²) in float64 over pixels that are integers or, through a lens's undistortion table,
  multiples of 1/64 px (:mod:`evtau.geometry.undistort`): every sum is then a dyadic value far
  inside float64's 53 bits, so adding and removing an entry is exact (no drift after millions of
  updates); the same sums over the OFF events (p = 0) of B_l in ``sums[l, 6:]``;
- the polarity of each entry ``buf_p``;
- the event-by-event line ``line`` (θ, ρ) and whether it is defined, ``valid``.

The line as the centroid of the event Hough space of B_l
--------------------------------------------------------
Each buffered event (u, v) is a curve ρ = u cos θ + v sin θ in the Hough space. Summing the votes
of the curves over a θ window around θ_l gives a centroid that cannot move in θ (every curve votes
once per column), so the centroid is taken where the curves concentrate: in the column θ where the
votes of B_l are tightest (the minimum spread of ρ_e(θ) over B_l), at their mean ρ̄(θ). Equivalently,
every pair (e_i, e_j) of B_l defines one Hough point (θ_ij, ρ_ij) exactly, and this is their centroid
weighted by the squared baseline |e_i − e_j|² (Lagrange's identity turns the pairwise sum into the
moments of B_l, in doubled angle because θ is defined modulo π). It is the total-least-squares line
of B_l, computed in O(1) from the sums: adding the new entry and removing the deleted one is the
paper's incremental update of the Hough space (Section III-A, "This computation is efficient").

Strokes: a line of some width (tape, paint, a cable) moving across the sensor gives ON events on
one edge and OFF events on the other, 2w apart. Pooled, the two edges bias the centroid towards
the polarity with more events (ON outnumbers OFF 1.5 : 1 on the simulated pad) and, since
B_l is small (20 events over 6 prototypes), the random mix of edges per prototype tilts θ by up to
atan(2w / half length) (±5° measured). When B_l holds both polarities, the fit therefore takes θ
from the within-polarity scatter (each edge about its own mean) and ρ as the midpoint of the two
edges' means: the stroke's centre line. With one polarity only (a step edge, or a thin line whose
edges coincide) it is the pooled fit above; with one or two events of the other polarity (too few
for the stroke fit) it is the majority polarity's alone, one edge: pooled, those strays — the
first events of the far edge, a leak event inside a dark stroke — tilt θ by the same mechanism
(0.3–1.7° measured on a slowing vehicle, where B_l renews slowly).

Distances follow Algorithm 1 ("For efficiency, it uses the Manhattan distance"): |Δu| + |Δv|
between an event and a prototype; the consistency test compares (θl, ρl) with (θl, ρe),
ρe = u cos θl + v sin θl, i.e. |ρe − ρl|.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from evtau.tracking.records import Algorithm1

__all__ = ["EventTrackerState", "age_line", "assign_event", "consistent_line", "fit_buffer"]

# outcomes of one event
NO_LINE = -1
SEVERAL_LINES = -2
SPURIOUS = 0
ACCEPTED = 1


class EventTrackerState:
    """Arrays of Algorithm 1 for ``n_lines`` lines (see the module docstring).

    B_l is stored by prototype: prototype k of line l owns a FIFO of at most ``max_per`` entries
    (``buf_*[l, k, :]``, oldest at ``head[l, k]``, ``count[l, k]`` of them), so the oldest entry of
    a prototype, and of B_l, are found in O(N_P) without scanning the buffer.
    """

    def __init__(self, n_lines: int, n_prototypes: int, buffer_size: int, max_per: int) -> None:
        shape = (n_lines, n_prototypes, max_per)
        self.proto_u = np.zeros((n_lines, n_prototypes), dtype=np.float64)
        self.proto_v = np.zeros((n_lines, n_prototypes), dtype=np.float64)
        self.proto_t = np.full((n_lines, n_prototypes), -1, dtype=np.int64)
        self.buf_u = np.zeros(shape, dtype=np.float64)
        self.buf_v = np.zeros(shape, dtype=np.float64)
        self.buf_t = np.zeros(shape, dtype=np.int64)
        self.buf_p = np.zeros(shape, dtype=np.int64)
        self.head = np.zeros((n_lines, n_prototypes), dtype=np.int64)
        self.count = np.zeros((n_lines, n_prototypes), dtype=np.int64)
        self.sums = np.zeros((n_lines, 12), dtype=np.float64)
        self.line = np.zeros((n_lines, 2), dtype=np.float64)
        self.valid = np.zeros(n_lines, dtype=np.int8)
        self.buffer_size = buffer_size

    def clear(self, l: int) -> None:
        """Forget P_l and B_l (re-initialisation of line ``l``)."""
        self.proto_t[l] = -1
        self.count[l] = 0
        self.head[l] = 0
        self.sums[l] = 0
        self.valid[l] = 0

    def buffer_len(self) -> np.ndarray:
        """|B_l| per line (N,)."""
        return self.count.sum(axis=1)

    def buffer_events(self, l: int) -> np.ndarray:
        """The (u, v, t, prototype) rows of B_l, shape (|B_l|, 4)."""
        rows = []
        m = self.buf_u.shape[2]
        for k in range(self.proto_t.shape[1]):
            for j in range(int(self.count[l, k])):
                i = (int(self.head[l, k]) + j) % m
                rows.append((self.buf_u[l, k, i], self.buf_v[l, k, i], self.buf_t[l, k, i], k))
        return np.array(rows, dtype=np.float64).reshape(-1, 4)

    def record(self) -> Algorithm1:
        """These arrays as the kernels take them (records.Algorithm1)."""
        return Algorithm1(
            self.proto_u,
            self.proto_v,
            self.proto_t,
            self.buf_u,
            self.buf_v,
            self.buf_t,
            self.buf_p,
            self.head,
            self.count,
            self.sums,
            self.line,
            self.valid,
        )


@njit(cache=True, nogil=True, inline="always")
def consistent_line(x, y, cos_t, sin_t, rho, gates, margin):
    """belongToLine over all lines: the only consistent line, NO_LINE or SEVERAL_LINES.

    ``x, y`` are centred pixel coordinates; line k is consistent when |x cos θk + y sin θk − ρk|
    is below ``gates[k]`` (the distance of (θk, ρe) from (θk, ρk) in the Hough space; a line's
    gate covers the half width of its stroke, see :mod:`evtau.tracking.packet`).

    An event consistent with one line but within ``gates[k] + margin`` of another line k is
    discarded as SEVERAL_LINES too: near the corner where two strokes meet, the crossing stroke's
    events that fall just outside its own gate (a line is never exactly on its stroke) would
    otherwise be taken by this line and rotate it about the corner.
    """
    found = NO_LINE
    near = 0
    for k in range(cos_t.shape[0]):
        d = abs(x * cos_t[k] + y * sin_t[k] - rho[k])
        g = gates[k]
        if d < g:
            if found != NO_LINE:
                return SEVERAL_LINES
            found = k
        elif d < g + margin:
            near += 1
    if found != NO_LINE and near > 0:
        return SEVERAL_LINES
    return found


@njit(cache=True, nogil=True, inline="always")
def _add_sums(l, u, v, sign, off, sums):
    """Add (sign = 1) or remove (sign = −1) the pixel (u, v) to the sums of B_l (and its OFF sums)."""
    sums[l, 0] += sign
    sums[l, 1] += sign * u
    sums[l, 2] += sign * v
    sums[l, 3] += sign * u * u
    sums[l, 4] += sign * u * v
    sums[l, 5] += sign * v * v
    if off:
        sums[l, 6] += sign
        sums[l, 7] += sign * u
        sums[l, 8] += sign * v
        sums[l, 9] += sign * u * u
        sums[l, 10] += sign * u * v
        sums[l, 11] += sign * v * v


@njit(cache=True, nogil=True, inline="always")
def _pop_oldest(l, k, buf_u, buf_v, buf_p, head, count, sums):
    """Remove the oldest entry of prototype k from B_l and from the Hough-space sums."""
    i = head[l, k]
    _add_sums(l, buf_u[l, k, i], buf_v[l, k, i], -1, buf_p[l, k, i] == 0, sums)
    head[l, k] = i + 1 if i + 1 < buf_u.shape[2] else 0
    count[l, k] -= 1


@njit(cache=True, nogil=True)
def age_line(l, t_old, proto_t, buf_u, buf_v, buf_t, buf_p, head, count, sums):
    """Delete prototypes and buffer entries of line l with timestamps before ``t_old``."""
    for k in range(proto_t.shape[1]):
        if 0 <= proto_t[l, k] < t_old:
            proto_t[l, k] = -1
        while count[l, k] > 0 and buf_t[l, k, head[l, k]] < t_old:
            _pop_oldest(l, k, buf_u, buf_v, buf_p, head, count, sums)


_MIN_PER_POLARITY = 3


@njit(cache=True, nogil=True, inline="always")
def buffer_moments(sums_l, cx, cy, min_events=2):
    """B_l's second moments as :func:`fit_buffer` fits them: (defined, λ1, λ2, 2·cuv, cuu − cvv,
    μu, μv): the variances along and across its line (px²), the doubled angle's arguments and
    the centroid (centred px); not defined with fewer than ``min_events`` (at least 2) events."""
    n = sums_l[0]
    if n < max(min_events, 2):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    su = sums_l[1]
    sv = sums_l[2]
    n0 = sums_l[6] if sums_l.shape[0] >= 12 else 0
    n1 = n - n0
    if n0 >= _MIN_PER_POLARITY and n1 >= _MIN_PER_POLARITY:
        # within-polarity scatter (each edge about its own mean) and the edges' midpoint
        su0 = sums_l[7]
        sv0 = sums_l[8]
        su1 = su - su0
        sv1 = sv - sv0
        f0 = float(n0)
        f1 = float(n1)
        cuu = (f0 * sums_l[9] - su0 * su0) / f0 + (f1 * (sums_l[3] - sums_l[9]) - su1 * su1) / f1
        cuv = (f0 * sums_l[10] - su0 * sv0) / f0 + (f1 * (sums_l[4] - sums_l[10]) - su1 * sv1) / f1
        cvv = (f0 * sums_l[11] - sv0 * sv0) / f0 + (f1 * (sums_l[5] - sums_l[11]) - sv1 * sv1) / f1
        nn = float(n)  # the scatters are sums, not n² moments
        mu = 0.5 * (su0 / f0 + su1 / f1) - cx
        mv = 0.5 * (sv0 / f0 + sv1 / f1) - cy
    else:
        suu = sums_l[3]
        suv = sums_l[4]
        svv = sums_l[5]
        if n0 > 0 and n1 > 0:
            # mixed, the minority polarity with fewer than 3 events: pooled, a stroke's two
            # edges would tilt θ by the random mix (the minority on the far edge, a leak event
            # inside the stroke); the fit is the majority's alone — one edge, whose ρ differs
            # from the stroke's midpoint by its half width (a jump the caller takes for a
            # re-anchoring, not a motion)
            if n0 > n1:
                n, su, sv, suu, suv, svv = (
                    n0,
                    sums_l[7],
                    sums_l[8],
                    sums_l[9],
                    sums_l[10],
                    sums_l[11],
                )
            else:
                n = n1
                su -= sums_l[7]
                sv -= sums_l[8]
                suu -= sums_l[9]
                suv -= sums_l[10]
                svv -= sums_l[11]
            if n < max(min_events, 2):
                return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        # n² × central second moments, exact in int64
        cuu = float(n * suu - su * su)
        cuv = float(n * suv - su * sv)
        cvv = float(n * svv - sv * sv)
        nn = float(n) * float(n)
        mu = su / n - cx
        mv = sv / n - cy
    half_diff = 0.5 * (cuu - cvv)
    root = math.sqrt(half_diff * half_diff + cuv * cuv)
    lam1 = (0.5 * (cuu + cvv) + root) / nn
    lam2 = (0.5 * (cuu + cvv) - root) / nn
    return True, lam1, lam2, 2.0 * cuv, cuu - cvv, mu, mv


@njit(cache=True, nogil=True, inline="always")
def fit_buffer(
    sums_l,
    cx,
    cy,
    theta_ref,
    min_spread2,
    min_events=2,
    max_resid2=math.inf,
    line_resid2=math.inf,
):
    """Centroid of the event Hough space of B_l (module docstring): (θ, ρ, defined).

    ``sums_l``: the 6 pooled sums, optionally followed by the 6 sums of the OFF events; with
    both polarities (at least 3 events each) the fit is the stroke's (module docstring); with
    one or two events of one polarity only, the fit is the other polarity's alone.
    θ is given in the representation closest to ``theta_ref``; ρ in centred pixels. The line is
    defined when those events (at least ``min_events``) spread along it with variance at least
    ``min_spread2`` and, across it, with variance at most ``max_resid2`` (the within-edge
    scatter when both polarities are present): B_l is line-like; and at most ``line_resid2``,
    the line's own gate (packet._residual_gate: what is line-like for this line).
    Clutter that crosses the consistency gate at an angle (the strands of a net, a ball's rim)
    fills the gate across its width, a line's own events do not.
    """
    ok, lam1, lam2, y2, x2, mu, mv = buffer_moments(sums_l, cx, cy, min_events)
    if not ok or lam1 < min_spread2:
        return theta_ref, 0.0, False
    # λ2: variance of B_l across its line (the TLS residual); a cloud, not a line
    if lam2 > max_resid2 or lam2 > line_resid2:
        return theta_ref, 0.0, False
    # direction of largest spread φ; the normal is φ + π/2
    theta = 0.5 * math.atan2(y2, x2) + 0.5 * math.pi
    theta += math.pi * math.floor((theta_ref - theta) / math.pi + 0.5)
    return theta, mu * math.cos(theta) + mv * math.sin(theta), True


@njit(cache=True, nogil=True, inline="always")
def assign_event(
    l,
    u,
    v,
    t,
    p,
    near,
    spacing,
    reach,
    buffer_size,
    t_old,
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
):
    """Algorithm 1 after belongToLine chose line l: prototypes P_l, then buffer B_l.

    Returns ACCEPTED (P_l and B_l updated, the Hough space of B_l changed) or SPURIOUS.

    A new prototype (fitsIn) must also lie within ``reach`` (Manhattan) of the nearest live
    prototype: the support of a segment grows along it contiguously. Without this bound, texture
    or noise events on the line's infinite extension, far beyond the segment's end, become
    prototypes and, with a lever arm of a hundred pixels, rotate the line (observed on the
    simulated landing pad: the first step of a run-away).

    Entries older than ``t_old`` are aged out on the way (Section III-A, "old elements of P_l and
    B_l are deleted by using their timestamp").
    """
    n_proto = proto_t.shape[1]
    max_per = buf_u.shape[2]
    best = -1
    best_d = 1 << 62
    free = -1
    n_p = 0
    for k in range(n_proto):
        while count[l, k] > 0 and buf_t[l, k, head[l, k]] < t_old:  # aging of B_l
            _pop_oldest(l, k, buf_u, buf_v, buf_p, head, count, sums)
        tk = proto_t[l, k]
        if tk < 0 or tk < t_old:  # empty (−1) or aged prototype
            proto_t[l, k] = -1
            if free < 0:
                free = k
            continue
        n_p += 1
        d = abs(u - proto_u[l, k]) + abs(v - proto_v[l, k])  # Manhattan
        if d < best_d:
            best_d = d
            best = k
    if best >= 0 and best_d <= near:  # nearToAnyPrototype → replacePrototype
        k = best
    elif n_p < n_proto and (best < 0 or spacing < best_d <= reach):  # ¬isFull ∧ fitsIn → add
        k = free
    else:  # far from every prototype: spurious
        return SPURIOUS
    proto_u[l, k] = u
    proto_v[l, k] = v
    proto_t[l, k] = t
    # B_l: at most max_per entries per prototype (its oldest makes room), at most buffer_size
    # entries in all (the oldest of B_l makes room)
    if count[l, k] >= max_per:
        _pop_oldest(l, k, buf_u, buf_v, buf_p, head, count, sums)
    elif sums[l, 0] >= buffer_size:
        oldest = -1
        t_min = 1 << 62
        for j in range(n_proto):
            if count[l, j] > 0:
                tj = buf_t[l, j, head[l, j]]
                if tj < t_min:
                    t_min = tj
                    oldest = j
        _pop_oldest(l, oldest, buf_u, buf_v, buf_p, head, count, sums)
    i = head[l, k] + count[l, k]
    if i >= max_per:
        i -= max_per
    buf_u[l, k, i] = u
    buf_v[l, k, i] = v
    buf_t[l, k, i] = t
    buf_p[l, k, i] = p
    count[l, k] += 1
    _add_sums(l, u, v, 1, p == 0, sums)
    return ACCEPTED
