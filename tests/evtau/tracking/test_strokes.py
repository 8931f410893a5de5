"""The failure modes found on the simulated landing pad, each on a small synthetic case.

Strokes (two edges, ON on one and OFF on the other), events on a line's extension beyond its
segment, a crossing stroke's events at a corner, lone edges and clutter in the event frames, and
a line pulled off its stroke that must be reported lost.
"""

import math

import numpy as np
import pytest

from evtau.events.dtype import make_events
from evtau.tracking.event_tracker import fit_buffer
from evtau.tracking.params import Algorithm1Config as A1
from evtau.tracking.params import LossConfig as Loss
from evtau.tracking.params import TrackerConfig
from evtau.tracking.tracker import LineTracker

EBE = TrackerConfig(gamma_e=1.0, gamma_i=0.0)


def _stroke_events(rng, camera, rho, w, n_on, n_off, t0=0, dt=10, along=(-60, 60)):
    """A horizontal stroke (θ = π/2) centred at ρ: ON events at ρ − w, OFF events at ρ + w."""
    s_on = rng.uniform(*along, n_on)
    s_off = rng.uniform(*along, n_off)
    u = np.concatenate([s_on, s_off]) + camera.cx
    v = np.concatenate([np.full(n_on, rho - w), np.full(n_off, rho + w)]) + camera.cy
    p = np.concatenate([np.ones(n_on), np.zeros(n_off)])
    order = rng.permutation(n_on + n_off)
    t = t0 + dt * np.arange(n_on + n_off)
    return make_events(t, np.rint(u[order]), np.rint(v[order]), p[order])


def _edge_sums(u_on, v_on, u_off, v_off):
    """The pixels of an ON and an OFF edge and B_l's sums over them: (u, v, pooled, OFF)."""
    u = np.concatenate([u_on, u_off])
    v = np.concatenate([v_on, v_off])
    return u, v, _sums(u, v), _sums(u_off, v_off)


def _sums(u, v) -> list:
    """The six Hough-space moment sums of B_l (event_tracker) over pixels (u, v)."""
    return [len(u), u.sum(), v.sum(), (u * u).sum(), (u * v).sum(), (v * v).sum()]


def test_fit_of_a_stroke_is_its_centre_line_whatever_the_polarity_balance(rng):
    # 14 ON events on the edge v = −3, 6 OFF on v = +3 (about a centre at v = 0)
    u_on = rng.integers(100, 240, 14)
    u_off = rng.integers(100, 240, 6)
    cy = 129.5
    v_on = np.full(14, round(cy - 3.5))
    v_off = np.full(6, round(cy + 2.5))
    _, _, pooled, off = _edge_sums(u_on, v_on, u_off, v_off)
    th, rh, ok = fit_buffer(np.array(pooled + off), 172.5, cy, 1.5, 1.0)
    assert ok and abs(th - math.pi / 2) < 1e-9
    centre = 0.5 * (v_on[0] + v_off[0]) - cy
    assert abs(rh - centre) < 1e-9
    # the pooled fit (what the tracker did before) is biased towards the ON edge by 1.2 px
    th0, rh0, _ = fit_buffer(np.array(pooled), 172.5, cy, 1.5, 1.0)
    assert rh0 - centre < -1.0


def test_fit_of_a_stroke_with_a_stray_polarity_is_its_majority_edge_not_tilted(rng):
    # 14 ON events on the edge v = −3 and 2 OFF at one end of the edge v = +3 (fewer than the
    # 3 per polarity the stroke fit needs): pooled, the two strays tilt θ; the fit is the ON
    # edge's alone, untilted, at that edge's ρ
    cy = 129.5
    u_on = rng.integers(100, 240, 14)
    u_off = np.array([235, 238])
    v_on = np.full(14, round(cy - 3.5))
    v_off = np.full(2, round(cy + 2.5))
    u, v, pooled, off = _edge_sums(u_on, v_on, u_off, v_off)
    th, rh, ok = fit_buffer(np.array(pooled + off), 172.5, cy, 1.5, 1.0)
    assert ok and abs(th - math.pi / 2) < 1e-9
    assert abs(rh - (v_on[0] - cy)) < 1e-9
    th0, _, _ = fit_buffer(np.array(pooled + [0] * 6), 172.5, cy, 1.5, 1.0)
    assert abs(th0 - math.pi / 2) > math.radians(0.5)  # what the pooled fit did
    # leak events (ON) inside the stroke make the majority no line (its scatter > 1 px)
    u_in = np.array([120, 160, 200, 230])
    v_in = np.full(4, round(cy))
    u2 = np.concatenate([u, u_in])
    v2 = np.concatenate([v, v_in])
    pooled2 = _sums(u2, v2)
    assert fit_buffer(np.array(pooled + off), 172.5, cy, 1.5, 1.0, 2, 1.0)[2]
    assert not fit_buffer(np.array(pooled2 + off), 172.5, cy, 1.5, 1.0, 2, 1.0)[2]


def test_event_tracker_sits_on_the_stroke_centre_not_on_an_edge(rng, camera):
    tr = LineTracker(EBE, camera, [[math.pi / 2, 10.5]])
    ev = _stroke_events(rng, camera, 10.5, 2.0, 300, 150)
    tr.process(ev)
    assert abs(tr.event_lines_px[0, 1] - 10.5) < 0.3
    assert abs(tr.lines_px[0, 1] - 10.5) < 0.3


