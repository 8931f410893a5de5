"""The runtime's closed loop and its safety: stalls, tracker loss, refused launches, errors."""

from __future__ import annotations

import os
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from waiting import wait_for

from evtau.config import load_config
from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.frames import rot_z
from evtau.geometry.lines import closest_representation
from groundstation.headless import ManeuverSpec, _sweep_notes, fly
from groundstation.maneuver import BIAS_SETTLE_TAUS, preflight_checks
from groundstation.oracle import OracleTracker
from groundstation.runtime import Runtime
from groundstation.vehicles.sim import SimWorld

F450 = str(Path(__file__).resolve().parents[2] / "config" / "vehicles" / "f450.toml")
PERFECT = "sim.estimate.enabled=false"  # the vehicle reports (and flies) its true state
# a vehicle that lags its velocity command and its old tuning (the file's comment), flown on a
# perfect state by the tests of the guidance's ways of removing a lag
LAGGING = str(Path(__file__).resolve().parents[1] / "lagging_vehicle.toml")


def station(*overrides, oracle=True):
    cfg = load_config(overrides=list(overrides))
    world = SimWorld(cfg)
    rt = Runtime(cfg, world, world, paced=False)
    seg = world.pattern.tracked_segments_m
    rt.set_reference(seg, np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1))).result()
    if oracle:
        rt.tracker = OracleTracker(world)
    return rt, world


def found_pattern(*overrides, first_events_s):
    """A station whose pattern was found in the first events, as *Track pattern lines* and a
    headless flight find it: (config, world, runtime, time)."""
    cfg = load_config(overrides=list(overrides))
    world = SimWorld(cfg)
    rt = Runtime(cfg, world, world, paced=False)
    t = run(rt, first_events_s, 0.0)
    track_the_pattern(rt, world)
    return cfg, world, rt, t


def track_the_pattern(rt, world) -> None:
    """*Track pattern lines*: the scene's pattern, found in the newest snapshot's events."""
    seg = world.pattern.tracked_segments_m
    planes = np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1))
    rt.set_reference(seg, planes, stroke_width_m=world.pattern.tracked_width_m).result()


def run(rt, seconds, t):
    for _ in range(int(round(seconds / rt.packet_s))):
        t += rt.packet_s
        rt.step(t)
    return t


def ready(rt, world, t):
    t = run(rt, 0.2, t)
    rt.set_goal(np.array([0.0, 0.0, -1.0]), world.state().yaw + np.radians(15)).result()
    rt._evaluate(world.state())
    t_end = t + 2.0  # as an operator waits for Launch to turn ready (the biases measured)
    while rt.maneuver.state.value != "ready" and t < t_end:
        t = run(rt, 0.02, t)
        rt._evaluate(world.state())
    assert rt.maneuver.state.value == "ready", rt.maneuver.reason
    rt.launch().result()
    return run(rt, 0.01, t)


def test_launch_without_a_goal_is_refused_naming_the_checks():
    rt, world = station()
    run(rt, 0.1, 0.0)
    with pytest.raises(ValueError, match=r"failing checks: .*goal \(no goal set"):
        rt.launch().result()
    assert rt.maneuver.state.value == "idle"


def test_a_tg_the_vehicle_model_cannot_fly_is_refused_with_the_shortest_that_it_can():
    """Tg = 2 s for the 1.5 m descent: within the speed bound, beyond a lagging vehicle."""
    cfg = load_config(LAGGING, [PERFECT, "guidance.Tg_s=2.0"])
    out = fly(cfg, ManeuverSpec(), oracle=True)
    assert out["state"] == "idle"
    assert re.search(
        r"arrival \(the vehicle model is up to 1[5-9]\.\d cm from the goal", out["error"]
    )
    assert re.search(r"the shortest Tg it reaches within is 2\.[1-3] s", out["error"])


def test_the_sweep_says_which_tg_was_not_launched_and_why():
    rows = {
        2.0: {
            "runs": 0,
            "failed": 0,
            "refused": 3,
            "refused_reason": "failing checks: arrival (x)",
        },
        4.0: {"runs": 3, "failed": 0, "refused": 0},
    }
    notes = _sweep_notes(rows)
    assert notes[0] == "Tg = 2 s: 3 of 3 runs not launched: failing checks: arrival (x)"
    assert "limits.max_arrival_error_m=0" in notes[1] and len(notes) == 2
    rows[2.0]["refused_reason"] = "failing checks: rotation (y)"
    assert len(_sweep_notes(rows)) == 1  # the arrival's way out only for the arrival check
    assert _sweep_notes({4.0: rows[4.0]}) == []


def test_oracle_maneuver_closes_the_gaps_and_reaches_the_goal():
    """Guidance + PX4-like vehicle on perfect lines and a perfect state: the vehicle ends at the
    goal, where the vehicle model said it would."""
    cfg = load_config(overrides=["guidance.Tg_s=3.0", "sim.wind.gust_sigma_m_s=0", PERFECT])
    out = fly(cfg, ManeuverSpec(goal_height_m=1.0, yaw_offset_deg=20.0), oracle=True)
    assert out["state"] == "done", out
    assert out["pose_error_tg_m"] < 0.06 and out["yaw_error_tg_deg"] < 0.5
    assert out["pose_error_settled_m"] < 0.03
    assert out["peak_speed_m_s"] <= cfg.limits.max_speed_m_s + 1e-9
    assert out["commands_per_sim_s"] >= 300
    # the vehicle model's prediction at launch was within a few cm of what the vehicle did
    assert abs(out["predicted_arrival_error_m"] - out["pose_error_tg_m"]) < 0.03, out


