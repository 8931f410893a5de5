"""Replaying a file in the ground station as if live: tracking only, no vehicle to command."""

import time

import numpy as np
import pytest

from evtau.config import load_config
from evtau.events.writers import write_events
from evtau.geometry.lines import closest_representation
from groundstation.app import make_dashboard
from groundstation.headless import ManeuverSpec, fly
from groundstation.recorder import read_recording
from groundstation.vehicles.base import VehicleError


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    cfg = load_config(overrides=["guidance.Tg_s=3.0", "guidance.settle_s=0.5"])
    path = tmp_path_factory.mktemp("rec") / "flight.h5"
    assert fly(cfg, ManeuverSpec(), oracle=True, record=str(path))["state"] == "done"
    return path


def test_a_recording_replays_live_with_its_lines_tracked_and_its_vehicle_state(recording):
    rec = read_recording(recording)
    dash = make_dashboard(load_config(), port=0, replay=str(recording), speed=2.0)
    rt = dash.runtime
    assert rt.tracker is not None, "tracking starts from the recording's own lines"
    rt.start()
    try:
        time.sleep(1.5)  # 3 s of the recording at ×2: into the descent
        t = rt.source.now()
        out = rt.output
        state = rt.vehicle.state()
    finally:
        rt.stop()
    assert out is not None and out.tracked.all()
    # the replayed tracker follows the lines the flight saw (the recording's, at that time)
    # (the recording has line rows only for steps with events: hovering, they are 20 ms apart)
    L = rec.lines
    times = np.unique(L["t"])
    t_near = times[np.argmin(np.abs(times - out.t_us * 1e-6))]
    assert abs(t_near - out.t_us * 1e-6) < 0.05
    near = L[L["t"] == t_near]
    assert len(near) == len(out.lines_px)
    # against the recorded lines at the tracker's own time (interpolated: in the descent a line
    # moves a pixel in 20 ms, and the nearest row may be 20 ms away); 0.76 px on an idle
    # machine, 2.05 px in a fresh-clone CI run (the replay paced at ×2 on a loaded machine)
    t_out = out.t_us * 1e-6
    rho = []
    for k, line in enumerate(out.lines_px):
        rows = L[L["line"] == k]
        seen = np.column_stack([rows["theta"], rows["rho"]]).astype(float)
        # each row in the (θ, ρ) / (θ + π, −ρ) form closest to the tracker's line
        seen = closest_representation(seen, np.broadcast_to(line, seen.shape))
        rho.append(np.interp(t_out, rows["t"], seen[:, 1]))
    assert np.abs(out.lines_px[:, 1] - np.array(rho)).max() < 3.0
    # the vehicle state is the recorded one at the replay clock, and nothing can be commanded
    s = rec.steps[np.argmin(np.abs(rec.steps["t"] - t))]
    assert np.allclose(state.position_ned_m, s["position_ned"], atol=0.05)
    assert not state.link_ok
    with pytest.raises(VehicleError, match="no vehicle to command"):
        rt.vehicle.arm().result(1)
    with pytest.raises(ValueError, match="link"):
        rt.launch().result(1)


def test_a_recording_with_segments_replays_with_them(tmp_path, recording):
    # (this oracle flight's tracker had none: give its first lines segments, as a pattern's
    # tracker records them)
    import shutil

    import h5py

    from groundstation.recorder import segment_rows

    rec = read_recording(recording)
    first = rec.lines[rec.lines["t"] == rec.lines["t"][0]]
    th, rh = first["theta"].astype(float), first["rho"].astype(float)
    n, d = np.column_stack([np.cos(th), np.sin(th)]), np.column_stack([-np.sin(th), np.cos(th)])
    cx, cy = 172.5, 129.5  # the simulated camera's principal point
    foot = rh[:, None] * n + (cx, cy)
    seg = np.stack([foot - 30 * d, foot + 30 * d], axis=1)
    path = tmp_path / "with_segments.h5"
    shutil.copy(recording, path)
    with h5py.File(path, "a") as f:
        ds = f["flight/segments"]
        ds.resize((len(seg),))
        ds[:] = segment_rows(float(rec.lines["t"][0]), seg)
    dash = make_dashboard(load_config(), port=0, replay=str(path), speed=2.0)
    assert np.allclose(dash.runtime.tracker.segments_px, seg, atol=1e-3)


def test_a_plain_event_file_replays_and_picked_lines_are_tracked(tmp_path, recording):
    rec = read_recording(recording)
    plain = tmp_path / "events.npz"
    write_events(plain, rec.events[rec.events["t"] < 1_500_000], (346, 260))
    dash = make_dashboard(load_config(), port=0, replay=str(plain))
    rt = dash.runtime
    assert rt.tracker is None, "a plain file has no lines of its own"
    first = rec.lines[rec.lines["t"] == rec.lines["t"][0]]
    lines = [np.array([a, b]) for a, b in zip(first["theta"], first["rho"], strict=True)]
    assert rt.set_reference_from_picked(lines).result(2) == 4
    rt.start()
    try:
        time.sleep(1.0)
        out = rt.output
    finally:
        rt.stop()
    assert out is not None and out.tracked.sum() >= 3 and rt._rates.events_hz > 10_000


def test_replay_refuses_what_it_cannot_show(tmp_path):
    with pytest.raises(ValueError, match="missing.h5: cannot open: No such file"):
        make_dashboard(load_config(), port=0, replay=str(tmp_path / "missing.h5"))
    with pytest.raises(ValueError, match="speed"):
        make_dashboard(load_config(), port=0, replay=str(tmp_path / "x.npz"), speed=0.0)
