"""The maneuver state machine and its named preflight checks."""

from dataclasses import replace

import numpy as np
import pytest

from evtau.config import load_config
from groundstation.maneuver import Action, Facts, Maneuver, ManeuverState, preflight_checks

CFG = load_config()
R_BODY_CAM = np.asarray(CFG.mounting.R_body_cam)
PAD = np.array([[np.pi / 2, -0.2], [0.0, 0.2], [np.pi / 2, 0.2], [0.0, -0.2]])
GROUND = np.array([0.0, 0.0, 1.0, -2.5])


def facts(**kw):
    base = dict(
        link_ok=True,
        armed=True,
        in_air=True,
        healthy_lines=PAD,
        tracked_lines=len(PAD),
        planes=GROUND,
        goal_lines=PAD * [1, 2],
        distance_to_goal_m=1.5,
        rotation_to_goal_rad=0.3,
        arrival_error_m=0.02,
        R_body_cam=R_BODY_CAM,
        telemetry_age_s=0.02,
    )
    base.update(kw)
    return Facts(**base)


def by_name(checks):
    return {c.name: c for c in checks}


def test_all_checks_pass_for_a_good_setup():
    checks = preflight_checks(facts(), CFG.guidance, CFG.limits)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]
    assert {
        "link",
        "airborne",
        "lines",
        "goal",
        "geometry",
        "peak_speed",
        "arrival",
        "rotation",
        "real_time",
        "biases",
    } <= set(by_name(checks))
    assert by_name(checks)["real_time"].detail == "simulated time: the world waits for the loop"


def test_a_paced_loop_that_keeps_the_wall_clock_may_launch():
    checks = by_name(preflight_checks(facts(loop_pace=1.0), CFG.guidance, CFG.limits))
    assert checks["real_time"].ok, checks["real_time"]


@pytest.mark.parametrize(
    "kw, name, words",
    [
        ({"link_ok": False}, "link", "no vehicle link"),
        ({"telemetry_age_s": 0.45}, "link", "vehicle state 450 ms old"),
        ({"telemetry_age_s": np.inf}, "link", "no vehicle position/velocity or attitude received"),
        ({"telemetry_age_s": np.nan}, "link", "no vehicle position/velocity or attitude received"),
        ({"armed": False}, "airborne", "not armed"),
        ({"in_air": False}, "airborne", "take off"),
        ({"healthy_lines": PAD[:2]}, "lines", "2 healthy lines (need ≥ 3): 4 tracked, 2 without"),
        ({"healthy_lines": PAD[:0], "tracked_lines": 0}, "lines", "has lost every line"),
        ({"healthy_lines": PAD[:0], "tracked_lines": -1}, "lines", "no lines tracked yet"),
        ({"goal_lines": None}, "goal", "no goal"),
        (
            {"healthy_lines": np.array([[0.3, 0.1], [0.3, -0.2], [0.3, 0.4]])},
            "geometry",
            "degenerate",
        ),
        ({"distance_to_goal_m": 5.0}, "peak_speed", "shortest Tg within the bound is 3.85 s"),
        (
            {"arrival_error_m": 0.17, "reaching_tg_s": 2.2},
            "arrival",
            "up to 17.0 cm from the goal at Tg and while it settles (tolerance 10 cm); the "
            "shortest Tg it reaches within is 2.2 s",
        ),
        ({"arrival_error_m": 0.4, "reaching_tg_s": np.inf}, "arrival", "does not reach"),
        ({"arrival_error_m": np.nan}, "arrival", "not predicted yet"),
        ({"rotation_to_goal_rad": np.radians(50)}, "rotation", "must be < 45°"),
        ({"loop_pace": 0.2}, "real_time", "loop at 20% of its steps (need ≥ 25%)"),
        (
            {"loop_pace": 1.0, "step_late_s": 0.3},
            "real_time",
            "events up to 300 ms old (need ≤ 100)",
        ),
        ({"loop_pace": 0.0}, "real_time", "measuring the loop's pace"),
        (
            {"velocity_bias_s": 0.2, "tilt_bias_s": 2.0},
            "biases",
            "measuring the estimate's biases in the lines: velocity 0.20 of 0.75 s, tilt 0.50 "
            "of 0.50 s",
        ),
        ({"velocity_bias_s": 1.0, "tilt_bias_s": 0.0}, "biases", "tilt 0.00 of 0.50 s"),
    ],
)
def test_each_failing_check_is_named_with_its_reason(kw, name, words):
    checks = by_name(preflight_checks(facts(**kw), CFG.guidance, CFG.limits))
    assert not checks[name].ok
    assert words in checks[name].detail
    others = [c for n, c in checks.items() if n != name and not c.ok and n != "geometry"]
    assert not others or name in ("lines",), others


def test_the_biases_flown_out_are_measured_before_launch_unless_they_are_off():
    """A maneuver launched before the velocity bias is measured flies it as drift (the
    simulator's vehicle: 11 cm in the first second on 0.3 m/s seen for 0.2 s)."""
    measured = facts(velocity_bias_s=0.8, tilt_bias_s=1.6)
    check = by_name(preflight_checks(measured, CFG.guidance, CFG.limits))["biases"]
    assert check.ok and check.detail == (
        "the estimate's biases measured in the lines (velocity 0.75 of 0.75 s, tilt 0.50 of 0.50 s)"
    )
    off = load_config(
        overrides=["guidance.velocity_bias_tau_s=0", "guidance.tilt_bias_tau_s=0"]
    ).guidance
    unmeasured = facts(velocity_bias_s=0.0, tilt_bias_s=0.0)
    check = by_name(preflight_checks(unmeasured, off, CFG.limits))["biases"]
    assert check.ok and check.detail == "no estimate bias is measured in the lines"
    # a pattern that is not level has no tilt to read (inf): the velocity's alone counts
    check = by_name(preflight_checks(facts(velocity_bias_s=0.5), CFG.guidance, CFG.limits))
    assert not check["biases"].ok and "tilt" not in check["biases"].detail