def test_the_simulated_vehicle_is_heard_as_telemetry():
    """The station hears the simulated state as MAVLink telemetry: samples 20 ms apart (50 Hz),
    10 ms late, their age said; the truth stays available for scoring."""
    cfg = load_config(
        overrides=["sim.telemetry_rate_hz=50", "sim.telemetry_latency_ms=10", PERFECT]
    )
    world = SimWorld(cfg)
    world.set_velocity_body(0.0, 0.0, 0.5, 0.0)
    world.start_offboard().result()
    t, ages, lags = world.now(), [], []
    for _ in range(500):
        t += 0.002
        world.read(t)
        heard, truth = world.state(), world.true_state()
        ages.append(heard.telemetry_age_s)
        assert heard.t_s == pytest.approx(truth.t_s - heard.telemetry_age_s, abs=1e-9)
        lags.append(truth.position_ned_m[2] - heard.position_ned_m[2])
        assert heard.flight_mode == truth.flight_mode == "OFFBOARD"
    ages = np.array(ages[50:])  # once the first samples are through
    assert ages.min() >= 0.010 - 1e-9 and ages.max() <= 0.030 + 1e-9, (ages.min(), ages.max())
    v = world.true_state().velocity_ned_m_s[2]
    assert v > 0.1 and np.mean(lags[-100:]) == pytest.approx(v * np.mean(ages[-100:]), rel=0.2)


def test_the_loop_packet_sets_the_command_rate():
    """One command per packet: 1 ms packets command at 1 kHz (the issue's aim), and fly as well
    as the default 2 ms ones."""
    still = ["sim.wind.gust_sigma_m_s=0", PERFECT]
    out = fly(load_config(overrides=["loop.packet_ms=1.0", *still]), ManeuverSpec(), oracle=True)
    assert out["state"] == "done", out
    assert out["commands_per_sim_s"] == pytest.approx(1000.0, rel=0.01)
    base = fly(load_config(overrides=still), ManeuverSpec(), oracle=True)
    assert out["pose_error_tg_m"] < base["pose_error_tg_m"] + 0.01, (out, base)


def test_event_stall_mid_maneuver_stops_the_vehicle():
    rt, world = station()
    t = ready(rt, world, 0.0)
    t = run(rt, 0.5, t)
    assert rt.maneuver.state.value == "running"
    moving = np.linalg.norm(rt.command[:3])
    assert moving > 0.1
    real_read = world.read
    world.read = lambda t_until: real_read(t_until)[:0]  # the camera goes silent
    t0 = t
    while rt.maneuver.state.value == "running" and t - t0 < 1.0:
        t = run(rt, rt.packet_s, t)
    assert rt.maneuver.state.value == "aborted" and "stalled" in rt.maneuver.reason
    assert t - t0 <= rt.config.limits.watchdog_s + 2 * rt.packet_s
    assert np.all(rt.command == 0.0)
    assert world.state().flight_mode == "HOLD"


def test_tracker_loss_mid_maneuver_stops_the_vehicle():
    rt, world = station()
    t = ready(rt, world, 0.0)
    t = run(rt, 0.3, t)
    oracle = rt.tracker
    real = oracle.process

    def two_lost(events):
        out = real(events)
        out.tracked[:2] = False
        return out

    grace = rt.config.limits.tracker_loss_s
    # lines dropped for less than the grace (and re-acquired) do not end the maneuver
    oracle.process = two_lost
    t = run(rt, 0.5 * grace, t)
    assert rt.maneuver.state.value == "running"
    oracle.process = real
    t = run(rt, 0.05, t)
    oracle.process = two_lost
    t = run(rt, 0.5 * grace, t)
    assert rt.maneuver.state.value == "running", "the grace restarts once lines are back"
    # a loss that lasts aborts once the grace is over (the tracker reports every few packets)
    t = run(rt, 0.5 * grace + 0.03, t)
    assert rt.maneuver.state.value == "aborted" and "tracker lost" in rt.maneuver.reason
    assert "(lost: lines 0, 1)" in rt.maneuver.reason  # which, for the operator
    assert np.all(rt.command == 0.0) and world.state().flight_mode == "HOLD"


def test_stale_vehicle_telemetry_mid_maneuver_stops_the_vehicle():
    """Position/velocity or attitude older than limits.telemetry_timeout_s: the outer velocity
    loop and the virtual image plane would act on a stale state, so the maneuver stops."""
    rt, world = station()
    t = ready(rt, world, 0.0)
    t = run(rt, 0.3, t)
    real_state = world.state
    age = {"s": 0.25}  # within the 0.3 s limit: flies on
    world.state = lambda: replace(real_state(), telemetry_age_s=age["s"])
    t = run(rt, 0.05, t)
    assert rt.maneuver.state.value == "running", rt.maneuver.reason
    age["s"] = 0.35
    t = run(rt, 2 * rt.packet_s, t)
    assert rt.maneuver.state.value == "aborted", rt.maneuver.reason
    assert "vehicle state 350 ms old (limits.telemetry_timeout_s 300 ms)" in rt.maneuver.reason
    assert np.all(rt.command == 0.0) and world.state().flight_mode == "HOLD"
    # and no new maneuver launches on it
    with pytest.raises(ValueError, match=r"link \(vehicle state 350 ms old"):
        rt.launch().result()


