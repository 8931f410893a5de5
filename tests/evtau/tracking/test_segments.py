"""Known segments: only the pixels along a line's segment vote in its event-frame Hough, and the
rigid pattern carries the segments as the vehicle moves."""

import math

import numpy as np
import pytest
from conftest import frame_candidate

from evtau.geometry.camera import Camera
from evtau.tracking.packet import (
    F_PHI,
    F_RHO0,
    F_SCALE,
    F_SEG,
    F_THETA0,
    F_TX,
    F_TY,
    N_FHEALTH,
    pattern_similarity,
    segment_intervals,
)
from evtau.tracking.params import TrackerConfig
from evtau.tracking.tracker import LineTracker

# the 4 sides of a square pad (centred px): θ, ρ and their segments (corner to corner)
SIDES = np.array([[0.0, 40.0], [math.pi / 2, 40.0], [0.0, -40.0], [math.pi / 2, -40.0]])
CORNERS = np.array(
    [
        [[40.0, -40.0], [40.0, 40.0]],
        [[40.0, 40.0], [-40.0, 40.0]],
        [[-40.0, 40.0], [-40.0, -40.0]],
        [[-40.0, -40.0], [40.0, -40.0]],
    ]
)


def _along(theta, p):
    return -p[..., 0] * math.sin(theta) + p[..., 1] * math.cos(theta)


def test_the_segments_move_with_the_pattern():
    # the vehicle yawed 7°, climbed (scale 0.8) and drifted: the image moved by x' = s R x + t
    phi, s, t = math.radians(7.0), 0.8, np.array([6.0, -4.0])
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    moved = s * CORNERS @ R.T + t
    th = SIDES[:, 0] + phi
    x = np.column_stack([th, s * SIDES[:, 1] + t[0] * np.cos(th) + t[1] * np.sin(th)])
    fh = np.zeros((4, N_FHEALTH))
    fh[:, F_THETA0], fh[:, F_RHO0] = SIDES[:, 0], SIDES[:, 1]
    fh[:, F_SEG : F_SEG + 4] = CORNERS.reshape(4, 4)
    got_phi, got_s, tx, ty, ok = pattern_similarity(x, np.zeros(4, dtype=np.int8), fh)
    assert ok and math.isclose(got_phi, phi) and math.isclose(got_s, s)
    assert np.allclose((tx, ty), t)
    fh[:, F_SCALE], fh[:, F_PHI], fh[:, F_TX], fh[:, F_TY] = got_s, got_phi, tx, ty
    seg = np.zeros((4, 2))
    segment_intervals(x, fh, 5.0, seg)
    for k in range(4):
        a = _along(x[k, 0], moved[k])
        assert np.allclose(seg[k], (a.min() - 5.0, a.max() + 5.0)), k
    # a line without a known segment, or margin 0: every pixel votes (lo = hi)
    fh[2, F_SEG : F_SEG + 4] = np.nan
    segment_intervals(x, fh, 5.0, seg)
    assert seg[2, 0] == seg[2, 1] and seg[0, 1] > seg[0, 0]
    segment_intervals(x, fh, 0.0, seg)
    assert np.all(seg[:, 0] == seg[:, 1])


def _edge(xs, rho, pol):
    return xs.astype(float), np.full(xs.size, float(rho)), np.full(xs.size, float(pol))


def test_only_the_pixels_along_the_segment_vote(rng):
    # the stroke (half width 2) of the segment x ∈ [−40, 40], seen by 30 pixels per edge, and a
    # denser stroke-like pair of clutter 6 px beside it, beyond its end (x ∈ [60, 160]: the
    # strands of a net along the line's extension)
    xs = rng.choice(np.arange(-40, 40), 30, replace=False)
    xc = rng.choice(np.arange(60, 160), 80, replace=False)
    parts = [
        _edge(xs, -2.0, 1.0),
        _edge(xs, 2.0, -1.0),
        _edge(xc, 4.0, 1.0),
        _edge(xc, 8.0, -1.0),
    ]
    x, y, p = (np.concatenate(a) for a in zip(*parts, strict=True))
    # the whole line votes: the clutter outvotes the stroke (its edges are under half the
    # peak) and the line is observed off the stroke (on the clutter, or a tilted blend of both)
    c = frame_candidate(x, y, p, (0.0, 0.0))
    assert c[2] > 0 and abs(c[1]) > 1.5
    # the segment votes (along = −x for this line): the stroke's centre
    c = frame_candidate(x, y, p, (-45.0, 45.0))
    assert c[2] > 0 and abs(c[1]) < 0.3 and abs(c[4] - 2.0) < 0.3
    assert abs(c[0] - math.pi / 2) < math.radians(0.3)


