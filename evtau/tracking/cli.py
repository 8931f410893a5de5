"""``evtau track``: run the line tracker on the simulator (with metrics) or on an event file.

Usage::

    evtau track sim --scene landing_pad --lighting good [--duration S] [--seeds N] [--json] [--out F.csv]
    evtau track FILE --lines "θ,ρ;θ,ρ;…" [--segments "u,v,u,v;…"] [--json] [--out F.json]
    evtau track RECORDING.h5 [--json]      (a ground-station recording: its own first lines)

``sim``: the simulated vehicle flies, open loop, a scripted motion and the tracker starts from the
pattern's analytic lines (its projection at t = 0):

- ``descent`` (default for every scene but the clutter ones): the paper's maneuver, 1.5 m down in
  Tg = 2 s along the intrinsic-tau profile (k = 0.5) with a 20° yaw, after a 0.2 s hover; the
  vertical and yaw setpoints are the profile's velocity plus a proportional correction on the
  profile's position, so the vehicle really descends 1.5 m (PX4 alone follows a velocity step
  at ~85 %).
- ``hover`` (default for flying_object, office, safety_net: the paper's Table I): hover with a
  small lateral and yaw oscillation (the lines move, so they make events) while the clutter acts.

Metrics (printed; with --json the last line is one JSON object):
``tracking_error_px`` mean over time and lines of the distance between the tracked and the
analytic line along the visible part of its segment; ``canny_error_px`` the paper's measure,
mean distance of the APS frames' Canny edge pixels of the true lines to the tracked lines (for a
stroke of half width w this is ≈ w for a centred line; ``canny_line_error_px`` compares the line
fitted to those pixels instead); ``lifetime`` per line and its minimum: the fraction of the time
a line is reported tracked and lies within ``--gate`` px of its truth; ``false_tracked`` the
fraction reported tracked while outside the gate (the vehicle would fly on a wrong line).

``FILE``: .npz (an array ``events`` or arrays t, x, y, p) or .npy (structured t, x, y, p) events,
tracked from ``--lines`` in centred pixels; writes the tracked lines, prints rates (no truth).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from evtau.events.dtype import time_packets

__all__ = ["main", "run_file", "run_sim"]

CLUTTER_SCENES = ("flying_object", "office", "safety_net")
_DESCENT_M = 1.5
_YAW_DEG = 20.0
_TG_S = 2.0
_LEAD_S = 0.2
_K_POS = 3.0  # 1/s, proportional correction on the profile's position


def _descent_command(t: float, prof, z0: float, yaw0: float, state) -> tuple:
    """(fwd, right, down, yawspeed_deg_s) flying the tau profile of the descent at time t."""
    tm = max(0.0, t - _LEAD_S)
    r = float(prof.r(tm))
    dr = float(prof.dr(tm)) if tm > 0 else 0.0
    z_ref = z0 + _DESCENT_M * (1.0 - r)
    yaw_ref = yaw0 + math.radians(_YAW_DEG) * (1.0 - r)
    z = float(state.position_ned_m[2])
    yaw = float(state.euler_rad[2])
    e_yaw = (yaw_ref - yaw + math.pi) % (2 * math.pi) - math.pi
    down = -_DESCENT_M * dr + _K_POS * (z_ref - z)
    yaw_rate = -_YAW_DEG * dr + math.degrees(_K_POS * e_yaw)
    return 0.0, 0.0, down, yaw_rate


def _hover_command(t: float) -> tuple:
    """Small lateral and yaw oscillation about the start position."""
    fwd = 0.15 * math.sin(2 * math.pi * t / 2.0)
    right = 0.15 * math.sin(2 * math.pi * t / 2.7 + 1.0)
    yaw = 6.0 * math.sin(2 * math.pi * t / 3.1)
    return fwd, right, 0.0, yaw


def run_sim(
    scene: str = "landing_pad",
    lighting: str = "good",
    duration_s: float | None = None,
    *,
    motion: str | None = None,
    config_path: str | None = None,
    overrides: tuple[str, ...] = (),
    packet_ms: float = 1.0,
    gate_px: float = 3.0,
    canny: bool = True,
    record: bool = True,
) -> dict:
    """Fly the simulator, track its pattern's lines, return metrics (and the samples)."""
    from evtau.config import load_config
    from evtau.guidance.tau import TauProfile
    from evtau.sim.simulation import Simulation
    from evtau.tracking.metrics import canny_errors_px, lifetime, segment_distance_px
    from evtau.tracking.tracker import LineTracker

    if lighting not in ("good", "dark"):
        raise ValueError(f"--lighting: expected good or dark, got {lighting!r}")
    motion = motion or ("hover" if scene in CLUTTER_SCENES else "descent")
    if motion not in ("descent", "hover"):
        raise ValueError(f"--motion: expected descent or hover, got {motion!r}")
    if duration_s is None:
        duration_s = _LEAD_S + _TG_S + 0.3 if motion == "descent" else 5.0
    if not duration_s > 0:
        raise ValueError(f"--duration: expected > 0 s, got {duration_s}")
    cfg = load_config(config_path, [f"sim.scene={scene}", f"sim.lighting={lighting}", *overrides])
    sim = Simulation(cfg)
    cam = sim.camera
    gt0 = sim.ground_truth()
    sel = np.flatnonzero(gt0.tracked)
    if len(sel) == 0:
        raise ValueError(f"--scene {scene}: the pattern has no tracked lines")
    tracker = LineTracker.from_config(cfg, gt0.hough_px[sel], segments_px=gt0.endpoints_px[sel])
    prof = TauProfile(_TG_S, 0.5)
    st = sim.state()
    z0, yaw0 = float(st.position_ned_m[2]), float(st.euler_rad[2])
    dt = packet_ms * 1e-3
    n_steps = int(round(duration_s / dt))
    T = np.zeros(n_steps)
    lines = np.zeros((n_steps, len(sel), 2))
    truth = np.zeros((n_steps, len(sel), 2))
    err = np.full((n_steps, len(sel)), np.nan)
    tracked = np.zeros((n_steps, len(sel)), dtype=bool)
    visible = np.zeros((n_steps, len(sel)), dtype=bool)
    canny_edge, canny_line, hw_all = [], [], []
    n_events = 0
    wall_tracker = 0.0
    for i in range(n_steps):
        t = (i + 1) * dt
        st = sim.state()
        cmd = _descent_command(t, prof, z0, yaw0, st) if motion == "descent" else _hover_command(t)
        sim.set_velocity_body(*cmd)
        pk = sim.step_until(t)
        w0 = time.perf_counter()
        out = tracker.process(pk.events)
        wall_tracker += time.perf_counter() - w0
        n_events += len(pk.events)
        gt = sim.ground_truth()
        seg = gt.endpoints_px[sel]
        T[i] = t
        lines[i] = out.lines_px
        truth[i] = gt.hough_px[sel]
        tracked[i] = out.tracked
        visible[i] = gt.visible[sel]
        err[i] = segment_distance_px(out.lines_px, seg, cam)
        if canny:
            for fr in pk.frames:
                ce = canny_errors_px(
                    fr.image, out.lines_px, gt.hough_px[sel], seg, gt.half_width_px[sel], cam
                )
                canny_edge.append(ce.edge_px)
                canny_line.append(ce.line_px)
                hw_all.append(gt.half_width_px[sel])
    err_v = np.where(visible, err, np.nan)
    life, false = lifetime(tracked, err_v, visible, gate_px)
    per_line = np.nanmean(err_v, axis=0) if np.isfinite(err_v).any() else np.full(len(sel), np.nan)

    def _mean(rows):
        a = np.array(rows, dtype=float)
        return float(np.nanmean(a)) if a.size and np.isfinite(a).any() else float("nan")

    labels = [gt0.labels[k] for k in sel]
    res = {
        "source": "sim",
        "scene": scene,
        "lighting": lighting,
        "motion": motion,
        "duration_s": duration_s,
        "n_lines": len(sel),
        "labels": labels,
        "n_events": int(n_events),
        "tracking_error_px": float(np.nanmean(err_v)),
        "tracking_error_p95_px": float(np.nanpercentile(err_v, 95)),
        "tracking_error_by_line_px": [float(x) for x in per_line],
        "canny_error_px": _mean(canny_edge),
        "canny_line_error_px": _mean(canny_line),
        "stroke_half_width_px": _mean(hw_all),
        "n_canny_frames": len(canny_edge),
        "lifetime": {
            "by_line": {lab: float(v) for lab, v in zip(labels, life, strict=True)},
            "min": float(np.nanmin(life)),
        },
        "false_tracked": {
            "by_line": {lab: float(v) for lab, v in zip(labels, false, strict=True)},
            "max": float(np.nanmax(false)),
        },
        "gate_px": gate_px,
        "tracker_events_per_s": n_events / wall_tracker if wall_tracker > 0 else float("nan"),
        "final_height_m": float(sim.state().height_m),
    }
    if record:
        res["_samples"] = (T, lines, truth, tracked, err_v)
    return res