def test_abort_zeroes_the_command_then_holds():
    rt, world = station()
    t = ready(rt, world, 0.0)
    t = run(rt, 0.6, t)
    v0 = np.linalg.norm(world.true_state().velocity_ned_m_s)
    rt.abort("test").result()
    assert np.all(rt.command == 0.0) and rt.maneuver.state.value == "aborted"
    t = run(rt, 2.5, t)
    assert world.state().flight_mode == "HOLD"
    # the truth stops; the estimate goes on reading its bias, as PX4's does while it holds
    assert np.linalg.norm(world.true_state().velocity_ned_m_s) < 0.25 * v0


def _done_in_line_hold(*overrides):
    rt, world = station("guidance.Tg_s=2.5", "guidance.settle_s=0.3", *overrides)
    t = ready(rt, world, 0.0)
    while rt.maneuver.state.value not in ("done", "aborted"):
        t = run(rt, 0.1, t)
    assert rt.maneuver.state.value == "done" and rt.maneuver.line_hold, rt.maneuver.reason
    return rt, world, t


def test_done_the_line_hold_commands_until_a_new_goal_ends_it_with_hold():
    """Done, the servo goes on commanding (the line hold); a new goal ends it, and the link is
    not left streaming the last setpoint: zero velocity, then Hold."""
    rt, world, t = _done_in_line_hold()
    sent = []
    rt.on_command = lambda _t, cmd: sent.append(cmd.copy())
    t = run(rt, 0.5, t)
    assert len(sent) >= 0.5 / rt.packet_s * 0.9 and world.state().flight_mode == "OFFBOARD"
    rt.set_goal(np.array([0.0, 0.0, -2.0]), world.state().yaw).result()
    assert np.all(rt.command == 0.0) and not rt.maneuver.commanding
    n = len(sent)
    t = run(rt, 0.3, t)
    assert len(sent) == n and world.state().flight_mode == "HOLD"
    rt._take_messages()
    assert any("line hold ended: new goal: holding" in m for m in rt._messages), rt._messages


def test_the_station_stopped_in_a_line_hold_leaves_the_vehicle_in_hold():
    rt, world, t = _done_in_line_hold()
    rt.stop()
    assert world.state().flight_mode == "HOLD" and np.all(rt.command == 0.0)
    assert not rt.maneuver.commanding and "ground station stopped" in rt.maneuver.reason


def test_without_a_line_hold_done_holds_at_once():
    rt, world = station("guidance.Tg_s=2.5", "guidance.settle_s=0.3", "guidance.line_hold_s=0")
    t = ready(rt, world, 0.0)
    while rt.maneuver.state.value not in ("done", "aborted"):
        t = run(rt, 0.1, t)
    assert rt.maneuver.state.value == "done" and not rt.maneuver.line_hold
    t = run(rt, 0.2, t)
    assert world.state().flight_mode == "HOLD" and np.all(rt.command == 0.0)


def test_a_failing_step_is_reported_and_the_loop_goes_on():
    rt, world = station()
    rt.paced = True
    calls = {"n": 0}
    real = world.read

    def flaky(t_until):
        calls["n"] += 1
        if calls["n"] == 50:
            raise RuntimeError("camera hiccup")
        return real(t_until)

    world.read = flaky
    rt.start()
    try:
        time.sleep(0.6)
        assert rt._thread.is_alive() and calls["n"] > 100
        _, snap = rt.latest.get()
        texts = [m for s in [snap] for m in s.messages] + [m.text for m in rt.log.drain()]
        seen = any("camera hiccup" in m for m in texts) or rt.maneuver.reason
        assert seen
    finally:
        rt.stop()


class _StallingClock:
    """A source with no events that stalls once: the pacing under test, not the simulator (whose
    camera alone may not keep real time on a slow machine)."""

    def __init__(self, camera, stall_at_call: int, stall_s: float) -> None:
        self.camera, self.t, self.calls = camera, 0.0, 0
        self.stall_at_call, self.stall_s = stall_at_call, stall_s

    def now(self) -> float:
        return self.t

    def read(self, t_until_s: float) -> np.ndarray:
        self.calls += 1
        if self.calls == self.stall_at_call:
            time.sleep(self.stall_s)
        self.t = t_until_s
        return np.zeros(0, dtype=EVENT_DTYPE)


