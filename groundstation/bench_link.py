"""``groundstation bench link``: what the onboard ↔ ground link costs and how late it is.

N onboard processes (``groundstation bench link --vehicles N``, default 1 and 4) each run a
*light* station on loopback: the simulated quadrotor hovering, its image lines from the truth
(OracleTracker, the truth taken every 10 ms), and events drawn on those lines' visible segments at 30 k/s per line instead of
the pixel renderer, so that four fit two cores. The loop, the snapshots and the link are the
real ones. One ground process (this one) watches all N with a RemoteRuntime each (the receiving
half of a dashboard; the several-vehicle dashboard itself is not built) and sends each vehicle an
intent every 100 ms (``set_guidance`` with its current Tg: token-checked, executed by the loop,
answered).

Each onboard process measures, in two phases of one run (the link publishing, then paused), the
mean wall time of its loop's steps: ``link_cost_fraction`` is with / without − 1, the mean over
the vehicles — what the link's thread adds to a step (the GIL it takes, the caches it shares).
``cpu_cost_fraction`` is the same for the process's CPU seconds per second (``process_time``,
all its threads, Zenoh's included): what the link costs the companion computer. Latencies use
the wall clock of this one computer on both ends.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time

import numpy as np

from evtau._cli import add_common, emit, load_from_args

__all__ = ["main"]

EVENTS_PER_LINE_HZ = 30_000.0


def _light_world(config):
    """A SimWorld that renders no pixels: events on the truth's visible segments instead."""
    from evtau.events.dtype import EVENT_DTYPE
    from groundstation.vehicles.sim import SimWorld

    class LightWorld(SimWorld):
        def __init__(self, cfg) -> None:
            super().__init__(cfg)
            self.sim.render_events = False
            self._rng = np.random.default_rng(0)
            self._t_events = self.sim.t_s
            self._truth = None

        def ground_truth(self):
            """The truth, computed at most every 10 ms (the oracle and the events share it)."""
            if self._truth is None or self.sim.t_s - self._truth.t_s >= 0.01:
                self._truth = self.sim.ground_truth()
            return self._truth

        def read(self, t_until_s: float) -> np.ndarray:
            super().read(t_until_s)
            t0, t1 = self._t_events, self.sim.t_s
            self._t_events = t1
            truth = self.ground_truth()
            seg = truth.endpoints_px[truth.visible]
            n = self._rng.poisson(EVENTS_PER_LINE_HZ * max(0.0, t1 - t0), len(seg))
            if n.sum() == 0:
                return np.zeros(0, EVENT_DTYPE)
            which = np.repeat(np.arange(len(seg)), n)
            lam = self._rng.random(len(which))[:, None]
            p = seg[which, 0] * (1 - lam) + seg[which, 1] * lam
            p += self._rng.normal(0.0, 0.5, p.shape)
            w, h = self.camera.width, self.camera.height
            ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
            ev = np.zeros(int(ok.sum()), EVENT_DTYPE)
            ev["t"] = np.sort(self._rng.integers(int(t0 * 1e6), int(t1 * 1e6) + 1, len(ev)))
            ev["x"], ev["y"] = p[ok, 0], p[ok, 1]
            ev["p"] = self._rng.choice(np.array([-1, 1], np.int8), len(ev))
            return ev

    return LightWorld(config)


def run_light_onboard(config, endpoint: str, name: str, phase_s: float) -> dict:
    """One light onboard station: warm up, ``phase_s`` with the link, ``phase_s`` paused."""
    from groundstation.app import pattern_scene
    from groundstation.link.onboard import OnboardLink, station_info
    from groundstation.link.session import open_session
    from groundstation.oracle import OracleTracker
    from groundstation.runtime import Runtime

    world = _light_world(config)
    rt = Runtime(config, world, world, paced=True)
    choose, names, scene = pattern_scene(rt, world)
    session = open_session(listen=[endpoint])
    link = OnboardLink(rt, session, name, info=station_info(rt, names, scene, "light simulated"))
    rt.start()
    choose(names[0]).result(30)
    rt.call(lambda: setattr(rt, "tracker", OracleTracker(world))).result(30)
    link.start()
    print("ready", flush=True)
    # the ground connects and starts asking; then the two phases
    deadline = time.monotonic() + 60
    while link.last_ground is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    out: dict = {"name": name}
    for phase, paused in (("with", False), ("without", True)):
        link.paused = paused
        rt.step_times_s.clear()
        steps0, pub0, n0 = rt.steps, link.publish_s, link.published
        bytes0 = sum(link.bytes_sent.values())
        c0, w0 = time.process_time(), time.monotonic()
        time.sleep(phase_s)
        c1, w1 = time.process_time(), time.monotonic()
        out[f"cpu_per_s_{phase}"] = (c1 - c0) / (w1 - w0)
        out[f"steps_per_s_{phase}"] = (rt.steps - steps0) / (w1 - w0)
        out[f"step_ms_{phase}"] = 1e3 * float(np.mean(rt.step_times_s))
        out[f"publish_s_per_s_{phase}"] = (link.publish_s - pub0) / (w1 - w0)
        out[f"snapshots_per_s_{phase}"] = (link.published - n0) / (w1 - w0)
        out[f"bytes_per_s_{phase}"] = (sum(link.bytes_sent.values()) - bytes0) / (w1 - w0)
    delays = np.array(link.intent_delay_ms)
    out["intent_delays_ms"] = delays.tolist()
    out["bytes_sent"] = dict(link.bytes_sent)
    link.stop()
    rt.stop()
    session.close()
    return out


