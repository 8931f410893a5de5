"""Health: silence is not loss, implausible motion is, lone edges do not move a stroke's line."""

import math

import numpy as np
import pytest
from conftest import events_on_line

from evtau.events.dtype import make_events
from evtau.tracking.params import LossConfig as Loss
from evtau.tracking.params import TrackerConfig
from evtau.tracking.synthetic import line_error_px
from evtau.tracking.tracker import LineTracker

SEG = np.array([[[-100.0, 0.0], [100.0, 0.0]]])  # centred px: the horizontal line θ = π/2, ρ = 0


def _feed(tr, rng, camera, lines, t, n_ms, per_ms=200):
    out = None
    for _ in range(n_ms):
        ev = [events_on_line(rng, camera, *l, per_ms, t0=t, dt=1000 // per_ms) for l in lines]
        ev = np.sort(np.concatenate(ev), order="t") if ev else make_events([], [], [], [])
        out = tr.process(ev)
        t += 1000
    return out, t


def test_a_still_camera_makes_a_line_stale_not_lost(rng, camera):
    cfg = TrackerConfig(frame_events=400, loss=Loss(stale_age_ms=50.0, lost_age_ms=100.0))
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0], [0.0, 30.0]])
    out, t = _feed(tr, rng, camera, [[math.pi / 2, 0.0], [0.0, 30.0]], 0, 30)
    assert out.tracked.all() and not out.stale.any()
    before = out.lines_px.copy()
    for _ in range(500):  # half a second without a single event: the camera does not move
        out = tr.process(make_events([t], [0], [0], 1))  # one stray pixel far from both lines
        t += 1000
    assert out.tracked.all(), [h.lost_reason for h in tr.health()]
    assert out.stale.all() and all(h.stale for h in tr.health())
    assert np.allclose(out.lines_px, before)  # the last estimate stands
    out, t = _feed(tr, rng, camera, [[math.pi / 2, 0.0], [0.0, 30.0]], t, 5)
    assert out.tracked.all() and not out.stale.any()


def test_silence_while_the_other_lines_move_is_loss(rng, camera):
    cfg = TrackerConfig(frame_events=400, loss=Loss(lost_age_ms=40.0))
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0], [0.0, 30.0]])
    out, t = _feed(tr, rng, camera, [[math.pi / 2, 0.0], [0.0, 30.0]], 0, 20)
    out, t = _feed(tr, rng, camera, [[0.0, 30.0]], t, 60)  # line 0 occluded
    assert not out.tracked[0] and out.tracked[1]
    assert tr.health()[0].lost_reason == "silent while the scene moves"


def test_a_line_does_not_follow_clutter_that_turns_faster_than_a_vehicle_can(rng, camera):
    # the true line is occluded; a short contour through its middle turns at 6 rad/s (the
    # tangent of a ball's rim rolling past): the line must never be reported tracked and wrong
    cfg = TrackerConfig(gamma_e=1.0, gamma_i=0.0)
    tr = LineTracker(cfg, camera, [[math.pi / 2, 0.0]])
    out, t = _feed(tr, rng, camera, [[math.pi / 2, 0.0]], 0, 30)
    assert out.tracked[0]
    wrong_and_tracked = 0
    for i in range(150):
        th = math.pi / 2 + 6.0 * i * 1e-3
        ev = events_on_line(rng, camera, th, 0.0, 200, t0=t, dt=5, along=(-25, 25))
        out = tr.process(ev)
        t += 1000
        err = line_error_px(out.lines_px, SEG, camera)[0]
        wrong_and_tracked += bool(out.tracked[0] and err > 3.0)
    assert wrong_and_tracked == 0
    assert not out.tracked[0]
    assert tr.health()[0].lost_reason == "implausibly fast motion"


def test_lone_edges_of_a_stroke_of_unknown_width_do_not_move_its_centre_line(rng, camera):
    # a stroke of half width 2 px centred on ρ = 0 seen by its ON edge only (slow motion,
    # asymmetric thresholds): the line starts on the centre and must stay there
    tr = LineTracker(TrackerConfig(frame_events=400), camera, [[math.pi / 2, 0.0]])
    out, t = _feed(tr, rng, camera, [[math.pi / 2, 2.0]], 0, 200, per_ms=20)
    assert tr._fr.counters[3] > 20  # event frames were made and saw the edge
    assert out.tracked[0]
    assert abs(out.lines_px[0, 1]) < 1.0, out.lines_px  # not snapped onto the edge (2 px)


def _mixed_polarity(rng, ev):
    ev = ev.copy()
    ev["p"] = rng.integers(0, 2, size=ev.size)
    return ev


def test_a_thin_line_is_told_from_a_stroke_by_its_buffer_and_observed_at_once(rng, camera):
    # a thin line (ON and OFF events on the same edge) 1.5 px from where the tracker starts:
    # within unknown_half_width_px a lone Hough peak is ambiguous until the width is known; the
    # buffer's coinciding polarities tell it within a few frames (not thin_line_frames)
    cfg = TrackerConfig(frame_events=400, loss=Loss(thin_line_frames=1000))
    tr = LineTracker(cfg, camera, [[math.pi / 2, 1.5]])
    t = 0
    for _ in range(40):
        ev = events_on_line(rng, camera, math.pi / 2, 0.0, 200, t0=t, dt=5)
        out = tr.process(_mixed_polarity(rng, ev))
        t += 1000
    assert out.tracked[0] and abs(out.lines_px[0, 1]) < 0.5, out.lines_px


@pytest.mark.parametrize("seed", range(8))
def test_a_stroke_started_near_one_edge_goes_to_its_centre(seed, camera):
    # the same start near one edge of a stroke of half width 2 px (ON on one edge, OFF on the
    # other): the edges are 4 px apart, not thin; the line goes to the centre, not onto an
    # edge, and learns the width (several seeds: a frame's tilted lone-edge candidate accepted
    # early can hold the line off the paired candidates for tens of frames)
    rng = np.random.default_rng(seed)
    cfg = TrackerConfig(frame_events=400, loss=Loss(thin_line_frames=1000))
    tr = LineTracker(cfg, camera, [[math.pi / 2, 1.5]])
    t = 0
    for _ in range(40):
        on = events_on_line(rng, camera, math.pi / 2, 2.0, 100, t0=t, dt=10)
        off = events_on_line(rng, camera, math.pi / 2, -2.0, 100, t0=t + 5, dt=10)
        off["p"] = 0
        out = tr.process(np.sort(np.concatenate([on, off]), order="t"))
        t += 1000
    assert out.tracked[0] and abs(out.lines_px[0, 1]) < 0.5, out.lines_px
    assert abs(out.lines_px[0, 0] - math.pi / 2) < math.radians(1.0), out.lines_px
    assert math.isclose(tr.health()[0].half_width_px, 2.0, abs_tol=0.5)
