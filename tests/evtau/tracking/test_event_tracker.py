"""Each mechanism of Algorithm 1 doing its job (paper Section III-A)."""

import math

import numpy as np
from conftest import events_on_line

from evtau.events.dtype import make_events
from evtau.tracking.event_tracker import fit_buffer
from evtau.tracking.packet import F_RESID2
from evtau.tracking.params import Algorithm1Config as A1
from evtau.tracking.params import TrackerConfig
from evtau.tracking.tracker import LineTracker

EBE = TrackerConfig(gamma_e=1.0, gamma_i=0.0)  # every event to Algorithm 1


def test_events_on_two_lines_are_discarded(rng, camera):
    # two lines crossing at the centre; events at the crossing are consistent with both
    tr = LineTracker(EBE, camera, [[0.0, 0.0], [math.pi / 2, 0.0]])
    ev = make_events(np.arange(50), camera.cx + rng.integers(-1, 2, 50) * 0.5, camera.cy, 1)
    out = tr.process(ev)
    assert out.n_discarded_several == 50
    assert out.n_predictions == 0
    assert tr.event_state.buffer_len().sum() == 0


def test_events_far_from_every_line_are_discarded(rng, camera):
    tr = LineTracker(EBE, camera, [[0.0, 0.0]])  # the vertical line x = 0
    ev = make_events(np.arange(100), camera.cx + 40 + rng.integers(0, 50, 100), 100, 1)
    out = tr.process(ev)
    assert out.n_discarded_none == 100 and out.n_predictions == 0


def test_spurious_event_far_from_prototypes_is_rejected(rng, camera):
    cfg = TrackerConfig(
        gamma_e=1.0, gamma_i=0.0, algorithm1=A1(n_prototypes=3, prototype_reach_px=100.0)
    )
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0]])  # the horizontal line y = 0
    # three prototypes at x = −60, 0, 60 on the line
    cx, cy = int(camera.cx), int(camera.cy)
    out = tr.process(make_events([0, 1, 2], cx + np.array([-60, 0, 60]), cy, 1))
    assert out.n_predictions == 3
    before = tr.event_state.buffer_len().copy()
    # on the line (consistent) but 30 px from every prototype: P_l is full → spurious
    out = tr.process(make_events([3], [cx + 30], [cy], 1))
    assert out.n_spurious == 1 and out.n_predictions == 0
    assert np.array_equal(tr.event_state.buffer_len(), before)
    # near a prototype: replaces it and is accepted
    out = tr.process(make_events([4], [cx + 3], [cy], 1))
    assert out.n_predictions == 1
    st = tr.event_state
    assert (cx + 3) in st.proto_u[0] and cx not in st.proto_u[0]


def test_buffer_bound_per_prototype_and_total(rng, camera):
    cfg = TrackerConfig(
        gamma_e=1.0, gamma_i=0.0, algorithm1=A1(buffer_size=20, max_per_prototype=4)
    )
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0]])
    # 200 events at one spot: one prototype, its FIFO holds the newest 4
    ev = make_events(np.arange(200), camera.cx + rng.integers(-2, 3, 200), camera.cy, 1)
    tr.process(ev)
    rows = tr.event_state.buffer_events(0)
    assert len(rows) == 4
    assert sorted(rows[:, 2]) == [196, 197, 198, 199]
    # many events along the line: total bound 20 and ≤ 4 per prototype
    ev = events_on_line(rng, camera, math.pi / 2, 0.0, 2000, t0=1000, dt=1, sigma=0.2)
    tr.process(ev)
    rows = tr.event_state.buffer_events(0)
    assert len(rows) <= 20
    assert np.bincount(rows[:, 3].astype(int)).max() <= 4
    # the Hough-space sums match the buffer exactly (incremental add/remove never drifts)
    s = tr.event_state.sums[0]
    assert s[0] == len(rows) and s[1] == rows[:, 0].sum() and s[5] == (rows[:, 1] ** 2).sum()


def test_aging_deletes_old_prototypes_and_buffer(rng, camera):
    cfg = TrackerConfig(gamma_e=1.0, gamma_i=0.0, algorithm1=A1(aging_ms=10.0))
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0], [math.pi / 2, 60.0]])
    tr.process(events_on_line(rng, camera, math.pi / 2, 0.0, 200, t0=0, dt=10))
    assert tr.event_state.buffer_len()[0] > 0
    # only the other line gets events for 20 ms of stream time
    tr.process(events_on_line(rng, camera, math.pi / 2, 60.0, 200, t0=3000, dt=100))
    st = tr.event_state
    assert st.buffer_len()[0] == 0 and np.all(st.proto_t[0] < 0)
    assert st.buffer_len()[1] > 0