def test_a_paced_loop_that_stalled_keeps_the_wall_clock_afterwards():
    """After a 0.8 s stall the schedule moves to now: no burst, and real time again after."""
    cfg = load_config()
    world = SimWorld(cfg)
    clock = _StallingClock(world.camera, stall_at_call=100, stall_s=0.8)
    rt = Runtime(cfg, clock, world, paced=True)
    rt.start()
    try:
        time.sleep(1.5)  # the stall at ~0.2 s, then the loop resumes
        assert clock.calls > clock.stall_at_call
        n0, w0, t0 = rt.steps, time.monotonic(), rt.source.now()
        time.sleep(1.5)
        n1, w1, t1 = rt.steps, time.monotonic(), rt.source.now()
    finally:
        rt.stop()
    rate = (n1 - n0) / (w1 - w0)
    assert 450 <= rate <= 510, f"{rate:.0f} steps/s after the stall (500 nominal)"
    assert (t1 - t0) / (w1 - w0) == pytest.approx(1.0, abs=0.05), "sim time runs at wall speed"


class _SlowClock(_StallingClock):
    """Every read takes five times its packet: the loop cannot keep real time."""

    def read(self, t_until_s: float) -> np.ndarray:
        time.sleep(0.010)
        return super().read(t_until_s)


def test_a_loop_that_cannot_keep_real_time_tells_the_operator():
    cfg = load_config()
    world = SimWorld(cfg)
    rt = Runtime(cfg, _SlowClock(world.camera, stall_at_call=-1, stall_s=0.0), world, paced=True)
    rt.start()

    def told():
        _, snap = rt.latest.get()
        return [m for m in snap.messages if "behind the wall clock" in m] if snap else []

    try:
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline and not told():
            time.sleep(0.1)
        time.sleep(1.0)  # still behind: no second warning within the minute
        warned = told()
    finally:
        rt.stop()
    assert len(warned) == 1, warned
    assert "cannot keep up" in warned[0]


@pytest.mark.parametrize("live", [False, True])
def test_only_a_live_world_refuses_a_loop_behind_the_wall_clock(live):
    """A simulated world waits for the loop (a slow machine only slows it): the dashboard on the
    simulator launches at any pace. A live one (a camera, a vehicle outside) does not: a loop
    making a fifth of its steps fails the preflight's real-time check. It still acts on events
    at most a step old: after each step that overran, the next one steps to now (before, its
    schedule fell up to 0.5 s behind, and it flew on events that old)."""
    cfg = load_config()
    world = SimWorld(cfg)
    clock = _SlowClock(world.camera, stall_at_call=-1, stall_s=0.0)
    clock.live = live
    rt = Runtime(cfg, clock, world, paced=True)
    rt.start()
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and rt._rates.loop_hz <= 0:
            time.sleep(0.05)
        time.sleep(1.0)  # a second more: a schedule falling behind would now be 0.6 s late
        facts = rt.call(lambda: rt._facts(world.state())).result(5)
        nice = os.getpriority(os.PRIO_PROCESS, rt._thread.native_id)
        warned = [m.text for m in rt.log.drain() if "nice" in m.text]
    finally:
        rt.stop()
    check = {c.name: c for c in preflight_checks(facts, cfg.guidance, cfg.limits)}["real_time"]
    if live:
        assert facts.loop_pace < 0.25 and not check.ok, check
        assert "of its steps" in check.detail, check
        # the newest events a step acts on are one step old at most: a slow read (10 ms) and
        # the step, with room for a loaded machine; a schedule 0.5 s behind fails by far
        assert facts.step_late_s < 0.1, facts.step_late_s
        # the live loop's thread asks for priority (loop.nice); only root may have it
        assert (nice == cfg.loop.nice and not warned) if os.geteuid() == 0 else warned, warned
    else:
        assert np.isnan(facts.loop_pace) and check.ok, check
        assert nice == os.getpriority(os.PRIO_PROCESS, 0) and not warned


def test_guidance_values_are_validated_before_they_reach_the_loop():
    rt, _ = station()
    from evtau.config import ConfigError

    with pytest.raises(ConfigError, match=r"Tg_s = -1.0 is out of range"):
        rt.set_guidance(Tg_s=-1.0)
    with pytest.raises(ConfigError, match=r"k = 0.7 is out of range"):
        rt.set_guidance(k=0.7)
    assert rt.set_guidance(Tg_s=4.0).result().Tg_s == 4.0


def test_messages_are_never_lost_between_snapshots():
    """A reader that skips snapshots still sees every message (messages_total counts them)."""
    rt, world = station()
    run(rt, 0.05, 0.0)
    _, snap = rt.latest.get()
    seen = snap.messages_total
    for k in range(3):
        rt.log.add("info", f"note {k}")
        rt._publish(1.0 + k, world.state())  # three snapshots; the reader looks only at the last
    _, snap = rt.latest.get()
    fresh = snap.messages_total - seen
    assert fresh == 3
    assert [m for m in snap.messages[-fresh:]] == [
        "[info] note 0",
        "[info] note 1",
        "[info] note 2",
    ]


def test_a_line_silent_a_moment_still_counts_for_launch_but_not_one_silent_long():
    rt, world = station()
    run(rt, 0.2, 0.0)
    rt.set_goal(np.array([0.0, 0.0, -1.0]), world.state().yaw).result()
    out = rt.output
    limit = rt.config.limits.launch_line_age_s
    out.age_us[:] = 0
    out.age_us[0] = int(0.4 * limit * 1e6)  # stale (> 100 ms) at hover, estimate still good
    assert len(rt._facts(world.state()).healthy_lines) == 4
    out.age_us[0] = int(1.2 * limit * 1e6)
    out.age_us[1] = int(1.2 * limit * 1e6)
    facts = rt._facts(world.state())
    assert len(facts.healthy_lines) == 2


