"""Helpers shared by the command lines of evtau and the ground station."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

__all__ = ["add_common", "emit", "fail", "load_from_args"]


def add_common(parser: argparse.ArgumentParser) -> None:
    """--config, --set and --json, the flags every command shares (shared/DESIGN.md)."""
    parser.add_argument(
        "--config", metavar="FILE", help="TOML file layered over config/default.toml"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one configuration key (repeatable), VALUE in TOML syntax",
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object as the last line"
    )


def load_from_args(args: argparse.Namespace, *, default_profile: str | None = None):
    """The validated Config of --config/--set; exits with a one-line reason on error.

    ``default_profile`` (a file under config/) is layered instead when no --config is given."""
    from evtau.config import ConfigError, config_dir, load_config

    path = args.config
    if path is None and default_profile is not None:
        path = config_dir() / default_profile
    try:
        return load_config(path, args.overrides)
    except ConfigError as exc:
        fail(str(exc))


def fail(message: str, code: int = 2):
    """Print a one-line reason to stderr and exit non-zero."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def _default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def emit(result: dict[str, Any], as_json: bool, text: str | None = None) -> None:
    """Print a human summary, then (with --json) the result as one JSON line."""
    if text:
        print(text)
    elif not as_json:
        for key, value in result.items():
            print(f"{key}: {value}")
    if as_json:
        print(json.dumps(result, default=_default))
