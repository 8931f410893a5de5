"""``groundstation``: the dashboard (no subcommand) and headless tools.

    groundstation [--config FILE] [--set section.key=VALUE]… [--host H] [--port N] [SUBCOMMAND …]

Subcommands: ``maneuver --headless`` (fly one maneuver or a Tg sweep), ``bench ui``.
"""

from __future__ import annotations

import argparse
import sys

from evtau._cli import add_common, load_from_args

__all__ = ["main", "vehicle_profile"]

PX4_PROFILE = "vehicles/px4.toml"
"""The configuration layered over the defaults for a MAVSDK vehicle (its header says why)."""


def vehicle_profile(connect: str | None) -> str | None:
    """The profile under config/ that ``--connect`` brings when no --config is given."""
    return PX4_PROFILE if connect else None


SUBCOMMANDS = {
    "maneuver": ("groundstation.headless", "fly one maneuver headless (--headless), or a --sweep"),
    "bench": ("groundstation.bench", "benchmarks: bench ui"),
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
    parser.add_argument("--token", help="operator token (default: generated when not on loopback)")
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
    config = load_from_args(args, default_profile=vehicle_profile(args.connect))
    from groundstation.app import serve

    return serve(
        config,
        host=args.host,
        port=args.port,
        token=args.token,
        connect=args.connect,
        record=args.record,
        replay=args.replay,
        speed=args.speed,
    )


if __name__ == "__main__":
    raise SystemExit(main())