def test_tau_gain_schedule_removes_the_vehicle_lag_at_tg():
    """Still air, perfect lines, the F450 with the outer velocity loop and without the
    feedforward's lead (the schedule alone): the error closing with the gaps' tau halves the ρ gap
    the vehicle's lag leaves at Tg with the constant K = 0.2 (and meets the paper's)."""
    out = {}
    for schedule in ("constant", "tau"):
        cfg = load_config(
            LAGGING,
            [
                "sim.vehicle.drag_z_per_s=1.0",  # the F450's (config/vehicles/f450.toml)
                f"guidance.K_schedule={schedule}",
                "guidance.Tg_s=4",
                "guidance.velocity_lead_s=0",
                "sim.wind.gust_sigma_m_s=0",
                PERFECT,
                # the schedule alone: the vertical bias, measured once the descent slows, reads
                # 0.01 m/s of a perfect state's (the lines' 50 ms windows) and moves ρ 0.15 px
                "guidance.velocity_bias_vertical_max_m_s=0",
            ],
        )
        out[schedule] = fly(cfg, ManeuverSpec(), oracle=True)
        assert out[schedule]["state"] == "done", out[schedule]
    assert out["tau"]["gap_error_rho_px"] < 0.32
    assert out["tau"]["gap_error_rho_px"] < 0.5 * out["constant"]["gap_error_rho_px"], out


def test_leading_the_feedforward_meets_the_papers_gap_error_in_still_air():
    """A lagging vehicle on a perfect state: fed the reference rates at t it arrives late and
    overshoots (1.5 px at Tg = 4 s); fed them 0.1 s ahead (guidance.velocity_lead_s) the ρ gap
    at Tg is within the paper's 0.32 px."""
    out = {}
    for lead in (0.0, 0.1):
        cfg = load_config(
            LAGGING,
            [
                PERFECT,
                f"guidance.velocity_lead_s={lead}",
                "guidance.Tg_s=4",
                "sim.wind.gust_sigma_m_s=0",
            ],
        )
        out[lead] = fly(cfg, ManeuverSpec(), oracle=True)
        assert out[lead]["state"] == "done", out[lead]
    assert out[0.1]["gap_error_rho_px"] < 0.32, out
    assert out[0.1]["gap_error_rho_px"] < 0.3 * out[0.0]["gap_error_rho_px"], out
    assert out[0.1]["gap_error_theta_deg"] < 0.5 * out[0.0]["gap_error_theta_deg"], out


@pytest.mark.parametrize("vehicle", [None, F450], ids=["sitl-fitted", "f450"])
def test_settling_holds_the_goal_in_gusts(vehicle):
    """After Tg the IBVS hold (settle_K, the bias flown out, the gap integral) converges and
    holds in the default 0.1 m/s gusts on the vehicle's biased estimate (3.5 / 2.5 cm after 3 s,
    seed 0; 2.2 cm for the first before the launch waited three time constants of the velocity
    bias and it was measured on lines levelled alike at both ends of its window, when seeds 1 / 2
    gave 3.0 / 0.2 cm against 3.5 / 0.9 now): what is left is the estimate's roll and pitch error
    (1°: 1.7 cm at 1 m) and the bias's changes. On a perfect state it holds within 1.7 cm."""
    cfg = load_config(vehicle, ["guidance.Tg_s=4", "guidance.settle_s=3"])
    out = fly(cfg, ManeuverSpec(), oracle=True)
    assert out["state"] == "done", out
    assert out["pose_error_settled_m"] < 0.045, out
    settle = ["guidance.Tg_s=4", "guidance.settle_s=3", PERFECT]
    perfect = fly(load_config(vehicle, settle), ManeuverSpec(), oracle=True)
    assert perfect["pose_error_settled_m"] < 0.02, perfect


def test_a_pattern_reference_gives_the_tracker_its_segments_in_the_image():
    # the tracker's Hough votes only along each stroke: the segments must be where the camera
    # sees the pattern's strokes (the simulator's projection), not just on the right lines
    rt, world = station(PERFECT, oracle=False)  # projected through the true pose
    gt = world.ground_truth()
    sel = np.flatnonzero(gt.tracked)
    seg = rt.tracker.segments_px
    want = gt.endpoints_px[sel]
    # the same endpoints, in either order
    err = np.minimum(
        np.abs(seg - want).max(axis=(1, 2)), np.abs(seg[:, ::-1] - want).max(axis=(1, 2))
    )
    assert np.all(err < 0.5), err


