"""``evtau bench sim``: simulator speed, simulated seconds per wall second.

The flight is the paper's descent (Section V-B, Fig. 4): 1.5 m in Tg (``guidance.Tg_s``: 3 s by
default, the paper's 2 s with ``--set guidance.Tg_s=2``) over the landing pad at 346×260, flown open
loop with the vertical velocity of the intrinsic-tau gap (shared/DESIGN.md,
Eq. 1 with k = 0.5): χ'(t) = −2t χ(0) / (k Tg^(2/k)) · (Tg² − t²)^(1/k − 1), χ(0) = −1.5 m,
commanded at 100 Hz. Run once in good light and once in the dark preset; the target is ≥ 1.0
(faster than real time) on one core.

usage: evtau bench sim [--json] [--distance M] [--rate HZ] [--config FILE] [--set KEY=VALUE]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from evtau._cli import add_common, emit, fail, load_from_args

__all__ = ["descent_speed_m_s", "main", "run_descent"]


def descent_speed_m_s(t_s: float, distance_m: float, Tg_s: float, k: float) -> float:
    """Downward speed χ'(t) of a gap χ(0) = −distance closing at Tg (Eq. 1); 0 outside [0, Tg]."""
    if not 0.0 <= t_s < Tg_s:
        return 0.0
    # Eq. (1) differentiated, with magnitudes: χ' = 2 t |χ0| / (k Tg^(2/k)) (Tg² − t²)^(1/k − 1)
    return 2.0 * t_s * distance_m / (k * Tg_s ** (2.0 / k)) * (Tg_s**2 - t_s**2) ** (1.0 / k - 1.0)


def run_descent(config: Any, *, distance_m: float = 1.5, rate_hz: float = 100.0) -> dict[str, Any]:
    """Fly the open-loop descent in ``config``; return speed and counts."""
    from evtau.sim.simulation import Simulation

    Tg, k = config.guidance.Tg_s, config.guidance.k
    sim = Simulation(config)
    h0 = sim.state().height_m
    dt = 1.0 / rate_hz
    n = int(round(Tg * rate_hz))
    events = renders = frames = 0
    t0 = time.perf_counter()
    for i in range(n):
        t = i * dt
        sim.set_velocity_body(0.0, 0.0, descent_speed_m_s(t + 0.5 * dt, distance_m, Tg, k), 0.0)
        p = sim.advance(dt)
        events += len(p.events)
        renders += p.renders
        frames += len(p.frames)
    wall = time.perf_counter() - t0
    st = sim.state()
    return {
        "sim_s": sim.t_s,
        "wall_s": wall,
        "realtime_factor": sim.t_s / wall,
        "events": events,
        "event_rate_hz": events / sim.t_s,
        "renders": renders,
        "frames": frames,
        "descended_m": h0 - st.height_m,
    }


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="evtau bench sim", description=__doc__.split("\n")[0])
    add_common(parser)
    parser.add_argument("--distance", type=float, default=1.5, metavar="M", help="descent (m)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="command rate")
    args = parser.parse_args(argv)
    if not args.distance > 0 or not args.rate > 0:
        fail(f"--distance and --rate must be > 0, got {args.distance}, {args.rate}")
    base = load_from_args(args)
    from dataclasses import replace

    from evtau.config import ConfigError
    from evtau.sim.simulation import Simulation

    try:
        # warm up: load the compiled kernels (numba cache) outside the timing
        Simulation(base).advance(0.02)
    except ConfigError as exc:
        fail(str(exc))
    result: dict[str, Any] = {
        "scene": base.sim.scene,
        "Tg_s": base.guidance.Tg_s,
        "distance_m": args.distance,
    }
    lines = []
    for light in ("good", "dark"):
        cfg = replace(base, sim=replace(base.sim, lighting=light))
        r = run_descent(cfg, distance_m=args.distance, rate_hz=args.rate)
        result[f"realtime_factor_{light}"] = round(r["realtime_factor"], 3)
        for key in ("wall_s", "events", "event_rate_hz", "renders", "frames", "descended_m"):
            v = r[key]
            result[f"{key}_{light}"] = round(v, 4) if isinstance(v, float) else v
        lines.append(
            f"{light:>4}: {r['sim_s']:.2f} s simulated in {r['wall_s']:.2f} s wall → "
            f"{r['realtime_factor']:.2f}× real time; {r['events']} events "
            f"({r['event_rate_hz'] / 1e3:.0f} k/s), {r['renders']} renders, "
            f"descended {r['descended_m']:.2f} m"
        )
    emit(result, args.json, "\n".join(lines))
    return 0