def test_a_segment_needs_fewer_votes_than_a_whole_line(rng):
    # a stroke seen by 10 pixels per edge (few events, in the dark): under the whole line's
    # threshold (12) nothing is found; within its segment (8) the stroke's centre
    xs = rng.choice(np.arange(-40, 40), 10, replace=False)
    parts = [_edge(xs, -1.5, 1.0), _edge(xs, 2.5, -1.0)]  # centred on the line y = 0.5
    x, y, p = (np.concatenate(a) for a in zip(*parts, strict=True))
    assert frame_candidate(x, y, p, (0.0, 0.0))[2] < 0  # no structure
    c = frame_candidate(x, y, p, (-45.0, 45.0))
    assert c[2] == 20 and abs(c[1] - 0.5) < 0.3 and abs(c[4] - 2.0) < 0.3


def test_segments_are_checked_against_their_lines():
    cam = Camera(width=346, height=260, fx=200.0, fy=200.0, cx=172.5, cy=129.5)
    px = CORNERS + (cam.cx, cam.cy)
    tr = LineTracker(TrackerConfig(), cam, SIDES, segments_px=px)
    assert np.allclose(tr.segments_px, px)
    assert np.allclose(tr.current_segments_px, px)  # a new tracker: its start ones
    # where the pattern's similarity carries them (a recording starts from these)
    phi, sc, t = math.radians(-5.0), 1.25, np.array([3.0, -7.0])
    fh = tr._fh
    fh[:, F_PHI], fh[:, F_SCALE], fh[:, F_TX], fh[:, F_TY] = phi, sc, t[0], t[1]
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    assert np.allclose(tr.current_segments_px, sc * CORNERS @ R.T + t + (cam.cx, cam.cy))
    fh[:, F_PHI] = np.nan  # the similarity not determined: none
    assert np.isnan(tr.current_segments_px).all()
    partly = px.copy()
    partly[1] = np.nan  # a line without a known segment
    tr.reset(SIDES, segments_px=partly)
    assert np.isnan(tr.segments_px[1]).all() and np.isfinite(tr.segments_px[0]).all()
    with pytest.raises(ValueError, match=r"segments_px: expected shape \(4, 2, 2\)"):
        LineTracker(TrackerConfig(), cam, SIDES, segments_px=px[:3])
    off = px.copy()
    off[2, 0, 0] += 10.0  # 10 px off line 2 (x = −40)
    with pytest.raises(ValueError, match=r"segments_px\[2\]: an endpoint is 10\.0 px from line 2"):
        LineTracker(TrackerConfig(), cam, SIDES, segments_px=off)
    half = px.copy()
    half[0, 1] = np.nan
    with pytest.raises(ValueError, match=r"segments_px\[0\]: expected finite endpoints or all NaN"):
        LineTracker(TrackerConfig(), cam, SIDES, segments_px=half)


def test_under_a_net_the_segments_keep_the_pad_tracked():
    # the first 1.2 s of the safety-net hover, seeds 2–4: without segments the strands along the
    # rest of the image width pull all four lines off the pad together (the rigid check cannot
    # see a common drift), with them the pad stays tracked. Three seeds, not one: each fix of
    # the tracker moved which single seed showed it (seed 1 until 2026-12-24, seed 0 after)
    from evtau.tracking.cli import run_sim

    def fly(*overrides):
        runs = [
            run_sim("safety_net", "good", 1.2, overrides=(f"sim.seed={s}", *overrides), canny=False)
            for s in (2, 3, 4)
        ]
        return [r["lifetime"]["min"] for r in runs], [r["false_tracked"]["max"] for r in runs]

    life, false = fly()
    assert min(life) >= 0.95 and max(false) <= 0.03, (life, false)
    # 0.887 / 0.905 / 0.966 and 11.3 / 8.3 / 2.5 % false (2026-12-25); with them 0.98 / 0.99 / 0.97
    life, false = fly("tracker.frames.segment_margin_px=0")
    assert np.mean(life) < 0.93 and np.mean(false) > 0.05, (life, false)
