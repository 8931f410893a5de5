"""``groundstation bench link``: what the onboard ↔ ground link costs and how late it is.

N onboard processes (``groundstation bench link --vehicles N``, default 1 and 4) each run a
*light* station on loopback: the simulated quadrotor hovering, its image lines from the truth
(OracleTracker, the truth taken every 10 ms), and events drawn on those lines' visible segments
at 30 k/s per line instead of the pixel renderer, so that four fit two cores. The loop, the
snapshots and the link are the real ones. One ground process (this one) watches all N with a
RemoteRuntime each (what a dashboard receives and decodes, without its browsers) and sends each vehicle an
intent every 100 ms (``set_guidance`` with its current Tg: token-checked, executed by the loop,
answered).

Each onboard process first publishes for ``--seconds`` while the ground measures latencies and
bytes. Then it measures the mean wall time of its loop's steps in ``PAIRS`` pairs of ``BLOCK_S``
blocks, the link publishing and paused, alternating which comes first, on slots of the wall
clock that every onboard process shares (all links on, or all paused): ``link_cost_fraction`` is
the median over the pairs of with / without − 1 (the mean over the vehicles), with the pairs'
quartiles beside it — what the link's thread adds to a step (the GIL it takes, the caches it
shares), and how much of that the machine's own noise could be. ``cpu_cost_fraction`` is the same
for the process's CPU seconds per second (``process_time``, all its threads, Zenoh's included):
what the link costs the companion computer. Latencies use the wall clock of this one computer on
both ends.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import threading
import time

import numpy as np

from evtau._cli import add_common, emit, load_from_args

__all__ = ["main"]

EVENTS_PER_LINE_HZ = 30_000.0
LIGHT_EVENTS_US = 10_000
"""The light world makes its events this far ahead, from one truth."""
PAIRS = 40
BLOCK_S = 0.5
"""The step cost is measured in ``PAIRS`` pairs of ``BLOCK_S`` blocks, link on and paused."""
SLOT_S = 0.6
"""A block starts each ``SLOT_S`` of the wall clock (its link switched 50 ms before it)."""
STARTUP_S = 120.0
"""How long a light onboard station may take to start (its first packets, compiled)."""


def _light_world(config):
    """A SimWorld that renders no pixels: events on the truth's visible segments instead."""
    from evtau.events.dtype import EVENT_DTYPE
    from groundstation.vehicles.sim import SimWorld

    class LightWorld(SimWorld):
        def __init__(self, cfg) -> None:
            super().__init__(cfg)
            self.sim.render_events = False
            self._rng = np.random.default_rng(0)
            self._made_us = int(round(self.sim.t_s * 1e6))
            self._pending = np.zeros(0, EVENT_DTYPE)
            self._truth = None

        def ground_truth(self):
            """The truth, computed at most every 10 ms (the oracle and the events share it)."""
            if self._truth is None or self.sim.t_s - self._truth.t_s >= 0.01:
                self._truth = self.sim.ground_truth()
            return self._truth

        def read(self, t_until_s: float) -> np.ndarray:
            super().read(t_until_s)
            t_us = int(round(self.sim.t_s * 1e6))
            # made 10 ms at a time from the truth of their start (as often as the truth is
            # taken): a dozen numpy calls each 10 ms, not each 2 ms step
            while self._made_us < t_us:
                self._pending = np.concatenate([self._pending, self._make(self._made_us)])
                self._made_us += LIGHT_EVENTS_US
            n = int(np.searchsorted(self._pending["t"], t_us, side="right"))
            out, self._pending = self._pending[:n], self._pending[n:]
            return out

        def _make(self, t0_us: int) -> np.ndarray:
            """Events on the truth's visible segments over ``LIGHT_EVENTS_US`` from ``t0_us``."""
            truth = self.ground_truth()
            seg = truth.endpoints_px[truth.visible]
            n = self._rng.poisson(EVENTS_PER_LINE_HZ * LIGHT_EVENTS_US * 1e-6, len(seg))
            which = np.repeat(np.arange(len(seg)), n)
            lam = self._rng.random(len(which))[:, None]
            p = seg[which, 0] * (1 - lam) + seg[which, 1] * lam
            p += self._rng.normal(0.0, 0.5, p.shape)
            w, h = self.camera.width, self.camera.height
            ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
            ev = np.zeros(int(ok.sum()), EVENT_DTYPE)
            ev["t"] = np.sort(self._rng.integers(t0_us + 1, t0_us + LIGHT_EVENTS_US + 1, len(ev)))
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
    # the first run of a fresh checkout compiles the numba kernels (~20 s on this machine)
    choose(names[0]).result(STARTUP_S)
    rt.call(lambda: setattr(rt, "tracker", OracleTracker(world))).result(STARTUP_S)
    link.start()
    print("ready", flush=True)
    # the ground connects and starts asking; then the two phases
    deadline = time.monotonic() + 60
    while link.last_ground is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    out: dict = {"name": name}
    # the ground's phase: the link publishing while the ground measures latencies and bytes
    out.update(_measure(rt, link, phase_s, paused=False, prefix="ground_"))
    time.sleep(1.0)  # the ground swaps its dashboards for sinks (bench_link)
    # the step cost: with and without in short alternating blocks; one long block of each
    # measured anything from 0 % to 17 % for the same code on this machine
    out["blocks"] = _blocks(rt, link)
    link.paused = False
    delays = np.array(link.intent_delay_ms)
    out["intent_delays_ms"] = delays.tolist()
    out["bytes_sent"] = dict(link.bytes_sent)
    link.stop()
    rt.stop()
    session.close()
    return out


