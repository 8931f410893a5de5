"""The maneuver state machine and its preflight checks (shared/DESIGN.md "Safety").

States: ``idle`` → ``ready`` → ``running`` (0 ≤ t ≤ Tg) → ``settling`` (optional IBVS hold after
Tg, which the paper suggests to reduce the residual) → ``done``, or ``aborted`` from anywhere.

- ``idle``: no goal, or a goal whose preflight checks do not all pass.
- ``ready``: a goal is set and every check passes; :meth:`Maneuver.launch` is allowed.
- ``running``/``settling``: the runtime computes a command at every line estimate. Tracker loss
  (< 3 healthy lines), an event or loop stall, a stale vehicle state, link loss or a servo error
  abort the maneuver.
- ``done``: the maneuver's figures are final. With ``guidance.line_hold_s`` > 0 the servo goes
  on holding the tracked lines on the goal lines (the line hold: settling's IBVS, every check of
  a running maneuver) until that time is up, the operator aborts or holds, a new goal is set or a
  fault ends it; then, or at once without a line hold, the command is zero and the vehicle is
  asked to hold. PX4's Hold holds its estimate's position, which drifts (the lines drift off the
  goal lines with it); the line hold holds what the camera sees.
- ``aborted``: the command is zero and the vehicle is asked to hold.

The machine holds no threads and does no I/O: the runtime calls :meth:`update` with the newest
facts and executes the returned :class:`Action`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from evtau.config import GuidanceConfig, LimitsConfig
from evtau.guidance.feasibility import TG_SEARCH_MAX_S
from evtau.guidance.ibvs import (
    ServoError,
    check_servo_lines,
    interaction_matrix,
    reduced_interaction_matrix,
)
from evtau.guidance.tau import TauProfile, shortest_tg

__all__ = ["Check", "Facts", "Maneuver", "ManeuverState", "preflight_checks", "stale_state"]


class ManeuverState(enum.StrEnum):
    IDLE = "idle"
    READY = "ready"
    RUNNING = "running"
    SETTLING = "settling"
    DONE = "done"
    ABORTED = "aborted"


@dataclass(frozen=True)
class Check:
    """One preflight check: its name, whether it passes, and why (shown to the operator)."""

    name: str
    ok: bool
    detail: str


@dataclass(frozen=True)
class Facts:
    """What the checks need to know, gathered by the runtime at one instant."""

    link_ok: bool
    armed: bool
    in_air: bool
    healthy_lines: np.ndarray
    """Healthy tracked lines on the virtual plane, normalized, (N, 2)."""
    planes: np.ndarray
    """Their planes in the virtual camera frame, (N, 4) or (4,)."""
    goal_lines: np.ndarray | None
    """Goal lines matched to ``healthy_lines`` (N, 2), or None when no goal is set."""
    distance_to_goal_m: float
    """Straight-line distance from the current to the goal pose (estimate)."""
    rotation_to_goal_rad: float
    """Yaw rotation from the current to the goal pose (estimate)."""
    tracked_lines: int = 0
    """Lines the tracker reports tracked (healthy ones also had events recently); -1: no
    tracker running."""
    arrival_error_m: float = float("nan")
    """Distance from the goal at Tg the vehicle model predicts (NaN: not predicted)."""
    reaching_tg_s: float = float("nan")
    """The shortest Tg the model reaches within ``limits.max_arrival_error_m`` (NaN: not asked)."""
    R_body_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    telemetry_age_s: float = float("inf")
    """Age of the vehicle's state (the older of position/velocity and attitude; inf: none yet)."""
    loop_pace: float = float("nan")
    """Loop: its steps over the last wall-clock second, as a fraction of its nominal rate
    1 / ``loop.packet_ms`` (NaN: a simulated world, which waits for the loop — lockstep or paced
    — so there is no wall clock to keep)."""
    step_late_s: float = 0.0
    """Loop: the latest a step finished after its schedule over the last second, s; on a live
    source, the age of the newest events a step acted on at its end."""
    velocity_bias_s: float = float("inf")
    """How long the velocity estimate's bias has been measured in the lines, s (inf: it is not
    measured, ``guidance.velocity_bias_tau_s`` = 0)."""
    tilt_bias_s: float = float("inf")
    """How long the attitude estimate's tilt has been read from the lines, s (inf: it is not
    read: ``guidance.tilt_bias_tau_s`` = 0, or the lines are not a level pattern)."""


