"""The default maneuver on the real pipeline: the tracker on the simulated camera's events, the
vehicle reporting (and flying) a PX4-like estimate, telemetry late and sampled. These are the
figures the README states for it (5 seeds, Tg = 3 s, the default 0.1 m/s gusts), with a margin."""

import numpy as np
import pytest

from evtau.config import load_config
from groundstation.headless import ManeuverSpec, fly

SEEDS = range(5)
HOLD_S = 5.0  # each flight goes on this long after done (the line hold)


@pytest.fixture(scope="module")
def flights():
    spec = ManeuverSpec(hold_s=HOLD_S)
    return [fly(load_config(overrides=[f"sim.seed={s}"]), spec) for s in SEEDS]


def test_every_default_flight_is_done(flights):
    assert [f["state"] for f in flights] == ["done"] * len(SEEDS), [
        f.get("reason") for f in flights
    ]


def test_pose_errors_against_the_truth(flights):
    """README: at Tg 2.5 cm mean, 3.7 worst; settled 3.3 / 5.3 cm (with the gaps' integral from
    launch instead of after Tg: 5.0 / 6.8 cm at Tg)."""
    tg = np.array([f["pose_error_tg_m"] for f in flights])
    settled = np.array([f["pose_error_settled_m"] for f in flights])
    assert tg.mean() < 0.035 and tg.max() < 0.05, tg
    assert settled.mean() < 0.04 and settled.max() < 0.065, settled


def test_gap_errors_self_reported_and_true(flights):
    """README: ρ 3.4 px mean (6.5 worst) as the servo sees it, 3.2 px (5.1) as the truth has
    it; θ 0.36° (0.37°)."""
    rho = np.array([f["gap_error_rho_px"] for f in flights])
    true_rho = np.array([f["true_gap_error_rho_px"] for f in flights])
    theta = np.array([f["gap_error_theta_deg"] for f in flights])
    assert rho.mean() < 4.5 and rho.max() < 8.0, rho
    assert true_rho.mean() < 4.5 and true_rho.max() < 7.0, true_rho
    assert theta.mean() < 0.5 and theta.max() < 0.65, theta
    assert all("gap_error_rho_px" in f["self_reported"] for f in flights)


def test_the_attitude_the_station_uses_has_the_tilt_seen_in_the_lines_taken_out(flights):
    """README: at Tg the roll/pitch the station used was 0.41° off the truth on average (0.64°
    worst) where the vehicle's estimate was 1.36° (1.84°) off (evtau/guidance/tilt.py); over
    each maneuver, median 0.39° (0.48°) where the estimate's was 1.57° (2.30°)."""
    estimate = np.array([f["tilt_error_estimate_tg_deg"] for f in flights])
    used = np.array([f["tilt_error_tg_deg"] for f in flights])
    assert estimate.mean() > 1.0  # the estimate is off here: the test can tell
    assert used.mean() < 0.6 * estimate.mean() and used.mean() < 0.8 and used.max() < 1.1, (
        used,
        estimate,
    )
    estimate = np.array([f["tilt_error_estimate_p50_deg"] for f in flights])
    used = np.array([f["tilt_error_p50_deg"] for f in flights])
    assert used.mean() < 0.5 * estimate.mean() and used.max() < 0.8, (used, estimate)


def test_flying_the_velocity_bias_out_is_what_keeps_the_vehicle_on_the_pattern():
    """The same flight without the bias measured in the lines (velocity_bias_tau_s = 0): the
    vehicle flies its estimate's bias and drifts decimetres, or loses the pattern."""
    off = fly(
        load_config(overrides=["sim.seed=1", "guidance.velocity_bias_tau_s=0"]), ManeuverSpec()
    )
    on = fly(load_config(overrides=["sim.seed=1"]), ManeuverSpec())
    assert on["state"] == "done"
    assert off["state"] == "aborted" or off["pose_error_tg_m"] > 2 * on["pose_error_tg_m"], off


def test_done_the_line_hold_keeps_the_vehicle_on_the_goal_where_hold_lets_it_drift(flights):
    """Issue 19: after done the vehicle sat in Hold, which holds the estimate's drifting
    position, and the lines drifted off the goal lines. The line hold goes on servoing on them.
    README: in the HOLD_S s after done it stayed 2.7 cm from the goal on average, 4.4 cm at most
    (mean of the 5 seeds; 5.9 cm worst); without it (line_hold_s = 0), Hold let seed 0 wander
    36 cm (2026-12-18)."""
    held = np.array([f["hold_error_max_m"] for f in flights])
    assert all("holding the lines" in f["hold_reason"] for f in flights), flights[0]["hold_reason"]
    mean = np.array([f["hold_error_mean_m"] for f in flights])
    assert mean.mean() < 0.04 and held.mean() < 0.065 and held.max() < 0.085, (mean, held)
    hold = fly(
        load_config(overrides=["sim.seed=0", "guidance.line_hold_s=0"]),
        ManeuverSpec(hold_s=HOLD_S),
    )
    assert hold["hold_error_max_m"] > 2 * held[0] and hold["hold_error_max_m"] > 0.15, hold


