"""``groundstation bench ui`` (``bench link``: bench_link.py): the control loop's rate with 0 and 3 browsers, and the image fps.

The runtime runs paced (500 steps/s of the default 2 ms packets, ``loop.packet_ms``) over the
simulated hover; the loop rate is
its steps per second and, since a loop that fell behind catches up in a burst, the lateness of
the steps against their schedule is reported beside it. The dashboard refreshes at 30 fps
(``image_fps`` from the intervals of the frames sent). The rate is measured first with no
browser, then with three headless chromium tabs connected, in one run.
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np

from evtau._cli import add_common, emit, fail, load_from_args

__all__ = ["main"]

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@functools.cache  # one wrapper script per process
def low_priority_chromium() -> str:
    """The path of a script that runs Debian's chromium at the lowest CPU priority.

    Browsers on this machine stand for operators' machines (bench ui, the e2e tests): they must
    not take the cores from the control loop. Playwright starts chromium in a session of its own,
    and Linux's autogroup scheduler shares the CPU fairly between sessions whatever their
    processes' nice values, so the script lowers its group too (without it, three tabs stalled
    the loop for up to 50 ms on 2 cores); where /proc/self/autogroup is missing it only nices.
    """
    import os
    import tempfile

    path = os.path.join(tempfile.mkdtemp(prefix="evtau-chromium-"), "chromium")
    with open(path, "w") as f:
        f.write(
            "#!/bin/sh\n"
            "echo 19 > /proc/self/autogroup 2>/dev/null\n"
            f'exec nice -n 19 {CHROMIUM} "$@"\n'
        )
    os.chmod(path, 0o755)
    return path


def _loop_rate(rt, seconds: float) -> dict[str, float]:
    """Steps per second over ``seconds``, and how late the steps finished (p50/p99, ms).

    The paced loop catches up after a stall (up to 0.5 s behind) with a burst of steps, so the
    plain rate alone can exceed the nominal 1/packet rate; the lateness shows the stalls. ``on_time``
    is the share of steps that finished within 10 ms of schedule (half the 50 Hz period at
    which the setpoints stream to PX4).
    """
    rt.lateness_s.clear()
    n0 = rt.steps
    t0 = time.perf_counter()
    time.sleep(seconds)
    dt = time.perf_counter() - t0
    late = np.array(rt.lateness_s) * 1e3
    return {
        "rate_hz": (rt.steps - n0) / dt,
        "late_p50_ms": float(np.percentile(late, 50)) if len(late) else float("nan"),
        "late_p99_ms": float(np.percentile(late, 99)) if len(late) else float("nan"),
        "on_time": float(np.mean(late <= 10.0)) if len(late) else float("nan"),
    }


def bench_ui(config, seconds: float = 5.0, clients: int = 3) -> dict:
    import socket

    from groundstation.app import make_dashboard

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    dash = make_dashboard(config, port=port)
    rt = dash.runtime
    rt.start()
    dash.start()
    try:
        time.sleep(1.0)  # warm up (numba, first renders)
        m0 = _loop_rate(rt, seconds)
        try:
            from playwright.sync_api import sync_playwright
        except ImportError:
            fail("bench ui needs playwright (pip install playwright) and /usr/bin/chromium")
        wrapper = low_priority_chromium()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=wrapper, args=ARGS)
            pages = []
            for _ in range(clients):
                page = browser.new_page(viewport={"width": 960, "height": 600})
                page.goto(dash.url)
                pages.append(page)
            t_wait = time.monotonic()
            while len(dash._clients) < clients and time.monotonic() - t_wait < 30:
                time.sleep(0.1)
            time.sleep(3.0)  # let the connections settle (the first scene upload is large)
            t0 = time.monotonic()
            m3 = _loop_rate(rt, seconds)
            fps = dash.delivered_fps(since=t0)
            connected = len(dash._clients)
            browser.close()
    finally:
        dash.stop()
        rt.stop()
    return {
        "loop_rate_hz_0_clients": m0["rate_hz"],
        "loop_rate_hz_3_clients": m3["rate_hz"],
        "ratio": m3["rate_hz"] / m0["rate_hz"] if m0["rate_hz"] else float("nan"),
        "late_p50_ms_0_clients": m0["late_p50_ms"],
        "late_p99_ms_0_clients": m0["late_p99_ms"],
        "late_p50_ms_3_clients": m3["late_p50_ms"],
        "late_p99_ms_3_clients": m3["late_p99_ms"],
        "on_time_0_clients": m0["on_time"],
        "on_time_3_clients": m3["on_time"],
        "image_fps": fps,
        "clients_connected": connected,
        "image_px": [config.camera.width, config.camera.height],
    }


def main(argv: list[str]) -> int:
    if "link" in argv:  # bench link: its own module and flags
        from groundstation import bench_link

        argv = list(argv)
        argv.remove("link")
        return bench_link.main(argv)
    p = argparse.ArgumentParser(prog="groundstation bench", description=__doc__)
    add_common(p)
    p.add_argument("target", choices=("ui", "link"), help="what to benchmark (link: bench_link.py)")
    p.add_argument("--seconds", type=float, default=5.0, help="measurement window per phase")
    args = p.parse_args(argv)
    cfg = load_from_args(args)
    out = bench_ui(cfg, args.seconds)
    text = (
        f"control loop: {out['loop_rate_hz_0_clients']:.0f} Hz with no browser, "
        f"{out['loop_rate_hz_3_clients']:.0f} Hz with {out['clients_connected']} "
        f"(ratio {out['ratio']:.3f}, target ≥ 0.95)\n"
        f"steps finished late by p50/p99 {out['late_p50_ms_0_clients']:.1f}/"
        f"{out['late_p99_ms_0_clients']:.1f} ms with none, {out['late_p50_ms_3_clients']:.1f}/"
        f"{out['late_p99_ms_3_clients']:.1f} ms with {out['clients_connected']}; within 10 ms: "
        f"{100 * out['on_time_0_clients']:.0f} % / {100 * out['on_time_3_clients']:.0f} %\n"
        f"event image delivered: {out['image_fps']:.1f} fps at "
        f"{out['image_px'][0]}×{out['image_px'][1]} (target ≥ 30)"
    )
    emit(out, args.json, text=text)
    return 0
