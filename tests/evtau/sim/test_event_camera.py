"""The simulated event camera: events lie on the analytic lines, noise at the configured rates,
the same seed gives the same events."""

import numpy as np
import pytest

from evtau.config import load_config
from evtau.events.dtype import EVENT_DTYPE
from evtau.sim.simulation import Simulation

CLEAN = [
    "sim.presets.good.leak_rate_hz=0",
    "sim.presets.good.shot_noise_rate_hz=0",
    "sim.event_camera.hot_pixels=0",
]


def edge_distance_px(events, truth, cam):
    """Distance of each event from the nearest stroke edge (line ± half width) of any segment."""
    u = events["x"] - cam.cx
    v = events["y"] - cam.cy
    th, rho = truth.hough_px[:, 0], truth.hough_px[:, 1]
    d = np.abs(u[:, None] * np.cos(th) + v[:, None] * np.sin(th) - rho)
    d = np.where(truth.visible, np.abs(d - truth.half_width_px), np.inf)
    return d.min(axis=1)


def test_signal_events_lie_on_the_analytic_lines():
    sim = Simulation(load_config(overrides=CLEAN))
    sim.set_velocity_body(0.6, -0.3, 0.2, 15.0)  # translate, descend and yaw: the vehicle tilts
    sim.advance(0.4)
    assert abs(np.degrees(sim.state().euler_rad[:2])).max() > 1.0
    near = total = 0
    for _ in range(40):
        p = sim.advance(0.005)
        truth = sim.ground_truth(sim.t_s - 0.0025)
        d = edge_distance_px(p.events, truth, sim.camera)
        near += int((d <= 1.5).sum())
        total += len(d)
    assert total > 5000
    assert near / total >= 0.90


def test_packets_are_time_ordered_and_typed():
    sim = Simulation(load_config())
    sim.set_velocity_body(0.5, 0.0, 0.0, 20.0)
    last = -1
    for _ in range(10):
        p = sim.advance(0.02)
        ev = p.events
        assert ev.dtype == EVENT_DTYPE
        assert np.all(np.diff(ev["t"]) >= 0) and (len(ev) == 0 or ev["t"][0] >= last)
        assert np.all((ev["t"] > p.t0_us - 1) & (ev["t"] <= p.t1_us))
        assert np.all((ev["x"] < 346) & (ev["y"] < 260)) and set(np.unique(ev["p"])) <= {0, 1}
        last = ev["t"][-1] if len(ev) else last
    # frames at ~30 fps and IMU at the vehicle rate come along
    p = sim.advance(0.5)
    assert 14 <= len(p.frames) <= 16 and p.frames[0].image.dtype == np.uint8
    assert len(p.imu) == 250 and np.all(np.diff(p.imu["t"]) > 0)


def test_refractory_period_is_respected_by_signal_events():
    sim = Simulation(load_config(overrides=CLEAN))
    sim.set_velocity_body(1.0, 0.0, 0.0, 30.0)
    ev = np.concatenate([sim.advance(0.01).events for _ in range(40)])
    pix = ev["y"].astype(np.int64) * 346 + ev["x"]
    order = np.lexsort((ev["t"], pix))
    same = np.diff(pix[order]) == 0
    gaps = np.diff(ev["t"][order])[same]
    assert len(gaps) > 1000 and gaps.min() >= 500 - 1  # 0.5 ms, µs rounding


STILL = ["sim.wind.gust_sigma_m_s=0"]  # no gusts: a camera that does not move at all