def _parse_lines(text: str) -> np.ndarray:
    try:
        rows = [[float(v) for v in part.split(",")] for part in text.split(";") if part.strip()]
        a = np.array(rows, dtype=float)
    except ValueError as e:
        raise ValueError(
            f"--lines: expected 'θ,ρ;θ,ρ;…' (radians, centred px), got {text!r}"
        ) from e
    if a.ndim != 2 or a.shape[1] != 2 or len(a) == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"--lines: expected 'θ,ρ;θ,ρ;…' of finite numbers, got {text!r}")
    return a


def _load_events(path: Path) -> np.ndarray:
    from evtau.events.dtype import EVENT_DTYPE, make_events

    if not path.exists():
        raise ValueError(f"{path}: no such file")
    if path.suffix.lower() not in (".npy", ".npz"):
        # every other format through the event readers (whole file in memory: a tool's input)
        from evtau.events import open_source

        with open_source(path) as src:
            packets = list(src)
        return np.concatenate(packets) if packets else make_events([], [], [], [])
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same one-line reason
        raise ValueError(f"{path}: not a readable .npy/.npz file ({e})") from e
    if isinstance(data, np.lib.npyio.NpzFile):
        if "events" in data.files:
            arr = data["events"]
        elif all(k in data.files for k in "txyp"):
            return make_events(data["t"], data["x"], data["y"], data["p"])
        else:
            raise ValueError(
                f"{path}: expected an array 'events' or arrays t, x, y, p; got {data.files}"
            )
    else:
        arr = data
    names = arr.dtype.names or ()
    if not all(k in names for k in "txyp"):
        raise ValueError(f"{path}: expected a structured array with fields t, x, y, p; got {names}")
    if arr.dtype == EVENT_DTYPE:
        return arr
    return make_events(arr["t"], arr["x"], arr["y"], arr["p"])