def stale_state(age_s: float, limit_s: float) -> str:
    """Why a vehicle state of age ``age_s`` is not flown on, or "" if it is fresh enough."""
    if age_s <= limit_s:
        return ""
    if not np.isfinite(age_s):
        return "no vehicle position/velocity or attitude received yet"
    return (
        f"vehicle state {age_s * 1e3:.0f} ms old (limits.telemetry_timeout_s "
        f"{limit_s * 1e3:.0f} ms): position/velocity or attitude telemetry stopped (the link, or "
        "the autopilot's estimator)"
    )


def _link_check(facts: Facts, limits: LimitsConfig) -> Check:
    if not facts.link_ok:
        return Check("link", False, "no vehicle link")
    if why := stale_state(facts.telemetry_age_s, limits.telemetry_timeout_s):
        return Check("link", False, why)
    return Check("link", True, "vehicle link up")


def preflight_checks(facts: Facts, guidance: GuidanceConfig, limits: LimitsConfig) -> list[Check]:
    """Every check of DESIGN.md "Safety", each named, in the order the operator reads them."""
    checks = [_link_check(facts, limits)]
    checks += [
        Check(
            "airborne",
            facts.armed and facts.in_air,
            "armed and in air"
            if facts.armed and facts.in_air
            else ("not armed" if not facts.armed else "armed but on the ground: take off first"),
        ),
    ]
    checks.append(_lines_check(facts))
    checks.append(_bias_check(facts, guidance))
    n = len(facts.healthy_lines)
    if facts.goal_lines is None:
        checks.append(Check("goal", False, "no goal set: pick a pattern or goal lines"))
    else:
        checks.append(Check("goal", True, f"{len(facts.goal_lines)} goal lines"))
    if n >= 3:
        try:
            J4 = reduced_interaction_matrix(
                interaction_matrix(facts.healthy_lines, facts.planes), facts.R_body_cam
            )
            cond = check_servo_lines(facts.healthy_lines, J4, guidance.max_condition)
            checks.append(Check("geometry", True, f"J well-conditioned (cond {cond:.1f})"))
        except (ServoError, ValueError) as exc:
            checks.append(Check("geometry", False, str(exc)))
    else:
        checks.append(Check("geometry", False, "needs ≥ 3 lines"))
    prof = TauProfile(guidance.Tg_s, guidance.k)
    d = facts.distance_to_goal_m
    if np.isfinite(d):
        peak = d * prof.peak_rate()
        ok = peak <= limits.max_speed_m_s
        detail = f"predicted peak speed {peak:.2f} m/s (bound {limits.max_speed_m_s:g})"
        if not ok:
            detail += (
                f"; the shortest Tg within the bound is "
                f"{shortest_tg(d, limits.max_speed_m_s, guidance.k):.2f} s"
            )
        checks.append(Check("peak_speed", ok, detail))
    else:
        checks.append(Check("peak_speed", False, "distance to the goal unknown"))
    if limits.max_arrival_error_m > 0.0 and np.isfinite(d):
        # the runtime predicts the approach only for a maneuver the checks above would fly
        passed = {c.name: c.ok for c in checks}
        blocked = [name for name in ("link", "airborne", "peak_speed") if not passed.get(name)]
        checks.append(_arrival_check(facts, limits.max_arrival_error_m, blocked))
    rot = abs(facts.rotation_to_goal_rad)
    rmax = np.radians(limits.max_goal_rotation_deg)
    checks.append(
        Check(
            "rotation",
            rot < rmax,
            f"rotation to goal {np.degrees(rot):.1f}° (must be < {limits.max_goal_rotation_deg:g}°)",
        )
    )
    checks.append(_realtime_check(facts, limits))
    yaw_peak = rot * prof.peak_rate()
    ymax = np.radians(limits.max_yaw_rate_deg_s)
    checks.append(
        Check(
            "yaw_rate",
            yaw_peak <= ymax,
            f"predicted peak yaw rate {np.degrees(yaw_peak):.1f}°/s "
            f"(bound {limits.max_yaw_rate_deg_s:g})",
        )
    )
    return checks


def _lines_check(facts: Facts) -> Check:
    """≥ 3 healthy lines, said so that no tracker, a lost tracker and lines silent for a moment
    read differently (issue 19: one text meant all three)."""
    n, tracked = len(facts.healthy_lines), facts.tracked_lines
    if tracked < 0:
        return Check("lines", False, "no lines tracked yet: Track pattern lines, or pick lines")
    if n >= 3:
        return Check("lines", True, f"{n} healthy lines (need ≥ 3)")
    if tracked == 0:
        return Check("lines", False, "the tracker has lost every line: track the lines again")
    return Check(
        "lines",
        False,
        f"{n} healthy lines (need ≥ 3): {tracked} tracked, {tracked - n} without recent events",
    )


