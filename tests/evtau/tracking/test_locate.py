"""Finding a ground pattern in the events through a wrong pose estimate (evtau/tracking/locate.py)."""

from __future__ import annotations

import numpy as np
import pytest

from evtau.config import load_config
from evtau.geometry.frames import rot_z
from evtau.sim.simulation import Simulation
from evtau.tracking.locate import locate_ground_pattern


@pytest.fixture(scope="module")
def hover():
    """0.1 s of a hover 2.5 m above the landing pad: events, the true camera pose, the pattern."""
    sim = Simulation(load_config(), aps=False)
    events = np.concatenate([sim.advance(0.002).events for _ in range(50)])
    return events, sim.T_world_cam(), sim


def test_a_wrong_estimate_is_corrected_by_the_events(hover):
    """The estimate 9° off in yaw, 22 cm off horizontally and 30 cm too high: the fit puts the
    pattern where the camera sees it, to within 1° and 5 cm."""
    events, T, sim = hover
    c_est = T[:3, 3] + np.array([0.1, -0.2, -0.3])
    R_est = rot_z(np.radians(9.0)) @ T[:3, :3]
    seg = sim.pattern.tracked_segments_m
    fit = locate_ground_pattern(events, sim.camera, R_est, c_est, seg, 0.045)
    # the pattern as the estimate's frame holds it: the camera's true view, moved with the estimate
    R2 = rot_z(np.radians(9.0))[:2, :2]
    expected = c_est[:2] + (seg[..., :2] - T[:2, 3]) @ R2.T
    assert np.degrees(fit.yaw_rad) == pytest.approx(9.0, abs=1.0)
    assert fit.plane_down_m == pytest.approx(c_est[2] - T[2, 3], abs=0.05)
    assert np.max(np.abs(fit.apply(seg)[..., :2] - expected)) < 0.05
    assert fit.support > 2 * fit.support_nominal
    # the camera's true position relative to the pattern, recovered from the estimate
    p, yaw = fit.pattern_from_world(c_est, 0.0)
    assert np.linalg.norm(p - T[:3, 3]) < 0.06


def test_an_estimate_far_too_high_is_found_at_the_right_height(hover):
    """PX4 SITL's EKF2 put the camera 2.44 m up where the truth had 1.69 m (issue 17): here 2.5 m
    seen as 3.6 m (k = 1.44), 5° off in yaw and 15 cm aside."""
    events, T, sim = hover
    c_est = T[:3, 3] + np.array([-0.15, 0.05, -1.1])
    R_est = rot_z(np.radians(-5.0)) @ T[:3, :3]
    seg = sim.pattern.tracked_segments_m
    fit = locate_ground_pattern(events, sim.camera, R_est, c_est, seg, 0.045)
    assert fit.scale == pytest.approx(3.6 / 2.5, rel=0.02)
    assert fit.plane_down_m == pytest.approx(c_est[2] - T[2, 3], abs=0.08)
    assert np.degrees(fit.yaw_rad) == pytest.approx(-5.0, abs=1.0)
    # as many events on the fitted strokes as on the true ones (this scene's texture makes the
    # rest), where the estimate puts almost none
    truth = locate_ground_pattern(events, sim.camera, T[:3, :3], T[:3, 3], seg, 0.045)
    assert fit.support == pytest.approx(truth.support, abs=0.03)
    assert fit.support > 5 * fit.support_nominal
    p, _ = fit.pattern_from_world(c_est, 0.0)
    assert np.linalg.norm(p - T[:3, 3]) < 0.08


def test_a_right_estimate_is_not_improved_on(hover):
    """From the true pose the fit finds nothing better than the pattern where it is: the runtime
    keeps the estimate's projection (it wants 1.5× the support)."""
    events, T, sim = hover
    fit = locate_ground_pattern(
        events, sim.camera, T[:3, :3], T[:3, 3], sim.pattern.tracked_segments_m, 0.045
    )
    assert fit.support < 1.5 * fit.support_nominal
    assert abs(np.degrees(fit.yaw_rad)) < 1.0


def test_too_few_events_give_no_fit(hover):
    events, T, sim = hover
    seg = sim.pattern.tracked_segments_m
    assert locate_ground_pattern(events[:50], sim.camera, T[:3, :3], T[:3, 3], seg, 0.045) is None
    with pytest.raises(ValueError, match="above the ground"):
        locate_ground_pattern(events, sim.camera, T[:3, :3], np.zeros(3), seg, 0.045)
