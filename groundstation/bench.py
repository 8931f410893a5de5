"""``groundstation bench ui``: the control loop's rate with 0 and 3 browsers, and the image fps.

The runtime runs lockstep (as fast as the CPU allows) over the simulated hover, so its loop rate
is the capacity left to the control path; the dashboard refreshes at its nominal 30 fps. The rate
is measured first with no browser, then with three headless chromium tabs connected, in one run.
"""

from __future__ import annotations

import argparse
import time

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


def _loop_rate(rt, seconds: float) -> float:
    n0 = rt.steps
    t0 = time.perf_counter()
    time.sleep(seconds)
    return (rt.steps - n0) / (time.perf_counter() - t0)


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
        rate0 = _loop_rate(rt, seconds)
        try:
            from playwright.sync_api import sync_playwright
        except ImportError:
            fail("bench ui needs playwright (pip install playwright) and /usr/bin/chromium")
        import os
        import tempfile

        # the browsers stand for operators' machines: on this one they run at the lowest CPU
        # priority so that the numbers are the server's cost, not chromium's software WebGL
        wrapper = os.path.join(tempfile.mkdtemp(prefix="evtau-bench-"), "chromium")
        with open(wrapper, "w") as f:
            f.write(f'#!/bin/sh\nexec nice -n 19 {CHROMIUM} "$@"\n')
        os.chmod(wrapper, 0o755)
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
            f0, t0 = dash.frames_sent, time.perf_counter()
            rate3 = _loop_rate(rt, seconds)
            fps = (dash.frames_sent - f0) / (time.perf_counter() - t0)
            connected = len(dash._clients)
            browser.close()
    finally:
        dash.stop()
        rt.stop()
    return {
        "loop_rate_hz_0_clients": rate0,
        "loop_rate_hz_3_clients": rate3,
        "ratio": rate3 / rate0 if rate0 else float("nan"),
        "image_fps": fps,
        "clients_connected": connected,
        "image_px": [config.camera.width, config.camera.height],
    }


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="groundstation bench", description=__doc__)
    add_common(p)
    p.add_argument("target", choices=("ui",), help="what to benchmark")
    p.add_argument("--seconds", type=float, default=5.0, help="measurement window per phase")
    args = p.parse_args(argv)
    cfg = load_from_args(args)
    out = bench_ui(cfg, args.seconds)
    text = (
        f"control loop: {out['loop_rate_hz_0_clients']:.0f} Hz with no browser, "
        f"{out['loop_rate_hz_3_clients']:.0f} Hz with {out['clients_connected']} "
        f"(ratio {out['ratio']:.3f}, target ≥ 0.95)\n"
        f"event image delivered: {out['image_fps']:.1f} fps at "
        f"{out['image_px'][0]}×{out['image_px'][1]} (target ≥ 30)"
    )
    emit(out, args.json, text=text)
    return 0