@pytest.mark.parametrize("lighting", ["good", "dark"])
def test_static_camera_produces_only_noise_at_the_configured_rate(lighting):
    sim = Simulation(load_config(overrides=[f"sim.lighting={lighting}", *STILL]))
    sim.advance(0.1)
    seconds = 1.0 if lighting == "good" else 0.3
    ev = np.concatenate([sim.advance(0.05).events for _ in range(int(seconds / 0.05))])
    rate = len(ev) / seconds
    assert rate == pytest.approx(sim.noise_rate_hz, rel=0.2)
    # noise, not signal: events near the pattern's edges no more than their share of the area
    truth = sim.ground_truth()
    d = edge_distance_px(ev, truth, sim.camera)
    v, u = np.mgrid[0:260, 0:346]
    area = np.zeros(u.size, EVENT_DTYPE)
    area["x"], area["y"] = u.ravel(), v.ravel()
    share = np.mean(edge_distance_px(area, truth, sim.camera) <= 1.5)
    assert np.mean(d <= 1.5) < 2.0 * share + 0.01


def test_dark_raises_noise_as_configured():
    good = Simulation(load_config(overrides=STILL))
    dark = Simulation(load_config(overrides=["sim.lighting=dark", *STILL]))
    n_good = len(good.advance(0.3).events)
    n_dark = len(dark.advance(0.3).events)
    c = load_config().sim.presets
    ratio = (c.dark.leak_rate_hz + c.dark.shot_noise_rate_hz) / (
        c.good.leak_rate_hz + c.good.shot_noise_rate_hz
    )
    assert ratio > 5
    assert n_dark / n_good == pytest.approx(dark.noise_rate_hz / good.noise_rate_hz, rel=0.25)
    assert dark.noise_rate_hz / good.noise_rate_hz == pytest.approx(ratio, rel=0.05)


def fly(seed, scene="flying_object"):
    sim = Simulation(load_config(overrides=[f"sim.seed={seed}", f"sim.scene={scene}"]))
    sim.set_velocity_body(0.4, 0.2, 0.1, 10.0)
    return np.concatenate([sim.advance(0.05).events for _ in range(6)])


def test_same_seed_gives_identical_events():
    a, b = fly(3), fly(3)
    assert len(a) > 1000 and np.array_equal(a, b)
    assert not np.array_equal(a, fly(4))


def test_ground_truth_lines_in_both_forms_agree():
    from evtau.geometry.lines import hough_from_normalized

    sim = Simulation(load_config())
    sim.set_velocity_body(0.3, 0.0, 0.0, 10.0)
    sim.advance(0.3)
    t = sim.ground_truth()
    assert t.visible[t.tracked].all() and t.tracked.sum() == 4
    np.testing.assert_allclose(
        hough_from_normalized(t.normalized, sim.camera.fx, sim.camera.fy), t.hough_px, atol=1e-9
    )
    # the projected endpoints lie on their line
    cam = sim.camera
    for (a, b), (th, rho) in zip(t.endpoints_px, t.hough_px, strict=True):
        for u, v in (a, b):
            assert (u - cam.cx) * np.cos(th) + (v - cam.cy) * np.sin(th) == pytest.approx(rho)
    # at an earlier time the pose (and the lines) were different
    assert not np.allclose(sim.ground_truth(sim.t_s - 0.2).hough_px, t.hough_px)


def test_a_world_without_rendering_flies_the_same_and_renders_nothing():
    # the light world of `groundstation bench link`: the vehicle and the truth move as they do
    # with rendering, and no pixel is rendered (no events, no frames, no render counted)
    seen, blind = Simulation(load_config()), Simulation(load_config())
    blind.render_events = False
    renders0 = blind.renders
    for sim in (seen, blind):
        sim.set_velocity_body(0.5, -0.2, 0.1, 20.0)
    for _ in range(50):
        p, q = seen.advance(0.01), blind.advance(0.01)
        assert len(p.events) and len(q.events) == 0 and not q.frames
    assert blind.renders == renders0
    assert np.array_equal(seen.state().position_ned_m, blind.state().position_ned_m)
    a, b = seen.ground_truth(), blind.ground_truth()
    assert np.array_equal(a.hough_px, b.hough_px) and np.array_equal(a.visible, b.visible)
