"""``evtau info FILE`` and ``evtau convert IN OUT``.

``info`` streams the whole file (bounded memory) and prints count, duration, resolution, rate and
polarity balance; ``--json`` ends the output with one JSON object. ``convert`` writes any readable
recording to ``.npz``, ``.h5`` or ``.npy``. Bad input exits 2 with a one-line reason naming the file
and position.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from evtau.events.detect import detect_format, open_source
from evtau.events.errors import EventFileError

__all__ = ["convert_main", "info_main", "summarize"]


def _sensor(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 1 or h < 1:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT, e.g. 346x260, got {text!r}"
        ) from None
    return w, h


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sensor",
        type=_sensor,
        default=None,
        metavar="WxH",
        help="sensor size if the file lacks it",
    )
    parser.add_argument(
        "--reorder-window-us",
        type=int,
        default=10_000,
        help="sort disorder up to this, µs (0: reject)",
    )


def _open(args):
    kwargs = {"reorder_window_us": args.reorder_window_us}
    if args.sensor:
        kwargs["sensor_size"] = args.sensor
    return open_source(args.file if hasattr(args, "file") else args.input, **kwargs)


def summarize(source) -> dict:
    """Count, time range, rate and polarity balance of a whole source (one streaming pass)."""
    n = n_on = 0
    t0 = t1 = None
    for packet in source:
        n += len(packet)
        n_on += int(np.count_nonzero(packet["p"]))
        t0 = int(packet["t"][0]) if t0 is None else t0
        t1 = int(packet["t"][-1])
    duration = (t1 - t0) * 1e-6 if n else 0.0
    w, h = source.sensor_size
    imu, frames = source.imu, source.frames
    return {
        "file": source.path,
        "reader": type(source).__name__,
        "count": n,
        "t_start_us": t0,
        "t_end_us": t1,
        "duration_s": duration,
        "width": w,
        "height": h,
        "rate_mev_s": n / duration / 1e6 if duration > 0 else None,
        "on_fraction": n_on / n if n else None,
        "calibration": None
        if source.calibration is None
        else vars(source.calibration) | {"distortion": list(source.calibration.distortion)},
        "imu_samples": 0 if imu is None else len(imu),
        "frames": 0 if frames is None else len(frames),
    }


def info_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="evtau info", description="summarize an event recording")
    parser.add_argument("file")
    parser.add_argument("--json", action="store_true", help="end with one JSON object")
    _common(parser)
    args = parser.parse_args(argv)
    try:
        fmt = detect_format(args.file)
        with _open(args) as source:
            s = {"format": fmt} | summarize(source)
    except EventFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rate = f"{s['rate_mev_s']:.3f} M ev/s" if s["rate_mev_s"] is not None else "-"
    on = f"{100 * s['on_fraction']:.1f} % ON" if s["on_fraction"] is not None else "-"
    print(f"{s['file']} ({s['format']}, {s['reader']})")
    print(f"  events      {s['count']:,}")
    print(f"  duration    {s['duration_s']:.6f} s  ({s['t_start_us']} .. {s['t_end_us']} µs)")
    print(f"  resolution  {s['width']} x {s['height']}")
    print(f"  rate        {rate}")
    print(f"  polarity    {on}")
    print(
        f"  imu/frames  {s['imu_samples']} samples / {s['frames']} frames; calibration {'yes' if s['calibration'] else 'no'}"
    )
    if args.json:
        print(json.dumps(s))
    return 0


def convert_main(argv: list[str]) -> int:
    from evtau.events.writers import write_events

    parser = argparse.ArgumentParser(
        prog="evtau convert", description="convert an event recording to .npz/.h5/.npy"
    )
    parser.add_argument("input")
    parser.add_argument("output")
    parser.add_argument("--compress", action="store_true", help="deflate (.npz) or gzip (.h5)")
    parser.add_argument("--json", action="store_true", help="end with one JSON object")
    _common(parser)
    args = parser.parse_args(argv)
    kwargs = {}
    if args.compress:
        kwargs = (
            {"compress": True} if args.output.lower().endswith(".npz") else {"compression": "gzip"}
        )
    try:
        with _open(args) as source:
            n = write_events(args.output, source, **kwargs)
    except EventFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"error: {args.output}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {n:,} events to {args.output}")
    if args.json:
        print(json.dumps({"input": args.input, "output": args.output, "count": n}))
    return 0


main = info_main
