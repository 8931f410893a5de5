"""The undistortion table, and the simulator's lens: a straight edge rendered bent, straightened by
the table (#21, lens distortion)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from evtau.config import load_config
from evtau.geometry.camera import Camera
from evtau.geometry.undistort import QUANTUM_PX, UndistortMap, kernel_table

EXAMPLE = "camera.calibration=cameras/davis346_example.toml"


@pytest.fixture(scope="module")
def lens() -> Camera:
    return Camera.from_config(load_config(None, [EXAMPLE]).camera)


def test_the_table_inverts_the_lens_to_its_quantum(lens):
    m = UndistortMap(lens)
    ys, xs = np.mgrid[0 : lens.height, 0 : lens.width]
    uv = m.apply(xs.ravel(), ys.ravel())
    # back through the lens: each entry lands on its own sensor pixel
    back = lens.pixel_from_normalized(lens.normalized_from_pixel(uv, undistort=False))
    err = np.abs(back - np.column_stack([xs.ravel(), ys.ravel()]))
    assert err.max() < QUANTUM_PX, err.max()
    assert np.all(uv / QUANTUM_PX == np.round(uv / QUANTUM_PX))  # dyadic: exact sums
    # a barrel lens: the corners' undistorted pixels lie far outside the sensor, yet in view
    u0, v0, u1, v1 = m.bounds_px
    assert u0 < -40 and v0 < -30 and u1 > lens.width + 40 and v1 > lens.height + 30
    corner = uv[0]
    assert not lens.in_image(corner) and lens.in_view(corner)
    assert not lens.in_view(corner - 5.0)


def test_a_pinhole_camera_has_the_identity_and_an_empty_kernel_table(lens):
    pinhole = dataclasses.replace(lens, distortion=(0.0,) * 5)
    m = UndistortMap(pinhole)
    assert np.array_equal(
        m.apply(np.array([0, 345, 17]), np.array([0, 259, 3])), [[0, 0], [345, 259], [17, 3]]
    )
    assert kernel_table(pinhole).shape == (0, 2)
    assert kernel_table(lens).shape == (lens.width * lens.height, 2)


def test_the_simulated_lens_bends_an_edge_that_the_table_straightens(lens):
    """The APS frame of the pad seen through the example lens: the Canny edges of each stroke,
    undistorted by the table, fit its analytic line; read as pinhole pixels they are bent by
    pixels (k1 = −0.345 bows a line 88 px off centre by about 12 px)."""
    from evtau.sim.simulation import Simulation
    from evtau.tracking.metrics import canny_errors_px

    cfg = load_config(None, [EXAMPLE, "sim.lighting=good", "sim.start_position_m=[0, 0, -1.3]"])
    sim = Simulation(cfg)
    frames = []
    while not frames:
        frames = sim.advance(0.02).frames
    gt = sim.ground_truth(frames[0].t_us * 1e-6)
    sel = np.flatnonzero(gt.tracked)
    args = (gt.hough_px[sel], gt.hough_px[sel], gt.endpoints_px[sel], gt.half_width_px[sel])
    assert np.all(np.abs(gt.hough_px[sel, 1]) > 70), gt.hough_px[sel]
    through = canny_errors_px(frames[0].image, *args, lens, near_px=8.0)
    pinhole = dataclasses.replace(lens, distortion=(0.0,) * 5)
    raw = canny_errors_px(frames[0].image, *args, pinhole, near_px=8.0)
    assert np.all(through.n_pixels > 50), through.n_pixels
    assert np.nanmax(through.line_px) < 0.2, through.line_px
    assert np.nanmin(raw.line_px) > 3.0, raw.line_px
