"""Replay pacing: slices are released when their time comes, by sleeping, at a speed factor."""

from __future__ import annotations

import time

import numpy as np
from conftest import SENSOR, random_events

from evtau.events import Replay, open_source, write_events


def test_replay_paces_at_speed_factor(tmp_path):
    ev = random_events(20_000, seed=2)
    ev["t"] = np.linspace(0, 600_000, len(ev)).astype(np.int64)  # 0.6 s of events
    write_events(tmp_path / "r.npz", ev, SENSOR)
    sleeps = []

    def sleep(s):
        sleeps.append(s)
        time.sleep(s)

    replay = Replay(open_source(tmp_path / "r.npz"), speed=2.0, slice_us=20_000, sleep=sleep)
    t0 = time.monotonic()
    release = []
    got = []
    for pk in replay:
        release.append((time.monotonic() - t0, int(pk["t"][-1])))
        got.append(pk)
    wall = time.monotonic() - t0
    np.testing.assert_array_equal(np.concatenate(got), ev)
    assert 0.28 <= wall < 0.45, wall  # 0.6 s of events at 2x
    for w, t_us in release:  # no slice before its time (at 2x)
        assert w >= t_us * 1e-6 / 2 - 0.005
    assert len(sleeps) > 10 and all(s > 0 for s in sleeps)  # it slept, it did not spin
    assert max(int(np.ptp(p["t"])) for p in got) < 20_000


def test_replay_infinite_speed_does_not_sleep(tmp_path):
    ev = random_events(5_000)
    write_events(tmp_path / "r.npz", ev, SENSOR)
    replay = Replay(open_source(tmp_path / "r.npz"), speed=float("inf"), sleep=lambda s: 1 / 0)
    np.testing.assert_array_equal(np.concatenate(list(replay)), ev)
