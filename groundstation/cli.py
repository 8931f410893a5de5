"""``groundstation``: the dashboard (no subcommand) and headless tools.

    groundstation [--config FILE] [--set section.key=VALUE]… [--host H] [--port N] [SUBCOMMAND …]

Subcommands: ``maneuver --headless`` (fly one maneuver or a Tg sweep), ``onboard`` (the loop on
the vehicle's computer; the dashboard then runs with ``--remote ENDPOINT``), ``bench ui``, ``evaluate --out DIR`` (the paper's tables and figures).
"""

from __future__ import annotations

import argparse
import os
import sys

from evtau._cli import add_common, load_from_args

__all__ = ["main", "operator_token", "vehicle_profile"]

PX4_PROFILE = "vehicles/px4.toml"
"""The configuration layered over the defaults for a MAVSDK vehicle (its header says why)."""


def vehicle_profile(connect: str | None) -> str | None:
    """The profile under config/ that ``--connect`` brings when no --config is given."""
    return PX4_PROFILE if connect else None


TOKEN_ENV = "EVTAU_OPERATOR_TOKEN"


def operator_token(token: str | None, token_file: str | None) -> str | None:
    """The operator token from --token, --token-file or $EVTAU_OPERATOR_TOKEN (one of them);
    ValueError naming the flag if it is empty, unreadable or given twice."""
    given = [w for w, v in (("--token", token), ("--token-file", token_file)) if v is not None]
    if os.environ.get(TOKEN_ENV):
        given.append(f"${TOKEN_ENV}")
    if len(given) > 1:
        raise ValueError(f"the operator token is given twice ({' and '.join(given)}): give one")
    if token_file is not None:
        try:
            with open(token_file, encoding="utf-8") as f:
                token = f.readline().strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"--token-file {token_file}: {exc}") from None
        if not token:
            raise ValueError(f"--token-file {token_file}: its first line is empty")
    elif token is None:
        token = os.environ.get(TOKEN_ENV) or None
    elif not token.strip():
        raise ValueError("--token is empty")
    return token.strip() if token is not None else None


SUBCOMMANDS = {
    "maneuver": ("groundstation.headless", "fly one maneuver headless (--headless), or a --sweep"),
    "onboard": ("groundstation.onboard", "the loop on the vehicle's computer, no web server"),
    "bench": ("groundstation.bench", "benchmarks: bench ui"),
    "evaluate": (
        "groundstation.evaluation.cli",
        "the paper's evaluation: tables, figures, report.md (--out DIR [--quick])",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    epilog = "subcommands:\n" + "\n".join(f"  {k:<10} {v[1]}" for k, v in SUBCOMMANDS.items())
    parser = argparse.ArgumentParser(
        prog="groundstation",
        description="evtau ground station: event-camera line tracking and tau guidance for PX4. "
        "With no subcommand, serves the dashboard on the simulated vehicle.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_common(parser)
    parser.add_argument(
        "--host", default="127.0.0.1", help="dashboard bind address (default 127.0.0.1)"
    )
    parser.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    parser.add_argument(
        "--token",
        help="operator token (visible in ps: prefer --token-file or $EVTAU_OPERATOR_TOKEN; "
        "default: generated when not on loopback)",
    )
    parser.add_argument(
        "--token-file", metavar="FILE", help="read the operator token from this file's first line"
    )
    parser.add_argument(
        "--allow-host",
        metavar="NAME",
        action="append",
        default=[],
        help="a host name the dashboard may be opened by, besides IP addresses, localhost and "
        "this computer's name (repeatable; other names are refused against DNS rebinding)",
    )
    parser.add_argument(
        "--connect",
        metavar="URL",
        help="MAVSDK connection (udpin://0.0.0.0:14540 for PX4 SITL); default: simulated vehicle",
    )
    parser.add_argument(
        "--replay",
        metavar="FILE",
        help="show an event file (any format evtau reads, or a recording) as if live: tracking only",
    )
    parser.add_argument(
        "--speed", type=float, default=1.0, help="with --replay: playback speed factor (default 1)"
    )
    parser.add_argument(
        "--remote",
        metavar="ENDPOINT",
        action="append",
        help="the loop runs onboard (groundstation onboard): watch and command the vehicle at "
        "this Zenoh endpoint, e.g. tcp/192.168.1.20:7447 (repeat for vehicles on several "
        "computers)",
    )
    parser.add_argument(
        "--vehicle",
        metavar="NAME",
        action="append",
        help="with --remote: the onboard vehicle's --name (default evtau); repeat for several "
        "vehicles in one dashboard (a vehicle list, one commanded at a time)",
    )
    parser.add_argument(
        "--record",
        metavar="FILE.h5",
        help="record the session (events, steps, lines, gaps, messages) to this HDF5 file",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # a subcommand takes the rest of the line
    for i, word in enumerate(argv):
        if word in SUBCOMMANDS:
            import importlib

            return int(
                importlib.import_module(SUBCOMMANDS[word][0]).main(argv[:i] + argv[i + 1 :]) or 0
            )
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        token = operator_token(args.token, args.token_file)
    except ValueError as exc:
        parser.error(str(exc))
    if args.vehicle and not args.remote:
        parser.error("--vehicle: names an onboard vehicle, with --remote ENDPOINT")
    if args.remote:
        from groundstation.link.session import check_endpoint, check_name

        given = [
            f
            for f, v in (
                ("--connect", args.connect),
                ("--replay", args.replay),
                ("--record", args.record),
                ("--config", args.config),
            )
            if v
        ]
        if given or args.overrides:
            given += ["--set"] if args.overrides else []
            parser.error(
                f"--remote: {', '.join(given)} belong to the onboard side (groundstation "
                "onboard …); the dashboard takes the vehicle's configuration from it"
            )
        try:
            endpoints = [check_endpoint(e, "--remote") for e in args.remote]
            names = [check_name(n) for n in (args.vehicle or ["evtau"])]
        except ValueError as exc:
            parser.error(str(exc))
        from groundstation.app import serve_remote

        return serve_remote(
            endpoints,
            names,
            host=args.host,
            port=args.port,
            token=token,
            allow_hosts=tuple(args.allow_host),
        )
    config = load_from_args(args, default_profile=vehicle_profile(args.connect))
    from groundstation.app import serve

    return serve(
        config,
        host=args.host,
        port=args.port,
        token=token,
        allow_hosts=tuple(args.allow_host),
        connect=args.connect,
        record=args.record,
        replay=args.replay,
        speed=args.speed,
    )


if __name__ == "__main__":
    raise SystemExit(main())
