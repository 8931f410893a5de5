"""Zenoh sessions and the key space of the onboard ↔ ground link.

Per vehicle ``<name>``::

    evtau/<name>/state      onboard → ground   vehicle, maneuver, checks, rates (msgpack)
    evtau/<name>/lines      onboard → ground   tracked, goal and candidate lines
    evtau/<name>/gaps       onboard → ground   new gap samples
    evtau/<name>/image      onboard → ground   the event image (PNG of saturated counts)
    evtau/<name>/messages   onboard → ground   new operator messages
    evtau/<name>/info       query, onboard     camera, configuration, patterns, scene
    evtau/<name>/intent     query, onboard     an operator intent; the reply: accepted or refused
    evtau/<name>/ground     ground → onboard   the ground's heartbeat (5 Hz)
    evtau/<name>/alive      liveliness token   held by the onboard process while it runs

Sessions are peers that only listen where told and only connect where told: multicast and
gossip scouting are off, so nothing is sent to any other address.
"""

from __future__ import annotations

import atexit
import json
import re

import zenoh

__all__ = ["NAME_RE", "check_endpoint", "check_name", "key", "open_session", "undeclare_all"]

NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")

_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):\d{1,5}$")


def check_name(name: str) -> str:
    """A vehicle name, as it appears in keys; ValueError saying what is allowed."""
    if not NAME_RE.match(name):
        raise ValueError(
            f"vehicle name {name!r}: use 1–32 letters, digits, '-' or '_' (it is a Zenoh key)"
        )
    return name


def check_endpoint(endpoint: str, flag: str) -> str:
    """A Zenoh endpoint ``tcp/HOST:PORT``; ValueError naming ``flag`` otherwise."""
    if not _ENDPOINT_RE.match(endpoint):
        raise ValueError(
            f"{flag} {endpoint!r}: expected a Zenoh endpoint like tcp/192.168.1.20:7447"
        )
    port = int(endpoint.rsplit(":", 1)[1])
    if not 0 <= port <= 65535:
        raise ValueError(f"{flag} {endpoint!r}: port {port} is not 0–65535")
    return endpoint


def key(name: str, what: str) -> str:
    return f"evtau/{name}/{what}"


_OPEN: list[zenoh.Session] = []


@atexit.register
def _close_all() -> None:
    """Close the sessions still open at exit: an open one keeps the interpreter from ending."""
    while _OPEN:
        try:
            _OPEN.pop().close()  # a closed one closes again harmlessly
        except Exception:  # noqa: BLE001 - closing at exit: nothing left to tell
            pass


def open_session(listen: list[str] | tuple[str, ...] = (), connect=()) -> zenoh.Session:
    """A peer session listening on ``listen`` and connecting to ``connect`` only."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # keep retrying a vehicle that is not up yet (the ground may start first)
    cfg.insert_json5("connect/timeout_ms", "-1")
    cfg.insert_json5("connect/exit_on_failure", "false")
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        where = ", ".join([*(f"listen {e}" for e in listen), *(f"connect {e}" for e in connect)])
        raise OSError(f"zenoh ({where}): {exc}") from None
    _OPEN.append(session)
    return session


def undeclare_all(declared: list) -> None:
    """Undeclare publishers, subscribers, queryables and tokens, newest first, and forget them
    (one already gone with its session is skipped)."""
    for d in reversed(declared):
        try:
            d.undeclare()
        except Exception:  # noqa: BLE001 - a session already closed
            pass
    declared.clear()
