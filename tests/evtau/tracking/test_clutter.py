"""Mechanisms against clutter (paper Table I): line-like buffers, innovation gate, rigid pattern,
opposite-polarity stroke pairs."""

import math

import numpy as np
from conftest import frame_candidate

from evtau.tracking.ekf import ekf_update, innovation_distance2
from evtau.tracking.event_tracker import fit_buffer
from evtau.tracking.frame_tracker import CAND_DIRECT
from evtau.tracking.packet import (
    F_RHO0,
    F_SCALE,
    F_THETA0,
    N_FHEALTH,
    pattern_line,
    pattern_similarity,
    rigid_disagreement,
)

CX, CY = 172.5, 129.5


def _sums(u, v):
    u = np.asarray(u, dtype=np.int64)
    v = np.asarray(v, dtype=np.int64)
    return np.array([u.size, u.sum(), v.sum(), (u * u).sum(), (u * v).sum(), (v * v).sum()])


def test_buffer_that_fills_the_gate_across_the_line_is_not_line_like(rng):
    # 20 events along v = 130 (±0.5 px): a line; the same spread ±4 px across it (a net strand
    # or a ball's rim crossing the consistency gate): a cloud, which must not move the EKF
    u = rng.integers(60, 280, 20)
    line = _sums(u, 130 + rng.integers(0, 2, 20))
    cloud = _sums(u, 130 + rng.integers(-4, 5, 20))
    th, _, ok = fit_buffer(line, CX, CY, math.pi / 2, 1.0, 2, 1.0)
    assert ok and abs(th - math.pi / 2) < 0.01
    assert not fit_buffer(cloud, CX, CY, math.pi / 2, 1.0, 2, 1.0)[2]
    assert fit_buffer(cloud, CX, CY, math.pi / 2, 1.0, 2, math.inf)[2]  # the gate did it


def test_innovation_distance_is_the_one_the_update_sees(rng):
    for _ in range(50):
        x = np.array([rng.uniform(0, math.pi), rng.uniform(-50, 50)])
        a = rng.normal(size=(2, 2))
        P = a @ a.T * 0.1 + np.diag([1e-4, 0.01])
        Qacc = np.abs(rng.normal(size=2)) * [1e-4, 0.1]
        z = x + rng.normal(size=2) * [0.05, 2.0]
        d2 = innovation_distance2(x, P, Qacc, z[0], z[1], 2.0, 1e-6, 0.01)
        assert math.isclose(d2, ekf_update(x.copy(), P.copy(), Qacc.copy(), *z, 2.0, 1e-6, 0.01))
    # the flipped representation of the same line is the same observation
    x = np.array([0.1, 20.0])
    P = np.diag([1e-4, 0.25])
    q = np.zeros(2)
    near = innovation_distance2(x, P, q, 0.1 + 0.001, 20.5, 2.0, 1e-6, 0.01)
    flip = innovation_distance2(x, P, q, 0.1 + 0.001 + math.pi, -20.5, 2.0, 1e-6, 0.01)
    assert math.isclose(near, flip)
    # a parallel clutter line 5 px away is far outside a line known to 0.5 px
    assert innovation_distance2(x, P, q, 0.1, 25.0, 2.0, 1e-6, 0.01) > 9.0


def test_rigid_disagreement_compares_a_line_turn_with_the_others_median():
    theta0 = np.array([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])  # any representation
    fh = np.zeros((4, N_FHEALTH))
    fh[:, F_THETA0] = theta0
    turn = math.radians(5.0)
    x = np.column_stack([theta0 + turn, np.zeros(4)])
    x[2, 0] += math.pi  # the flipped representation turned the same
    lost = np.zeros(4, dtype=np.int8)
    # all four turned by the vehicle's yaw: no disagreement
    assert rigid_disagreement(3, x[3, 0], x, lost, fh) < 1e-9
    # a line that did not turn with the others, or a candidate turning it away
    assert math.isclose(rigid_disagreement(3, theta0[3], x, lost, fh), turn)
    assert math.isclose(rigid_disagreement(0, theta0[0] + 3 * turn, x, lost, fh), 2 * turn)
    # one wrong other line does not move the median
    x[1, 0] += math.radians(20.0)
    assert rigid_disagreement(3, x[3, 0], x, lost, fh) < 1e-9
    # fewer than two other tracked lines: undefined (one line could itself be wrong)
    lost[1] = lost[2] = 1
    assert math.isnan(rigid_disagreement(3, x[3, 0], x, lost, fh))


def _moved(lines0, phi, s, t):
    """Lines (θ, ρ) of a pattern after the image similarity x' = s R(φ) x + t."""
    th = lines0[:, 0] + phi
    rh = s * lines0[:, 1] + t[0] * np.cos(th) + t[1] * np.sin(th)
    return np.column_stack([th, rh])