def _first_rows(path: str, table: str) -> np.ndarray | None:
    """The rows of a recording's ``/flight/<table>`` at its first time, by line, or None.

    The recording's layout is a file convention (groundstation/recorder.py); nothing of the
    application is imported.
    """
    if Path(path).suffix.lower() not in (".h5", ".hdf5"):
        return None
    import h5py

    try:
        with h5py.File(path, "r") as f:
            if f"flight/{table}" not in f:
                return None
            rows = f[f"flight/{table}"][:]
    except OSError:
        return None
    if len(rows) == 0:
        return None
    first = rows[rows["t"] == rows["t"][0]]
    return first[np.argsort(first["line"])]


def recorded_lines(path: str) -> np.ndarray | None:
    """The first tracked lines of a ground-station recording (HDF5 ``/flight/lines``), or None."""
    first = _first_rows(path, "lines")
    return None if first is None else np.column_stack([first["theta"], first["rho"]]).astype(float)


def recorded_segments(path: str, n_lines: int) -> np.ndarray | None:
    """The segments of a ground-station recording's first ``n_lines`` tracked lines (HDF5
    ``/flight/segments``, (N, 2, 2) image px, NaN rows: none), or None if it holds none for
    that many lines (its tracker was restarted with other lines)."""
    first = _first_rows(path, "segments")
    if first is None or len(first) != n_lines:
        return None
    return first["endpoints"].astype(float)


def _parse_segments(text: str, n_lines: int) -> np.ndarray:
    """'u1,v1,u2,v2;…' (image px, one per line; '-' for a line without one) → (N, 2, 2)."""
    parts = [p.strip() for p in text.split(";") if p.strip()]
    if len(parts) != n_lines:
        raise ValueError(
            f"--segments: expected {n_lines} segments (one per line, '-' for none), "
            f"got {len(parts)}"
        )
    out = np.full((n_lines, 2, 2), np.nan)
    for k, part in enumerate(parts):
        if part == "-":
            continue
        try:
            v = [float(a) for a in part.split(",")]
        except ValueError:
            v = []
        if len(v) != 4 or not np.all(np.isfinite(v)):
            raise ValueError(
                f"--segments: segment {k}: expected 'u1,v1,u2,v2' (image px) or '-', got {part!r}"
            )
        out[k] = np.reshape(v, (2, 2))
    return out


