"""Tracking through a real lens (#21): the example DAVIS346 calibration (k1 = −0.345), rendered
with its distortion, tracked in undistorted pixels through the camera's table."""

from __future__ import annotations

import numpy as np
import pytest

from evtau.geometry.lines import closest_representation
from evtau.tracking.cli import run_sim

EXAMPLE = "camera.calibration=cameras/davis346_example.toml"


def test_the_default_descent_through_the_example_lens_is_tracked_to_half_a_pixel():
    """README (lens table): 0.47 px and a 99.5 % lifetime in good light; the issue's bound is
    0.5 px and 99 %."""
    r = run_sim("landing_pad", "good", overrides=(EXAMPLE,), canny=False, record=False)
    assert r["tracking_error_px"] <= 0.5, r["tracking_error_px"]
    assert r["lifetime"]["min"] >= 0.99, r["lifetime"]
    assert r["false_tracked"]["max"] <= 0.01, r["false_tracked"]


def test_without_the_table_the_same_descent_is_lost(monkeypatch):
    """The table is what makes it work: events taken at their sensor pixels are bent off the
    straight lines by pixels (measured: 10 px mean error, 55 % lifetime over 2.5 s)."""
    import evtau.tracking.tracker as tracker

    monkeypatch.setattr(tracker, "kernel_table", lambda camera: np.zeros((0, 2), np.float32))
    r = run_sim("landing_pad", "good", 1.6, overrides=(EXAMPLE,), canny=False, record=False)
    assert r["tracking_error_px"] > 1.0, r["tracking_error_px"]  # measured 1.5 (pinhole: 0.34)


def test_the_detector_finds_the_pads_lines_through_the_lens():
    from evtau.config import load_config
    from evtau.sim.simulation import Simulation
    from evtau.tracking.detector import detect_lines, detect_near

    cfg = load_config(None, [EXAMPLE, "sim.start_position_m=[0, 0, -1.3]"])
    sim = Simulation(cfg)
    ev = np.concatenate([sim.advance(0.002).events for _ in range(60)])
    gt = sim.ground_truth()
    truth = gt.hough_px[gt.tracked]
    half = gt.half_width_px[gt.tracked]
    assert np.all(np.abs(truth[:, 1]) > 70)  # out where the lens bends lines most
    found, _ = detect_lines(ev[-4000:], sim.camera, max_lines=8)
    for line, hw in zip(truth, half, strict=True):  # a stroke's edge or its centre
        d = np.abs(found - np.array([closest_representation(line, f) for f in found]))
        best = int(np.argmin(d[:, 1] + 10 * d[:, 0]))
        assert d[best, 1] < hw + 1.0 and np.degrees(d[best, 0]) < 0.5, (line, found[best])
    # a click on the north stroke's middle (undistorted pixels, as the view shows them)
    th, rh = truth[0]
    click = np.array([sim.camera.cx, sim.camera.cy]) + rh * np.array([np.cos(th), np.sin(th)])
    near = detect_near(ev, click, sim.camera)
    assert near is not None
    near = closest_representation(truth[0], near)
    assert abs(near[1] - rh) < 1.0 and np.degrees(abs(near[0] - th)) < 0.5, (truth[0], near)


@pytest.mark.parametrize("with_table", [True, False])
def test_the_event_view_puts_a_strokes_events_on_its_edges_through_the_table(with_table):
    """The dashboard's event view places events at their undistorted pixels, where the tracked
    and goal lines are drawn: the north stroke's events lie on its two straight edges (ρ ± w)."""
    from evtau.config import load_config
    from evtau.sim.simulation import Simulation
    from groundstation.dashboard.overlay import display_table, event_counts

    cfg = load_config(None, [EXAMPLE, "sim.start_position_m=[0, 0, -1.3]"])
    sim = Simulation(cfg)
    sim.set_velocity_body(0.0, 0.0, 0.4, 0.0)  # descending: the strokes sweep outwards
    sim.advance(0.3)
    ev = np.concatenate([sim.advance(0.002).events for _ in range(10)])
    cam = sim.camera
    table = display_table(cam) if with_table else None
    counts = event_counts(ev, cam.width, cam.height, "count", len(ev), table).sum(axis=2)
    gt = sim.ground_truth()
    (th, rh), hw, seg = gt.hough_px[0], gt.half_width_px[0], gt.endpoints_px[0]
    v, u = np.nonzero(counts)
    d = (u - cam.cx) * np.cos(th) + (v - cam.cy) * np.sin(th) - rh
    lo, hi = sorted(seg[:, 0])
    near = (u > lo + 15) & (u < hi - 15) & (np.abs(d) < hw + 6)  # the stroke, not its corners
    assert near.sum() > 100
    off_edge = np.average(np.abs(np.abs(d[near]) - hw), weights=counts[v[near], u[near]])
    # measured 0.48 px through the table, 2.9 px without
    if with_table:
        assert off_edge < 0.8, off_edge
    else:
        assert off_edge > 1.8, off_edge
