"""Wiring of the ground station: a vehicle and event source, the runtime, the dashboard."""

from __future__ import annotations

import contextlib
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future

import numpy as np

from evtau.config import Config
from groundstation.runtime import Runtime

__all__ = ["build_station", "make_dashboard", "serve"]


def _ground_planes(n: int) -> np.ndarray:
    return np.tile([0.0, 0.0, 1.0, 0.0], (n, 1))


def build_station(
    config: Config, connect: str | None = None, replay: str | None = None, speed: float = 1.0
):
    """(runtime, source): the simulated quadrotor, a MAVSDK vehicle carrying the sim camera, or
    (``replay``) an event file played as if live, tracking only."""
    if replay:
        from groundstation.vehicles.replay import FileReplaySource, ReplayVehicle

        if connect:
            raise ValueError("--replay shows a file, tracking only: drop --connect")
        src = FileReplaySource(replay, config, speed=speed)
        return Runtime(config, src, ReplayVehicle(src, config), paced=True), src
    if not connect:
        from groundstation.vehicles.sim import SimWorld

        world = SimWorld(config)
        return Runtime(config, world, world, paced=True), world
    from groundstation.priority import raise_process
    from groundstation.vehicles.mavsdk_link import MavsdkVehicle
    from groundstation.vehicles.sim_camera import SimCameraSource

    # a live vehicle: the whole process at the loop's priority (priority.py: the GIL)
    refused = raise_process(config.loop.nice)

    vehicle = MavsdkVehicle(  # 50 Hz telemetry: the sim camera rides its poses
        connect,
        telemetry_rate_hz=50.0,
        command_timeout_s=config.limits.watchdog_s,
        nice=config.loop.nice,
    )
    source = SimCameraSource(config, vehicle)
    rt = Runtime(config, source, vehicle, paced=True)
    if refused:
        rt.log.add("warning", refused)
    return rt, source


def make_dashboard(
    config: Config,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    token: str | None = None,
    connect: str | None = None,
    replay: str | None = None,
    speed: float = 1.0,
    allow_hosts: tuple[str, ...] = (),
):
    """Build (not start) the runtime and the dashboard over it, tracking the scene's pattern
    (or, replaying a file, the recording's own lines / the lines the operator picks)."""
    from groundstation.dashboard.app import Dashboard

    runtime, source = build_station(config, connect, replay, speed)
    if replay:
        return _replay_dashboard(
            runtime, replay, host=host, port=port, token=token, allow_hosts=allow_hosts
        )
    choose_pattern, names, world = pattern_scene(runtime, source)
    dash = Dashboard(
        runtime,
        host=host,
        port=port,
        token=token,
        allow_hosts=allow_hosts,
        patterns=names,
        choose_pattern=choose_pattern,
        world=world,
    )
    track_pattern(runtime, choose_pattern, names[0], live=bool(connect))
    return dash


def pattern_scene(runtime: Runtime, source) -> tuple[Callable[[str], Future], list[str], dict]:
    """(choose_pattern, pattern names (the scene's first), world) for the simulated scene."""
    from evtau.sim.patterns import available_patterns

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
        return runtime.set_reference(
            seg, _ground_planes(len(seg)), stroke_width_m=pattern.tracked_width_m
        )

    grey = np.where(pattern.tracked, 20, 170).astype(np.uint8)
    colors = np.repeat(grey[:, None, None], 2, axis=1).repeat(3, axis=2)
    names = [pattern.name] + [n for n in available_patterns() if n != pattern.name]
    return choose_pattern, names, {"segments": pattern.segments_m, "colors": colors}


def track_pattern(runtime: Runtime, choose_pattern, name: str, *, live: bool) -> None:
    """Track the scene's pattern: now on the simulated vehicle; on a live one, whose pose is not
    known yet and whose estimate is off (PX4: degrees of yaw), once the camera sees it, where it
    is seen (Runtime.set_reference finds it in the events)."""
    if not live:
        choose_pattern(name).result()
        return
    threading.Thread(
        target=_track_when_seen, args=(runtime, choose_pattern, name), daemon=True
    ).start()


def _track_when_seen(runtime: Runtime, choose_pattern, name: str, timeout_s: float = 60.0) -> None:
    """Choose the pattern again once the newest snapshot holds 2000 events (or give up)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        _, snap = runtime.latest.get()
        if snap is not None and len(snap.recent_events) >= 2000:
            time.sleep(0.3)  # the fit takes the newest 0.3 s
            try:
                choose_pattern(name).result(10)
            except (ValueError, TimeoutError) as exc:
                runtime.log.add("warning", f"pattern {name!r} not tracked: {exc}")
            return
        time.sleep(0.1)


def _replay_dashboard(runtime: Runtime, path: str, **kw):
    from evtau.tracking.cli import recorded_lines, recorded_segments
    from groundstation.dashboard.app import Dashboard

    def choose_pattern(name: str) -> Future:
        f: Future = Future()
        f.set_exception(
            ValueError(
                f"replaying {path}: there is no pattern scene; pick lines on the image, then "
                "Track picked lines"
            )
        )
        return f

    dash = Dashboard(runtime, patterns=[], choose_pattern=choose_pattern, world={}, **kw)
    lines = recorded_lines(path)
    if lines is not None and len(lines) >= 3:
        seg = recorded_segments(path, len(lines))
        try:
            runtime.set_reference_from_picked(list(lines), seg).result()
        except ValueError as exc:
            if seg is None:
                raise
            # segments that do not fit the first lines: track without them, and say so
            runtime.log.add("warning", f"{path}: the recording's segments are not used: {exc}")
            runtime.set_reference_from_picked(list(lines)).result()
    return dash


def lan_addresses() -> list[str]:
    """This computer's non-loopback IPv4 addresses (the route to a documentation address, no
    packet sent, and the host name's), for the URL other computers open."""
    found = set()
    with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.connect(("192.0.2.1", 9))  # TEST-NET-1: picks the outgoing interface, sends nothing
        found.add(s.getsockname()[0])
    with contextlib.suppress(OSError):
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            found.add(info[4][0])
    return sorted(a for a in found if not a.startswith("127."))


