"""The simulated vehicle's estimate: PX4-like errors, reported and flown."""

import numpy as np
import pytest

from evtau.config import load_config
from evtau.sim.estimate import EstimateErrors
from evtau.sim.params import EstimateConfig
from groundstation.vehicles.sim import SimWorld


def test_the_errors_have_the_configured_spread_and_correlation_time():
    cfg = EstimateConfig()
    errors = EstimateErrors(cfg, seed=3)
    xs = np.array([errors.step(0.02).velocity_m_s for _ in range(60_000)])  # 20 min at 50 Hz
    assert xs[:, :2].std(axis=0) == pytest.approx([cfg.velocity_xy_std_m_s] * 2, rel=0.25)
    assert xs[:, 2].std() == pytest.approx(cfg.velocity_z_std_m_s, rel=0.25)
    x = xs[:, 0] - xs[:, 0].mean()
    lag = int(cfg.velocity_tau_s / 0.02)
    corr = np.dot(x[:-lag], x[lag:]) / np.dot(x, x)
    assert corr == pytest.approx(np.exp(-1.0), abs=0.12)  # exp(−τ/τ) at a lag of τ


def test_off_the_estimate_is_the_truth():
    errors = EstimateErrors(EstimateConfig(enabled=False), seed=0)
    e = errors.step(0.02)
    assert not e.position_m.any() and not e.velocity_m_s.any() and not e.attitude_rad.any()


def test_the_station_hears_the_estimate_and_the_vehicle_flies_it():
    """PX4 tracks its estimate: with a biased estimate the truth flies the command minus the
    bias, and the telemetry reads the command."""
    cfg = load_config(overrides=["sim.wind.gust_sigma_m_s=0", "sim.estimate.velocity_tau_s=1000"])
    world = SimWorld(cfg)
    world.set_velocity_body(0.0, 0.0, 0.3, 0.0)
    world.start_offboard().result()
    t = world.now()
    for _ in range(2000):  # 4 s
        t += 0.002
        world.read(t)
    heard, truth = world.state(), world.true_state()
    e = world._errors.current
    assert np.linalg.norm(heard.position_ned_m - truth.position_ned_m) > 0.01
    assert heard.roll - truth.roll == pytest.approx(e.attitude_rad[0], abs=3e-3)  # 10–30 ms old
    assert heard.velocity_ned_m_s[2] == pytest.approx(0.3, abs=0.03)
    assert truth.velocity_ned_m_s[2] == pytest.approx(0.3 - e.velocity_m_s[2], abs=0.03)
    assert np.abs(e.velocity_m_s[2]) > 0.02  # the seed draws a bias worth seeing
