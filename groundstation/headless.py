"""``groundstation maneuver --headless``: fly one maneuver (or a Tg sweep) and print a summary.

On the simulated vehicle the runtime runs lockstep, as fast as the CPU allows: sim time advances
one packet (``loop.packet_ms``) per step whatever the wall clock does, so results are
deterministic given the seed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from evtau._cli import add_common, emit, fail, load_from_args
from evtau.config import Config
from groundstation.cli import vehicle_profile
from groundstation.maneuver import ManeuverState
from groundstation.runtime import Runtime
from groundstation.vehicles.base import VehicleError

__all__ = ["FlightTrace", "ManeuverSpec", "SWEEP_TG_S", "fly", "main", "sweep"]


@dataclass(frozen=True)
class ManeuverSpec:
    """One maneuver: the goal relative to the pattern and the start pose (sim)."""

    goal_height_m: float = 1.0
    """Goal height above the pattern centre."""
    goal_offset_m: tuple[float, float] = (0.0, 0.0)
    """Goal north/east offset from the pattern centre."""
    yaw_offset_deg: float = 20.0
    """Goal yaw minus start yaw."""
    warmup_s: float = 0.3
    """Tracking before launch."""
    hold_s: float = 0.0
    """After done, go on this long (the line hold, or Hold without one) and report how far the
    vehicle wandered from the goal meanwhile (``hold_error_*``, against the truth)."""


@dataclass
class FlightTrace:
    """One flight as its figures need it (the paper's Fig. 4, 5 and 7), filled by :func:`fly`.

    Positions are NED metres in the truth's frame, sampled every ``TRACE_DT_S`` of the
    maneuver; gaps are the servo's own (tracked − goal, stacked [θ₁, ρ₁, …], unit focal length,
    as the paper plots them) with their tau references, every 10 ms."""

    t_s: list[float] = dataclasses.field(default_factory=list)
    """Seconds since launch of each position sample."""
    true_position_m: list[np.ndarray] = dataclasses.field(default_factory=list)
    estimate_position_m: list[np.ndarray] = dataclasses.field(default_factory=list)
    goal_position_m: np.ndarray | None = None
    """The goal in the truth's frame (what the pose errors are measured against)."""
    gap_t_s: np.ndarray | None = None
    gaps: np.ndarray | None = None
    """(samples, 2N) the servo's gaps."""
    ref_gaps: np.ndarray | None = None
    """(samples, 2N) their references, Eq. (1)–(2)."""
    main_gap: int = -1
    """Index of the main ρ gap (the largest at launch)."""
    goal_lines: np.ndarray | None = None
    """(N, 2) goal lines, normalized, on the virtual plane."""
    initial_lines: np.ndarray | None = None
    """(N, 2) the tracked lines at launch, the same frame."""
    Tg_s: float = float("nan")


TRACE_DT_S = 0.01


SELF_REPORTED = ("gap_error_rho_px", "gap_error_theta_deg", "gap_error_rho_px_max", "lifetime")
"""Figures the station measures on itself (the servo's gaps from the tracked lines, the
tracker's own health flag); every ``true_*`` and the simulator's ``pose_error_*`` are against
the truth."""


def _gap_figures(out: dict[str, Any], prefix: str, gaps: np.ndarray | None, f: float) -> None:
    """ρ (px, mean and max) and θ (°, mean) gap errors of a gap vector [θ₁, ρ₁, …]."""
    if gaps is None:
        return
    out[f"{prefix}gap_error_rho_px"] = float(np.mean(np.abs(gaps[1::2])) * f)
    out[f"{prefix}gap_error_theta_deg"] = float(np.degrees(np.mean(np.abs(gaps[0::2]))))
    out[f"{prefix}gap_error_rho_px_max"] = float(np.max(np.abs(gaps[1::2])) * f)


def _true_gaps(rt, truth, state) -> np.ndarray | None:
    """The gaps as they truly were: the analytic lines of the true pose (``truth``, a
    LineTruth) on the virtual plane of the true attitude (``state``), against the goal lines."""
    from evtau.guidance.gaps import features_near_goal

    if truth is None or state is None or rt.goal_lines is None:
        return None
    lines_px = truth.hough_px[truth.tracked]
    if len(lines_px) != len(rt.goal_lines):
        return None
    lines = rt.virtual_lines(lines_px, state)
    return (features_near_goal(lines, rt.goal_lines) - rt.goal_lines).reshape(-1)


