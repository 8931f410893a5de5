"""The flight recorder: everything of a run on disk, the loop never waiting, losses never silent."""

import time

import numpy as np
import pytest

from evtau.config import load_config
from evtau.events import open_source
from evtau.events.dtype import make_events
from groundstation.headless import ManeuverSpec, fly
from groundstation.recorder import (
    GAP_DTYPE,
    LINE_DTYPE,
    STEP_DTYPE,
    Recorder,
    read_recording,
    step_row,
)
from groundstation.vehicles.base import VehicleState
from groundstation.vehicles.sim import SimWorld


def test_a_recorded_maneuver_holds_its_events_steps_lines_gaps_and_messages(tmp_path):
    # the perfect state: the recorded positions are then the true ones (else the estimate's)
    cfg = load_config(
        overrides=["guidance.Tg_s=3.0", "guidance.settle_s=0.5", "sim.estimate.enabled=false"]
    )
    world = SimWorld(cfg)
    seen = []
    read = world.read

    def counting_read(t):
        ev = read(t)
        seen.append(ev.copy())
        return ev

    world.read = counting_read
    path = tmp_path / "flight.h5"
    out = fly(cfg, ManeuverSpec(), world=world, oracle=True, record=str(path))
    assert out["state"] == "done"
    rec = read_recording(path)
    # every event the loop read, in order, and readable by evtau's own reader (replayable)
    ev = np.concatenate(seen)
    assert len(rec.events) == len(ev) > 10_000
    assert np.array_equal(rec.events, ev)
    with open_source(path) as src:
        assert src.sensor_size == (346, 260) and sum(len(p) for p in src) == len(ev)
    # one step per loop iteration; the maneuver's states in order
    steps = rec.steps
    assert len(steps) == len(seen)
    assert np.all(np.diff(steps["t"]) > 0)
    names = [rec.attrs["maneuver_states"][i] for i in steps["state"]]
    order = [n for i, n in enumerate(names) if i == 0 or n != names[i - 1]]
    assert order[-3:] == ["running", "settling", "done"]
    running = steps[np.array(names) == "running"]
    assert np.abs(running["command"][:, 2]).max() > 0.3, "the descent commands are recorded"
    # the vehicle came down 1.5 m and the record shows it
    z = steps["position_ned"][:, 2]
    assert z[0] == pytest.approx(-2.5, abs=0.05) and z[-1] - z[0] > 1.2
    # lines of the tracker output, 4 per output
    assert set(np.unique(rec.lines["line"])) == {0, 1, 2, 3}
    # gaps of every command; the main gap closes
    g = rec.gaps
    assert len(g) >= 8 * 0.9 * 3.0 / 0.002
    rho0 = g[(g["index"] == 1)]
    assert abs(rho0["gap"][-1]) < 0.2 * abs(rho0["gap"][0])
    texts = [t for _, t in rec.messages]
    assert any("maneuver launched" in t for t in texts)
    assert any("maneuver done" in t for t in texts)
    assert '"Tg_s": 3.0' in rec.attrs["config"]
    # evtau track replays it from the recording's own first lines, and lands where the loop did
    from evtau.geometry.lines import closest_representation
    from evtau.tracking.cli import run_file

    last = rec.lines[rec.lines["t"] == rec.lines["t"][-1]]
    live = np.column_stack([last["theta"], last["rho"]])
    replay = closest_representation(np.array(run_file(str(path), None)["final_lines_px"]), live)
    assert np.abs(replay[:, 1] - live[:, 1]).max() < 1.0
    assert np.degrees(np.abs(replay[:, 0] - live[:, 0])).max() < 0.5


def packets(n, size=10_000):
    rng = np.random.default_rng(0)
    for i in range(n):
        t = np.arange(i * size, (i + 1) * size)
        yield make_events(t, rng.integers(0, 346, size), rng.integers(0, 260, size), t % 2)


