"""Snapping a click onto a line: refine_line and detect_near on synthetic strokes."""

import numpy as np

from evtau.events.dtype import make_events
from evtau.geometry.camera import Camera
from evtau.tracking.detector import detect_near, refine_line

CAM = Camera(346, 260, 220.0, 220.0, 172.5, 129.5)


def stroke_events(theta, rho, half_width=2.0, n=1500, noise=400, seed=0):
    """Both edges of a painted stroke (ON on one, OFF on the other) plus background noise."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-150, 150, n)
    side = rng.choice([-1.0, 1.0], n)
    nrm = np.array([np.cos(theta), np.sin(theta)])
    d = np.array([-np.sin(theta), np.cos(theta)])
    p = (rho + side * half_width)[:, None] * nrm + s[:, None] * d + [CAM.cx, CAM.cy]
    p += rng.normal(0, 0.3, p.shape)
    q = np.column_stack([rng.uniform(0, 345, noise), rng.uniform(0, 259, noise)])
    xy = np.concatenate([p, q])
    ok = (xy[:, 0] >= 0) & (xy[:, 0] < 346) & (xy[:, 1] >= 0) & (xy[:, 1] < 260)
    xy = np.round(xy[ok]).astype(int)
    pol = np.concatenate([(side > 0).astype(int), rng.integers(0, 2, noise)])[ok]
    return make_events(np.arange(len(xy)), xy[:, 0], xy[:, 1], pol)


def test_refine_line_lands_on_the_stroke_centre_from_a_rough_start():
    ev = stroke_events(0.6, 30.0)
    got = refine_line(ev, np.array([0.6 + np.radians(4), 33.0]), CAM)
    assert abs(got[0] - 0.6) < np.radians(0.5) and abs(got[1] - 30.0) < 0.5


def test_detect_near_finds_the_line_through_a_click_and_nothing_in_noise():
    ev = stroke_events(2.0, -20.0)
    # a pixel on the stroke centre
    uv = np.array([CAM.cx, CAM.cy]) - 20.0 * np.array([np.cos(2.0), np.sin(2.0)])
    got = detect_near(ev, uv, CAM)
    assert got is not None
    assert abs(got[0] - 2.0) < np.radians(1.0) and abs(got[1] + 20.0) < 1.0
    noise_only = stroke_events(2.0, -20.0, n=0, noise=600, seed=1)
    assert detect_near(noise_only, np.array([60.0, 60.0]), CAM) is None


def concat(*evs):
    ev = np.concatenate(evs)
    ev["t"] = np.arange(len(ev))
    return ev


def test_detect_near_picks_a_wide_strokes_centre_untilted_beside_a_corner():
    # a horizontal stroke 6 px wide whose end meets a vertical one 25 px from the click, with
    # several clicks along it: each gives the horizontal stroke's centre, not an edge and not a
    # diagonal across both edges (which collects as many pixels as one edge)
    rng = np.random.default_rng(3)
    horiz = stroke_events(np.pi / 2, 30.0, half_width=3.0, n=1200, noise=0, seed=4)
    horiz = horiz[horiz["x"] >= 120]
    vert = stroke_events(0.0, 120 - CAM.cx, half_width=3.0, n=1200, noise=300, seed=5)
    vert = vert[vert["y"] >= 30 + CAM.cy - 3]
    ev = concat(horiz, vert)
    for u in (145.0, 160.0, 200.0):
        uv = np.array([u, CAM.cy + 30.0 + rng.uniform(-1, 1)])
        got = detect_near(ev, uv, CAM)
        assert got is not None, u
        assert abs(got[0] - np.pi / 2) < np.radians(1.0) and abs(got[1] - 30.0) < 1.0, (u, got)


def test_detect_near_uses_the_newest_events_where_the_line_moved():
    old = stroke_events(0.3, 10.0, n=1500, noise=0, seed=6)
    new = stroke_events(0.3, 20.0, n=1500, noise=200, seed=7)
    ev = concat(old, new)
    uv = np.array([CAM.cx, CAM.cy]) + 20.0 * np.array([np.cos(0.3), np.sin(0.3)])
    got = detect_near(ev, uv, CAM)
    assert got is not None and abs(got[0] - 0.3) < np.radians(1.0) and abs(got[1] - 20.0) < 1.0
