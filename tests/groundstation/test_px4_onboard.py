"""The two-computer set-up against PX4 itself: ``groundstation onboard --connect`` on PX4 v1.15.4
SITL (SIH), commanded from the ground over Zenoh by a RemoteRuntime — the receiving half of the
dashboard, with the token, every command a query with the vehicle's reply (#20, #17).

What the simulated vehicle cannot show: PX4's arming and takeoff answered across the link, its
estimate published back, the real tracker on the simulated camera over SIH's truth, and the
maneuver flown by the onboard loop with PX4, the onboard process and the ground on two cores.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from px4_sitl import URL
from test_link_e2e import Program
from waiting import free_port, wait_for

from groundstation.link.remote import RemoteRuntime
from groundstation.link.session import open_session

TOKEN = "px4-onboard-token"
ATTEMPTS = 2
"""Launches before giving up on one that is done (a maneuver may stop safely, tracker lost)."""


@pytest.fixture
def onboard(px4, tmp_path):
    token = tmp_path / "token"
    token.write_text(TOKEN + "\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = Program(
        "onboard",
        "--connect",
        URL,
        "--listen",
        endpoint,
        "--name",
        "px4",
        "--token-file",
        str(token),
    )
    session = open_session(connect=[endpoint])
    ground = None
    try:
        ground = RemoteRuntime(session, "px4", token=TOKEN, info_timeout_s=120)
        ground.start()
        yield proc, ground
    finally:
        if ground is not None:
            ground.stop()
        session.close()
        proc.stop()


def _answer(fut, what, timeout=30.0):
    """The vehicle's reply to a command; a vehicle action's own outcome when it sends one."""
    res = fut.result(timeout=timeout)
    while hasattr(res, "result"):
        res = res.result(timeout=timeout)
    return res


def _launch(ground, snap, why, presses=3):
    """Press Launch as an operator does: the onboard loop re-checks the preflight when the press
    arrives, and a check can fail in between (a fresh-clone CI saw real_time refuse it: events
    222 ms old for a moment while PX4, the loop and the ground shared two cores); the refusal
    names the check, and the operator presses again once it is ready."""
    last = None
    for _ in range(presses):
        wait_for(lambda: snap().maneuver_state == "ready", timeout=30, what="ready", explain=why)
        try:
            return _answer(ground.launch(), "launch")
        except ValueError as exc:
            if "failing checks" not in str(exc):
                raise
            last = exc
    raise AssertionError(f"not launched in {presses} presses: {last}")


def test_onboard_on_px4_flies_the_maneuver_commanded_over_the_link(onboard):
    proc, ground = onboard

    def snap():
        return ground.latest.get()[1]

    def why():
        s = snap()
        if s is None:
            return "no snapshot\n" + proc.output()
        v = s.vehicle
        return (
            f"{s.maneuver_state}: {s.maneuver_reason}; {v.flight_mode} armed={v.armed} "
            f"in_air={v.in_air} z={v.position_ned_m[2]:.2f}\n" + proc.output()
        )

    wait_for(
        lambda: (
            snap() is not None
            and snap().vehicle.link_ok
            and np.all(np.isfinite(snap().vehicle.position_ned_m))
        ),
        timeout=120,
        what="PX4's state over the link",
        explain=why,
    )
    if not snap().vehicle.in_air:
        # PX4 refuses to arm for a few seconds after boot (its estimator settling): say so, retry
        def armed() -> bool:
            try:
                _answer(ground.vehicle_action("arm"), "arm", 10)
            except Exception:  # noqa: BLE001 - refused: PX4's reason is in the messages
                time.sleep(1.0)
                return False
            return True

        wait_for(armed, timeout=60, what="PX4 to arm", explain=why)
        _answer(ground.vehicle_action("takeoff", 2.5), "takeoff", 30)
    wait_for(
        lambda: (
            snap().vehicle.in_air
            and snap().vehicle.flight_mode == "HOLD"
            and snap().vehicle.position_ned_m[2] < -2.0
        ),
        timeout=90,
        what="in the air, holding at 2.5 m",
        explain=why,
    )
    runs = []
    for _ in range(ATTEMPTS):
        _answer(ground.choose_pattern("landing_pad"), "pattern", 60)
        wait_for(
            lambda: snap().lines.healthy.sum() >= 3, timeout=60, what="the pad tracked", explain=why
        )
        _answer(ground.set_goal_spec("above pattern", np.array([0.0, 0.0, -1.0]), 0.0), "goal")
        _launch(ground, snap, why)
        wait_for(
            lambda: snap().maneuver_state in ("done", "aborted"),
            timeout=90,
            what="the maneuver to end",
            explain=why,
        )
        s = snap()
        runs.append((s.maneuver_state, s.maneuver_reason))
        if s.maneuver_state == "done":
            break
    state, reason = runs[-1]
    assert state == "done", runs
    s = snap()
    # the gaps came to the ground live, from the launch to past Tg
    tg = ground.guidance.Tg_s
    assert s.gap_history[0].t < 0.1 and s.gap_history[-1].t > tg
    # flown by PX4: the vehicle came down towards the goal 1 m above the pad (its estimate)
    assert math.isfinite(s.vehicle.position_ned_m[2]) and s.vehicle.position_ned_m[2] > -1.5
    # and Hold, asked over the link, is PX4's Hold
    _answer(ground.abort("test: hold"), "hold")
    wait_for(lambda: snap().vehicle.flight_mode == "HOLD", timeout=30, what="HOLD", explain=why)
    assert "wrong or missing operator token" not in proc.output()
    # landed, over the link: PX4 is left as the next test found it, on the ground
    _answer(ground.vehicle_action("land"), "land", 30)
    wait_for(lambda: not snap().vehicle.in_air, timeout=90, what="landed", explain=why)