def _true_goal(rt):
    """The goal in the truth's frame: the truth is measured against the goal relative to the
    pattern, which the camera truly sees at the origin; the estimate's frame may hold it
    elsewhere (the pattern's fit, ``reference_fit``)."""
    if rt.reference_fit is None:
        return rt.goal
    pos, yaw = rt.reference_fit.pattern_from_world(rt.goal.position_ned_m, rt.goal.yaw)
    return dataclasses.replace(rt.goal, position_ned_m=pos, yaw=yaw)


def _pose_error(state, goal) -> tuple[float, float]:
    d = float(np.linalg.norm(state.position_ned_m - goal.position_ned_m))
    yaw = float(np.degrees(abs((state.yaw - goal.yaw + np.pi) % (2 * np.pi) - np.pi)))
    return d, yaw


def _tilt_error_deg(s, truth) -> float:
    """The roll/pitch error of ``s`` against ``truth`` (deg, magnitude)."""
    d = (np.array([s.roll - truth.roll, s.pitch - truth.pitch]) + np.pi) % (2 * np.pi) - np.pi
    return float(np.degrees(np.hypot(*d)))


def _tilt_errors(out: dict[str, Any], estimate, used, truth) -> None:
    """The roll/pitch error against the truth (deg, magnitude) of the vehicle's attitude
    estimate (``tilt_error_estimate_tg_deg``) and of the attitude the station used, its tilt
    bias taken out (``tilt_error_tg_deg``; evtau/guidance/tilt.py)."""
    if estimate is None or used is None or truth is None:
        return
    out["tilt_error_estimate_tg_deg"] = _tilt_error_deg(estimate, truth)
    out["tilt_error_tg_deg"] = _tilt_error_deg(used, truth)


def _tilt_spread(out: dict[str, Any], samples: list[tuple[float, float]]) -> None:
    """The same two errors over the maneuver, from launch to its end (one sample per loop step
    or poll): ``tilt_error_{estimate_,}p50_deg`` and ``…p90_deg``. One instant (Tg) can fall
    inside a short episode of a wrong line; these say how the attitude was flown."""
    if not samples:
        return
    a = np.asarray(samples, dtype=float)
    for i, key in ((0, "tilt_error_estimate"), (1, "tilt_error")):
        out[f"{key}_p50_deg"] = float(np.percentile(a[:, i], 50))
        out[f"{key}_p90_deg"] = float(np.percentile(a[:, i], 90))


def fly(
    config: Config,
    spec: ManeuverSpec,
    *,
    world=None,
    oracle: bool = False,
    wall_timeout_s: float = 600.0,
    record: str | None = None,
    trace: FlightTrace | None = None,
) -> dict[str, Any]:
    """Fly one maneuver lockstep on the simulated vehicle; returns the summary dict.

    With ``oracle`` the analytic image lines replace the tracker (guidance and vehicle only);
    with ``record`` the run is recorded to that HDF5 file (groundstation/recorder.py); a
    ``trace`` is filled with the flight's trajectory and gaps.
    """
    from groundstation.vehicles.sim import SimWorld

    world = world if world is not None else SimWorld(config)
    rt = Runtime(config, world, world, paced=False)
    pattern = world.pattern
    seg = pattern.tracked_segments_m
    # as on a live vehicle (fly_mavsdk), the pattern is found in the camera's first events: the
    # vehicle's estimate alone (sim.estimate) puts it decimetres and degrees off
    if record:
        rt.start_recording(record).result()
    t = world.now()
    for _ in range(int(round(_FIRST_EVENTS_S / rt.packet_s))):
        t += rt.packet_s
        rt.step(t)
    rt.set_reference(
        seg,
        np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1)),
        stroke_width_m=pattern.tracked_width_m,
    ).result()
    if oracle:
        from groundstation.oracle import OracleTracker

        rt.tracker = OracleTracker(world)
    try:
        return _fly_lockstep(rt, world, spec, wall_timeout_s, trace)
    finally:
        if record:
            rt.stop_recording(wait=True).result()


def _trace_sample(trace: FlightTrace, tm: float, world) -> None:
    if trace.t_s and tm - trace.t_s[-1] < TRACE_DT_S - 1e-9:
        return
    trace.t_s.append(float(tm))
    trace.true_position_m.append(world.true_state().position_ned_m.copy())
    trace.estimate_position_m.append(world.state().position_ned_m.copy())