def _blocks(rt, link) -> list[dict]:
    """``PAIRS`` pairs of blocks, the link publishing ("with") and paused ("without").

    Each block starts on a slot of the wall clock (``SLOT_S``), and the slot's number says which
    it is, so that every onboard process of one run has its link on, or paused, at the same
    time: with four vehicles on one machine, "with" is all four links on and "without" all four
    paused (each counting its own blocks, the processes' blocks were offset by their start-up,
    and a "without" block overlapped other vehicles' "with"). Within a pair the order alternates
    (ABBA…), so that the machine's drifts fall on both alike."""
    pairs: dict[int, dict] = {}
    while sum(len(p) == 2 for p in pairs.values()) < PAIRS:
        slot = math.ceil(time.time() / SLOT_S)
        time.sleep(max(0.0, slot * SLOT_S - time.time()))
        pair, second = divmod(slot, 2)
        paused = second == pair % 2  # pair by pair: without-with, then with-without
        block = _measure(rt, link, BLOCK_S, paused=paused)
        if second == 0:
            pairs[pair] = {}
        if pair in pairs:  # a pair's second block without its first (the start) is dropped
            pairs[pair]["without" if paused else "with"] = block
    return [p for _, p in sorted(pairs.items()) if len(p) == 2]


class _Sink:
    """The least a ground can be: subscribed to each vehicle's messages, dropping them, and
    sending the heartbeat (an onboard side without one holds and says the ground is lost)."""

    def __init__(self, session, vehicles: int) -> None:
        from groundstation.link import codec
        from groundstation.link.session import key

        self._decl = [
            session.declare_subscriber(f"evtau/v{i}/*", lambda _sample: None)
            for i in range(vehicles)
        ]
        beats = [session.declare_publisher(key(f"v{i}", "ground")) for i in range(vehicles)]
        self._decl += beats
        self._stop = threading.Event()

        def beat() -> None:
            while not self._stop.wait(0.1):
                for b in beats:
                    b.put(codec.encode({"wall": time.time()}))

        self._thread = threading.Thread(target=beat, daemon=True)

    def __enter__(self) -> _Sink:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        from groundstation.link.session import undeclare_all

        self._stop.set()
        self._thread.join(2.0)
        undeclare_all(self._decl)


def _measure(rt, link, seconds: float, *, paused: bool, prefix: str = "") -> dict:
    """The loop's and the link's figures over ``seconds`` with the link publishing or paused."""
    link.paused = paused
    time.sleep(0.05)  # a publish under way finishes
    rt.step_times_s.clear()
    steps0, pub0, n0 = rt.steps, link.publish_s, link.published
    bytes0 = sum(link.bytes_sent.values())
    c0, w0 = time.process_time(), time.monotonic()
    time.sleep(seconds)
    c1, w1 = time.process_time(), time.monotonic()
    dt = w1 - w0
    return {
        f"{prefix}cpu_per_s": (c1 - c0) / dt,
        f"{prefix}steps_per_s": (rt.steps - steps0) / dt,
        f"{prefix}step_ms": 1e3 * float(np.mean(rt.step_times_s)),
        f"{prefix}publish_s_per_s": (link.publish_s - pub0) / dt,
        f"{prefix}snapshots_per_s": (link.published - n0) / dt,
        f"{prefix}bytes_per_s": (sum(link.bytes_sent.values()) - bytes0) / dt,
    }