def test_reference_segments_lie_on_the_reference_lines_when_the_vehicle_tilts():
    # the real camera's pose is the virtual camera's turned by the tilt (R_world_virtual
    # R_virtual_cam): its segments must lie on the lines the runtime tracks, at any attitude
    from evtau.guidance.goal import lines_from_segments

    rt, world = station(oracle=False)
    seg = world.pattern.tracked_segments_m
    st = replace(world.state(), roll=np.radians(8.0), pitch=np.radians(-6.0))
    lines = rt.pixel_lines_from_virtual(lines_from_segments(seg, rt.T_world_virtual(st)), st)
    uv = rt.pixel_segments(seg, st) - (rt.camera.cx, rt.camera.cy)
    n = np.stack([np.cos(lines[:, 0]), np.sin(lines[:, 0])], axis=-1)
    d = np.einsum("kej,kj->ke", uv, n) - lines[:, 1:2]
    assert np.abs(d).max() < 1e-6, d
    level = rt.pixel_segments(seg, replace(st, roll=0.0, pitch=0.0))
    assert np.abs(level - rt.pixel_segments(seg, st)).max() > 10.0  # the tilt moved them


def test_a_goal_asked_for_while_the_pattern_is_found_is_kept(monkeypatch):
    """The pattern's fit takes ~0.5 s in the caller's thread; a goal from another dashboard
    callback meanwhile is queued after the new reference (which resets the goal), not before."""
    import threading

    rt, world = station()
    seg = world.pattern.tracked_segments_m
    fitting = threading.Event()

    def slow_fit(*_args):
        fitting.set()
        time.sleep(0.3)
        return None

    monkeypatch.setattr(rt, "_locate_pattern", slow_fit)
    rt.start()
    try:
        # the pattern is fitted to a snapshot's events: the first comes within a packet or two
        def events_seen() -> bool:
            snap = rt.latest.get()[1]
            return snap is not None and len(snap.recent_events) > 0

        wait_for(events_seen, timeout=30, what="a snapshot with events")
        planes = np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1))
        ref: list = []
        thread = threading.Thread(
            target=lambda: ref.append(rt.set_reference(seg, planes, stroke_width_m=0.045))
        )
        thread.start()
        assert fitting.wait(5)
        goal = rt.set_goal(np.array([0.0, 0.0, -1.0]), 0.2, "meanwhile")
        thread.join(5)
        ref[0].result(5)
        goal.result(5)
        assert rt.goal is not None and rt.goal.description == "meanwhile"
    finally:
        rt.stop()


def test_tracked_lines_count_before_a_goal_is_set():
    """Four tracked lines and no goal: the lines check passes and only the goal check fails
    (issue 19: it read "0 healthy lines" then, as when the tracker had lost everything)."""
    rt, world = station()
    run(rt, 0.2, 0.0)
    checks = {
        c.name: c for c in preflight_checks(rt._facts(world.state()), rt.guidance, rt.config.limits)
    }
    assert checks["lines"].ok and "4 healthy lines" in checks["lines"].detail, checks["lines"]
    assert not checks["goal"].ok and "no goal set" in checks["goal"].detail


@pytest.mark.parametrize("height_m", [1.0, 1.5])
def test_pattern_lines_are_tracked_from_a_standing_start_close_to_the_pattern(height_m):
    """Issue 19: after a flight down to 1 m, *Track pattern lines* lost every line for good
    (the strokes are 7–10 px wide there, and the running half width, learned from 0, locked
    the pairs out). The pattern's stroke width, projected at each line's depth, seeds it."""
    start = f"sim.start_position_m=[0, 0, -{height_m}]"
    cfg, world, rt, t = found_pattern(start, first_events_s=0.2)
    expected = 0.5 * world.pattern.tracked_width_m * cfg.camera.fx / height_m
    np.testing.assert_allclose(rt.tracker._hw, expected, rtol=0.15)
    tracked = []
    for _ in range(10):  # 1 s
        t = run(rt, 0.1, t)
        tracked.append(int(rt.output.tracked.sum()))
    assert min(tracked[2:]) == 4, tracked
    gt = world.ground_truth()
    truth = gt.hough_px[gt.tracked]
    np.testing.assert_allclose(rt.tracker._hw, gt.half_width_px[gt.tracked], rtol=0.3)
    got = closest_representation(rt.output.lines_px, truth)
    err = np.abs(got[:, 1] - truth[:, 1])  # px, against the simulator's analytic lines
    assert err.max() < 2.0, err


def test_the_velocity_estimates_bias_is_seen_in_the_lines_while_hovering():
    """Hovering over the found pattern with the real tracker, the station measures the
    estimate's velocity bias in the lines' motion (what it flies out), the vertical too while
    the camera moves vertically slower than velocity_bias_vertical_max_m_s, and shows it in its
    snapshot: within 0.05 m/s of the simulator's truth on average (4 seeds, 0.8–2.3 s after
    the pattern was found; up to 0.18 m/s horizontally and 0.12 m/s vertically while the bias
    changes), where the bias itself averages 0.15 m/s per horizontal axis, 0.09 vertically. (The
    maxima were 0.17 alone and 0.26 after other tests while lockstep snapshots followed the wall
    clock: the pattern was fitted to whichever snapshot's events the CPU's speed left newest.)"""
    errors, sizes = [], []
    for seed in range(4):
        _, world, rt, t = found_pattern(f"sim.seed={seed}", first_events_s=0.3)
        for _ in range(4):
            t = run(rt, 0.5, t)
            e, yaw = world._errors.current.velocity_m_s, world.true_state().yaw
            c, s_ = np.cos(yaw), np.sin(yaw)
            truth = np.array([c * e[0] + s_ * e[1], -s_ * e[0] + c * e[1], e[2]])
            rt._publish(t, world.state())
            seen = rt.latest.get()[1].velocity_bias
            errors.append(np.abs(seen - truth))
            sizes.append(np.abs(truth))
    errors, sizes = np.array(errors), np.array(sizes)
    assert errors[:, :2].mean() < 0.08 and errors[:, :2].max() < 0.25, errors
    assert errors[:, 2].mean() < 0.06 and errors[:, 2].max() < 0.2, errors[:, 2]
    assert sizes[:, :2].mean() > 0.1 and sizes[:, 2].mean() > 0.04  # worth measuring


