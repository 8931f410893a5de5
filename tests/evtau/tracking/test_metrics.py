"""Metrics of `evtau track`: segment distance, Canny edges, lifetime; a short simulated descent."""

import json
import math
import re

import numpy as np
import pytest

from evtau.geometry.camera import Camera
from evtau.tracking.metrics import canny_errors_px, lifetime, segment_distance_px

CAM = Camera(346, 260, 220.0, 220.0, 172.5, 129.5)


def test_segment_distance_of_a_shifted_and_a_tilted_line():
    seg = np.array([[[100.0, 129.5], [240.0, 129.5]]])  # horizontal through the centre row
    assert segment_distance_px([[math.pi / 2, 2.0]], seg, CAM)[0] == pytest.approx(2.0)
    # tilted about the segment's middle (x = −2.5 centred): mean |x·sin| over the segment
    d = segment_distance_px([[math.pi / 2 + 0.01, -2.5 * math.cos(math.pi / 2 + 0.01)]], seg, CAM)
    xs = np.linspace(100, 240, 64) - 172.5
    expect = np.mean(
        np.abs(xs * math.cos(math.pi / 2 + 0.01) - (-2.5) * math.cos(math.pi / 2 + 0.01))
    )
    assert d[0] == pytest.approx(expect, rel=1e-6)
    # outside the sensor: NaN
    off = np.array([[[400.0, 10.0], [500.0, 10.0]]])
    assert np.isnan(segment_distance_px([[math.pi / 2, 0.0]], off, CAM)[0])


def test_canny_edges_of_a_stroke_are_its_half_width_from_its_centre_line():
    img = np.full((260, 346), 60, np.uint8)
    img[126:134, 60:290] = 200  # a bright stroke, rows 126..133: edges at 125.5 and 133.5
    truth = np.array([[math.pi / 2, 130.0 - 0.5 - 129.5 + 0.0]])  # centre row 129.5 → ρ = 0
    truth[0, 1] = 0.0
    seg = np.array([[[60.0, 129.5], [289.0, 129.5]]])
    ce = canny_errors_px(img, truth, truth, seg, np.array([4.0]), CAM)
    assert ce.n_pixels[0] > 100
    assert 3.0 < ce.edge_px[0] < 5.0  # both edges, ≈ w from the centre line
    assert ce.line_px[0] < 0.6  # the centre line, to the half pixel Canny places edges at
    shifted = truth + [0.0, 2.0]
    ce2 = canny_errors_px(img, shifted, truth, seg, np.array([4.0]), CAM)
    assert ce2.line_px[0] == pytest.approx(2.0, abs=0.6)


def test_canny_finds_a_stroke_in_a_dark_noisy_frame():
    """A dark DAVIS frame spans a few tens of grey levels with noise: the measure stretches and
    smooths it, so it still finds the stroke's edges (raw Canny at 50/150 finds none)."""
    import cv2

    rng = np.random.default_rng(3)
    img = np.full((260, 346), 14.0)
    img[126:134, 60:290] = 26.0
    img = np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8)
    assert cv2.Canny(img, 50, 150).sum() == 0
    truth = np.array([[math.pi / 2, 0.0]])
    seg = np.array([[[60.0, 129.5], [289.0, 129.5]]])
    ce = canny_errors_px(img, truth, truth, seg, np.array([4.0]), CAM)
    assert ce.n_pixels[0] > 100
    assert 3.0 < ce.edge_px[0] < 5.0
    assert ce.line_px[0] < 0.6
    off = canny_errors_px(img, [[math.pi / 2, 2.0]], truth, seg, np.array([4.0]), CAM)
    assert off.line_px[0] == pytest.approx(2.0, abs=0.6)  # a tracked line 2 px off reads 2 px


def test_lifetime_counts_wrong_lines_as_lost_and_reports_them():
    tracked = np.array([[1, 1], [1, 0], [1, 1], [1, 1]], bool)
    err = np.array([[0.5, 0.5], [0.5, 9.0], [9.0, 0.5], [0.5, np.nan]])
    visible = np.ones((4, 2), bool)
    life, false = lifetime(tracked, err, visible, gate_px=3.0)
    assert life.tolist() == [0.75, 2 / 3]
    assert false.tolist() == [0.25, 0.0]
    with pytest.raises(ValueError, match="expected equal shapes"):
        lifetime(tracked[:2], err, visible)


