"""The safety side apart from the loop (groundstation/commander.py): a frozen loop is caught by
the wall-clock watchdog, and abort reaches the vehicle link at once while the loop is busy."""

from __future__ import annotations

import threading
import time

import numpy as np

from evtau.config import load_config
from groundstation.oracle import OracleTracker
from groundstation.runtime import Runtime
from groundstation.vehicles.sim import SimWorld


class LiveWorld:
    """The simulated world as a *live* source (the watchdog and the real-time check apply), with
    a hook that freezes the loop thread inside its read, or slows every read down."""

    live = True

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.camera = world.camera
        self.pattern = world.pattern
        self.freeze = threading.Event()
        self.thaw = threading.Event()
        self.frozen_at: float | None = None
        self.read_s = 0.0

    def now(self) -> float:
        return self.world.now()

    def read(self, t_until_s: float) -> np.ndarray:
        if self.freeze.is_set():
            self.frozen_at = time.monotonic()
            self.thaw.wait(10.0)
        if self.read_s:
            time.sleep(self.read_s)
        return self.world.read(t_until_s)

    def __getattr__(self, name):  # truth for the oracle
        return getattr(self.world, name)


class Recording:
    """The vehicle, with the wall time of each zero command and each Hold."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.zeros: list[float] = []
        self.holds: list[float] = []
        self.nonzero_after_hold = 0

    def set_velocity_body(self, *v: float) -> None:
        if not any(v):
            self.zeros.append(time.monotonic())
        elif self.holds:
            self.nonzero_after_hold += 1
        self.world.set_velocity_body(*v)

    def hold(self):
        self.holds.append(time.monotonic())
        return self.world.hold()

    def __getattr__(self, name):
        return getattr(self.world, name)


def wait_for(pred, what, timeout_s=30.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


def flying_station():
    cfg = load_config(overrides=["guidance.Tg_s=3.0"])
    world = SimWorld(cfg)
    source, vehicle = LiveWorld(world), Recording(world)
    rt = Runtime(cfg, source, vehicle, paced=True)
    seg = world.pattern.tracked_segments_m
    rt.set_reference(seg, np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1))).result()
    rt.tracker = OracleTracker(world)
    rt.start()
    return rt, world, source, vehicle


def goal_ready(rt, world):
    """A 1 m descent and 0.2 rad of yaw from where the vehicle is; waits for the preflight."""
    s = world.state()
    rt.set_goal(np.array([*s.position_ned_m[:2], -1.5]), s.yaw + 0.2).result(5)
    wait_for(lambda: rt.maneuver.state.value == "ready", f"ready ({rt.maneuver.reason})")


def test_a_frozen_loop_mid_maneuver_gets_zero_and_hold_within_the_watchdog():
    rt, world, source, vehicle = flying_station()
    try:
        goal_ready(rt, world)
        rt.launch().result(5)
        wait_for(lambda: rt.maneuver.state.value == "running", "running")
        time.sleep(0.3)
        assert np.any(rt.command != 0.0)  # descending
        vehicle.zeros.clear()
        source.freeze.set()  # the loop thread stops inside its next read
        wait_for(lambda: vehicle.holds, "Hold from the watchdog", timeout_s=5.0)
        # the command shown is the command sent, with the loop still frozen (a fresh-clone CI
        # saw 'aborted' with the last descent command still shown: the watchdog aborted alone)
        assert np.all(rt.command == 0.0), rt.command
        source.thaw.set()
        wd = rt.config.limits.watchdog_s
        frozen = source.frozen_at
        assert frozen is not None
        assert vehicle.zeros and vehicle.zeros[0] <= vehicle.holds[0]  # zero first, then Hold
        late = vehicle.holds[0] - frozen
        assert late <= wd + 0.05, f"Hold {late * 1e3:.0f} ms after the loop froze"
        assert rt.maneuver.state.value == "aborted" and "control loop stalled" in rt.maneuver.reason
        time.sleep(0.2)  # the loop resumes: its backlog must not fly the vehicle again
        assert vehicle.nonzero_after_hold == 0
        assert rt.commander.watchdog_trips == 1

        def said():  # the operator is told where the loop was stuck
            snap = rt.latest.get()[1]
            return [m for m in snap.messages if "the loop was in" in m] if snap else []

        wait_for(said, "the watchdog's message", timeout_s=5.0)
        assert "test_commander.py" in said()[0] and "read" in said()[0], said()
    finally:
        source.thaw.set()
        rt.stop()


def test_abort_reaches_the_link_at_once_while_the_loop_is_busy():
    """Each step takes 50 ms (a loop far behind): an abort acts on the link from the caller's
    thread, not after the loop's queue. p99 < 20 ms from the call to Hold on the link."""
    rt, world, source, vehicle = flying_station()
    source.read_s = 0.05
    try:
        wait_for(lambda: rt.steps > 5, "the loop to run")
        latency = []
        for _ in range(50):
            n = len(vehicle.holds)
            t0 = time.monotonic()
            rt.abort("test abort")
            wait_for(lambda n=n: len(vehicle.holds) > n, "Hold", timeout_s=5.0)
            latency.append(vehicle.holds[-1] - t0)
            time.sleep(0.005)
    finally:
        rt.stop()
    p99 = float(np.percentile(latency, 99))
    assert p99 < 0.020, f"abort → Hold p99 {p99 * 1e3:.1f} ms"


def test_a_launch_pressed_before_an_abort_does_not_start_after_it():
    rt, world, source, vehicle = flying_station()
    try:
        goal_ready(rt, world)
        source.read_s = 0.2  # the loop is slow to take the launch
        launch = rt.launch()
        rt.abort("operator abort")
        source.read_s = 0.0
        try:
            launch.result(5)
        except ValueError as exc:
            assert "aborted after Launch was pressed" in str(exc)
        time.sleep(0.5)
        assert rt.maneuver.state.value != "running", rt.maneuver.state
    finally:
        rt.stop()