def bench_link(config, vehicles: int, phase_s: float) -> dict:
    """N light onboard processes and this ground; see the module docstring."""
    import socket

    from groundstation.link.remote import RemoteRuntime
    from groundstation.link.session import open_session

    ports = []
    for _ in range(vehicles):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "groundstation.bench_link",
                "_onboard",
                f"tcp/127.0.0.1:{port}",
                f"v{i}",
                str(phase_s),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        for i, port in enumerate(ports)
    ]
    try:
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("a light onboard station did not start")
        session = open_session(connect=[f"tcp/127.0.0.1:{p}" for p in ports])
        remotes = [RemoteRuntime(session, f"v{i}") for i in range(vehicles)]
        for r in remotes:
            r.start()
        stop = threading.Event()

        def ask(r: RemoteRuntime) -> None:
            while not stop.wait(0.1):
                try:
                    r.set_guidance(Tg_s=r.guidance.Tg_s).result(5)
                except ValueError:
                    pass  # counted as missing in the latencies

        askers = [threading.Thread(target=ask, args=(r,), daemon=True) for r in remotes]
        for a in askers:
            a.start()
        t_start = time.monotonic()
        b0 = [sum(r.bytes_received.values()) for r in remotes]
        # the "with" phase: 1 s settling + phase_s in the onboard processes
        time.sleep(1.0 + phase_s)
        dt = time.monotonic() - t_start
        b1 = [sum(r.bytes_received.values()) for r in remotes]
        rtt = np.concatenate([np.array(r.intent_rtt_ms) for r in remotes])
        snap_delay = np.concatenate([np.array(r.snapshot_delay_ms) for r in remotes])
        per_kind = {}
        for r in remotes:
            for k, v in r.bytes_received.items():
                per_kind[k] = per_kind.get(k, 0.0) + v
        stop.set()
        results = []
        for p in procs:
            line = p.stdout.readline()
            results.append(json.loads(line))
        for r in remotes:
            r.stop()
        session.close()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(10)
    delays = np.concatenate([np.array(r["intent_delays_ms"]) for r in results])
    cost = [r["step_ms_with"] / r["step_ms_without"] - 1.0 for r in results]
    cpu_cost = [
        (r["cpu_per_s_with"] - r["cpu_per_s_without"]) / r["cpu_per_s_without"] for r in results
    ]
    return {
        "vehicles": vehicles,
        "link_cost_fraction": float(np.mean(cost)),
        "link_cost_fraction_each": cost,
        "step_ms_with_link": float(np.mean([r["step_ms_with"] for r in results])),
        "step_ms_without_link": float(np.mean([r["step_ms_without"] for r in results])),
        "cpu_cost_fraction": float(np.mean(cpu_cost)),
        "onboard_cpu_per_s_with_link": float(np.mean([r["cpu_per_s_with"] for r in results])),
        "onboard_cpu_per_s_without_link": float(np.mean([r["cpu_per_s_without"] for r in results])),
        "onboard_steps_per_s": float(np.mean([r["steps_per_s_with"] for r in results])),
        "publish_cpu_s_per_s": float(np.mean([r["publish_s_per_s_with"] for r in results])),
        "snapshots_per_s": float(np.mean([r["snapshots_per_s_with"] for r in results])),
        "bytes_per_s_per_vehicle": float(np.mean([r["bytes_per_s_with"] for r in results])),
        "bytes_per_s_received_per_vehicle": float(np.mean(np.array(b1) - np.array(b0)) / dt),
        "bytes_per_s_by_message": {k: v / vehicles / dt for k, v in per_kind.items()},
        "intent_latency_p50_ms": float(np.percentile(delays, 50)) if len(delays) else None,
        "intent_latency_p99_ms": float(np.percentile(delays, 99)) if len(delays) else None,
        "intent_rtt_p99_ms": float(np.percentile(rtt, 99)) if len(rtt) else None,
        "intents_answered": int(len(rtt)),
        "snapshot_latency_p50_ms": float(np.percentile(snap_delay, 50)),
        "snapshot_latency_p99_ms": float(np.percentile(snap_delay, 99)),
    }


def main(argv: list[str]) -> int:
    if argv and argv[0] == "_onboard":  # one light onboard station (bench_link's children)
        from evtau.config import load_config

        endpoint, name, phase_s = argv[1], argv[2], float(argv[3])
        out = run_light_onboard(load_config(), endpoint, name, phase_s)
        print(json.dumps(out), flush=True)
        return 0
    p = argparse.ArgumentParser(prog="groundstation bench link", description=__doc__)
    add_common(p)
    p.add_argument("--vehicles", type=int, action="append", help="onboard processes (1 and 4)")
    p.add_argument("--seconds", type=float, default=5.0, help="each phase, s")
    args = p.parse_args(argv)
    cfg = load_from_args(args)
    runs = [bench_link(cfg, n, args.seconds) for n in (args.vehicles or [1, 4])]
    lines = []
    for r in runs:
        lines.append(
            f"{r['vehicles']} vehicle(s): the link adds {100 * r['link_cost_fraction']:.1f} % to "
            f"an onboard step ({r['step_ms_without_link']:.3f} → {r['step_ms_with_link']:.3f} ms; "
            f"target ≤ 5 %) and {100 * r['cpu_cost_fraction']:.0f} % to its CPU; {r['bytes_per_s_per_vehicle'] / 1e3:.0f} kB/s "
            f"per vehicle at {r['snapshots_per_s']:.0f} snapshots/s (target ≤ 250); intent "
            f"latency p50/p99 {r['intent_latency_p50_ms']:.1f}/{r['intent_latency_p99_ms']:.1f} ms "
            f"(target p99 < 50); snapshot latency p50/p99 {r['snapshot_latency_p50_ms']:.1f}/"
            f"{r['snapshot_latency_p99_ms']:.1f} ms (target p99 < 100)"
        )
    emit({"runs": runs}, args.json, text="\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