def test_a_slow_disk_never_blocks_the_loop_and_what_it_drops_is_counted(tmp_path, monkeypatch):
    rec = Recorder(tmp_path / "slow.h5", (346, 260), max_pending_events=50_000, flush_s=0.05)
    real = rec._write

    def slow(batch):
        time.sleep(0.5)
        real(batch)

    monkeypatch.setattr(rec, "_write", slow)
    worst = 0.0
    for p in packets(30):
        t0 = time.perf_counter()
        rec.add_events(p)
        rec.add_step(step_row(float(p["t"][0]), VehicleState(), np.zeros(4), "idle", np.nan))
        worst = max(worst, time.perf_counter() - t0)
    assert worst < 0.02, f"an add took {worst * 1e3:.1f} ms"
    assert rec.dropped_events > 0 and "DROPPED" in rec.status
    rec.close()
    back = read_recording(tmp_path / "slow.h5")
    assert len(back.events) + rec.dropped_events == 300_000
    assert len(back.steps) == 30, "steps are never dropped"


def test_a_write_error_stops_the_recording_says_why_and_keeps_what_was_written(tmp_path):
    errors = []
    rec = Recorder(tmp_path / "full.h5", (346, 260), flush_s=0.05, on_error=errors.append)
    gen = packets(4)
    rec.add_events(next(gen))
    deadline = time.monotonic() + 5
    while rec.events_written == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rec.events_written == 10_000

    def disk_full(batch):
        raise OSError(28, "No space left on device")

    rec._write = disk_full
    rec.add_events(next(gen))
    while not errors and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(errors) == 1 and "No space left" in errors[0] and "full.h5" in errors[0]
    rec.add_events(next(gen))  # ignored now, no second report
    rec.close()
    assert len(errors) == 1 and "STOPPED" in rec.status
    assert len(read_recording(tmp_path / "full.h5").events) == 10_000


def test_bad_recording_paths_are_refused_naming_them(tmp_path):
    (tmp_path / "taken.h5").write_bytes(b"")
    with pytest.raises(ValueError, match="taken.h5.*exists"):
        Recorder(tmp_path / "taken.h5", (346, 260))
    with pytest.raises(ValueError, match=r"\.h5 or \.hdf5.*flight\.txt"):
        Recorder(tmp_path / "flight.txt", (346, 260))
    (tmp_path / "afile").write_bytes(b"")
    with pytest.raises(ValueError, match="cannot create the folder"):
        Recorder(tmp_path / "afile" / "x.h5", (346, 260))


def test_a_recording_keeps_the_segments_its_tracker_votes_along(tmp_path):
    # a pattern reference gives the tracker its strokes' segments; the recording keeps them, so
    # `evtau track FILE.h5` (and the dashboard's replay) tracks as the loop did
    from evtau.geometry.lines import closest_representation
    from evtau.tracking.cli import recorded_segments, run_file
    from groundstation.runtime import Runtime

    cfg = load_config(overrides=["sim.estimate.enabled=false"])  # projected through the truth
    world = SimWorld(cfg)
    rt = Runtime(cfg, world, world, paced=False)
    seg_m = world.pattern.tracked_segments_m
    rt.set_reference(seg_m, np.tile([0.0, 0.0, 1.0, 0.0], (len(seg_m), 1))).result()
    path = tmp_path / "hover.h5"
    t = 0.0
    for k in range(300):  # the recording starts mid-flight: the pattern has moved since
        if k == 150:
            rt.start_recording(str(path)).result()
            want = rt.tracker.current_segments_px
        t += rt.packet_s
        rt.step(t)
    live = rt.output.lines_px
    rt.stop_recording(wait=True).result()
    rec = read_recording(path)
    assert np.isfinite(want).all() and len(rec.segments) == len(want)
    assert np.abs(want - rt.tracker.segments_px).max() > 0.3, "the pattern moved"
    assert np.allclose(rec.segments["endpoints"], want, atol=1e-3)
    assert np.allclose(recorded_segments(str(path), len(want)), want, atol=1e-3)
    res = run_file(str(path), None)
    assert res["segments"] == len(want) and "note" not in res
    replayed = closest_representation(np.array(res["final_lines_px"]), live)
    assert np.abs(replayed[:, 1] - live[:, 1]).max() < 1.0
    # the same file with other segments given: checked against the recorded lines
    bad = ";".join(["10,10,20,20"] * len(want))
    with pytest.raises(ValueError, match=r"segments_px\[0\]: an endpoint is .* px from line 0"):
        run_file(str(path), None, segments_text=bad)


