"""The vehicles one dashboard watches, and the one it commands (#20: several vehicles).

Each member is a runtime — the in-process :class:`~groundstation.runtime.Runtime`, or a
:class:`~groundstation.link.remote.RemoteRuntime` per onboard vehicle — with its patterns and
scene. One member is *selected*: the event view, gap plots and messages are its, and every
command goes to it. The selection is the dashboard's, shared by every browser (they share one
event image); only an operator may change it, and a command pressed on controls labelled for
another vehicle than the selected one is refused (see ``Dashboard._guard``).
"""

from __future__ import annotations

import html
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Fleet", "Member", "fleet_markdown"]


@dataclass
class Member:
    """One vehicle: its runtime, the patterns it can track and its 3-D world."""

    runtime: Any
    patterns: list[str] = field(default_factory=list)
    choose_pattern: Callable[[str], Future] | None = None
    world: dict[str, Any] = field(default_factory=dict)


class Fleet:
    """Named members, one selected (the first, at the start)."""

    def __init__(self, members: dict[str, Member]) -> None:
        if not members:
            raise ValueError("a dashboard needs at least one vehicle")
        cams = {(m.runtime.camera.width, m.runtime.camera.height) for m in members.values()}
        if len(cams) > 1:
            sizes = ", ".join(
                f"{n} {m.runtime.camera.width}×{m.runtime.camera.height}"
                for n, m in members.items()
            )
            raise ValueError(f"the vehicles' sensors differ ({sizes}): one dashboard per sensor")
        self.members = dict(members)
        self.selected = next(iter(self.members))

    @property
    def names(self) -> list[str]:
        return list(self.members)

    @property
    def member(self) -> Member:
        return self.members[self.selected]

    @property
    def runtime(self) -> Any:
        return self.member.runtime

    def select(self, name: str) -> bool:
        """Make ``name`` the selected vehicle; True if that changed it. ValueError if unknown."""
        if name not in self.members:
            raise ValueError(f"vehicle {name!r}: not one of {', '.join(self.names)}")
        changed = name != self.selected
        self.selected = name
        return changed


def _row(name: str, m: Member, selected: bool) -> str:
    rt = m.runtime
    _, snap = rt.latest.get()
    lost = getattr(rt, "lost_reason", None)  # a RemoteRuntime's; in process: the snapshot's
    if lost is None:
        lost = snap.onboard_link if snap is not None else ""
    if snap is None:
        link = "LOST" if lost else "waiting"
        return f"| {'▶ ' if selected else ''}**{html.escape(name)}** | {link} | – | – | – |"
    v = snap.vehicle
    link = f"LOST ({html.escape(lost)})" if lost else ("ok" if v.link_ok else "no vehicle link")
    battery = f"{v.battery_percent:.0f} %" if np.isfinite(v.battery_percent) else "–"
    return (
        f"| {'▶ ' if selected else ''}**{html.escape(name)}** | {link} | "
        f"{html.escape(v.flight_mode)}{' armed' if v.armed else ''} | {battery} | "
        f"{snap.maneuver_state.upper()} |"
    )


def fleet_markdown(fleet: Fleet) -> str:
    """The vehicle list: link, mode, battery and maneuver state of each, the selected marked."""
    rows = [_row(n, m, n == fleet.selected) for n, m in fleet.members.items()]
    return (
        "| vehicle | link | mode | battery | maneuver |\n|---|---|---|---|---|\n"
        + "\n".join(rows)
        + f"\n\n*commands go to **{html.escape(fleet.selected)}***"
    )