def test_a_fit_after_aging_shrank_the_buffer_re_anchors_instead_of_moving_the_line(camera):
    # a still camera: B_l ages out in bulk, and the fit of the survivors plus one new event
    # differs from the last fit by sampling noise, not by a motion — the line must not move
    tr = LineTracker(TrackerConfig(gamma_e=1.0, gamma_i=0.0), camera, [[math.pi / 2, 0.0]])
    rng = np.random.default_rng(1)
    u = np.rint(rng.uniform(-60, 60, 40) + camera.cx)
    out = tr.process(make_events(np.arange(40) * 1000, u, np.full(40, round(camera.cy)), 1))
    before = out.lines_px[0].copy()
    n_before = int(tr._ev.sums[0, 0])
    # 30 ms later one event 1 px off the line near one end: aging removes ~a third of B_l
    ev = make_events([69_999], [round(camera.cx + 55)], [round(camera.cy) + 1], 1)
    out = tr.process(ev)
    assert 8 <= tr._ev.sums[0, 0] < n_before  # B_l shrank and its fit is defined …
    assert tr._ev.valid[0] and abs(tr._ev.line[0, 0] - before[0]) > math.radians(0.05)
    assert out.tracked[0]
    assert abs(out.lines_px[0, 0] - before[0]) < 1e-12  # … the fused line did not follow it
    assert abs(out.lines_px[0, 1] - before[1]) < 1e-12


def test_each_line_learns_its_own_scatter_across_it(camera):
    # the residual gate of B_l is the line's own: its usual variance across the line, learned
    # while it is tracked, follows how widely its events scatter (a sharp edge, a blurred one)
    usual, measured = [], []
    for sigma in (0.3, 0.6):
        rng = np.random.default_rng(3)
        tr = LineTracker(EBE, camera, [[math.pi / 2, 0.0]])
        ev = events_on_line(rng, camera, math.pi / 2, 0.0, 6000, dt=50, sigma=sigma)
        for k in range(0, len(ev), 200):
            tr.process(ev[k : k + 200])
        usual.append(tr._fh[0, F_RESID2])
        measured.append(np.var(ev["y"] - camera.cy))  # across the horizontal line
    for u, m in zip(usual, measured, strict=True):
        assert 0.7 * m < u < 1.3 * m, (usual, measured)
    assert usual[1] > 1.3 * usual[0]


def _band_pull(camera, a1: A1, seed: int) -> float:
    """How far (px) a tight line is pulled in the 50 ms after a quarter of its events begin to
    come 1 px off it (its usual scatter then adapts to them, over ten aging_ms)."""
    rng = np.random.default_rng(seed)
    cfg = TrackerConfig(gamma_e=1.0, gamma_i=0.0, algorithm1=a1)
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.5]])  # the pixel row v = cy + 0.5
    pull = 0.0
    for k in range(650):
        u = rng.uniform(-80, 80, 20)
        v = np.full(20, 0.5)
        if k >= 600:  # its usual scatter learned (0.5 s), a band of events on the next row
            v[rng.random(20) < 0.25] = 1.5
        t = k * 1000 + 50 * np.arange(20)
        out = tr.process(make_events(t, np.rint(u + camera.cx), np.rint(v + camera.cy), 1))
        if k >= 600:
            pull = max(pull, abs(out.lines_px[0, 1] - 0.5))
    return pull


def test_events_off_a_tight_line_within_the_fixed_gate_do_not_pull_it(camera):
    # issue 19 item 7: a hovering line's B_l is tight, and events off it but within the fixed
    # 1 px residual gate turned or shifted it; its own gate (2.5 × its usual std, at least
    # 0.3 px) refuses a B_l that they widen
    for seed in range(3):
        kept = _band_pull(camera, A1(), seed)
        pulled = _band_pull(camera, A1(fit_residual_factor=100.0), seed)  # the fixed gate only
        assert kept < 0.3 and pulled > 0.35, (seed, kept, pulled)


def test_centroid_is_baseline_weighted_mean_of_pair_lines(rng):
    # the Hough-space centroid of B_l (fit_buffer) equals the doubled-angle mean of the lines
    # through all pairs of events weighted by their squared baseline (module docstring)
    u = rng.integers(0, 346, 20)
    v = (0.3 * u + rng.normal(0, 2.0, 20) + 50).round().astype(np.int64)
    sums = np.array([20, u.sum(), v.sum(), (u * u).sum(), (u * v).sum(), (v * v).sum()])
    theta, rho, ok = fit_buffer(sums, 172.5, 129.5, 2.0, 1.0)
    assert ok
    i, j = np.triu_indices(20, 1)
    du, dv = u[j] - u[i], v[j] - v[i]
    w = du**2 + dv**2
    phi = np.arctan2(dv, du)  # pair direction
    mean2 = np.angle(np.sum(w * np.exp(2j * phi))) / 2  # doubled-angle weighted mean
    normal = mean2 + np.pi / 2
    d = (theta - normal + np.pi / 2) % np.pi - np.pi / 2
    assert abs(d) < 1e-9
    # ρ is the mean of the events' Hough curves at θ: ρ̄(θ) = mean(u cos θ + v sin θ)
    rho_mean = np.mean((u - 172.5) * np.cos(theta) + (v - 129.5) * np.sin(theta))
    assert abs(rho - rho_mean) < 1e-9


def test_event_tracker_follows_a_translating_line(rng, camera):
    tr = LineTracker(EBE, camera, [[0.3, 10.0]])
    for k in range(60):  # the line moves 0.1 px per packet of 100 events
        tr.process(events_on_line(rng, camera, 0.3, 10.0 + 0.1 * k, 100, t0=k * 1000, dt=10))
    th, rh = tr.lines_px[0]
    # 0.02 rad since prototype_reach_px (was 0.01: 0.015 measured after the stroke fixes)
    assert abs(th - 0.3) < 0.02 and abs(rh - 15.9) < 0.5