def _pair_costs(blocks: list[dict], what: str) -> np.ndarray:
    return np.array([b["with"][what] / b["without"][what] - 1.0 for b in blocks])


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
    procs: list[subprocess.Popen] = []
    try:
        # one after the other: the first compiles the numba kernels into the cache and the
        # others load them (four compiling at once on two cores took over 30 s each)
        for i, port in enumerate(ports):
            procs.append(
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
            )
            if procs[-1].stdout.readline().strip() != "ready":
                raise RuntimeError(
                    f"the light onboard station v{i} did not start (its error above)"
                )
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
        for r in remotes:
            r.stop()
        # the step cost's blocks: the ground only receives (no decoding), so that on this one
        # machine its work does not take the onboard loop's cores in the "with" blocks alone
        with _Sink(session, vehicles):
            results = [json.loads(p.stdout.readline()) for p in procs]
        session.close()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(10)
    delays = np.concatenate([np.array(r["intent_delays_ms"]) for r in results])
    # per vehicle, the median over its pairs of blocks; then the mean over the vehicles
    pairs = [_pair_costs(r["blocks"], "step_ms") for r in results]
    cost = [float(np.median(c)) for c in pairs]
    every = np.concatenate(pairs)
    cpu_cost = [float(np.median(_pair_costs(r["blocks"], "cpu_per_s"))) for r in results]

    def block_mean(what: str, side: str) -> float:
        return float(np.mean([b[side][what] for r in results for b in r["blocks"]]))

    return {
        "vehicles": vehicles,
        "link_cost_fraction": float(np.mean(cost)),
        "link_cost_fraction_each": cost,
        # the spread of the pairs (the machine's noise at this block length)
        "link_cost_fraction_p25_p75": [
            float(np.percentile(every, 25)),
            float(np.percentile(every, 75)),
        ],
        "pairs": int(len(every)),
        "block_s": BLOCK_S,
        "step_ms_with_link": block_mean("step_ms", "with"),
        "step_ms_without_link": block_mean("step_ms", "without"),
        "cpu_cost_fraction": float(np.mean(cpu_cost)),
        "onboard_cpu_per_s_with_link": block_mean("cpu_per_s", "with"),
        "onboard_cpu_per_s_without_link": block_mean("cpu_per_s", "without"),
        "onboard_steps_per_s": float(np.mean([r["ground_steps_per_s"] for r in results])),
        "publish_cpu_s_per_s": float(np.mean([r["ground_publish_s_per_s"] for r in results])),
        "snapshots_per_s": float(np.mean([r["ground_snapshots_per_s"] for r in results])),
        "bytes_per_s_per_vehicle": float(np.mean([r["ground_bytes_per_s"] for r in results])),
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
        lo, hi = r["link_cost_fraction_p25_p75"]
        lines.append(
            f"{r['vehicles']} vehicle(s): the link adds {100 * r['link_cost_fraction']:.1f} % to "
            f"an onboard step (median of {r['pairs']} pairs of {r['block_s']:g} s blocks, "
            f"quartiles {100 * lo:.1f} / {100 * hi:.1f} %; {r['step_ms_without_link']:.3f} → "
            f"{r['step_ms_with_link']:.3f} ms; target ≤ 5 %) and {100 * r['cpu_cost_fraction']:.0f} % to its CPU; {r['bytes_per_s_per_vehicle'] / 1e3:.0f} kB/s "
            f"per vehicle at {r['snapshots_per_s']:.0f} snapshots/s (target ≤ 250); intent "
            f"latency p50/p99 {r['intent_latency_p50_ms']:.1f}/{r['intent_latency_p99_ms']:.1f} ms "
            f"(target p99 < 50); snapshot latency p50/p99 {r['snapshot_latency_p50_ms']:.1f}/"
            f"{r['snapshot_latency_p99_ms']:.1f} ms (target p99 < 100)"
        )
    emit({"runs": runs}, args.json, text="\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
