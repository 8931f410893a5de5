"""The tau profile flown on the vehicle model before launch: who keeps up, and the shortest Tg."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from evtau.config import load_config
from evtau.guidance.feasibility import predict_approach, shortest_reaching_tg

F450 = str(Path(__file__).resolve().parents[3] / "config" / "vehicles" / "f450.toml")
DESCENT = np.array([0.0, 0.0, 1.5])  # the paper's 1.5 m descent (forward, right, down)
LAGGING = str(Path(__file__).resolve().parents[2] / "lagging_vehicle.toml")  # (its comment)


def lagging(*more):
    return load_config(LAGGING, more)


def guidance(cfg, Tg):
    return replace(cfg.guidance, Tg_s=Tg)


def test_the_default_vehicle_flies_the_2_s_descent():
    """Fitted to what PX4 SITL's controller tracks (its estimate), the default vehicle follows
    the 2 s profile (peak 1.15 m/s) within the preflight's tolerance."""
    cfg = load_config()
    at2 = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 2.0), cfg.limits.max_speed_m_s)
    assert at2.miss_m < cfg.limits.max_arrival_error_m and at2.saturated_s == 0.0, at2


def test_a_lagging_vehicle_cannot_descend_1_5_m_in_2_s_but_can_in_4():
    """Its profile peaks at 1.15 m/s (within the 2 m/s bound), but the vehicle lags: the outer loop
    commands the bound for over a second, PX4 clamps it at 1.5 m/s, and the vehicle arrives well
    short (18 cm at Tg = 2 s)."""
    cfg = lagging()
    at2 = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 2.0), cfg.limits.max_speed_m_s)
    at4 = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 4.0), cfg.limits.max_speed_m_s)
    assert 0.12 < at2.shortfall_m < 0.25, at2
    assert at2.saturated_s > 0.5 and at2.peak_command_m_s == pytest.approx(2.0)
    assert at4.shortfall_m < 0.05 and at4.saturated_s == 0.0, at4


def test_a_lighter_vehicle_flies_the_2_s_descent():
    cfg = load_config(F450)
    at2 = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 2.0), cfg.limits.max_speed_m_s)
    assert at2.shortfall_m < 0.06 and at2.saturated_s == 0.0, at2


def test_the_prediction_step_is_fine_enough():
    """The prediction's 20 ms steps predict what a 2 ms integration (the simulator's) does,
    within 1 cm (within 10 % where the vehicle is 19 cm short)."""
    cfg = load_config()
    for Tg in (2.0, 3.0, 6.0):
        g = guidance(cfg, Tg)
        coarse = predict_approach(cfg.sim.vehicle, DESCENT, g, 2.0).shortfall_m
        fine = predict_approach(cfg.sim.vehicle, DESCENT, g, 2.0, step_s=0.002).shortfall_m
        assert abs(coarse - fine) < max(0.01, 0.1 * fine), (Tg, coarse, fine)


def test_leading_the_feedforward_removes_the_vehicles_lag_at_tg():
    """Without the lead the lagging vehicle flies the profile late and overshoots the goal by
    1.3–3.7 cm at Tg = 3–6 s; with a 0.1 s lead it arrives within 3 mm."""
    cfg = lagging()
    assert cfg.guidance.velocity_lead_s == pytest.approx(0.1)
    for Tg in (3.0, 4.0, 6.0):
        led = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, Tg), 2.0)
        g0 = replace(cfg.guidance, Tg_s=Tg, velocity_lead_s=0.0)
        late = predict_approach(cfg.sim.vehicle, DESCENT, g0, 2.0)
        assert led.shortfall_m < 0.003, (Tg, led)
        assert late.shortfall_m > 0.012, (Tg, late)


def test_the_2_s_shortfall_is_px4s_descent_limit():
    """PX4 clamps descent setpoints at MPC_Z_VEL_MAX_DN (1.5 m/s): above it the outer loop's
    extra command is lost. With the limit raised, the same profile arrives within a third of the
    distance (the 2 m/s bound still binds for half a second)."""
    cfg = lagging()
    clamped = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 2.0), 2.0)
    cfg = lagging("sim.vehicle.MPC_Z_VEL_MAX_DN=3.0")
    raised = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 2.0), 2.0)
    assert raised.shortfall_m < 0.35 * clamped.shortfall_m, (raised, clamped)


def test_the_shortest_reaching_tg_reaches_and_a_shorter_one_does_not():
    cfg = lagging()
    tol = 0.10
    tg = shortest_reaching_tg(cfg.sim.vehicle, DESCENT, guidance(cfg, 3.0), 2.0, tol)
    assert 2.0 < tg < 3.0
    assert predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, tg), 2.0).shortfall_m <= tol
    # (to the search's 0.1 s: the shortfall need not be monotonic within it)
    shorter = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, tg - 0.2), 2.0)
    assert shorter.shortfall_m > tol
    # from a Tg that does not reach, the search goes up
    assert shortest_reaching_tg(cfg.sim.vehicle, DESCENT, guidance(cfg, 1.0), 2.0, tol) == tg


def test_no_motion_arrives_and_a_bad_displacement_is_refused():
    cfg = load_config()
    assert predict_approach(cfg.sim.vehicle, np.zeros(3), cfg.guidance, 2.0).shortfall_m < 1e-9
    with pytest.raises(ValueError, match="displacement must be finite"):
        predict_approach(cfg.sim.vehicle, [0.0, np.nan, 1.0], cfg.guidance, 2.0)


def test_a_vehicle_that_crosses_the_goal_at_tg_is_not_arriving():
    """The F450 at Tg = 1.6 s: 1 cm from the goal at Tg, passing it at speed, and 13 cm beyond it
    0.3 s later (flown in the simulator, perfect lines: 0.9 cm at Tg, 14 cm past), with the outer
    velocity loop. The miss counts the settling; at Tg = 2 s the F450 arrives and stays."""
    cfg = lagging("sim.vehicle.drag_z_per_s=1.0", "guidance.velocity_lead_s=0.03")  # F450
    crossing = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 1.6), 2.0)
    assert crossing.shortfall_m < 0.03, crossing
    assert crossing.settle_miss_m > 0.10 and crossing.miss_m == crossing.settle_miss_m, crossing
    arriving = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 2.0), 2.0)
    assert arriving.miss_m < 0.03, arriving
    # without the settle window it would launch
    blind = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 1.6), 2.0, settle_s=0.0)
    assert blind.miss_m == blind.shortfall_m < 0.03, blind


def test_a_vehicle_short_at_tg_keeps_its_shortfall_as_its_miss():
    cfg = lagging()
    short = predict_approach(cfg.sim.vehicle, DESCENT, guidance(cfg, 2.0), 2.0)
    assert short.miss_m == pytest.approx(short.shortfall_m), short  # it closes in afterwards