def _trace_finish(trace: FlightTrace, rt, goal) -> None:
    from evtau.geometry.lines import canonical

    trace.goal_position_m = np.asarray(goal.position_ned_m, dtype=float).copy()
    trace.Tg_s = float(rt.guidance.Tg_s)
    samples = list(rt._gaps)
    if samples:
        trace.gap_t_s = np.array([g.t for g in samples])
        trace.gaps = np.stack([g.gaps for g in samples])
        trace.ref_gaps = np.stack([g.ref_gaps for g in samples])
    if rt.servo is not None:
        trace.main_gap = rt.servo.main_gap
        goal_lines = np.asarray(rt.servo.goal, dtype=float)
        trace.goal_lines = goal_lines.copy()
        trace.initial_lines = canonical(goal_lines + rt.servo.references.gaps0.reshape(-1, 2))


_READY_WAIT_S = 5.0
"""Simulated seconds a lockstep flight waits for the checks to pass after its goal is set."""


def _fly_lockstep(
    rt, world, spec: ManeuverSpec, wall_timeout_s: float, trace: FlightTrace | None = None
) -> dict[str, Any]:
    t = world.now()
    dt = rt.packet_s
    wall0 = time.perf_counter()
    for _ in range(int(round(spec.warmup_s / dt))):
        t += dt
        rt.step(t)
    center = rt.reference_segments.reshape(-1, 3).mean(axis=0)  # where the pattern was found
    goal_pos = np.array(
        [
            center[0] + spec.goal_offset_m[0],
            center[1] + spec.goal_offset_m[1],
            center[2] - spec.goal_height_m,
        ]
    )
    goal_yaw = world.state().yaw + np.radians(spec.yaw_offset_deg)  # as the operator sees it
    rt.set_goal(goal_pos, goal_yaw, "headless").result()
    rt._evaluate(world.state())
    # as an operator waits for Launch to turn ready (the biases measured, the lines healthy)
    t_ready = t + _READY_WAIT_S
    while rt.maneuver.state != ManeuverState.READY and t < t_ready:
        t += dt
        rt.step(t)
        rt._evaluate(world.state())
    try:
        rt.launch().result()
    except ValueError as exc:
        return {"state": rt.maneuver.state.value, "error": str(exc)}
    n_commands = 0

    def on_command(_t: float, _cmd: np.ndarray) -> None:
        nonlocal n_commands
        n_commands += 1

    rt.on_command = on_command
    state_at_tg = truth_at_tg = attitude_at_tg = None
    tilts: list[tuple[float, float]] = []
    Tg = rt.guidance.Tg_s
    t_end = None
    while True:
        t += dt
        rt.step(t)
        st = rt.maneuver.state
        tm = rt.maneuver.elapsed(t)
        if trace is not None and np.isfinite(tm):
            _trace_sample(trace, tm, world)
        if np.isfinite(tm):
            truth = world.true_state()
            tilts.append(
                (_tilt_error_deg(world.state(), truth), _tilt_error_deg(rt.vehicle_state(), truth))
            )
        if state_at_tg is None and np.isfinite(tm) and tm >= Tg:
            state_at_tg, truth_at_tg = world.true_state(), world.ground_truth()
            attitude_at_tg = (world.state(), rt.vehicle_state())
        if st in (ManeuverState.DONE, ManeuverState.ABORTED):
            t_end = t
            break
        if time.perf_counter() - wall0 > wall_timeout_s:
            rt.abort("headless wall-clock timeout")
            t += dt
            rt.step(t)
            t_end = t
            break
    wall = time.perf_counter() - wall0
    goal = _true_goal(rt)
    end = world.true_state()
    held = []
    if spec.hold_s > 0 and rt.maneuver.state == ManeuverState.DONE:
        t_hold = t
        while t < t_hold + spec.hold_s:
            t += dt
            rt.step(t)
            if len(held) < (t - t_hold) / 0.05:
                held.append(_pose_error(world.true_state(), goal)[0])
    if trace is not None:
        _trace_finish(trace, rt, goal)
    f = rt.camera.fx
    out: dict[str, Any] = {"state": rt.maneuver.state.value, "reason": rt.maneuver.reason}
    _gap_figures(out, "", rt.summary.get("gaps_at_tg"), f)
    _gap_figures(out, "true_", _true_gaps(rt, truth_at_tg, state_at_tg), f)
    if state_at_tg is not None:
        d, y = _pose_error(state_at_tg, goal)
        out["pose_error_tg_m"], out["yaw_error_tg_deg"] = d, y
        _tilt_errors(out, *attitude_at_tg, state_at_tg)
    _tilt_spread(out, tilts)
    d, y = _pose_error(end, goal)
    out["pose_error_settled_m"], out["yaw_error_settled_deg"] = d, y
    out["predicted_arrival_error_m"] = float(rt.summary.get("predicted_arrival_m", np.nan))
    out["peak_speed_m_s"] = float(rt.summary.get("peak_speed", 0.0))
    sim_dur = (t_end - rt.summary.get("t0", t_end)) if t_end is not None else float("nan")
    # one command per loop step: loop.packet_ms sets this, it is not a measured speed
    out["commands_per_sim_s"] = n_commands / sim_dur if sim_dur > 0 else 0.0
    lat = np.fromiter(rt._latency_ms, float) if rt._latency_ms else np.array([np.nan])
    out["latency_p50_ms"] = float(np.percentile(lat, 50))
    out["latency_p99_ms"] = float(np.percentile(lat, 99))
    out["realtime_factor"] = (t - spec.warmup_s) / wall if wall > 0 else float("nan")
    health = rt.tracker.health() if rt.tracker is not None else ()
    elapsed_us = max(1, int((t - 0.0) * 1e6))
    out["lifetime"] = [min(1.0, h.tracked_us / elapsed_us) for h in health]
    if held:
        out["hold_error_max_m"] = float(np.max(held))
        out["hold_error_mean_m"] = float(np.mean(held))
        out["hold_reason"] = rt.maneuver.reason
    out["tilt_bias_deg"] = np.degrees(rt.tilt_bias.value).tolist()
    out["Tg_s"] = Tg
    out["seed"] = rt.config.sim.seed
    out["self_reported"] = [k for k in SELF_REPORTED if k in out]
    return out


