"""``groundstation onboard``: the loop on the vehicle's computer, watched and commanded from the
ground over Zenoh (groundstation/link).

    groundstation onboard [--connect URL] [--listen ENDPOINT]… [--name NAME]
                          [--token-file FILE] [--record FILE.h5] [--config FILE] [--set k=v]…

It runs the events, tracker, guidance, safety checks, vehicle link and recorder, and no web
server. The dashboard on the ground (``groundstation --remote ENDPOINT``) draws the same UI from
what it publishes. Its messages go to stdout.
"""

from __future__ import annotations

import argparse
import secrets
import signal
import sys
import threading
import time

from evtau._cli import add_common, load_from_args
from groundstation.cli import operator_token, vehicle_profile

__all__ = ["DEFAULT_LISTEN", "main", "run_onboard"]

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def _loopback(endpoint: str) -> bool:
    host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="groundstation onboard",
        description="The control loop on the vehicle's computer (no web server): events, "
        "tracker, guidance, safety, the MAVSDK link and the recorder. The ground's dashboard "
        "connects with groundstation --remote ENDPOINT.",
    )
    add_common(parser)
    parser.add_argument(
        "--connect",
        metavar="URL",
        help="MAVSDK connection (serial:///dev/ttyS1:921600 on a companion computer, "
        "udpin://0.0.0.0:14540 for PX4 SITL); default: simulated vehicle",
    )
    parser.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        help=f"Zenoh endpoint the ground connects to (repeatable; default {DEFAULT_LISTEN}; "
        "tcp/0.0.0.0:7447 for a ground on another computer, which then needs the token)",
    )
    parser.add_argument(
        "--name", default="evtau", help="vehicle name, its Zenoh keys evtau/NAME/… (default evtau)"
    )
    parser.add_argument(
        "--token-file", metavar="FILE", help="operator token: the first line of this file"
    )
    parser.add_argument("--token", help="operator token (visible in ps: prefer --token-file)")
    parser.add_argument("--record", metavar="FILE.h5", help="record the session onboard")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from groundstation.link.session import check_endpoint, check_name

    try:
        listen = [check_endpoint(e, "--listen") for e in (args.listen or [DEFAULT_LISTEN])]
        name = check_name(args.name)
        token = operator_token(args.token, args.token_file)
    except ValueError as exc:
        parser.error(str(exc))
    config = load_from_args(args, default_profile=vehicle_profile(args.connect))
    if token is None and not all(_loopback(e) for e in listen):
        token = secrets.token_urlsafe(12)
        print(f"operator token (give it to the ground: --token-file): {token}", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    return run_onboard(
        config, listen, name, token=token, connect=args.connect, record=args.record, stop=stop
    )


def run_onboard(
    config,
    listen: list[str],
    name: str,
    *,
    token: str | None,
    connect: str | None,
    record: str | None,
    stop: threading.Event,
) -> int:
    """Run the loop and its link until ``stop`` is set; 2 with a message if it cannot start."""
    from groundstation.app import build_station, pattern_scene, track_pattern
    from groundstation.link.onboard import OnboardLink, station_info
    from groundstation.link.session import open_session

    try:
        runtime, source = build_station(config, connect)
        session = open_session(listen=listen)
    except (ValueError, OSError) as exc:
        print(f"groundstation onboard: {exc}", file=sys.stderr)
        return 2
    choose_pattern, names, world = pattern_scene(runtime, source)
    info = station_info(runtime, names, world, connect or "simulated")
    link = OnboardLink(
        runtime, session, name, token=token, info=info, choose_pattern=choose_pattern
    )
    code = 0
    try:
        # numba compiles each kernel at its first call: here, not in the first packets
        print(f"compiled the kernels in {runtime.warm_up():.1f} s", flush=True)
        runtime.start()
        if record:
            try:
                runtime.start_recording(record).result(10)
            except ValueError as exc:
                print(f"groundstation onboard: --record: {exc}", file=sys.stderr)
                code = 2
                return code
        track_pattern(runtime, choose_pattern, names[0], live=bool(connect))
        link.start()
        what = f"MAVSDK vehicle {connect}" if connect else "simulated vehicle"
        print(
            f"evtau onboard {name!r}: {what} over {names[0]!r}; the ground connects to "
            + ", ".join(listen)
            + (" (operator token required)" if token else ""),
            flush=True,
        )
        _print_messages(runtime, stop)
    finally:
        link.stop()
        runtime.stop()  # holds a commanding vehicle, closes a recording
        session.close()
        if close_source := getattr(runtime.source, "close", None):
            close_source()
        runtime.vehicle.close()
    if record and code == 0:
        print(f"recorded to {record}", flush=True)
    return code


def _print_messages(runtime, stop: threading.Event) -> None:
    """The operator messages on stdout until ``stop`` (the onboard side has no screen)."""
    seen = 0
    while not stop.wait(0.2):
        _, snap = runtime.latest.get()
        if snap is None:
            continue
        fresh = min(snap.messages_total - seen, len(snap.messages))
        seen = snap.messages_total
        for m in snap.messages[len(snap.messages) - fresh :] if fresh > 0 else ():
            print(f"{time.strftime('%H:%M:%S')} {m}", flush=True)
