import math

import numpy as np
import pytest

from evtau.events.dtype import make_events
from evtau.geometry.camera import Camera
from evtau.tracking.frame_tracker import WIDTH_UNKNOWN, FrameTrackerState, frame_candidates
from evtau.tracking.records import HoughParams


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def camera():
    return Camera(346, 260, 220.0, 220.0, 172.5, 129.5)


def events_on_line(rng, camera, theta, rho, n, t0=0, dt=10, sigma=0.3, along=(-100, 100)):
    """n events near the centred line (θ, ρ), times t0, t0+dt, …"""
    s = rng.uniform(*along, size=n)
    c, sn = np.cos(theta), np.sin(theta)
    d = rho + rng.normal(0.0, sigma, size=n)
    x = d * c - s * sn + camera.cx
    y = d * sn + s * c + camera.cy
    t = t0 + dt * np.arange(n)
    return make_events(
        t, np.rint(x).clip(0, camera.width - 1), np.rint(y).clip(0, camera.height - 1), 1
    )


def frame_candidate(x, y, p, seg=(0.0, 0.0)):
    """The event-frame candidate of the line y = 0.5 (stroke width unknown, default gates) in
    the frame pixels (x, y, polarity), centred; ``seg`` the interval along the line that votes
    ((0, 0): the whole line). Returns cand[0] (θ, ρ, votes, distance, half width, kind, extent).
    """
    fr = FrameTrackerState(1, x.size, 346, 260, (2 * 16 + 3, 2 * 24 + 3))
    fr.seg[:] = seg
    fr.pix_x[:], fr.pix_y[:], fr.pix_p[:] = x, y, p
    hough = HoughParams(
        gate_theta=math.radians(4.0),
        gate_rho=6.0,
        widen=2.0,  # for lost lines
        d_theta=math.radians(0.5),  # Hough bins
        d_rho=1.0,
        scale=100.0,  # θ weight of the Hough distance
        min_votes=12,  # votes of a cluster (whole line)
        seg_min_votes=8,  # votes of a cluster (segment)
        pair_max=12.0,  # widest stroke
        unknown_hw=0.5,
        pol_min=0.5,  # polarity purity
    )
    frame_candidates(
        fr.record(),
        x.size,
        np.array([[math.pi / 2, 0.5]]),
        np.zeros(1, dtype=np.int8),
        np.zeros(1),
        np.array([WIDTH_UNKNOWN]),
        hough,
    )
    return fr.cand[0]