def test_a_recording_holds_the_truth_beside_the_estimate_the_station_flew(tmp_path):
    """The steps keep the vehicle's truth where it has one (the simulator; PX4 SITL's SIH) beside
    the estimate: a flight's figures can be checked against the truth afterwards (issue 17's
    PX4 aborts were diagnosed from recordings that lacked it)."""
    from groundstation.runtime import Runtime

    cfg = load_config()  # the default PX4-like estimate: off the truth by centimetres
    world = SimWorld(cfg)
    rt = Runtime(cfg, world, world, paced=False)
    path = tmp_path / "hover.h5"
    rt.start_recording(str(path)).result(10)
    t = 0.0
    for i in range(750):
        t += rt.packet_s
        rt.step(t)
        if i == 100:  # track the pad: the biases are measured in its lines from then on
            seg = world.pattern.tracked_segments_m
            planes = np.tile([0.0, 0.0, 1.0, 0.0], (len(seg), 1))
            rt.set_reference(seg, planes, stroke_width_m=world.pattern.tracked_width_m).result()
    truth = world.true_state()
    biases = rt.velocity_bias.value.copy(), rt.tilt_bias.value.copy()
    rt.stop_recording(wait=True).result(10)
    steps = read_recording(path).steps
    last = steps[-1]
    # and the biases the station measured in the lines and flew out, as they were then
    np.testing.assert_allclose(last["velocity_bias"], biases[0], atol=1e-6)
    np.testing.assert_allclose(last["tilt_bias"], biases[1], atol=1e-6)
    assert np.abs(biases[0]).max() > 1e-3, biases  # measured, not the zero of no lines
    np.testing.assert_allclose(last["true_position_ned"], truth.position_ned_m, atol=1e-5)
    np.testing.assert_allclose(
        last["true_attitude"], (truth.roll, truth.pitch, truth.yaw), atol=1e-5
    )
    # the flown columns are the estimate's, a few centimetres from the truth
    err = np.linalg.norm(steps["position_ned"] - steps["true_position_ned"], axis=1)
    assert 1e-3 < np.median(err) < 0.5, np.median(err)


def test_a_recording_made_before_the_truth_was_kept_reads_with_the_truth_unknown(tmp_path):
    import h5py

    path = tmp_path / "old.h5"
    old = np.dtype([(n, STEP_DTYPE.fields[n][0]) for n in STEP_DTYPE.names[:7]])
    with h5py.File(path, "w") as f:
        for name in ("t", "x", "y", "p"):
            f[name] = np.zeros(0, dtype="<i8" if name == "t" else "<u2")
        g = f.create_group("flight")
        g["steps"] = np.zeros(3, dtype=old)
        for name, dt in (
            ("lines", LINE_DTYPE),
            ("gaps", GAP_DTYPE),
            ("messages", np.dtype([("wall_time", "<f8"), ("text", h5py.string_dtype())])),
        ):
            g.create_dataset(name, data=np.zeros(0, dtype=dt))
    steps = read_recording(path).steps
    assert steps.dtype == STEP_DTYPE and len(steps) == 3
    assert np.isnan(steps["true_position_ned"]).all() and not np.isnan(steps["position_ned"]).any()
    assert np.isnan(steps["velocity_bias"]).all()