BIAS_SETTLE_TAUS = {"velocity": 3.0, "tilt": 1.0}
"""How many of its low-pass time constants each bias the station flies out must have been
measured before launch. Both start as the mean of their first samples; the velocity's samples
(one per 50 ms window) are noisy: after one time constant the simulator's b̂ was 0.18 m/s off
the estimate's true error at launch (rms, 12 seeds), after three 0.07–0.10, as while flying
(PX4 SITL: 0.32 and 0.067 m/s, 12 flights each). The tilt's (one per 20 ms) average 25 samples
in one."""


def _bias_check(facts: Facts, guidance: GuidanceConfig) -> Check:
    """The estimate's biases the station measures in the lines and flies out (the velocity's,
    evtau/guidance/visual_velocity.py; the tilt's, tilt.py) are measured before launch. Launched
    at once, the simulator's vehicle drifted 11 cm in the first second on a 0.3 m/s velocity
    bias the filter had seen for 0.2 s."""
    parts, short = [], False
    for what, got, tau in (
        ("velocity", facts.velocity_bias_s, guidance.velocity_bias_tau_s),
        ("tilt", facts.tilt_bias_s, guidance.tilt_bias_tau_s),
    ):
        if tau <= 0.0 or not np.isfinite(got):
            continue
        need = BIAS_SETTLE_TAUS[what] * tau
        short |= got < need
        parts.append(f"{what} {min(got, need):.2f} of {need:.2f} s")
    if not parts:
        return Check("biases", True, "no estimate bias is measured in the lines")
    if short:
        return Check(
            "biases",
            False,
            f"measuring the estimate's biases in the lines: {', '.join(parts)} (keep the lines in "
            "view)",
        )
    return Check(
        "biases", True, f"the estimate's biases measured in the lines ({', '.join(parts)})"
    )


MIN_LOOP_PACE = 0.25
"""A live loop making fewer than this fraction of its nominal steps per second does not launch:
125 of 500 a second, 2.5 times the 50 Hz of setpoints the vehicle link streams to PX4."""


def _realtime_check(facts: Facts, limits: LimitsConfig) -> Check:
    """A loop paced by the wall clock must keep it: one that falls behind flies on old events
    (issue 17: 1076 steps of 2 ms took 6 s on PX4). A live loop steps to now after a step that
    overran (runtime.py), so what it costs is steps, not lag: it must make a quarter of its
    steps, and act on events at most half the watchdog old."""
    pace, late = facts.loop_pace, facts.step_late_s
    if not np.isfinite(pace):
        return Check("real_time", True, "simulated time: the world waits for the loop")
    if pace <= 0.0:
        return Check("real_time", False, "measuring the loop's pace (its first second)")
    late_max = limits.watchdog_s / 2
    ok = pace >= MIN_LOOP_PACE and late <= late_max
    detail = (
        f"loop at {pace:.0%} of its steps (need ≥ {MIN_LOOP_PACE:.0%}), on events up to "
        f"{late * 1e3:.0f} ms old (need ≤ {late_max * 1e3:.0f})"
    )
    if not ok:
        detail += ": this computer cannot keep up with the events and the tracker"
    return Check("real_time", ok, detail)


def _arrival_check(facts: Facts, tolerance_m: float, blocked: list[str]) -> Check:
    e = facts.arrival_error_m
    if not np.isfinite(e):
        if blocked:  # e.g. a Tg the speed bound refuses: say what to fix first, not "yet"
            return Check("arrival", False, f"predicted once {' and '.join(blocked)} pass")
        return Check("arrival", False, "the vehicle model's approach is not predicted yet")
    detail = (
        f"the vehicle model is up to {100 * e:.1f} cm from the goal at Tg and while it "
        f"settles (tolerance {100 * tolerance_m:g} cm)"
    )
    ok = e <= tolerance_m
    if not ok:
        r = facts.reaching_tg_s
        detail += (
            f"; the shortest Tg it reaches within is {r:.1f} s"
            if np.isfinite(r)
            else f"; it does not reach the goal at any Tg up to {TG_SEARCH_MAX_S:g} s"
        )
    return Check("arrival", ok, detail)


class Action(enum.StrEnum):
    """What the runtime must do after an update."""

    NONE = "none"
    COMMAND = "command"  # compute and send the servo command
    DONE_COMMAND = "done_command"  # just done, and the line hold goes on commanding
    STOP = "stop"  # zero velocity, then hold


