"""``evtau bench tracker``: the line tracker beside the paper's two baselines, the same work on
the same recording, compute-bound on one core (paper Section V-A, Table II).

Every method keeps the same 4-line set current over the same recording, as fast as it can
(nothing waits for the data), and is timed on the wall clock in this one process:

- **ours**: the whole pipeline (split + Algorithm 1 + event frames + EKFs), fed packets of
  ``--packet-us`` of the recording; every event updates a line, every packet ends with the whole
  line set current.
- **Method 2**: OpenCV Hough on binary images of 2000 events, peaks associated with the lines by
  the tracker's own rule (:mod:`evtau.tracking.baselines`).
- **Method 1**: OpenCV Canny + Hough on the recording's APS frames (30 fps), same association.

Figures per method, all measured:

- ``*events_per_s``: events of the recording digested per second of compute. Method 1 reads APS
  frames, not events: its figure is the recording's events per second of the compute it needs to
  keep up with the recording's frames (data rate × compute frame rate / fps).
- ``*cpu_s_per_s``: compute seconds per second of recording at its event rate (< 1 keeps up).
- ``*refresh_hz``: line-set refreshes per second of compute (ours: packets; baselines: frames).
- ``*latency_ms``: compute per refresh (p99), and event-to-estimate (p99): the wait for the
  refresh's data at the recording's rate (a packet, 2000 events, a frame period) plus compute.
- ``*commands_per_s``: refreshes per second of compute with one velocity command each
  (:func:`evtau.guidance.bench.command_fn`, the runtime's servo): Table II's second row.
- ``*error_px`` against the analytic lines, and ``*lifetime_truth``: the fraction of refreshes
  each line is within ``TRUTH_GATE_PX`` of its true line, worst line (measured against truth,
  unlike ``lifetime_self``, the tracker's own health flag).

``ratio_vs_method1`` and ``ratio_vs_method2`` are ratios of ``events_per_s``: compute-bound, the
same recording, one run. The per-stage costs (tracker per packet, servo, whole step) and the
tracker's cost per event are given for 4, 8, 16 and 32 lines (the paper's linear-cost claim).

The recording is synthetic (:mod:`evtau.tracking.synthetic`): moving segments, edge noise and
background noise, with analytic ground truth.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from evtau.events.dtype import time_packets
from evtau.tracking.baselines import HoughBaseline
from evtau.tracking.synthetic import MovingSegments, grid_pattern, line_error_px
from evtau.tracking.tracker import LineTracker

__all__ = ["TRUTH_GATE_PX", "main", "run"]

TRUTH_GATE_PX = 2.0  # a line within this of its true line (mean distance along it) is tracked
APS_FPS = 30.0
LINES = (4, 8, 16, 32)
LENS = "cameras/davis346_example.toml"  # a 4 mm lens, k1 = −0.345 (config/cameras)


def _truth(scene: MovingSegments, estimates: list[tuple[float, np.ndarray]]) -> dict[str, float]:
    """Error and lifetime against the analytic lines, skipping the first refreshes (10, or a
    fifth of a short run)."""
    errs = np.array([line_error_px(l, scene.segments_at(t), scene.camera) for t, l in estimates])
    errs = errs[min(10, len(errs) // 5) :]
    if errs.size == 0:
        return {"error_px": float("nan"), "lifetime_truth": float("nan")}
    within = np.nan_to_num(errs, nan=np.inf) <= TRUTH_GATE_PX
    return {
        "error_px": float(np.nanmean(errs)),
        "lifetime_truth": float(within.mean(axis=0).min()),
    }


def _figures(
    wall: np.ndarray, n_events: int, stream_s: float, wait_s: float, servo_s: float
) -> dict[str, float]:
    """The shared figures of one method from its per-refresh compute times ``wall`` (s)."""
    total = float(wall.sum())
    return {
        "events_per_s": n_events / total,
        "cpu_s_per_s": total / stream_s,
        "refresh_hz": len(wall) / total,
        "compute_p99_ms": float(np.percentile(wall, 99) * 1e3),
        "event_to_estimate_p99_ms": float((wait_s + np.percentile(wall, 99)) * 1e3),
        "commands_per_s": len(wall) / (total + len(wall) * servo_s),
    }


def _ours(scene, events, cfg, packet_us, command) -> dict[str, Any]:
    packets = time_packets(events, packet_us)
    warm = LineTracker(cfg, scene.camera, scene.lines_at(0))
    warm.process(packets[0])  # compile / load the cache outside the timing
    tracker = LineTracker(cfg, scene.camera, scene.lines_at(0))
    track_s = np.empty(len(packets))
    step_s = np.empty(len(packets))
    estimates = []
    for i, p in enumerate(packets):
        t0 = time.perf_counter()
        out = tracker.process(p)
        t1 = time.perf_counter()
        command()
        step_s[i] = time.perf_counter() - t0
        track_s[i] = t1 - t0
        estimates.append((out.t_us, out.lines_px))
    return {
        "track_s": track_s,
        "step_s": step_s,
        "lifetime_self": float(min(h.lifetime for h in tracker.health())),
        **_truth(scene, estimates),
    }


def _method2(scene, events, cfg) -> tuple[np.ndarray, dict[str, float]]:
    n = cfg.frame_events
    base = HoughBaseline(cfg, scene.camera, scene.lines_at(int(events["t"][0])), min_votes=40)
    base.event_frame(events[:n])  # OpenCV's first call allocates
    base.lines = scene.lines_at(int(events["t"][0]))
    frames = len(events) // n
    wall = np.empty(frames)
    estimates = []
    for f in range(frames):
        e = events[f * n : (f + 1) * n]
        t0 = time.perf_counter()
        lines = base.event_frame(e)
        wall[f] = time.perf_counter() - t0
        estimates.append((float(e["t"][-1]), lines.copy()))
    return wall, _truth(scene, estimates)


def _method1(scene, duration_s, cfg) -> tuple[np.ndarray, dict[str, float]]:
    times = np.arange(0.0, duration_s, 1.0 / APS_FPS) * 1e6
    images = [scene.render_aps(t, seed=i) for i, t in enumerate(times)]
    base = HoughBaseline(cfg, scene.camera, scene.lines_at(0), min_votes=60)
    base.aps_frame(images[0])
    base.lines = scene.lines_at(0)
    wall = np.empty(len(images))
    estimates = []
    for i, (t, im) in enumerate(zip(times, images, strict=True)):
        t0 = time.perf_counter()
        lines = base.aps_frame(im)
        wall[i] = time.perf_counter() - t0
        estimates.append((float(t), lines.copy()))
    return wall, _truth(scene, estimates)


def _linear_fit(xs: tuple[int, ...], ys: list[float]) -> dict[str, float]:
    x, y = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    slope, intercept = np.polyfit(x, y, 1)
    r2 = 1.0 - np.sum((y - (slope * x + intercept)) ** 2) / np.sum((y - y.mean()) ** 2)
    return {"per_line": float(slope), "intercept": float(intercept), "r2": float(r2)}


def _lens(duration_s, event_rate_hz, packet_us, seed, cfg, pinhole) -> dict[str, Any]:
    """The 4-line tracker through the example DAVIS346 lens (its events bent as the lens bends
    them, undistorted by the camera's table): the lookup's cost per event, beside the pinhole's
    of the same run."""
    from evtau.config import load_config
    from evtau.geometry.camera import Camera

    lens = Camera.from_config(load_config(None, [f"camera.calibration={LENS}"]).camera)
    scene = MovingSegments(grid_pattern(4), camera=lens)
    noise = 0.1 * event_rate_hz
    ev = scene.events(duration_s, (event_rate_hz - noise) / 4, noise, seed=seed)
    res = _ours(scene, ev, cfg, packet_us, lambda: None)
    track = res["track_s"]
    return {
        "calibration": LENS,
        "events_per_s": float(len(ev) / track.sum()),
        "ns_per_event": float(track.sum() / len(ev) * 1e9),
        "pinhole_ns_per_event": pinhole["ns_per_event"],
        "error_px": res["error_px"],
        "lifetime_truth": res["lifetime_truth"],
    }


def run(
    duration_s: float = 1.0, event_rate_hz: float = 1.2e6, packet_us: int = 1000, seed: int = 0
) -> dict[str, Any]:
    """Everything in one run; returns the result dictionary."""
    from evtau.config import load_config
    from evtau.guidance.bench import command_fn, ground_segments

    config = load_config()
    cfg = config.tracker
    stages: dict[str, dict[str, float]] = {}
    ours = scene4 = ev4 = None
    for n in LINES:
        scene = MovingSegments(grid_pattern(n))
        noise = 0.1 * event_rate_hz
        ev = scene.events(duration_s, (event_rate_hz - noise) / n, noise, seed=seed)
        command = command_fn(config, ground_segments(n))
        command()  # compile / load the servo kernels outside the timing
        res = _ours(scene, ev, cfg, packet_us, command)
        track, step = res["track_s"], res["step_s"]
        stages[str(n)] = {
            "ns_per_event": float(track.sum() / len(ev) * 1e9),
            "events_per_s": float(len(ev) / track.sum()),
            "tracker_us_per_packet": float(track.mean() * 1e6),
            "servo_us": float((step - track).mean() * 1e6),
            "step_us": float(step.mean() * 1e6),
        }
        if n == 4:
            ours, scene4, ev4 = res, scene, ev
    assert ours is not None and scene4 is not None and ev4 is not None
    stream_s = (int(ev4["t"][-1]) - int(ev4["t"][0])) * 1e-6
    data_rate = len(ev4) / stream_s
    servo_s = stages["4"]["servo_us"] * 1e-6
    mine = _figures(ours["track_s"], len(ev4), stream_s, packet_us * 1e-6, servo_s)
    w2, truth2 = _method2(scene4, ev4, cfg)
    m2 = _figures(
        w2,
        len(w2) * cfg.frame_events,
        len(w2) * cfg.frame_events / data_rate,
        cfg.frame_events / data_rate,
        servo_s,
    )
    w1, truth1 = _method1(scene4, duration_s, cfg)
    m1 = _figures(w1, int(data_rate * len(w1) / APS_FPS), len(w1) / APS_FPS, 1.0 / APS_FPS, servo_s)
    result: dict[str, Any] = {
        "source": "synthetic",
        "duration_s": stream_s,
        "recording_events_per_s": data_rate,
        "packet_us": packet_us,
        "lines": 4,
        **mine,
        "error_px": ours["error_px"],
        "lifetime_truth": ours["lifetime_truth"],
        "lifetime_self": ours["lifetime_self"],
        "truth_gate_px": TRUTH_GATE_PX,
    }
    for name, figs, truth in (("method2", m2, truth2), ("method1", m1, truth1)):
        result.update({f"{name}_{k}": v for k, v in figs.items()})
        result.update({f"{name}_{k}": v for k, v in truth.items()})
    result["lens"] = _lens(duration_s, event_rate_hz, packet_us, seed, cfg, stages["4"])
    result["ratio_vs_method2"] = mine["events_per_s"] / m2["events_per_s"]
    result["ratio_vs_method1"] = mine["events_per_s"] / m1["events_per_s"]
    result["stages_by_lines"] = stages
    result["tracker_cost_fit_ns"] = _linear_fit(
        LINES, [stages[str(n)]["ns_per_event"] for n in LINES]
    )
    result["step_cost_fit_us"] = _linear_fit(LINES, [stages[str(n)]["step_us"] for n in LINES])
    return result


def _text(r: dict[str, Any]) -> str:
    rows = [
        f"recording: synthetic, {r['duration_s']:.2f} s, {r['recording_events_per_s'] / 1e6:.2f} M "
        f"events/s, 4 lines; compute-bound on one core, same run",
        f"{'':10}{'M events/s':>11}{'CPU s/s':>9}{'refresh/s':>10}{'commands/s':>11}"
        f"{'event→est p99':>15}{'error':>8}{'lifetime':>9}",
    ]
    for label, p in (("ours", ""), ("Method 2", "method2_"), ("Method 1", "method1_")):
        rows.append(
            f"{label:10}{r[p + 'events_per_s'] / 1e6:11.2f}{r[p + 'cpu_s_per_s']:9.3f}"
            f"{r[p + 'refresh_hz']:10.0f}{r[p + 'commands_per_s']:11.0f}"
            f"{r[p + 'event_to_estimate_p99_ms']:12.2f} ms{r[p + 'error_px']:6.2f}px"
            f"{100 * r[p + 'lifetime_truth']:8.0f}%"
        )
    rows.append(
        f"ratios (events/s): ours/Method 2 = {r['ratio_vs_method2']:.2f}×, "
        f"ours/Method 1 = {r['ratio_vs_method1']:.1f}×   (lifetime: within "
        f"{r['truth_gate_px']:.0f} px of the truth, worst line; the tracker's own flag says "
        f"{100 * r['lifetime_self']:.0f}%)"
    )
    rows.append("per stage, by lines: ns/event, tracker µs/packet, servo µs, whole step µs")
    for n, st in r["stages_by_lines"].items():
        rows.append(
            f"  {n:>2} lines: {st['ns_per_event']:6.0f} {st['tracker_us_per_packet']:9.1f} "
            f"{st['servo_us']:9.1f} {st['step_us']:9.1f}"
        )
    f = r["tracker_cost_fit_ns"]
    rows.append(
        f"  tracker ≈ {f['intercept']:.0f} + {f['per_line']:.1f}·L ns/event (R² = {f['r2']:.3f})"
    )
    ln = r["lens"]
    rows.append(
        f"through the lens ({ln['calibration']}: events bent by it, undistorted by the table): "
        f"{ln['ns_per_event']:.0f} ns/event vs {ln['pinhole_ns_per_event']:.0f} pinhole, "
        f"{ln['events_per_s'] / 1e6:.2f} M events/s, error {ln['error_px']:.2f} px, lifetime "
        f"{100 * ln['lifetime_truth']:.0f}%"
    )
    return "\n".join(rows)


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
    print(_text(r))
    if ns.json:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
