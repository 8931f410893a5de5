"""Wiring of the ground station: a vehicle and event source, the runtime, the dashboard."""

from __future__ import annotations

import signal
import threading
from concurrent.futures import Future

import numpy as np

from evtau.config import Config
from groundstation.runtime import Runtime

__all__ = ["serve", "build_sim_station"]


def _ground_planes(n: int) -> np.ndarray:
    return np.tile([0.0, 0.0, 1.0, 0.0], (n, 1))


def build_sim_station(config: Config):
    """(runtime, world) flying the simulated quadrotor over ``config.sim.scene``."""
    from groundstation.vehicles.sim import SimWorld

    world = SimWorld(config)
    runtime = Runtime(config, world, world, paced=True)
    return runtime, world


def serve(
    config: Config, *, host: str, port: int, token: str | None = None, connect: str | None = None
) -> int:
    """Run the dashboard until interrupted."""
    from evtau.sim.patterns import available_patterns
    from groundstation.dashboard.app import Dashboard

    if connect:
        raise SystemExit("error: --connect: the dashboard on a MAVSDK vehicle is not available yet")
    runtime, world = build_sim_station(config)
    pattern = world.pattern

    def choose_pattern(name: str) -> Future:
        if name != pattern.name:
            f: Future = Future()
            f.set_exception(
                ValueError(
                    f'the simulated scene shows {pattern.name!r}; restart with --set sim.scene="{name}" to fly over {name!r}'
                )
            )
            return f
        seg = pattern.tracked_segments_m
        return runtime.set_reference(seg, _ground_planes(len(seg)))

    colors = np.where(
        pattern.tracked[:, None, None], np.array([20, 20, 20]), np.array([170, 170, 170])
    ).astype(np.uint8)
    colors = np.broadcast_to(colors, (len(pattern.segments_m), 2, 3)).copy()
    names = [pattern.name] + [n for n in available_patterns() if n != pattern.name]
    dash = Dashboard(
        runtime,
        host=host,
        port=port,
        token=token,
        patterns=names,
        choose_pattern=choose_pattern,
        world={"segments": pattern.segments_m, "colors": colors},
    )
    choose_pattern(pattern.name)
    runtime.start()
    dash.start()
    print(
        f"evtau ground station: {dash.url}  (simulated vehicle over {pattern.name!r})", flush=True
    )
    if dash.require_token:
        print(f"operator token (enter it in the dashboard to command): {dash.token}", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    dash.stop()
    runtime.stop()
    return 0