def run_file(
    path: str,
    lines_text: str | None,
    *,
    segments_text: str | None = None,
    config_path=None,
    overrides=(),
    packet_ms=1.0,
    detect: int | None = None,
) -> dict:
    """Track ``--lines`` (or ``--detect N`` lines found in the file's first events, or a
    recording's own first lines, and their segments) through an event file; ``--segments`` the
    lines' segments, when known."""
    from evtau.config import load_config
    from evtau.geometry.camera import Camera
    from evtau.tracking.detector import detect_initial_lines
    from evtau.tracking.tracker import LineTracker

    segments = None
    if lines_text and detect is not None:
        raise ValueError("--lines and --detect: give one of them")
    if lines_text:
        lines0 = _parse_lines(lines_text)
    elif detect is not None:
        lines0 = None
    else:
        lines0 = recorded_lines(path)
        if lines0 is None:
            raise ValueError(
                "--lines: required for file input ('θ,ρ;θ,ρ;…'), unless the file is a "
                "ground-station recording (it holds its tracked lines)"
            )
        segments = recorded_segments(path, len(lines0))
    ev = _load_events(Path(path))
    if len(ev) == 0:
        raise ValueError(f"{path}: no events")
    cfg = load_config(config_path, list(overrides))
    if lines0 is None:
        window = max(cfg.tracker.frame_events, 4000)
        lines0 = detect_initial_lines(
            ev,
            Camera.from_config(cfg.camera),
            detect,
            window=window,
            max_width_px=cfg.tracker.frames.stroke_max_width_px,
        )
    if segments_text:
        segments = _parse_segments(segments_text, len(lines0))
    note = None
    try:
        tracker = LineTracker.from_config(cfg, lines0, segments_px=segments)
    except ValueError as exc:
        if segments_text or segments is None:
            raise
        # a recording's segments that do not fit its first lines: track without them
        note = f"the recording's segments are not used: {exc}"
        tracker = LineTracker.from_config(cfg, lines0)
    t = ev["t"]
    T, L, TR = [], [], []
    wall = 0.0
    for packet in time_packets(ev, int(round(packet_ms * 1000)), keep_empty=True):
        w0 = time.perf_counter()
        out = tracker.process(packet)
        wall += time.perf_counter() - w0
        if out.t_us >= 0:
            T.append(out.t_us * 1e-6)
            L.append(out.lines_px)
            TR.append(out.tracked)
    h = tracker.health()
    return {
        "source": str(path),
        "n_events": int(len(ev)),
        "duration_s": float((int(t[-1]) - int(t[0])) * 1e-6),
        "n_lines": len(lines0),
        "events_per_s": len(ev) / wall if wall > 0 else float("nan"),
        "final_lines_px": tracker.lines_px.tolist(),
        "segments": int(np.isfinite(tracker.segments_px).all(axis=(1, 2)).sum()),
        "lifetime": {"by_line": [x.lifetime for x in h], "min": min(x.lifetime for x in h)},
        "_samples": (np.array(T), np.array(L), None, np.array(TR), None),
    } | ({"note": note} if note else {})


def _write_out(path: str, res: dict) -> None:
    T, lines, truth, tracked, err = res["_samples"]
    p = Path(path)
    if p.suffix == ".json":
        rec = {k: v for k, v in res.items() if not k.startswith("_")}
        rec["samples"] = [
            {
                "t_s": float(T[i]),
                "lines_px": lines[i].tolist(),
                "tracked": tracked[i].tolist(),
                **({"truth_px": truth[i].tolist()} if truth is not None else {}),
            }
            for i in range(len(T))
        ]
        p.write_text(json.dumps(rec))
        return
    if p.suffix != ".csv":
        raise ValueError(f"--out: expected a .csv or .json file, got {path!r}")
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        head = ["t_s", "line", "theta_rad", "rho_px", "tracked"]
        if truth is not None:
            head += ["truth_theta_rad", "truth_rho_px", "error_px"]
        w.writerow(head)
        for i in range(len(T)):
            for l in range(lines.shape[1]):
                row = [
                    f"{T[i]:.4f}",
                    l,
                    f"{lines[i, l, 0]:.6f}",
                    f"{lines[i, l, 1]:.4f}",
                    int(tracked[i, l]),
                ]
                if truth is not None:
                    row += [f"{truth[i, l, 0]:.6f}", f"{truth[i, l, 1]:.4f}", f"{err[i, l]:.4f}"]
                w.writerow(row)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="evtau track",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "source",
        help="'sim' or an event file (any format evtau info reads; a recording needs no --lines)",
    )
    parser.add_argument("--lines", help="file input: initial lines 'θ,ρ;θ,ρ;…' (rad, centred px)")
    parser.add_argument(
        "--detect",
        type=int,
        default=None,
        metavar="N",
        help="file input: start from the N strongest lines the detector finds in the file's "
        "first events (the dashboard's candidates), instead of --lines",
    )
    parser.add_argument(
        "--segments",
        help="file input: the lines' segments 'u1,v1,u2,v2;…' (image px, one per line, '-' for "
        "none): only pixels along them vote in the event-frame Hough (a recording brings its own)",
    )
    parser.add_argument(
        "--scene", default="landing_pad", help="sim: pattern name (config/patterns)"
    )
    parser.add_argument("--lighting", default="good", choices=("good", "dark"))
    parser.add_argument("--duration", type=float, default=None, help="sim: seconds of flight")
    parser.add_argument("--motion", choices=("descent", "hover"), default=None)
    parser.add_argument("--gate", type=float, default=3.0, help="lifetime correctness gate, px")
    parser.add_argument("--no-canny", action="store_true", help="skip the Canny metric")
    parser.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="sim: fly seeds 0…N−1 (sim.seed) and report lifetime and error per seed and their "
        "mean; the other metrics are seed 0's (one clutter run is one sample: seeds differ a lot)",
    )
    parser.add_argument("--config", default=None, help="TOML config file")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument("--out", default=None, help="write tracked lines over time (.csv/.json)")
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object as the last line"
    )
    return parser