def test_short_simulated_descent_in_gusts_is_tracked_within_one_pixel():
    """The default light gusts: the vehicle hovers, drifts slowly and changes direction first.

    Few events, mostly one polarity, one edge of each stroke at a time: a line must neither
    snap onto an edge (2 px) nor be declared lost because the camera barely moves.
    """
    from evtau.tracking.cli import run_sim

    r = run_sim("landing_pad", "good", 0.8, canny=False, record=False)
    assert r["tracking_error_px"] < 1.0, r["tracking_error_by_line_px"]
    assert r["lifetime"]["min"] > 0.9, r["lifetime"]
    assert r["false_tracked"]["max"] < 0.02, r["false_tracked"]


def test_track_sim_over_seeds_reports_each_seed_and_their_mean(capsys):
    from evtau.tracking.cli import main

    args = ["sim", "--scene", "office", "--duration", "0.4", "--no-canny", "--json"]
    assert main([*args, "--seeds", "2"]) == 0
    sd = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["seeds"]
    assert sd["n"] == 2 and len(sd["lifetime_min_by_seed"]) == 2
    assert sd["lifetime_min_mean"] == sum(sd["lifetime_min_by_seed"]) / 2
    # each seed is its own flight: seed 1 alone gives the second entry
    assert main([*args, "--set", "sim.seed=1"]) == 0
    one = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert one["lifetime"]["min"] == sd["lifetime_min_by_seed"][1]
    assert one["tracking_error_px"] == sd["tracking_error_px_by_seed"][1]
    assert main([*args, "--seeds", "0"]) == 2  # refused with a reason


def test_track_file_takes_the_lines_segments_and_names_a_bad_one(tmp_path, capsys):
    from evtau.events.dtype import make_events
    from evtau.tracking.cli import main

    rng = np.random.default_rng(0)
    n = 20_000
    t = np.arange(n) * 20
    v = rng.integers(40, 220, n)  # a vertical line x = cx (u = 172 or 173)
    u = np.where(rng.random(n) < 0.5, 172, 173)
    path = tmp_path / "line.npz"
    np.savez(path, events=make_events(t, u, v, t % 2))
    lines = "0,0;1.5708,0"
    ok = ["--lines", lines, "--segments", "172.5,40,172.5,220;-", "--json"]
    assert main([str(path), *ok]) == 0
    assert (
        abs(json.loads(capsys.readouterr().out.strip().splitlines()[-1])["final_lines_px"][0][1])
        < 1
    )
    for segments, why in (
        ("172.5,40,172.5,220", r"--segments: expected 2 segments \(one per line"),
        ("172.5,40,172.5;-", r"--segments: segment 0: expected 'u1,v1,u2,v2'"),
        ("200,40,200,220;-", r"segments_px\[0\]: an endpoint is 27\.5 px from line 0"),
    ):
        assert main([str(path), "--lines", lines, "--segments", segments]) == 2
        assert re.search(why, capsys.readouterr().err), segments


def test_the_papers_canny_measure_on_the_default_descent_is_the_strokes_half_width():
    """README: `canny_error_px` above the paper's 2.23 px because Canny marks the pad's strokes'
    two edges, half a stroke width (3.3 px over the whole descent) from the centre line we track;
    the line fitted to those edge pixels is within 0.6 px of ours, in good light and in the dark
    (whose frames are stretched before Canny)."""
    from evtau.tracking.cli import run_sim

    dark = run_sim("landing_pad", "dark", 2.2, record=False)
    assert abs(dark["canny_error_px"] - dark["stroke_half_width_px"]) < 0.4, dark["canny_error_px"]
    assert dark["n_canny_frames"] > 0 and dark["canny_line_error_px"] < 0.9, dark
    r = run_sim("landing_pad", "good", 2.2, record=False)
    assert abs(r["canny_error_px"] - r["stroke_half_width_px"]) < 0.3, r["canny_error_px"]
    assert r["canny_line_error_px"] < 0.6 and r["tracking_error_px"] < 0.5, r