@dataclass
class Maneuver:
    """The state machine. Not thread-safe by itself: the runtime serialises calls."""

    guidance: GuidanceConfig
    state: ManeuverState = ManeuverState.IDLE
    checks: list[Check] = field(default_factory=list)
    t0: float = float("nan")
    """Start time (runtime clock, s)."""
    reason: str = ""
    """Why the machine is where it is (abort reason, failed checks)."""
    line_hold: bool = False
    """Done, and still holding the lines on the goal lines (see the module's docstring)."""
    line_hold_end: str = ""
    """Why the last line hold ended ("" while none has ended since the launch)."""

    @property
    def commanding(self) -> bool:
        """Velocity commands fly the vehicle: running, settling, or done in a line hold."""
        return self.state in (ManeuverState.RUNNING, ManeuverState.SETTLING) or (
            self.state == ManeuverState.DONE and self.line_hold
        )

    def end_line_hold(self, why: str) -> bool:
        """End a line hold (the runtime then zeroes and holds); returns whether one was on."""
        if not self.line_hold:
            return False
        self.line_hold = False
        self.line_hold_end = why
        self.reason = f"maneuver complete; line hold ended: {why}"
        return True

    def evaluate(self, checks: list[Check]) -> None:
        """Preflight: idle ⇄ ready as the checks pass or fail (only before launch)."""
        self.checks = checks
        if self.state in (ManeuverState.IDLE, ManeuverState.READY):
            failing = [c for c in checks if not c.ok]
            self.state = ManeuverState.READY if not failing else ManeuverState.IDLE
            self.reason = "; ".join(f"{c.name}: {c.detail}" for c in failing)

    @property
    def failing(self) -> list[Check]:
        return [c for c in self.checks if not c.ok]

    def launch(self, now: float) -> None:
        """Start the maneuver at ``now``; raises ValueError naming the failing checks otherwise."""
        if self.state != ManeuverState.READY:
            names = ", ".join(c.name for c in self.failing) or self.state.value
            raise ValueError(f"cannot launch: {self.state.value}; failing checks: {names}")
        self.state = ManeuverState.RUNNING
        self.t0 = now
        self.line_hold_end = ""
        self.reason = ""

    def elapsed(self, now: float) -> float:
        return now - self.t0 if np.isfinite(self.t0) else float("nan")

    def abort(self, reason: str) -> bool:
        """Abort from any active state (a line hold ends, its maneuver stays done); returns
        whether the state changed."""
        if self.end_line_hold(reason):
            return True
        if self.state in (ManeuverState.DONE, ManeuverState.ABORTED, ManeuverState.IDLE):
            if self.state == ManeuverState.IDLE:
                self.reason = reason
            return False
        self.state = ManeuverState.ABORTED
        self.reason = reason
        return True

    def reset(self) -> None:
        """Back to idle after done/aborted (a new goal must pass the checks again)."""
        self.state = ManeuverState.IDLE
        self.t0 = float("nan")
        self.reason = ""
        self.line_hold = False
        self.line_hold_end = ""

    def advance(self, now: float, *, fault: str = "") -> Action:
        """Move running → settling → done (→ the line hold's end) by time; any ``fault`` aborts
        (or ends the line hold). Returns the action."""
        t = self.elapsed(now)
        Tg, settle = self.guidance.Tg_s, self.guidance.settle_s
        if self.line_hold:
            if fault:
                self.end_line_hold(fault)
                return Action.STOP
            if t >= Tg + settle + self.guidance.line_hold_s:
                self.end_line_hold(f"its {self.guidance.line_hold_s:g} s are over")
                return Action.STOP
            return Action.COMMAND
        if self.state not in (ManeuverState.RUNNING, ManeuverState.SETTLING):
            return Action.NONE
        if fault:
            self.abort(fault)
            return Action.STOP
        if self.state == ManeuverState.RUNNING and t >= Tg:
            self.state = ManeuverState.SETTLING if settle > 0 else ManeuverState.DONE
        if self.state == ManeuverState.SETTLING and t >= Tg + settle:
            self.state = ManeuverState.DONE
        if self.state == ManeuverState.DONE:
            if self.guidance.line_hold_s > 0:
                self.line_hold = True
                self.reason = (
                    "maneuver complete: holding the lines on the goal lines "
                    f"(up to {self.guidance.line_hold_s:g} s; Abort or Hold ends it)"
                )
                return Action.DONE_COMMAND
            self.reason = "maneuver complete"
            return Action.STOP
        return Action.COMMAND
