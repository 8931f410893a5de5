"""Synthetic events and small recordings the tests write themselves."""

from __future__ import annotations

import numpy as np
import pytest

from evtau.events import EVENT_DTYPE

SENSOR = (346, 260)


def random_events(n: int, seed: int = 0, sensor=SENSOR, t0: int = 1_000_000) -> np.ndarray:
    """Time-ordered random events (tonic's create_random_input, in our dtype)."""
    rng = np.random.default_rng(seed)
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = t0 + np.cumsum(rng.integers(0, 50, n))
    ev["x"] = rng.integers(0, sensor[0], n)
    ev["y"] = rng.integers(0, sensor[1], n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


def write_rpg(folder, ev, *, p=None, extras: bool = True) -> str:
    """An RPG-layout folder; returns its events.txt path."""
    folder.mkdir(parents=True, exist_ok=True)
    pol = ev["p"] if p is None else p
    with open(folder / "events.txt", "w") as f:
        for e, q in zip(ev, pol, strict=True):
            f.write(f"{e['t'] / 1e6:.6f} {e['x']} {e['y']} {q}\n")
    if extras:
        (folder / "calib.txt").write_text("199.1 198.2 132.3 110.4 -0.37 0.16 0.0001 -0.0002 0.0\n")
        (folder / "imu.txt").write_text(
            "1.000100 0.1 0.2 9.8 0.01 0.02 0.03\n1.000200 0.1 0.2 9.7 0.01 0.02 0.04\n"
        )
        (folder / "groundtruth.txt").write_text(
            "# timestamp px py pz qx qy qz qw\n1.0001 1 2 3 0 0 0 1\n"
        )
        import cv2

        (folder / "images").mkdir(exist_ok=True)
        cv2.imwrite(
            str(folder / "images" / "frame_00000000.png"),
            np.full((SENSOR[1], SENSOR[0]), 9, np.uint8),
        )
        (folder / "images.txt").write_text("1.000050 images/frame_00000000.png\n")
    return str(folder / "events.txt")


@pytest.fixture
def events() -> np.ndarray:
    return random_events(5000)