def test_pattern_line_puts_a_lost_line_where_the_other_lines_put_it():
    # the 4 sides of a square pad; the vehicle yawed 7°, climbed (scale 0.8) and drifted
    lines0 = np.array([[0.0, 40.0], [math.pi / 2, 35.0], [0.0, -45.0], [math.pi / 2, -38.0]])
    fh = np.zeros((4, N_FHEALTH))
    fh[:, F_THETA0], fh[:, F_RHO0] = lines0[:, 0], lines0[:, 1]
    now = _moved(lines0, math.radians(7.0), 0.8, (6.0, -4.0))
    x = now.copy()
    x[1] = (x[1, 0] + math.pi, -x[1, 1])  # the flipped representation of the same line
    x[3] = (0.3, 99.0)  # line 3 was lost somewhere else
    lost = np.array([0, 0, 0, 1], dtype=np.int8)
    th, rh, ok = pattern_line(3, x, lost, fh)
    assert ok and math.isclose(th, now[3, 0], abs_tol=1e-9) and math.isclose(rh, now[3, 1])
    # one of three others misplaced by 2 px moves the prediction by about that, not more
    x[0, 1] += 2.0
    th, rh, ok = pattern_line(3, x, lost, fh)
    assert ok and abs(rh - now[3, 1]) < 2.5
    # two other tracked lines, both parallel (0 and 2): not determined
    lost[1] = 1
    assert not pattern_line(3, x, lost, fh)[2]
    # three parallel others do not tell the shift along them: not determined either
    par = np.array([[0.0, 40.0], [0.0, 0.0], [0.0, -45.0], [math.pi / 2, -38.0]])
    fh[:, F_THETA0], fh[:, F_RHO0] = par[:, 0], par[:, 1]
    x = _moved(par, 0.1, 1.1, (3.0, 2.0))
    assert not pattern_line(3, x, np.array([0, 0, 0, 1], dtype=np.int8), fh)[2]


def _edge_pixels(rho, pol, rng, n=150):
    """Pixels of the horizontal line y = rho (centred), polarity pol (+1 / −1), x ∈ [−80, 80)."""
    x = rng.choice(np.arange(-80, 80), size=n, replace=False).astype(float)
    return x, np.full(n, float(rho)), np.full(n, float(pol))


def _candidate(pols, rng):
    xs, ys, ps = zip(
        *(_edge_pixels(r, p, rng) for r, p in zip((-2.0, 2.0), pols, strict=True)), strict=True
    )
    x, y, p = np.concatenate(xs), np.concatenate(ys), np.concatenate(ps)
    return frame_candidate(x, y, p)


def test_stroke_pair_needs_opposite_polarities(rng):
    # two parallel edges 4 px apart: ON on one and OFF on the other is a stroke (half width 2)
    c = _candidate((1.0, -1.0), rng)
    assert c[2] > 0 and c[5] == CAND_DIRECT and abs(c[4] - 2.0) < 0.3 and abs(c[1]) < 0.3
    # both edges ON (two clutter edges, or one edge split in two): not a pair of this width; the
    # line is not pulled to their midpoint as a stroke of half width 2
    c = _candidate((1.0, 1.0), rng)
    assert not (c[2] > 0 and c[4] > 1.0)
    # both mixed (the motion reversed within the frame): pairs as a stroke
    c = _candidate((0.0, 0.0), rng)
    assert c[2] > 0 and abs(c[4] - 2.0) < 0.3


def test_with_two_lines_left_the_pattern_uses_its_last_scale():
    # two of the pad's four sides lost at once (clutter): the two left cross at 90°; the scale
    # is the last one fitted while three or more were tracked (pattern_similarity)
    lines0 = np.array([[0.0, 40.0], [math.pi / 2, 35.0], [0.0, -45.0], [math.pi / 2, -38.0]])
    fh = np.zeros((4, N_FHEALTH))
    fh[:, F_THETA0], fh[:, F_RHO0] = lines0[:, 0], lines0[:, 1]
    now = _moved(lines0, math.radians(-4.0), 1.3, (-5.0, 8.0))
    all_tracked = np.zeros(4, dtype=np.int8)
    assert math.isclose(pattern_similarity(now, all_tracked, fh)[1], 1.3)
    fh[:, F_SCALE] = 1.3
    x = now.copy()
    x[2] = (1.0, -10.0)  # lost elsewhere
    x[3] = (0.3, 99.0)
    lost = np.array([0, 0, 1, 1], dtype=np.int8)
    for l in (2, 3):
        th, rh, ok = pattern_line(l, x, lost, fh)
        assert ok and math.isclose(th, now[l, 0], abs_tol=1e-9)
        assert math.isclose(rh, now[l, 1], abs_tol=1e-9)
    # a scale off by Δs (the height changed since) moves the prediction by at most
    # Δs (|ρ0| of this line + |ρ0| of the two it is placed from)
    ds = 0.05 * 1.3
    fh[:, F_SCALE] = 1.3 + ds
    th, rh, ok = pattern_line(3, x, lost, fh)
    assert ok and 0.0 < abs(rh - now[3, 1]) <= ds * (38.0 + 40.0 + 35.0)
    # no scale fitted yet, or the two left nearly parallel: not determined
    fh[:, F_SCALE] = math.nan
    assert not pattern_line(3, x, lost, fh)[2]
    fh[:, F_SCALE] = 1.3
    x[1] = (x[0, 0] + math.radians(10.0), x[1, 1])
    assert not pattern_line(3, x, lost, fh)[2]
    # fewer than three tracked: no scale to fit
    assert math.isnan(pattern_similarity(x, lost, fh)[1])