_LOOP_WAIT_S = 30.0
_FIRST_EVENTS_S = 0.3
"""Events the simulated camera makes before the pattern is looked for in them."""
"""How long the headless flight waits for the control loop to take an intent."""


def _wait(pred, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``pred`` until it holds (True) or ``timeout_s`` of wall clock passed (False)."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            return False
        time.sleep(poll_s)
    return True


def _positioned(state) -> bool:
    return state.link_ok and bool(np.all(np.isfinite(state.position_ned_m)))


def fly_mavsdk(
    config: Config,
    spec: ManeuverSpec,
    url: str,
    *,
    takeoff_m: float | None = None,
    oracle: bool = False,
    record: str | None = None,
    px4_log_dir: str | None = None,
) -> dict[str, Any]:
    """Fly one maneuver on a MAVSDK vehicle (PX4 SITL or hardware), paced to the wall clock.

    The simulated camera rides the vehicle (groundstation/vehicles/sim_camera.py: the pattern on
    the ground under home, rendered from the simulator's truth where PX4 SITL sends it). Pose
    errors are measured against the goal from PX4's estimate (``pose_error_*``, what PX4 reports)
    and, on SITL, from SIH's truth (``true_pose_error_*``). ``command_rate_hz``, ``loop_rate_hz``
    and ``event_age_p99_ms`` (how old the newest events were when a step ended) are measured on
    the wall clock over the maneuver; with ``px4_log_dir`` (PX4 SITL's run directory) the
    setpoints PX4 itself received are read from its ULog.
    """
    from groundstation.app import build_station

    rt, source = build_station(config, url)
    vehicle = rt.vehicle
    try:
        warm_s = rt.warm_up()  # compile the kernels while MAVSDK connects, not mid-flight
        vehicle.connected.result(timeout=60)
        if not _wait(lambda: _positioned(vehicle.state()), 30):
            return {"state": "idle", "error": f"no position relative to home from {url} in 30 s"}
        if takeoff_m is not None:
            start = np.array([0.0, 0.0, -takeoff_m])  # above home: the pattern's centre
            if not vehicle.state().in_air:
                vehicle.arm().result(timeout=20)
                vehicle.takeoff(takeoff_m).result(timeout=20)
                _wait(lambda: vehicle.state().in_air and vehicle.state().flight_mode == "HOLD", 60)

            # back over the pattern (a takeoff drifts, a maneuver before this one ended elsewhere)
            def there() -> bool:
                s = vehicle.state()
                return bool(
                    np.linalg.norm(s.position_ned_m - start) < 0.15
                    and np.linalg.norm(s.velocity_ned_m_s) < 0.1
                )

            if not _wait(there, 3.0, 0.1):
                try:
                    vehicle.goto(start, vehicle.state().yaw).result(timeout=20)
                    _wait(there, 60, 0.1)
                except VehicleError:
                    pass  # said in the messages; the maneuver starts where the vehicle is
        s = vehicle.state()
        if not (s.armed and s.in_air):
            return {
                "state": "idle",
                "error": "the vehicle is not armed and in air (pass --takeoff ALT)",
            }
        seg = source.pattern.tracked_segments_m
        rt.start()
        if record:
            rt.start_recording(record).result(10)

        # the pattern is found in the newest snapshot's events (Runtime.set_reference)
        def seeing() -> bool:
            snap = rt.latest.get()[1]
            return snap is not None and len(snap.recent_events) >= 2000

        if not _wait(seeing, 30):
            return {"state": "idle", "error": f"no events from the camera: {source.error}"}
        time.sleep(0.3)
        try:
            rt.set_reference(
                seg,
                np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1)),
                stroke_width_m=source.pattern.tracked_width_m,
            ).result(_LOOP_WAIT_S)
            if oracle:
                from groundstation.oracle import OracleTracker

                rt.call(lambda: setattr(rt, "tracker", OracleTracker(source))).result(_LOOP_WAIT_S)
        except TimeoutError:
            return {
                "state": "idle",
                "error": f"the control loop did not take the pattern within {_LOOP_WAIT_S:g} s "
                f"(it made {rt._rates.loop_hz:.0f} steps/s)",
            }
        time.sleep(spec.warmup_s)
        center = rt.reference_segments.reshape(-1, 3).mean(axis=0)
        goal = np.array(
            [
                center[0] + spec.goal_offset_m[0],
                center[1] + spec.goal_offset_m[1],
                center[2] - spec.goal_height_m,
            ]
        )
        rt.set_goal(goal, vehicle.state().yaw + np.radians(spec.yaw_offset_deg), "headless").result(
            10
        )
        _wait(lambda: rt.maneuver.state == ManeuverState.READY, 10)
        commands: list[float] = []
        rt.on_command = lambda _t, _cmd: commands.append(time.monotonic())
        at_launch = (vehicle.state(), vehicle.true_state())
        try:
            rt.launch().result(10)
        except ValueError as exc:
            rt._take_messages()  # the operator's view of why, as a flown summary has it
            return {
                "state": rt.maneuver.state.value,
                "error": str(exc),
                "messages": list(rt._messages)[-20:],
            }
        Tg = rt.guidance.Tg_s
        at_tg = true_at_tg = lines_at_tg = used_at_tg = None
        _wait(lambda: rt.maneuver.state != ManeuverState.READY, 10, 0.002)
        steps0, wall0 = rt.steps, time.monotonic()
        tilts: list[tuple[float, float]] = []
        t_tilt = 0.0
        while rt.maneuver.state not in (ManeuverState.DONE, ManeuverState.ABORTED):
            if time.monotonic() - t_tilt >= 0.02 and (truth := vehicle.true_state()) is not None:
                t_tilt = time.monotonic()  # every 20 ms: this thread shares the loop's cores
                est, used = vehicle.state(), rt.vehicle_state()
                tilts.append((_tilt_error_deg(est, truth), _tilt_error_deg(used, truth)))
            if at_tg is None and rt.maneuver.elapsed(rt.source.now()) >= Tg:
                at_tg, true_at_tg = vehicle.state(), vehicle.true_state()
                used_at_tg = rt.vehicle_state()
                lines_at_tg = source.ground_truth() if source.truth else None
            if time.monotonic() - wall0 > Tg + rt.guidance.settle_s + 30:
                rt.abort("headless timeout").result(5)
            time.sleep(0.002)
        wall = time.monotonic() - wall0
        steps = rt.steps - steps0
        t_end = rt.maneuver.elapsed(rt.source.now())
        out: dict[str, Any] = {"state": rt.maneuver.state.value, "reason": rt.maneuver.reason}
        out["t_end_s"] = float(t_end)  # since launch: when it was done, or stopped
        _gap_figures(out, "", rt.summary.get("gaps_at_tg"), rt.camera.fx)
        _gap_figures(out, "true_", _true_gaps(rt, lines_at_tg, true_at_tg), rt.camera.fx)
        if at_tg is not None:
            out["pose_error_tg_m"], out["yaw_error_tg_deg"] = _pose_error(at_tg, rt.goal)
        out["pose_error_settled_m"], out["yaw_error_settled_deg"] = _pose_error(
            vehicle.state(), rt.goal
        )
        true_goal = _true_goal(rt)
        fit = rt.reference_fit
        if fit is not None:
            out["pattern_fit"] = {
                "yaw_deg": float(np.degrees(fit.yaw_rad)),
                "shift_m": fit.shift_m.tolist(),
                "plane_down_m": fit.plane_down_m,
                "support": fit.support,
            }
        if at_launch[1] is not None:
            # where the estimate (through the pattern's fit) put the vehicle against its truth
            est, truth = at_launch
            pos = est.position_ned_m
            if fit is not None:
                pos = fit.pattern_from_world(pos, est.yaw)[0]
            out["launch_position_error_m"] = float(np.linalg.norm(pos - truth.position_ned_m))
        _tilt_errors(out, at_tg, used_at_tg, true_at_tg)
        _tilt_spread(out, tilts)
        for key, truth in (("tg", true_at_tg), ("settled", vehicle.true_state())):
            if truth is not None:
                d, y = _pose_error(truth, true_goal)
                out[f"true_pose_error_{key}_m"], out[f"true_yaw_error_{key}_deg"] = d, y
        out["predicted_arrival_error_m"] = float(rt.summary.get("predicted_arrival_m", np.nan))
        out["peak_speed_m_s"] = float(rt.summary.get("peak_speed", 0.0))
        out["command_rate_hz"] = len(commands) / wall if wall > 0 else 0.0
        out["loop_rate_hz"] = steps / wall if wall > 0 else float("nan")
        lat = np.fromiter(rt._latency_ms, float) if rt._latency_ms else np.array([np.nan])
        out["latency_p50_ms"] = float(np.percentile(lat, 50))
        out["latency_p99_ms"] = float(np.percentile(lat, 99))
        late = np.fromiter(rt.lateness_s, float)[-max(1, steps) :] if rt.lateness_s else [np.nan]
        # the age of the newest events a step acted on, at its end (the loop steps to now)
        out["event_age_p99_ms"] = float(np.percentile(late, 99) * 1e3)
        out["camera_load"] = source.render_s / max(source.now(), 1e-9)
        out["camera_dropped_events"] = source.dropped_events
        out["camera_truth"] = source.truth
        out["warm_up_s"] = warm_s
        out["tilt_bias_deg"] = np.degrees(rt.tilt_bias.value).tolist()
        out["Tg_s"] = Tg
        # the thread that ended the maneuver (the watchdog's, an abort's) may log its message
        # just after the state changed: it belongs in the summary
        why = out["reason"][:40]

        def reason_logged() -> bool:
            rt._take_messages()
            return any(why in m for m in rt._messages)

        _wait(reason_logged, 1.0, 0.02)
        out["messages"] = list(rt._messages)[-20:]
        # PX4's estimate, not the truth: pose_error_*; the servo's own gaps
        out["self_reported"] = [
            k for k in (*SELF_REPORTED, "pose_error_tg_m", "pose_error_settled_m") if k in out
        ]
        if px4_log_dir:
            from groundstation.px4_log import setpoint_timing

            out.update(setpoint_timing(px4_log_dir))
        return out
    finally:
        rt.stop()  # closes a recording
        source.close()
        vehicle.close()