def _run(ns: argparse.Namespace) -> dict:
    """The results of ``evtau track`` for the parsed arguments (ValueError: a bad argument)."""
    if ns.out is not None and Path(ns.out).suffix not in (".csv", ".json"):
        raise ValueError(f"--out: expected a .csv or .json file, got {ns.out!r}")
    if ns.source == "sim":
        if ns.seeds < 1:
            raise ValueError(f"--seeds: expected ≥ 1, got {ns.seeds}")
        runs = [
            run_sim(
                ns.scene,
                ns.lighting,
                ns.duration,
                motion=ns.motion,
                config_path=ns.config,
                overrides=(*ns.set, f"sim.seed={seed}") if ns.seeds > 1 else tuple(ns.set),
                gate_px=ns.gate,
                canny=not ns.no_canny and seed == 0,
                record=seed == 0,
            )
            for seed in range(ns.seeds)
        ]
        res = runs[0]
        if ns.seeds > 1:
            mins = [r["lifetime"]["min"] for r in runs]
            errs = [r["tracking_error_px"] for r in runs]
            res["seeds"] = {
                "n": ns.seeds,
                "lifetime_min_by_seed": mins,
                "lifetime_min_mean": float(np.mean(mins)),
                "tracking_error_px_by_seed": errs,
                "tracking_error_px_mean": float(np.mean(errs)),
            }
    else:
        res = run_file(
            ns.source,
            ns.lines,
            segments_text=ns.segments,
            config_path=ns.config,
            overrides=tuple(ns.set),
            detect=ns.detect,
        )
    if ns.out:
        _write_out(ns.out, res)
    return res


def _print(ns: argparse.Namespace, out: dict) -> None:
    if ns.source == "sim":
        print(
            f"scene {out['scene']} ({out['lighting']} light, {out['motion']}, {out['duration_s']:.1f} s, "
            f"{out['n_events']} events)"
        )
        print(
            f"tracking error vs analytic lines: {out['tracking_error_px']:.3f} px mean "
            f"(p95 {out['tracking_error_p95_px']:.2f}), by line "
            + ", ".join(f"{x:.2f}" for x in out["tracking_error_by_line_px"])
        )
        print(
            f"Canny edge pixels → tracked line: {out['canny_error_px']:.3f} px "
            f"(stroke half width {out['stroke_half_width_px']:.2f} px); "
            f"Canny line → tracked line: {out['canny_line_error_px']:.3f} px"
        )
        print(
            "lifetime: "
            + ", ".join(f"{k} {v:.1%}" for k, v in out["lifetime"]["by_line"].items())
            + f"; min {out['lifetime']['min']:.1%}; false tracked max {out['false_tracked']['max']:.1%}"
        )
        if "seeds" in out:
            sd = out["seeds"]
            print(
                f"over seeds 0–{sd['n'] - 1}: lifetime min "
                + ", ".join(f"{x:.1%}" for x in sd["lifetime_min_by_seed"])
                + f" (mean {sd['lifetime_min_mean']:.1%}); tracking error mean "
                f"{sd['tracking_error_px_mean']:.3f} px"
            )
    else:
        print(
            f"{out['source']}: {out['n_events']} events, {out['duration_s']:.2f} s, "
            f"{out['events_per_s'] / 1e6:.2f} M events/s; lifetime min {out['lifetime']['min']:.1%}"
            f"; {out['segments']} of {out['n_lines']} lines with a segment"
        )
        if "note" in out:
            print(f"note: {out['note']}")


def main(argv: list[str] | None = None) -> int:
    ns = _parser().parse_args(argv)
    try:
        res = _run(ns)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = {k: v for k, v in res.items() if not k.startswith("_")}
    _print(ns, out)
    if ns.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