def test_a_lockstep_station_finds_the_same_pattern_whatever_the_wall_clock_does():
    """Lockstep (headless), the result depends on the seed only. Two stations stepped alike
    but for where the wall clock stood still for 40 ms (before the last step or the one before
    it) fit the pattern to the same events and track the same lines (the pattern's fit reads
    the newest snapshot, which once followed the wall clock: a stall put a snapshot on the step
    after it, one packet apart in the two stations)."""

    def found(stall_before: int) -> np.ndarray:
        cfg = load_config(overrides=["sim.seed=0"])
        world = SimWorld(cfg)
        rt = Runtime(cfg, world, world, paced=False)
        t = run(rt, 0.3 - stall_before * rt.packet_s, 0.0)
        time.sleep(0.04)
        t = run(rt, stall_before * rt.packet_s, t)
        track_the_pattern(rt, world)
        fit = rt.reference_fit
        assert fit is not None  # the pattern was found in the events
        run(rt, 0.2, t)
        # the fit's support (the share of the events on the fitted strokes) says which events
        # it read; the fit itself is on a grid, and a few events' difference may not move it
        return np.array([fit.support, fit.support_nominal, *rt.tracker.lines_px.ravel()])

    np.testing.assert_array_equal(found(2), found(1))


def test_a_pattern_not_found_in_the_events_is_said_and_tracked_where_the_estimate_puts_it():
    """A pattern the events do not show (here twice the size of the pad seen): the fit is
    refused and the operator is told so, with the support it had (it was silent)."""
    cfg = load_config(overrides=["sim.seed=0"])
    world = SimWorld(cfg)
    rt = Runtime(cfg, world, world, paced=False)
    t = run(rt, 0.3, 0.0)
    seg = world.pattern.tracked_segments_m * [2.0, 2.0, 1.0]
    rt.set_reference(seg, np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1)), stroke_width_m=0.045)
    run(rt, 0.01, t)
    warned = [m.text for m in rt.log.drain() if m.severity == "warning"]
    assert rt.reference_fit is None and rt.tracker is not None
    assert any(
        "the pattern was not found in the events (at best" in m and "on its strokes" in m
        for m in warned
    ), warned


def test_launch_waits_for_the_biases_to_be_measured_in_the_lines():
    """Right after the pattern is found the velocity bias has hardly been measured: the launch
    is refused by name until it has been long enough (the simulator's vehicle drifted
    11 cm in the first second of a maneuver launched 0.2 s after the lines were found)."""
    _, world, rt, t = found_pattern("sim.seed=0", first_events_s=0.3)
    t = run(rt, 0.05, t)
    rt.set_goal(np.array([0.0, 0.0, -1.0]), world.state().yaw).result()
    with pytest.raises(ValueError, match=r"biases \(measuring the estimate's biases in the lines"):
        rt.launch().result()
    need_v = BIAS_SETTLE_TAUS["velocity"] * rt.guidance.velocity_bias_tau_s
    need_t = BIAS_SETTLE_TAUS["tilt"] * rt.guidance.tilt_bias_tau_s
    while rt.velocity_bias.measured_s < need_v or rt.tilt_bias.measured_s < need_t:
        t = run(rt, 0.05, t)
        assert t < 3.0, (rt.velocity_bias.measured_s, rt.tilt_bias.measured_s)
    rt._evaluate(world.state())
    assert rt.maneuver.state.value == "ready", rt.maneuver.reason
    # what it measured is the estimate's error (truth: the simulator's), within 0.15 m/s of it
    # (low-passed, it lags; 0.07-0.10 m/s rms before launch over 12 seeds) and well within its size
    err = world.state().velocity_ned_m_s - world.true_state().velocity_ned_m_s
    b_ned = rot_z(world.state().yaw) @ rt.velocity_bias.value
    miss = np.linalg.norm(b_ned[:2] - err[:2])
    assert miss < 0.15 and miss < 0.5 * np.linalg.norm(err[:2]), (b_ned, err)
    rt.launch().result()


def test_the_vertical_bias_is_held_while_the_camera_moves_vertically():
    """The same hover with velocity_bias_vertical_max_m_s = 0: the vertical bias stays 0 (the
    horizontal-only measurement of before)."""
    _, world, rt, t = found_pattern(
        "sim.seed=0", "guidance.velocity_bias_vertical_max_m_s=0", first_events_s=0.3
    )
    t = run(rt, 1.0, t)
    assert rt.velocity_bias.value[2] == 0.0 and np.any(rt.velocity_bias.value[:2])