def test_an_unpredicted_arrival_names_the_check_to_fix_first():
    """The runtime predicts the approach only for a Tg the speed bound allows: a refused Tg must
    not read as "not predicted yet" beside it (the operator would wait for nothing)."""
    checks = by_name(
        preflight_checks(
            facts(distance_to_goal_m=5.0, arrival_error_m=np.nan), CFG.guidance, CFG.limits
        )
    )
    assert not checks["peak_speed"].ok and not checks["arrival"].ok
    assert checks["arrival"].detail == "predicted once peak_speed pass"
    grounded = facts(distance_to_goal_m=5.0, arrival_error_m=np.nan, in_air=False)
    detail = by_name(preflight_checks(grounded, CFG.guidance, CFG.limits))["arrival"].detail
    assert detail == "predicted once airborne and peak_speed pass"


def test_no_arrival_check_when_the_prediction_is_off():
    limits = load_config(overrides=["limits.max_arrival_error_m=0"]).limits
    checks = by_name(preflight_checks(facts(arrival_error_m=np.nan), CFG.guidance, limits))
    assert "arrival" not in checks and all(c.ok for c in checks.values())


def test_state_machine_runs_through_settling_to_done():
    m = Maneuver(replace(CFG.guidance, line_hold_s=0.0))
    m.evaluate(preflight_checks(facts(goal_lines=None), CFG.guidance, CFG.limits))
    assert m.state == ManeuverState.IDLE
    with pytest.raises(ValueError, match="failing checks: goal"):
        m.launch(0.0)
    m.evaluate(preflight_checks(facts(), CFG.guidance, CFG.limits))
    assert m.state == ManeuverState.READY
    m.launch(10.0)
    tg, settle = 10.0 + CFG.guidance.Tg_s, CFG.guidance.settle_s
    assert m.advance(10.5) == Action.COMMAND and m.state == ManeuverState.RUNNING
    assert m.advance(tg) == Action.COMMAND and m.state == ManeuverState.SETTLING
    assert m.advance(tg + settle - 0.1) == Action.COMMAND and m.state == ManeuverState.SETTLING
    assert m.advance(tg + settle) == Action.STOP and m.state == ManeuverState.DONE
    assert m.advance(tg + settle + 1.0) == Action.NONE


def test_fault_aborts_with_reason():
    m = Maneuver(CFG.guidance)
    m.evaluate(preflight_checks(facts(), CFG.guidance, CFG.limits))
    m.launch(0.0)
    assert m.advance(0.5, fault="tracker lost: 2 healthy lines") == Action.STOP
    assert m.state == ManeuverState.ABORTED and "tracker lost" in m.reason
    # checks no longer move an aborted maneuver
    m.evaluate(preflight_checks(facts(), CFG.guidance, CFG.limits))
    assert m.state == ManeuverState.ABORTED
    m.reset()
    assert m.state == ManeuverState.IDLE


def test_done_holds_the_lines_until_its_time_is_up_or_a_fault_or_an_abort_ends_it():
    """Issue 19: after done the vehicle sat in PX4's Hold, which holds its estimate's drifting
    position, and the lines drifted off the goal lines. Done, the servo goes on holding them."""
    g = replace(CFG.guidance, line_hold_s=10.0)
    end = g.Tg_s + g.settle_s

    def done_at(t0=0.0):
        m = Maneuver(g)
        m.evaluate(preflight_checks(facts(), g, CFG.limits))
        m.launch(t0)
        assert m.advance(t0 + end - 0.1) == Action.COMMAND and not m.line_hold
        assert m.advance(t0 + end) == Action.DONE_COMMAND
        assert m.state == ManeuverState.DONE and m.line_hold and m.commanding
        assert "holding the lines" in m.reason
        return m

    m = done_at()
    assert m.advance(end + 9.9) == Action.COMMAND and m.state == ManeuverState.DONE
    assert m.advance(end + 10.0) == Action.STOP
    assert m.state == ManeuverState.DONE and not m.commanding and "10 s are over" in m.reason
    assert m.line_hold_end == "its 10 s are over"
    assert m.advance(end + 11.0) == Action.NONE
    # a fault ends it (the maneuver stays done: its figures were taken)
    m = done_at()
    assert m.advance(end + 1.0, fault="tracker lost: 2 healthy lines") == Action.STOP
    assert m.state == ManeuverState.DONE and not m.commanding and "tracker lost" in m.reason
    # the operator's abort ends it
    m = done_at()
    assert m.abort("operator abort") and m.state == ManeuverState.DONE and not m.commanding
    assert m.advance(end + 1.0) == Action.NONE
    # and so does a reset (a new goal)
    m = done_at()
    m.reset()
    assert m.state == ManeuverState.IDLE and not m.commanding


def test_no_settling_when_disabled():
    g = CFG.guidance.__class__(settle_s=0.0, line_hold_s=0.0)
    m = Maneuver(g)
    m.evaluate(preflight_checks(facts(), g, CFG.limits))
    m.launch(0.0)
    assert m.advance(g.Tg_s) == Action.STOP and m.state == ManeuverState.DONE
