"""The whole loop on a PX4-like vehicle through the real MAVSDK library.

The simulated event camera rides the peer vehicle (poses from MAVSDK telemetry), the tracker and
guidance run in the runtime, velocity commands go out as offboard setpoints. Shown: a maneuver
streams setpoints at ≥ 50 Hz without gaps, abort gives zero velocity then Hold, and a link killed
mid-maneuver stops the maneuver with the operator told.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from px4_peer import Px4PeerProcess, free_udp_port

from evtau.config import load_config
from groundstation.oracle import OracleTracker
from groundstation.priority import raise_process
from groundstation.runtime import Runtime
from groundstation.vehicles.mavsdk_link import MavsdkVehicle
from groundstation.vehicles.sim_camera import SimCameraSource

TIMEOUT_S = 15.0


def wait_for(pred, what, timeout_s=TIMEOUT_S):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def flying():
    port = free_udp_port()
    cfg = load_config(overrides=["guidance.Tg_s=3.0"])
    raise_process(cfg.loop.nice)  # as build_station does for a live vehicle
    vehicle = MavsdkVehicle(  # at the loop's priority, as build_station makes it
        f"udpin://127.0.0.1:{port}",
        connect_timeout_s=TIMEOUT_S,
        link_timeout_s=0.5,
        nice=cfg.loop.nice,
    )
    peer = Px4PeerProcess(port).start()
    try:
        vehicle.connected.result(timeout=TIMEOUT_S + 1)
        wait_for(lambda: vehicle.state().link_ok, "telemetry")
        vehicle.arm().result(timeout=TIMEOUT_S)
        vehicle.takeoff(2.5).result(timeout=TIMEOUT_S)
        wait_for(
            lambda: vehicle.state().flight_mode == "HOLD" and vehicle.state().in_air, "airborne"
        )
        source = SimCameraSource(cfg, vehicle)
        rt = Runtime(cfg, source, vehicle, paced=True)
        seg = source.pattern.tracked_segments_m
        rt.start()
        rt.set_reference(seg, np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1))).result(5)
        # analytic lines: this test is about the vehicle link, not the tracker's accuracy
        rt.call(lambda: setattr(rt, "tracker", OracleTracker(source))).result(5)
        yield rt, vehicle, peer
    finally:
        if "rt" in locals():
            rt.stop()
            source.close()  # the camera's process
        vehicle.close()
        peer.stop()


def launch(rt, vehicle):
    s = vehicle.state()
    rt.set_goal(np.array([s.position_ned_m[0], s.position_ned_m[1], -1.5]), s.yaw + 0.2).result(5)
    wait_for(lambda: rt.maneuver.state.value == "ready", f"ready ({rt.maneuver.reason})")
    rt.launch().result(5)
    wait_for(lambda: rt.maneuver.state.value == "running", "running")


def test_maneuver_streams_setpoints_and_abort_holds(flying):
    rt, vehicle, peer = flying
    launch(rt, vehicle)
    t0 = time.monotonic()
    time.sleep(1.5)
    assert rt.maneuver.state.value == "running", rt.maneuver.reason
    sp = [s for s in peer.setpoints() if s.t_s >= t0 - 0.5]
    t = np.array([s.t_s for s in sp])
    assert len(sp) > 50
    assert (len(t) - 1) / (t[-1] - t[0]) >= 49.5 and np.max(np.diff(t)) < 0.1
    assert max(abs(s.velocity[2]) for s in sp) > 0.1  # the maneuver commanded the descent
    t_abort = time.monotonic()
    rt.abort("test abort").result(5)
    wait_for(lambda: vehicle.state().flight_mode == "HOLD", "Hold after abort")
    after = [s for s in peer.setpoints() if s.t_s >= t_abort]
    hold = [c for c in peer.commands() if c.t_s >= t_abort]
    assert hold and after and after[0].t_s <= hold[0].t_s + 0.05  # zero first, then the mode
    assert rt.maneuver.state.value == "aborted" and np.all(rt.command == 0.0)
    # the last setpoints before the mode switch are zero: the vehicle is stopped, then held
    before_hold = [s for s in after if s.t_s <= hold[0].t_s]
    assert before_hold and np.abs(before_hold[-1].velocity).sum() < 1e-9


def test_link_killed_mid_maneuver_stops_it_and_tells_the_operator(flying):
    rt, vehicle, peer = flying
    launch(rt, vehicle)
    time.sleep(0.5)
    peer.kill()
    wait_for(lambda: rt.maneuver.state.value == "aborted", "the maneuver to stop", timeout_s=3.0)
    assert "link" in rt.maneuver.reason or "stalled" in rt.maneuver.reason, rt.maneuver.reason
    assert np.all(rt.command == 0.0)
    time.sleep(0.2)
    _, snap = rt.latest.get()
    told = (
        [m for m in snap.messages]
        + [m.text for m in rt.log.drain()]
        + [m.text for m in vehicle.messages()]
    )
    assert rt.maneuver.reason and (any("link" in m for m in told) or snap.maneuver_reason)


def test_headless_maneuver_on_a_mavsdk_vehicle(capsys):
    """`groundstation maneuver --headless --connect URL --takeoff 2.5 --json` flies to done.

    With --oracle (analytic lines): this test is about the vehicle path, arming, takeoff,
    offboard and the summary, not about the tracker — so the simulated camera riding the peer is
    a third of the DAVIS346's size: at full size it ran at 0.1× real time on a slow 2-core
    machine, the link (rightly) zeroed the stale commands and the maneuver could not finish."""
    import json

    from groundstation.headless import main

    flown = []
    for _ in range(3):
        port = free_udp_port()
        peer = Px4PeerProcess(port).start()
        try:
            rc = main(
                [
                    "--headless",
                    "--connect",
                    f"udpin://127.0.0.1:{port}",
                    "--takeoff",
                    "2.5",
                    "--Tg",
                    "3",
                    "--oracle",
                    "--json",
                    *("--set", "camera.width=116", "--set", "camera.height=87"),
                    *("--set", "camera.fx=73.3", "--set", "camera.fy=73.3"),
                    *("--set", "camera.cx=57.5", "--set", "camera.cy=43.0"),
                ]
            )
        finally:
            peer.stop()
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        flown.append(out)
        if rc == 0 and out["state"] == "done":
            break
        # A CI host that stands still for seconds (seen: a 19 s stall of the whole process, the
        # peer and MAVSDK's callbacks with it) must end the flight safely, and only that may
        # fail it: aborted by a stall check (events, state, loop), with its reason.
        stalled = any(w in out.get("reason", "") for w in ("stalled", "ms old", "link lost"))
        assert out["state"] == "aborted" and stalled, json.dumps(out)
    assert out["state"] == "done", json.dumps(flown)
    # the peer follows commands almost at once, so the goal is reached closely; fresh commands
    # at least as often as the 50 Hz setpoint stream sends them (the loop paces the simulated
    # camera riding the vehicle, which on a slow machine does not keep 500 steps/s)
    assert out["pose_error_settled_m"] < 0.1 and out["command_rate_hz"] > 50, json.dumps(out)
