"""``evtau bench tracker``: throughput, estimate rate and latency of the line tracker, side by side
with the paper's two baselines on the same recording (paper Section V-A, Table II).

- Tracker: the whole pipeline (split + Algorithm 1 + event frames + EKFs) fed 1 ms packets; input
  events per second of wall time on one core, with 4, 8, 16 and 32 lines (cost per event should
  grow linearly with the number of lines).
- ``rate_hz``: fused line estimates (one per EKF prediction or update) per second of stream time,
  limited by the real-time factor when the tracker is slower than the recording.
- ``latency_p99_ms``: wall time from handing a packet to the tracker to its estimate, 99th pct.
- Method1: OpenCV Canny + HoughLines on APS-like frames at 30 fps; Method2: OpenCV HoughLines on
  images of 2000 events. Their rates are the lower of the data rate and the compute rate.

The recording is synthetic (:mod:`evtau.tracking.synthetic`): moving segments, edge noise and
background noise, with analytic ground truth; the tracking error against it is reported too.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from evtau.tracking.params import TrackerConfig
from evtau.tracking.synthetic import MovingSegments, grid_pattern, line_error_px
from evtau.tracking.tracker import LineTracker

__all__ = ["main", "run"]


def _packets(events: np.ndarray, packet_us: int) -> list[np.ndarray]:
    t = events["t"]
    edges = np.arange(int(t[0]), int(t[-1]) + packet_us + 1, packet_us)
    idx = np.searchsorted(t, edges)
    return [events[a:b] for a, b in zip(idx[:-1], idx[1:], strict=True) if b > a]


def _run_tracker(scene: MovingSegments, events: np.ndarray, cfg: TrackerConfig, packet_us: int):
    packets = _packets(events, packet_us)
    warm = LineTracker(cfg, scene.camera, scene.lines_at(0))
    warm.process(packets[0])  # compile / load the cache outside the timing
    tracker = LineTracker(cfg, scene.camera, scene.lines_at(0))
    lat = np.empty(len(packets))
    n_est = 0
    outs = []
    for i, p in enumerate(packets):
        t0 = time.perf_counter()
        out = tracker.process(p)
        lat[i] = time.perf_counter() - t0
        n_est += out.n_estimates
        outs.append((out.t_us, out.lines_px))
    wall = float(lat.sum())
    errs = [line_error_px(lines, scene.segments_at(t), scene.camera) for t, lines in outs[10:]]
    return {
        "events_per_s": len(events) / wall,
        "n_estimates": n_est,
        "latency_p99_ms": float(np.percentile(lat, 99) * 1e3),
        "error_px": float(np.nanmean(errs)) if errs else float("nan"),
        "lifetime_min": float(min(h.lifetime for h in tracker.health())),
    }


def _method2(events: np.ndarray, camera, n: int = 2000) -> tuple[float, int]:
    """OpenCV Hough on binary images of n events; returns (compute Hz, frames)."""
    import cv2

    img = np.zeros((camera.height, camera.width), dtype=np.uint8)
    frames = len(events) // n
    t0 = time.perf_counter()
    for f in range(frames):
        e = events[f * n : (f + 1) * n]
        img[:] = 0
        img[e["y"], e["x"]] = 255
        cv2.HoughLines(img, 1, np.pi / 180, 40)
    return frames / (time.perf_counter() - t0), frames


def _method1(scene: MovingSegments, duration_s: float, fps: float = 30.0) -> float:
    """OpenCV Canny + Hough on APS-like frames; returns the compute Hz."""
    import cv2

    times = np.arange(0.0, duration_s, 1.0 / fps) * 1e6
    images = [scene.render_aps(t, seed=i) for i, t in enumerate(times)]
    t0 = time.perf_counter()
    for im in images:
        cv2.HoughLines(cv2.Canny(im, 50, 150), 1, np.pi / 180, 60)
    return len(images) / (time.perf_counter() - t0)


def run(
    duration_s: float = 1.0, event_rate_hz: float = 1.2e6, packet_us: int = 1000, seed: int = 0
):
    """Everything in one run; returns the result dictionary."""
    cfg = TrackerConfig()
    by_lines: dict[str, float] = {}
    ns_per_event: dict[str, float] = {}
    main_res = None
    scene4 = ev4 = None
    for n in (4, 8, 16, 32):
        segs = grid_pattern(n)
        scene = MovingSegments(segs)
        noise = 0.1 * event_rate_hz
        ev = scene.events(duration_s, (event_rate_hz - noise) / n, noise, seed=seed)
        res = _run_tracker(scene, ev, cfg, packet_us)
        by_lines[str(n)] = res["events_per_s"]
        ns_per_event[str(n)] = 1e9 / res["events_per_s"]
        if n == 4:
            main_res, scene4, ev4 = res, scene, ev
    assert main_res is not None and scene4 is not None and ev4 is not None
    stream_s = (int(ev4["t"][-1]) - int(ev4["t"][0])) * 1e-6
    data_rate = len(ev4) / stream_s
    realtime = min(1.0, main_res["events_per_s"] / data_rate)
    rate_hz = main_res["n_estimates"] / stream_s * realtime
    m2_compute, m2_frames = _method2(ev4, scene4.camera, cfg.frame_events)
    method2 = min(m2_frames / stream_s, m2_compute)
    m1_compute = _method1(scene4, duration_s)
    method1 = min(30.0, m1_compute)
    ls = np.array([4, 8, 16, 32], dtype=float)
    cost = np.array([ns_per_event[k] for k in ("4", "8", "16", "32")])
    slope, intercept = np.polyfit(ls, cost, 1)
    r2 = 1.0 - np.sum((cost - (slope * ls + intercept)) ** 2) / np.sum((cost - cost.mean()) ** 2)
    return {
        "source": "synthetic",
        "duration_s": stream_s,
        "recording_events_per_s": data_rate,
        "events_per_s": main_res["events_per_s"],
        "events_per_s_by_lines": by_lines,
        "ns_per_event_by_lines": ns_per_event,
        "cost_fit_ns": {"per_line": float(slope), "intercept": float(intercept), "r2": float(r2)},
        "rate_hz": rate_hz,
        "latency_p99_ms": main_res["latency_p99_ms"],
        "packet_us": packet_us,
        "method1_rate_hz": method1,
        "method1_compute_hz": m1_compute,
        "method2_rate_hz": method2,
        "method2_compute_hz": m2_compute,
        "ratio_vs_method1": rate_hz / method1,
        "ratio_vs_method2": rate_hz / method2,
        "tracking_error_px": main_res["error_px"],
        "lifetime_min": main_res["lifetime_min"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evtau bench tracker", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object as the last line"
    )
    parser.add_argument("--duration", type=float, default=1.0, help="recording length, s")
    parser.add_argument("--rate", type=float, default=1.2e6, help="recording event rate, events/s")
    parser.add_argument("--packet-us", type=int, default=1000, help="packet length, µs")
    parser.add_argument("--seed", type=int, default=0)
    ns = parser.parse_args(argv)
    if ns.duration <= 0 or ns.rate <= 0 or ns.packet_us <= 0:
        parser.error("--duration, --rate and --packet-us must be > 0")
    r = run(ns.duration, ns.rate, ns.packet_us, ns.seed)
    print(
        f"recording: synthetic, {r['duration_s']:.2f} s, {r['recording_events_per_s'] / 1e6:.2f} M events/s"
    )
    for n, eps in r["events_per_s_by_lines"].items():
        print(
            f"  {n:>2} lines: {eps / 1e6:6.2f} M events/s  ({r['ns_per_event_by_lines'][n]:.0f} ns/event)"
        )
    f = r["cost_fit_ns"]
    print(
        f"  cost ≈ {f['intercept']:.0f} + {f['per_line']:.1f}·L ns/event (linear fit R² = {f['r2']:.3f})"
    )
    print(
        f"fused estimates: {r['rate_hz']:.0f} Hz, packet→estimate latency p99 {r['latency_p99_ms']:.3f} ms"
    )
    print(
        f"Method1 (Hough on APS, 30 fps): {r['method1_rate_hz']:.1f} Hz (compute {r['method1_compute_hz']:.0f} Hz)"
    )
    print(
        f"Method2 (Hough on 2000-event frames): {r['method2_rate_hz']:.1f} Hz (compute {r['method2_compute_hz']:.0f} Hz)"
    )
    print(
        f"ratios: tracker/Method1 = {r['ratio_vs_method1']:.0f}×, tracker/Method2 = {r['ratio_vs_method2']:.0f}×"
    )
    print(f"tracking error vs analytic lines (4 lines): {r['tracking_error_px']:.3f} px")
    if ns.json:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