def _mean(values: list[float]) -> float:
    """The mean of the finite values, NaN if none."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _table(rows: dict[float, dict[str, float]]) -> str:
    """The sweep's table: pose errors against the truth, the gaps the servo saw (self) and the
    gaps of the true pose (true)."""
    head = f"{'Tg [s]':>7} {'runs':>5} {'pose err Tg [cm]':>17} {'± std':>7} {'model [cm]':>11} {'settled [cm]':>13} {'ρ gap self/true [px]':>21} {'θ gap self/true [°]':>20} {'peak [m/s]':>11}"
    lines = [head, "-" * len(head)]
    for Tg, r in rows.items():
        lines.append(
            f"{Tg:>7g} {r['runs']:>5d} {100 * r['pose_error_tg_m']:>17.1f} {100 * r['pose_error_tg_std_m']:>7.1f} "
            f"{100 * r['predicted_arrival_error_m']:>11.1f} "
            f"{100 * r['pose_error_settled_m']:>13.1f} "
            f"{r['gap_error_rho_px']:>14.2f}/{r.get('true_gap_error_rho_px', np.nan):<6.2f} "
            f"{r['gap_error_theta_deg']:>13.2f}/{r.get('true_gap_error_theta_deg', np.nan):<6.2f} "
            f"{r['peak_speed_m_s']:>11.2f}"
        )
    return "\n".join(lines)


def _sweep_notes(rows: dict[float, dict[str, Any]]) -> list[str]:
    """Lines under the sweep's table: the Tg rows whose runs the preflight refused, and why."""
    notes = [
        f"Tg = {Tg:g} s: {r['refused']} of {r['refused'] + r['runs'] + r['failed']} runs not "
        f"launched: {r['refused_reason']}"
        for Tg, r in rows.items()
        if r.get("refused")
    ]
    if any("arrival (" in r.get("refused_reason", "") for r in rows.values()):
        notes.append("(to fly a Tg the vehicle model misses: --set limits.max_arrival_error_m=0)")
    return notes