def _hover(seconds: float):
    """Hovering at 2.5 m, seed 0, every 10 ms: (t, healthy mask (tracked, not stale), each
    line's θ error against its stroke's truth, deg)."""
    from test_runtime import found_pattern, run

    _, world, rt, t = found_pattern("sim.seed=0", first_events_s=0.3)
    t_end = t + seconds
    while t < t_end:
        t = run(rt, 0.01, t)
        out = rt.output
        if out is None:
            continue
        truth = world.ground_truth()
        true = truth.hough_px[truth.tracked]
        d = np.degrees(np.abs((out.lines_px[:, 0] - true[:, 0] + np.pi / 2) % np.pi - np.pi / 2))
        yield t, out.tracked & ~out.stale, d


def _hover_off_share(seconds: float) -> float:
    """The share of healthy line samples of :func:`_hover` more than 1.5° off their stroke."""
    healthy = off = 0
    for _, h, d in _hover(seconds):
        healthy += int(h.sum())
        off += int((h & (d > 1.5)).sum())
    return off / max(healthy, 1)


def test_hovering_a_line_stays_line_like_by_its_own_scatter():
    """Issue 19 item 7, the part that is fixed: B_l's fixed 1 px residual gate let events off a
    hovering line's tight B_l (0.2 px std) turn it; each line's own gate (2.5 × its usual std)
    refuses them. README: over 30 s of hover, healthy samples more than 1.5° off 1.8 % → 0.76 %
    (2026-12-24); over this test's 8 s, 1.66 % with the fixed gate alone, 0.31 % now."""
    share = _hover_off_share(8.0)
    assert share < 0.008, share


@pytest.mark.xfail(
    strict=True,
    reason="open (issue 19 item 7): hovering at 2.5 m in Hold, seed 0, a line reported healthy "
    "(tracked, not stale) is 2–4° off its stroke for a while. 2026-12-24: B_l's fixed 1 px "
    "residual gate was one cause (events off a hovering line's tight B_l, 0.2 px std, turned "
    "it); with each line's own gate (2.5 × its usual std) these 30 s hold 12 such episodes of "
    "8–200 ms (30 of up to 430 ms before; none over 50 ms in the first 8 s). What is left is "
    "the event frames: in one episode their candidates for the line (pairs and lone edges "
    "alike) sat 2–3° off the truth; in another, lone-edge candidates one Hough bin off the "
    "estimate walked the line 3° in 40 ms, each frame's window centred where the last one put "
    "it. Trusting a frame no more than its bins' quantisation (bin²/12 added to the "
    "observation floor) cut that walk and raised the clutter lifetimes, but a line turning at "
    "57°/s then lagged 2.2 px (test_tracker, bound 2), a pattern-held line 6.5 px, and the "
    "lens bench's lifetime fell to 91 %: not taken. Each frame candidate refitted to its "
    "edges' pixels instead (frame_tracker._refine, 2026-12-24): 15 episodes of 10–94 ms, the "
    "θ error's rms 0.44° → 0.34°. The 94 ms one (line 2 near 13 s): B_l went undefined for "
    "10 ms, re-anchored on two edges with its fit 3.9° off the line, and as it refilled each "
    "step of its fit converging back was applied to the line as motion, up to the rate "
    "limit's 2° slack (+2.5° in one packet, the events' own line +0.3°); the frames then took "
    "100 ms to pull it back. Not applying the part of B_l's θ step that moves its fit towards "
    "the fused line (tried 2026-12-25): 4 episodes, longest 32 ms, rms 0.26°, but the flying "
    "object's lifetimes over 16 seeds fell 99.3 / 97.0 → 99.1 / 94.4 % (mean / worst): not "
    "taken. The same only while B_l is not full (refilling): 9 episodes, longest 60 ms, rms "
    "0.30°; flying object 99.4 / 98.3 %, office 99.0 / 95.4 (was 99.1 / 96.7), net 99.3 / 98.0 "
    "(was 99.4 / 98.7): not taken either",
)
def test_hovering_no_healthy_line_stays_off_its_stroke():
    since: dict[int, float] = {}
    longest = 0.0  # s a healthy line stayed more than 2° off the truth
    for t, healthy, off in _hover(30.0):
        for i in range(len(off)):
            if healthy[i] and off[i] > 2.0:
                longest = max(longest, t - since.setdefault(i, t))
            else:
                since.pop(i, None)
    assert longest < 0.05, f"a healthy line stayed over 2° off its stroke for {longest:.2f} s"
