import numpy as np
import pytest

from evtau.events.dtype import make_events
from evtau.geometry.camera import Camera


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