SWEEP_TG_S = (2.0, 4.0, 6.0, 8.0, 10.0)
"""The paper's Fig. 6 durations."""

_SWEEP_KEYS = (
    "pose_error_tg_m",
    "pose_error_settled_m",
    "gap_error_rho_px",
    "gap_error_theta_deg",
    "true_gap_error_rho_px",
    "true_gap_error_theta_deg",
    "peak_speed_m_s",
    "predicted_arrival_error_m",
)


def sweep(
    profile,
    overrides: list[str],
    spec: ManeuverSpec,
    runs: int,
    *,
    seed0: int = 0,
    Tgs: tuple[float, ...] = SWEEP_TG_S,
    oracle: bool = False,
    connect: str | None = None,
    takeoff_m: float | None = None,
    on_row=None,
) -> dict[float, dict[str, Any]]:
    """Fig. 6: fly ``runs`` seeds (seed0, seed0 + 1, …) at each Tg; per Tg the means over the
    done runs (against the truth), the spread of the pose error at Tg, each done run's pose
    error (``pose_errors_tg_m``), and how many were refused by the preflight or failed.

    ``on_row(Tg, row, rows)`` is called as each Tg's row is complete."""
    from evtau.config import load_config

    rows: dict[float, dict[str, Any]] = {}
    for Tg in Tgs:
        flown = []
        for i in range(runs):
            c = load_config(profile, [*overrides, f"guidance.Tg_s={Tg}", f"sim.seed={seed0 + i}"])
            if connect:  # each run flies back over the pattern first (--takeoff, 2.5 m)
                r = fly_mavsdk(c, spec, connect, takeoff_m=takeoff_m or 2.5)
                if "true_pose_error_tg_m" in r:  # SITL: against the truth, not the estimate
                    r["pose_error_tg_m"] = r["true_pose_error_tg_m"]
                    r["pose_error_settled_m"] = r["true_pose_error_settled_m"]
            else:
                r = fly(c, spec, oracle=oracle)
            flown.append(r)
        ok = [r for r in flown if r["state"] == "done" and "pose_error_tg_m" in r]
        row: dict[str, Any] = {k: _mean([r.get(k, np.nan) for r in ok]) for k in _SWEEP_KEYS}
        row["pose_errors_tg_m"] = [float(r["pose_error_tg_m"]) for r in ok]
        row["pose_error_tg_std_m"] = float(np.std(row["pose_errors_tg_m"])) if ok else float("nan")
        row["runs"] = len(ok)
        refused = [r["error"] for r in flown if "error" in r]
        row["refused"] = len(refused)
        row["failed"] = len(flown) - len(ok) - len(refused)
        if row["failed"]:
            failed = [r for r in flown if all(r is not o for o in ok) and "error" not in r]
            row["failed_reasons"] = sorted({r.get("reason") or "" for r in failed})
        if refused:  # not launched: the preflight's reason (the same for every seed, mostly)
            row["refused_reason"] = refused[0]
        rows[Tg] = row
        if on_row is not None:
            on_row(Tg, row, rows)
    return rows


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="groundstation maneuver", description=__doc__)
    add_common(p)
    p.add_argument("--headless", action="store_true", help="no dashboard (required for now)")
    p.add_argument("--pattern", help="scene pattern (sim.scene), e.g. landing_pad")
    p.add_argument("--Tg", type=float, help="maneuver duration, s (guidance.Tg_s)")
    p.add_argument("--k", type=float, help="intrinsic-tau k (guidance.k)")
    p.add_argument("--kappa", type=float, help="tau coupling κ (guidance.kappa)")
    p.add_argument("--K", type=float, help="IBVS gain (guidance.K)")
    p.add_argument("--seed", type=int, help="simulation seed (sim.seed)")
    p.add_argument("--lighting", choices=("good", "dark"), help="sim.lighting")
    p.add_argument(
        "--goal-height", type=float, default=1.0, help="goal height above the pattern, m"
    )
    p.add_argument(
        "--goal-offset",
        type=float,
        nargs=2,
        default=(0.0, 0.0),
        metavar=("N", "E"),
        help="goal offset from the pattern centre, m",
    )
    p.add_argument("--yaw-offset", type=float, default=20.0, help="goal yaw − start yaw, deg")
    p.add_argument("--oracle", action="store_true", help="analytic lines instead of the tracker")
    p.add_argument(
        "--record", metavar="FILE.h5", help="record the flight (events, steps, lines, gaps) here"
    )
    p.add_argument(
        "--sweep", action="store_true", help="Fig. 6: Tg = 2, 4, 6, 8, 10 s × --runs seeds"
    )
    p.add_argument("--runs", type=int, default=20, help="seeded runs per Tg in a sweep")
    p.add_argument(
        "--connect",
        metavar="URL",
        help="fly a MAVSDK vehicle (e.g. udpin://0.0.0.0:14540) carrying the simulated camera",
    )
    p.add_argument(
        "--takeoff",
        type=float,
        metavar="ALT",
        help="with --connect: arm and take off to ALT m first (or fly back to ALT above home)",
    )
    p.add_argument(
        "--px4-log",
        metavar="DIR",
        help="with --connect to PX4 SITL: its run dir (e.g. /tmp/px4-sitl-run); the setpoints PX4 "
        "received are read from its newest ULog",
    )
    args = p.parse_args(argv)
    if not args.headless:
        fail(
            "maneuver: only --headless is available from the command line; run `groundstation` for the dashboard"
        )
    if args.record and args.sweep:
        fail("maneuver --sweep flies many runs; --record records one: drop one of them")
    if args.connect and args.sweep and args.oracle:
        fail("maneuver --sweep --connect flies the real tracker; drop --oracle")
    mapping = {
        "pattern": "sim.scene",
        "Tg": "guidance.Tg_s",
        "k": "guidance.k",
        "kappa": "guidance.kappa",
        "K": "guidance.K",
        "seed": "sim.seed",
        "lighting": "sim.lighting",
    }
    for attr, key in mapping.items():
        v = getattr(args, attr)
        if v is not None:
            args.overrides.append(f"{key}={json.dumps(v)}")
    cfg = load_from_args(args, default_profile=vehicle_profile(args.connect))
    spec = ManeuverSpec(args.goal_height, tuple(args.goal_offset), args.yaw_offset)
    if args.connect and not args.sweep:
        out = fly_mavsdk(
            cfg,
            spec,
            args.connect,
            takeoff_m=args.takeoff,
            oracle=args.oracle,
            record=args.record,
            px4_log_dir=args.px4_log,
        )
        emit(out, args.json)
        return 0 if out["state"] == "done" else 1
    if not args.sweep:
        out = fly(cfg, spec, oracle=args.oracle, record=args.record)
        emit(out, args.json)
        return 0 if out["state"] == "done" else 1
    from evtau.config import config_dir

    profile = args.config
    if profile is None and vehicle_profile(args.connect):
        profile = config_dir() / vehicle_profile(args.connect)

    def show(Tg: float, row: dict[str, Any], rows: dict[float, dict[str, Any]]) -> None:
        print(
            _table({Tg: row}).splitlines()[-1] if len(rows) > 1 else _table({Tg: row}), flush=True
        )

    rows = sweep(
        profile,
        args.overrides,
        spec,
        args.runs,
        seed0=cfg.sim.seed,
        oracle=args.oracle,
        connect=args.connect,
        takeoff_m=args.takeoff,
        on_row=show,
    )
    notes = _sweep_notes(rows)
    emit(
        {str(k): v for k, v in rows.items()},
        args.json,
        text="\n" + "\n".join([_table(rows), *notes]),
    )
    return 0