def _tilt_error_deg(state, truth) -> float:
    return float(np.degrees(np.hypot(state.roll - truth.roll, state.pitch - truth.pitch)))


def test_the_attitude_estimates_tilt_is_read_from_the_pattern_and_taken_out():
    """Hovering at 2.5 m over the found pattern with the real tracker, an estimate off by a
    constant tilt (0.9–4.2°, 4 seeds): after 1.5 s the attitude the station uses
    (vehicle_state) was 0.5–1.1° from the simulator's truth, and the snapshot shows the
    correction; off (tilt_bias_tau_s = 0) the station uses the estimate as it is."""
    still = ["sim.estimate.attitude_std_deg=2.0", "sim.estimate.attitude_tau_s=1000"]
    raw, used = [], []
    for seed in range(4):
        _, world, rt, t = found_pattern(f"sim.seed={seed}", *still, first_events_s=0.3)
        t = run(rt, 1.5, t)
        truth = world.true_state()
        raw.append(_tilt_error_deg(world.state(), truth))
        used.append(_tilt_error_deg(rt.vehicle_state(), truth))
        rt._publish(t, world.state())
        np.testing.assert_allclose(
            rt.latest.get()[1].tilt_bias_deg, np.degrees(rt.tilt_bias.value), atol=1e-9
        )
    raw, used = np.array(raw), np.array(used)
    assert raw.mean() > 2.0, raw  # the estimate is off: reading nothing would fail below
    assert used.mean() < 0.5 * raw.mean() and used.max() < 1.5, (used, raw)
    _, world, rt, t = found_pattern(
        "sim.seed=0", *still, "guidance.tilt_bias_tau_s=0", first_events_s=0.3
    )
    t = run(rt, 0.5, t)
    s = rt.vehicle_state()
    assert (s.roll, s.pitch) == (world.state().roll, world.state().pitch)


def test_the_recent_events_ring_keeps_the_newest_events_in_order_across_wraps():
    """The ring the snapshots' event view, picking and the pattern's fit read (copied as bytes,
    evtau.events.dtype.copy_events_into): after packets of every size, wrapping and larger than the ring, it
    holds exactly the newest events, oldest first."""
    cfg = load_config()
    world = SimWorld(cfg)
    rt = Runtime(cfg, world, world, paced=False, recent_events=50)
    rng = np.random.default_rng(3)
    sent = []
    t0 = 0
    for n in [0, 7, 30, 13, 49, 50, 1, 120, 3, 44]:
        ev = np.zeros(n, EVENT_DTYPE)
        ev["t"] = t0 + np.arange(n)
        ev["x"], ev["y"] = rng.integers(0, 346, n), rng.integers(0, 260, n)
        ev["p"] = rng.choice([-1, 1], n)
        t0 += n
        sent.append(ev)
        rt._remember(ev)
        got = rt.recent_events()
        want = np.concatenate(sent)[-50:]
        assert np.array_equal(got, want), n
        got["x"] = 0  # a copy: the ring is not changed through it
        assert np.array_equal(rt.recent_events(), want)
    # events of another layout (not contiguous) are copied field by field
    wide = np.zeros(10, [("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1"), ("z", "f8")])
    wide["t"] = t0 + np.arange(10)
    rt._remember(wide[["t", "x", "y", "p"]])
    assert np.array_equal(rt.recent_events()["t"][-10:], t0 + np.arange(10))


def test_the_pattern_found_while_the_camera_moved_is_tracked_where_the_camera_sees_it(monkeypatch):
    """Issue 17: on PX4 SITL the fit (half a second or more on a loaded machine) ended with the
    camera 10–20 px from where it was fitted while PX4's estimate said it stood still; projected
    through the state after the fit, the lines missed the strokes, and 3 of 12 flights aborted
    with the tracker lost. The tracker now starts from the fitted snapshot's own state and
    catches up on the events the loop read meanwhile.

    Here the loop steps 0.6 s during the fit while the vehicle slides 0.1–0.2 m east in Hold,
    and its reported state stays what it was when the fit began, as PX4's did: projected through
    that state, two lines started 5 and 7 px off their strokes."""
    cfg, world, rt, t = found_pattern(first_events_s=0.3)
    clock = [t]
    real_fit = rt._locate_pattern
    frozen = world.state()

    def slow_fit(*args):
        fit = real_fit(*args)
        monkeypatch.setattr(world, "state", lambda: frozen)
        world._hold_p = world._hold_p + np.array([0.0, 0.3, 0.0])
        clock[0] = run(rt, 0.6, clock[0])  # the loop goes on while the fit ran
        return fit

    monkeypatch.setattr(rt, "_locate_pattern", slow_fit)
    track_the_pattern(rt, world)
    moved = world.true_state().position_ned_m[1] - frozen.position_ned_m[1]
    assert moved > 0.1, moved  # the camera really moved while the fit ran
    t = run(rt, 0.05, clock[0])
    gt = world.ground_truth()
    truth = gt.hough_px[gt.tracked]
    assert rt.output.tracked.all(), rt.output.tracked
    got = closest_representation(rt.output.lines_px, truth)
    err = np.abs(got[:, 1] - truth[:, 1])  # px, against the simulator's analytic lines
    assert err.max() < 2.0, err
