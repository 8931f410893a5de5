"""``evtau bench io``: read throughput per file format and peak memory while streaming.

Generates one file per format in a temporary folder (``--events N`` events, default 50 M, for the
binary formats; text and bags, which decode in Python, get at most 2 M and 200 k) and streams each
in a fresh process, so its peak RSS is the reader's alone. Prints M events/s per format and the
peak RSS; ``--json`` ends with ``{"throughput_mev_s": {format: …}, "peak_rss_mb": …, …}``.
Target: binary formats ≥ 20 M ev/s, memory independent of the file size.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from evtau.events.dtype import EVENT_DTYPE

__all__ = ["main"]

_SENSOR = (346, 260)
_GEN_CHUNK = 1 << 20
_TEXT_MAX, _BAG_MAX = 2_000_000, 200_000
BINARY = ("npy", "npz", "hdf5", "aedat4")


def _packets(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t0 = 0
    for i in range(0, n, _GEN_CHUNK):
        m = min(_GEN_CHUNK, n - i)
        ev = np.empty(m, EVENT_DTYPE)
        ev["t"] = t0 + np.cumsum(rng.integers(0, 3, m))  # ~1 M ev/s
        ev["x"] = rng.integers(0, _SENSOR[0], m)
        ev["y"] = rng.integers(0, _SENSOR[1], m)
        ev["p"] = rng.integers(0, 2, m)
        t0 = int(ev["t"][-1])
        yield ev


def _generate(fmt: str, folder: str, n: int) -> str:
    from evtau.events.writers import writer_for

    if fmt in ("npy", "npz", "hdf5"):
        path = os.path.join(folder, "events." + {"hdf5": "h5"}.get(fmt, fmt))
        with writer_for(path, _SENSOR) as w:
            for ev in _packets(n):
                w.write(ev)
        return path
    if fmt == "rpg":
        path = os.path.join(folder, "events.txt")
        with open(path, "w") as f:
            for ev in _packets(n):
                np.savetxt(
                    f,
                    np.column_stack([ev["t"] * 1e-6, ev["x"], ev["y"], ev["p"]]),
                    fmt=("%.6f", "%d", "%d", "%d"),
                )
        return path
    if fmt == "rosbag":
        from evtau.events.rosbag import write_bag

        path = os.path.join(folder, "events.bag")
        write_bag(
            path,
            (pk for ev in _packets(n) for pk in np.array_split(ev, max(1, len(ev) // 20_000))),
            _SENSOR,
        )
        return path
    if fmt == "aedat4":
        import dv_processing as dv

        path = os.path.join(folder, "events.aedat4")
        w = dv.io.MonoCameraWriter(path, dv.io.MonoCameraWriter.EventOnlyConfig("bench", _SENSOR))
        for i in range(0, n, _GEN_CHUNK):
            m = min(_GEN_CHUNK, n - i)  # dv's own generator: 1 µs apart, like a busy sensor
            w.writeEvents(
                dv.data.generate.uniformEventsWithinTimeRange(
                    i, datetime.timedelta(microseconds=m), _SENSOR, m, i
                )
            )
        del w
        return path
    raise ValueError(f"expected a format of {BINARY + ('rpg', 'rosbag')}, got {fmt!r}")


def _read(path: str, decoder: str = "evtau") -> dict:
    """Stream a file once; runs in a child process. ``decoder="dv"``: an AEDAT4 file decoded by
    dv-processing, through the same checks (StreamChecks) as evtau's readers."""
    from evtau.events.detect import open_source
    from evtau.events.source import Chunk, StreamChecks

    t = time.perf_counter()
    n = 0
    if decoder == "dv":
        import dv_processing as dv

        rec = dv.io.MonoCameraRecording(path)
        checks = StreamChecks(path, tuple(rec.getEventResolution()), 10_000, 100_000, None)
        while (batch := rec.getNextEventBatch()) is not None:
            a = batch.numpy()
            chunk = Chunk(a["timestamp"].astype(np.int64), a["x"], a["y"], a["polarity"], str)
            n += sum(len(pk) for pk in checks.feed(chunk))
        n += sum(len(pk) for pk in checks.flush())
    else:
        size = _SENSOR if path.endswith((".txt", ".npy")) else None
        with open_source(path, sensor_size=size) as source:
            for packet in source:
                n += len(packet)
    dt = time.perf_counter() - t
    return {
        "events": n,
        "seconds": dt,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evtau bench io", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--events", type=int, default=50_000_000, help="events per binary file (default 50 M)"
    )
    parser.add_argument(
        "--formats", default="npy,npz,hdf5,aedat4,rpg,rosbag", help="comma-separated"
    )
    parser.add_argument(
        "--aedat4", metavar="FILE", help="also read this AEDAT4 recording, by evtau and by dv"
    )
    parser.add_argument("--json", action="store_true", help="end with one JSON object")
    parser.add_argument("--_read", help=argparse.SUPPRESS)
    parser.add_argument("--_decoder", default="evtau", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._read:
        print(json.dumps(_read(args._read, args._decoder)))
        return 0
    if args.events < 1:
        print(f"error: --events must be ≥ 1, got {args.events}", file=sys.stderr)
        return 2
    formats = [f for f in args.formats.split(",") if f]
    try:
        import dv_processing  # noqa: F401 - writes the AEDAT4 file, and reads it beside evtau

        have_dv = True
    except ImportError:
        have_dv = False

    results, skipped = {}, {}

    def run(name: str, fmt: str, path: str, decoder: str = "evtau", gen_s: float = 0.0) -> bool:
        out = subprocess.run(
            [sys.executable, "-m", "evtau.events.bench", "--_read", path, "--_decoder", decoder],
            capture_output=True,
            text=True,
            check=False,
        )
        if out.returncode != 0:
            print(
                f"error: reading {name} failed: {out.stderr.strip().splitlines()[-1:]}",
                file=sys.stderr,
            )
            return False
        r = json.loads(out.stdout.strip().splitlines()[-1])
        r.update(format=fmt, bytes=os.path.getsize(path), generate_s=gen_s)
        results[name] = r
        print(
            f"{name:<12} {r['events']:>12,} ev  {r['bytes'] / 1e6:9.1f} MB  "
            f"{r['events'] / r['seconds'] / 1e6:8.1f} M ev/s  peak RSS {r['peak_rss_mb']:7.1f} MB",
            flush=True,
        )
        return True

    if args.aedat4:
        if not os.path.isfile(args.aedat4):
            print(f"error: --aedat4 {args.aedat4}: no such file", file=sys.stderr)
            return 2
        if not run("file", "aedat4", args.aedat4):
            return 1
        if have_dv and not run("file_dv", "aedat4", args.aedat4, "dv"):
            return 1
    with tempfile.TemporaryDirectory(prefix="evtau-bench-io-") as folder:
        for fmt in formats:
            if fmt == "aedat4" and not have_dv:
                skipped[fmt] = "dv-processing (its writer makes the file) not installed"
                continue
            if fmt == "rosbag":
                try:
                    import rosbags  # noqa: F401
                except ImportError:
                    skipped[fmt] = "rosbags not installed"
                    continue
            n = min(args.events, {"rpg": _TEXT_MAX, "rosbag": _BAG_MAX}.get(fmt, args.events))
            t = time.perf_counter()
            path = _generate(fmt, folder, n)
            gen_s = time.perf_counter() - t
            if not run(fmt, fmt, path, gen_s=gen_s):
                return 1
            if fmt == "aedat4" and not run("aedat4_dv", fmt, path, "dv"):
                return 1
            os.remove(path) if os.path.isfile(path) else None
    mev = {f: r["events"] / r["seconds"] / 1e6 for f, r in results.items()}
    ratio = {  # evtau's AEDAT4 reader against dv-processing's, same file, same checks
        k: mev[k] / mev[k + "_dv"] for k in ("aedat4", "file") if k in mev and k + "_dv" in mev
    }
    summary = {
        "events": args.events,
        "aedat4_vs_dv": ratio,
        "throughput_mev_s": mev,
        "peak_rss_mb": max((r["peak_rss_mb"] for r in results.values()), default=None),
        "peak_rss_mb_by_format": {f: r["peak_rss_mb"] for f, r in results.items()},
        "events_by_format": {f: r["events"] for f, r in results.items()},
        "target_binary_mev_s": 20.0,
        "skipped": skipped,
    }
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