def serve(
    config: Config,
    *,
    host: str,
    port: int,
    token: str | None = None,
    connect: str | None = None,
    record: str | None = None,
    replay: str | None = None,
    speed: float = 1.0,
    allow_hosts: tuple[str, ...] = (),
) -> int:
    """Run the dashboard until interrupted (Ctrl-C); with ``record``, record the session; with
    ``replay``, show an event file as if live (tracking only)."""
    try:
        dash = make_dashboard(
            config,
            host=host,
            port=port,
            token=token,
            connect=connect,
            replay=replay,
            speed=speed,
            allow_hosts=allow_hosts,
        )
    except (ValueError, OSError) as exc:
        print(f"groundstation: {exc}", file=sys.stderr)
        return 2
    runtime = dash.runtime
    runtime.start()
    if record:
        try:
            runtime.start_recording(record).result(10)
        except ValueError as exc:
            runtime.stop()
            runtime.vehicle.close()
            if close_source := getattr(runtime.source, "close", None):
                close_source()
            print(f"groundstation: --record: {exc}", file=sys.stderr)
            return 2
    dash.start()
    if replay:
        where = f"replaying {replay} at ×{speed:g}, tracking only"
    else:
        where = (
            f"MAVSDK vehicle {connect} carrying the simulated camera"
            if connect
            else "simulated vehicle"
        ) + f" over {runtime.source.pattern.name!r}"
    print(f"evtau ground station: {dash.url}  ({where})", flush=True)
    _print_lan_and_token(dash, host)
    _wait_for_signal()
    dash.stop()
    runtime.stop()  # closes a recording
    if close_source := getattr(runtime.source, "close", None):
        close_source()  # the simulated camera's process on a live vehicle
    runtime.vehicle.close()
    if record:
        print(f"recorded to {record}", flush=True)
    return 0


def make_remote_dashboard(
    endpoints: list[str],
    names: list[str],
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    token: str | None = None,
    allow_hosts: tuple[str, ...] = (),
    info_timeout_s: float = 30.0,
):
    """Build (not start) the dashboard over the onboard vehicles ``names``, reached through
    ``endpoints`` (one Zenoh session connected to them all, groundstation/link); with several,
    a vehicle list and one selected at a time (dashboard/fleet.py). OSError if a vehicle does
    not answer within ``info_timeout_s``."""
    from groundstation.dashboard.app import Dashboard
    from groundstation.dashboard.fleet import Fleet, Member
    from groundstation.link.remote import RemoteRuntime
    from groundstation.link.session import open_session

    if len(set(names)) != len(names):
        raise ValueError(f"--vehicle: a name given twice in {', '.join(names)}")
    session = open_session(connect=list(endpoints))
    try:
        members = {}
        for name in names:
            remote = RemoteRuntime(session, name, token=token, info_timeout_s=info_timeout_s)
            members[name if len(names) > 1 else ""] = Member(
                remote, remote.patterns, remote.choose_pattern, remote.world
            )
        dash = Dashboard(
            None,
            host=host,
            port=port,
            token=token,
            allow_hosts=allow_hosts,
            fleet=Fleet(members),
        )
    except BaseException:
        session.close()
        raise
    dash.session = session
    return dash


def serve_remote(
    endpoints: list[str],
    names: list[str],
    *,
    host: str,
    port: int,
    token: str | None = None,
    allow_hosts: tuple[str, ...] = (),
) -> int:
    """The dashboard on the ground for the onboard vehicles ``names`` at ``endpoints``, until
    interrupted."""
    where = ", ".join(endpoints)
    print(
        f"evtau ground station: waiting for onboard {', '.join(map(repr, names))} at {where} …",
        flush=True,
    )
    try:
        dash = make_remote_dashboard(
            endpoints, names, host=host, port=port, token=token, allow_hosts=allow_hosts
        )
    except (ValueError, OSError) as exc:
        print(f"groundstation: --remote: {exc}", file=sys.stderr)
        return 2
    remotes = [m.runtime for m in dash.fleet.members.values()]
    for remote in remotes:
        remote.start()
    dash.start()
    vehicles = "; ".join(f"{r.name!r}: {r.info.get('vehicle', '?')}" for r in remotes)
    print(f"evtau ground station: {dash.url}  (onboard {vehicles} at {where})", flush=True)
    _print_lan_and_token(dash, host)
    _wait_for_signal()
    dash.stop()
    for remote in remotes:
        remote.stop()
    dash.session.close()
    return 0


def _print_lan_and_token(dash, host: str) -> None:
    if host in ("0.0.0.0", "::"):
        for address in lan_addresses():
            print(f"  from other computers: http://{address}:{dash.door.port}", flush=True)
    if dash.require_token:
        print(f"operator token (enter it in the dashboard to command): {dash.token}", flush=True)


def _wait_for_signal() -> None:
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
