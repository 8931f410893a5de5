"""Wiring of the ground station: a vehicle and event source, the runtime, the dashboard."""

from __future__ import annotations

import signal
import sys
import threading
from concurrent.futures import Future

import numpy as np

from evtau.config import Config
from groundstation.runtime import Runtime

__all__ = ["build_station", "make_dashboard", "serve"]


def _ground_planes(n: int) -> np.ndarray:
    return np.tile([0.0, 0.0, 1.0, 0.0], (n, 1))


def build_station(config: Config, connect: str | None = None):
    """(runtime, source): the simulated quadrotor, or a MAVSDK vehicle carrying the sim camera."""
    if not connect:
        from groundstation.vehicles.sim import SimWorld

        world = SimWorld(config)
        return Runtime(config, world, world, paced=True), world
    from groundstation.vehicles.mavsdk_link import MavsdkVehicle
    from groundstation.vehicles.sim_camera import SimCameraSource

    vehicle = MavsdkVehicle(connect, telemetry_rate_hz=50.0)  # the sim camera rides its poses
    source = SimCameraSource(config, vehicle)
    return Runtime(config, source, vehicle, paced=True), source


def make_dashboard(
    config: Config,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    token: str | None = None,
    connect: str | None = None,
):
    """Build (not start) the runtime and the dashboard over it, tracking the scene's pattern."""
    from evtau.sim.patterns import available_patterns
    from groundstation.dashboard.app import Dashboard

    runtime, source = build_station(config, connect)
    pattern = source.pattern

    def choose_pattern(name: str) -> Future:
        if name != pattern.name:
            f: Future = Future()
            f.set_exception(
                ValueError(
                    f"the simulated scene shows {pattern.name!r}; restart with "
                    f'--set sim.scene="{name}" to fly over {name!r}'
                )
            )
            return f
        seg = pattern.tracked_segments_m
        return runtime.set_reference(seg, _ground_planes(len(seg)))

    grey = np.where(pattern.tracked, 20, 170).astype(np.uint8)
    colors = np.repeat(grey[:, None, None], 2, axis=1).repeat(3, axis=2)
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
    choose_pattern(pattern.name).result()
    return dash


def serve(
    config: Config,
    *,
    host: str,
    port: int,
    token: str | None = None,
    connect: str | None = None,
    record: str | None = None,
) -> int:
    """Run the dashboard until interrupted (Ctrl-C); with ``record``, record the session."""
    dash = make_dashboard(config, host=host, port=port, token=token, connect=connect)
    runtime = dash.runtime
    runtime.start()
    if record:
        try:
            runtime.start_recording(record).result(10)
        except ValueError as exc:
            runtime.stop()
            runtime.vehicle.close()
            print(f"groundstation: --record: {exc}", file=sys.stderr)
            return 2
    dash.start()
    where = (
        f"MAVSDK vehicle {connect} carrying the simulated camera"
        if connect
        else "simulated vehicle"
    )
    print(
        f"evtau ground station: {dash.url}  ({where} over {runtime.source.pattern.name!r})",
        flush=True,
    )
    if dash.require_token:
        print(f"operator token (enter it in the dashboard to command): {dash.token}", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    dash.stop()
    runtime.stop()  # closes a recording
    runtime.vehicle.close()
    if record:
        print(f"recorded to {record}", flush=True)
    return 0
