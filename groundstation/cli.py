"""``groundstation``: the dashboard (no subcommand) and headless tools."""

from __future__ import annotations

import argparse
import sys

from evtau._cli import add_common, load_from_args

__all__ = ["main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="groundstation",
        description="evtau ground station: event-camera line tracking and tau guidance for PX4.",
    )
    add_common(parser)
    parser.add_argument("--host", default="127.0.0.1", help="dashboard bind address")
    parser.add_argument("--port", type=int, default=8080, help="dashboard port")
    parser.add_argument(
        "--connect",
        metavar="URL",
        help="MAVSDK connection (udpin://0.0.0.0:14540 for PX4 SITL); default: simulated vehicle",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    load_from_args(args)
    parser.print_help()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
