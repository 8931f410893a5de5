"""``evtau bench tracker``: the same work for every method, measured in one run."""

import json

import numpy as np
import pytest

from evtau.tracking import bench
from evtau.tracking.baselines import HoughBaseline, associate_peaks
from evtau.tracking.params import TrackerConfig
from evtau.tracking.synthetic import MovingSegments, grid_pattern, line_error_px


@pytest.fixture(scope="module")
def result():
    # a slow recording: a data-bound rate ratio would be ~2000 estimates per event frame
    return bench.run(duration_s=0.3, event_rate_hz=3e5)


def test_ratios_are_events_per_second_of_compute(result):
    r = result
    assert r["ratio_vs_method2"] == pytest.approx(r["events_per_s"] / r["method2_events_per_s"])
    assert r["ratio_vs_method1"] == pytest.approx(r["events_per_s"] / r["method1_events_per_s"])
    # compute-bound: every method digests the recording faster than it comes (this machine)
    for p in ("", "method2_", "method1_"):
        assert r[p + "events_per_s"] > r["recording_events_per_s"]
        assert r[p + "cpu_s_per_s"] == pytest.approx(
            r["recording_events_per_s"] / r[p + "events_per_s"], rel=0.02
        )
    # Method 2 digests 2000 events per refresh; the ratio is of work, not of a definition
    assert r["method2_events_per_s"] == pytest.approx(2000 * r["method2_refresh_hz"])
    assert 0.2 < r["ratio_vs_method2"] < 50


def test_each_method_is_graded_against_the_truth(result):
    r = result
    assert r["error_px"] < 0.5 and r["lifetime_truth"] >= 0.95
    # the baselines track too, less well: Hough's 1 px / 0.5° bins, Canny's stroke edges
    assert r["error_px"] < r["method2_error_px"] < 2.0
    assert r["method1_error_px"] < 4.0
    assert r["event_to_estimate_p99_ms"] < r["method1_event_to_estimate_p99_ms"]


def test_through_the_example_lens_the_tracker_is_as_accurate(result):
    """Events bent by a real lens (k1 = −0.345) and undistorted by the table: tracked as well
    as the pinhole's (measured 0.27 vs 0.26 px, both 100 %)."""
    ln = result["lens"]
    assert ln["calibration"].endswith("davis346_example.toml")
    assert ln["error_px"] < 0.5 and ln["lifetime_truth"] >= 0.95, ln
    assert ln["events_per_s"] > result["recording_events_per_s"]


def test_the_synthetic_scene_bends_its_events_through_a_lens():
    from evtau.config import load_config
    from evtau.geometry.camera import Camera
    from evtau.geometry.undistort import undistort_map

    lens = Camera.from_config(load_config(None, [f"camera.calibration={bench.LENS}"]).camera)
    scene = MovingSegments(grid_pattern(4), camera=lens, omega_rad_s=0.0, amplitude_px=(0, 0))
    ev = scene.events(0.05, 100_000, 0.0, edge_sigma_px=0.0)
    uv = undistort_map(lens).apply(ev["x"], ev["y"]) - [lens.cx, lens.cy]
    raw = np.column_stack([ev["x"], ev["y"]]).astype(float) - [lens.cx, lens.cy]
    th, rh = scene.lines_at(0)[2]  # a horizontal segment, 55 px above the centre
    # its events between the vertical segments (x = ±75 px): undistorted, on the straight
    # segment to the pixel's rounding; at their sensor pixels, bowed by pixels
    for pts, through in ((uv, True), (raw, False)):
        mid = np.abs(pts[:, 0]) < 60
        d = np.abs(pts[:, 0] * np.cos(th) + pts[:, 1] * np.sin(th) - rh)
        d = d[mid & (d < 12)]
        assert len(d) > 100
        if through:
            assert d.max() < 0.75, d.max()
        else:
            assert np.percentile(d, 90) > 1.5, np.percentile(d, 90)


def test_per_stage_costs_by_lines(result):
    st = result["stages_by_lines"]
    assert set(st) == {"4", "8", "16", "32"}
    for s in st.values():
        assert s["step_us"] == pytest.approx(s["tracker_us_per_packet"] + s["servo_us"], rel=1e-6)
        assert s["servo_us"] > 0
    assert st["32"]["ns_per_event"] > st["4"]["ns_per_event"]


def test_json_is_the_last_line(capsys):
    assert bench.main(["--json", "--duration", "0.1", "--rate", "3e5"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert "Method 2" in "\n".join(out[:-1])
    assert json.loads(out[-1])["lines"] == 4


def test_association_takes_the_nearest_peak_once_in_either_representation():
    lines = np.array([[0.5, 10.0], [0.52, 14.0], [2.0, -30.0]])
    peaks = np.array([[0.51, 11.0], [0.5 + np.pi, -13.0], [2.5, -30.0]])
    out = associate_peaks(lines, peaks, np.radians(4.0), 6.0, 100.0)
    assert out[0] == pytest.approx([0.51, 11.0])  # nearer of the two to line 0
    assert out[1, 1] == pytest.approx(13.0)  # the flipped representation, ρ sign follows
    assert out[1, 0] == pytest.approx(0.5, abs=1e-9)
    assert out[2] == pytest.approx(lines[2])  # 29° away: outside the gate, keeps its estimate


def test_method2_follows_moving_lines():
    scene = MovingSegments(grid_pattern(4))
    ev = scene.events(0.2, 2.7e5, 3e4, seed=3)
    cfg = TrackerConfig()
    base = HoughBaseline(cfg, scene.camera, scene.lines_at(0), min_votes=40)
    for f in range(len(ev) // 2000):
        e = ev[f * 2000 : (f + 1) * 2000]
        lines = base.event_frame(e)
    err = line_error_px(lines, scene.segments_at(float(e["t"][-1])), scene.camera)
    assert np.all(err < 2.0)