def test_events_on_the_extension_beyond_the_segment_do_not_become_prototypes(camera):
    cfg = TrackerConfig(gamma_e=1.0, gamma_i=0.0, algorithm1=A1(n_prototypes=6))
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0]])
    cx, cy = int(camera.cx), int(camera.cy)
    # a segment from x = −40 to 0: prototypes at −40, −20, 0
    tr.process(make_events([0, 1, 2], cx + np.array([-40, -20, 0]), cy, 1))
    # a texture event on the line's extension 120 px beyond the segment's end
    out = tr.process(make_events([3], [cx + 120], [cy + 1], 1))
    assert out.n_spurious == 1 and out.n_predictions == 0
    assert (cx + 120) not in tr.event_state.proto_u[0][tr.event_state.proto_t[0] >= 0]
    # the segment may still grow along itself
    out = tr.process(make_events([4], [cx + 25], [cy], 1))
    assert out.n_predictions == 1


def test_events_at_a_corner_just_outside_the_crossing_lines_gate_are_discarded(camera):
    cfg = TrackerConfig(
        gamma_e=1.0, gamma_i=0.0, algorithm1=A1(consistency_px=2.5, crossing_margin_px=2.0)
    )
    # a horizontal line y = 0 and a vertical line x = 40 meeting at a corner
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0], [0.0, 40.0]])
    cx, cy = int(camera.cx), int(camera.cy)
    # events of the vertical stroke 3–4 px from its line (outside its gate), on the horizontal
    # line's band: consistent with the horizontal line only, but near the crossing line
    out = tr.process(make_events([0, 1, 2], cx + np.array([37, 38, 43]), cy, 1))
    assert out.n_discarded_several == 3 and out.n_predictions == 0
    # away from the corner they are taken
    out = tr.process(make_events([3, 4], cx + np.array([-30, -10]), cy, 1))
    assert out.n_predictions == 2


def _frames_run(tr, rng, camera, make, n_packets, t0=0):
    out = None
    for k in range(n_packets):
        out = tr.process(make(t0 + k * 1000))
    return out


@pytest.mark.xfail(
    reason="open: the running half width starts at 0 and passes 1 px (from then on only pairs "
    "within max(1 px, 35 %) of it are associated) after 2 pairs, at 1.5 px, and the 3 px pairs "
    "are locked out; set from the first pair it passes, but a first pair from clutter then sets "
    "a wrong width and the clutter lifetimes fall (8 seeds: safety net 0.89 → 0.84, office "
    "0.96 → 0.87, one seed 0.32). Re-measured 2026-12-18, 16 seeds (mean / worst): the pairs' "
    "mean first: safety net 0.994 / 0.989 → 0.863 / 0.050; the width test only after 7 pairs: "
    "office 0.991 / 0.959 → 0.970 / 0.714",
    strict=True,
)
def test_event_frames_observe_the_stroke_centre_and_its_width(rng, camera):
    cfg = TrackerConfig(frame_events=400)
    tr = LineTracker(cfg, camera, [[math.pi / 2, 12.0]])  # starts 1.5 px off, near one edge

    def make(t):
        return _stroke_events(rng, camera, 10.5, 3.0, 120, 80, t0=t, dt=5)

    _frames_run(tr, rng, camera, make, 60)
    assert abs(tr.lines_px[0, 1] - 10.5) < 0.4
    assert abs(tr._hw[0] - 3.0) < 0.6  # the running half width (it widens the gate)


@pytest.mark.xfail(
    reason="open: a lone edge 0.5 px beyond the stroke's edge is taken for the stroke seen by "
    "that edge (CAND_EDGE, shifted by the half width) and keeps confirming the line. Tried "
    "2026-12-18 (16 seeds, mean / worst): the polarity of the stroke's last pure pair refuting "
    "a lone edge, flying object 0.986 / 0.922 → 0.976 / 0.912; a 25 ms limit on lone-edge-only "
    "confirmation while the other edge is in view, safety net 0.994 / 0.989 → 0.982 / 0.954, "
    "and it broke test_segments' net and test_tracker's pattern-held line. Tried 2026-12-24: a "
    "lone edge refused while B_l holds one polarity: the landing pad's real strokes feed one "
    "polarity for hundreds of events (line 2 of a hover: 421 OFF, 25 ON since its last pair), "
    "and a simulated flight (seed 0, launched after 3.6 s of hover) aborted, tracker lost",
    strict=True,
)
def test_line_pulled_off_its_stroke_is_reported_lost(rng, camera):
    cfg = TrackerConfig(frame_events=400, loss=Loss(lost_missed_frames=3))
    tr = LineTracker(cfg, camera, [[math.pi / 2, 10.5]])

    def stroke(t):
        return _stroke_events(rng, camera, 10.5, 3.0, 120, 80, t0=t, dt=5)

    out = _frames_run(tr, rng, camera, stroke, 40)
    assert out.tracked[0] and tr._hw[0] > 2.0

    # clutter: a single edge 4 px away (a ball's rim sweeping along the line) replaces the stroke
    def clutter(t):
        s = rng.uniform(-60, 60, 200)
        return make_events(
            t + 5 * np.arange(200), np.rint(s + camera.cx), round(14.0 + camera.cy), 1
        )

    out = _frames_run(tr, rng, camera, clutter, 40, t0=40_000)
    assert not out.tracked[0]  # the events still feed it, but no frame confirms it: lost
