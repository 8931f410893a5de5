"""``evtau``: the library's tools (bench, track, info, convert)."""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main"]

# subcommand → module whose ``main(argv)`` runs it; imported only when used
_COMMANDS = {
    ("bench", "sim"): ("evtau.sim.bench", "simulator speed, simulated s per wall s"),
    ("bench", "tracker"): ("evtau.tracking.bench", "line tracker events/s, estimate rate vs Hough"),
    ("bench", "servo"): ("evtau.guidance.bench", "one velocity command, kernels vs plain numpy"),
    # no fixed target: the rest of the line (`sim` or a FILE) goes to the command
    ("track", ""): ("evtau.tracking.cli", "track lines: sim (with metrics) or an event FILE"),
    ("bench", "io"): ("evtau.events.bench", "event file read M ev/s per format, peak memory"),
    # "module:function" runs a function other than main
    ("info", ""): (
        "evtau.events.cli:info_main",
        "FILE: count, duration, resolution, rate, polarity",
    ),
    ("convert", ""): (
        "evtau.events.cli:convert_main",
        "IN OUT: rewrite a recording as .npz/.h5/.npy",
    ),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    groups: dict[str, list[tuple[str, str]]] = {}
    for (group, name), (_, doc) in _COMMANDS.items():
        groups.setdefault(group, []).append((name, doc))
    usage = "evtau COMMAND [TARGET] [options]\n\ncommands:\n" + "\n".join(
        f"  {g} {n:<10} {d}" for g, items in groups.items() for n, d in items
    )
    parser = argparse.ArgumentParser(prog="evtau", usage=usage, add_help=False)
    parser.add_argument("command", nargs="?")
    parser.add_argument("-h", "--help", action="store_true")
    ns, rest = parser.parse_known_args(argv[:1])
    if ns.command is None or ns.help:
        print("usage: " + usage)
        return 0
    rest = argv[1:]
    key: tuple[str, ...] = (ns.command,)
    if rest and (ns.command, rest[0]) in _COMMANDS:
        key = (ns.command, rest[0])
        rest = rest[1:]
    elif (ns.command, "") in _COMMANDS:  # a command without targets takes every argument
        key = (ns.command, "")
    elif ns.command in groups and (ns.command, "") not in _COMMANDS:
        names = ", ".join(n for n, _ in groups[ns.command])
        print(f"error: evtau {ns.command} needs a target: {names}", file=sys.stderr)
        return 2
    if key not in _COMMANDS:
        print(f"error: unknown command {' '.join(key)!r}; see evtau --help", file=sys.stderr)
        return 2
    module_name, _, function = _COMMANDS[key][0].partition(":")
    module = importlib.import_module(module_name)
    return int(getattr(module, function or "main")(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
