"""Every reader on small files written here; round trips for every writer/reader pair; seek."""

from __future__ import annotations

import json
import tracemalloc

import h5py
import numpy as np
import pytest
from conftest import SENSOR, random_events, write_rpg

from evtau.events import EVENT_DTYPE, EventFileError, open_source, write_events
from evtau.events.hdf5 import Hdf5Source
from evtau.events.numpy_io import NpySource, NpzSource
from evtau.events.rpg import RpgSource


def read_all(source) -> np.ndarray:
    packets = list(source)
    for pk in packets:
        assert pk.dtype == EVENT_DTYPE and len(pk) > 0
    out = np.concatenate(packets)
    assert not (np.diff(out["t"]) < 0).any()
    return out


@pytest.mark.parametrize("name,kwargs", [("e.npz", {}), ("c.npz", {"compress": True}), ("e.h5", {}),
                                         ("g.h5", {"compression": "gzip"}), ("e.npy", {})])  # fmt: skip
def test_round_trip_writers(tmp_path, events, name, kwargs):
    path = tmp_path / name
    assert write_events(path, events, SENSOR, **kwargs) == len(events)
    with open_source(path, chunk_events=777) as s:
        assert s.sensor_size == SENSOR
        assert s.count == len(events)
        assert s.t_range_us == (events["t"][0], events["t"][-1])
        np.testing.assert_array_equal(read_all(s), events)
        # seek: the first event at or after t, and nothing before
        t = int(events["t"][3210])
        s.seek(t)
        tail = read_all(s)
        np.testing.assert_array_equal(tail, events[events["t"] >= t])


def test_convert_between_every_pair(tmp_path, events):
    src = tmp_path / "a.npz"
    write_events(src, events, SENSOR)
    for ext in ("h5", "npy", "npz"):
        out = tmp_path / f"b.{ext}"
        with open_source(src) as s:
            write_events(out, s)
        np.testing.assert_array_equal(read_all(open_source(out, sensor_size=SENSOR)), events)
        src = out


def test_rpg_folder_with_metadata(tmp_path, events):
    write_rpg(tmp_path / "seq", events)
    s = open_source(tmp_path / "seq", sensor_size=SENSOR, chunk_events=300)
    assert isinstance(s, RpgSource)
    np.testing.assert_array_equal(read_all(s), events)
    assert s.calibration.fx == pytest.approx(199.1) and s.calibration.distortion[
        0
    ] == pytest.approx(-0.37)
    assert s.imu["t"].tolist() == [1000100, 1000200] and s.imu["acc"][1, 2] == pytest.approx(9.7)
    assert s.groundtruth["q"][0, 3] == 1.0
    assert (
        len(s.frames) == 1 and s.frames[0].t_us == 1000050 and s.frames[0].image.shape == (260, 346)
    )
    assert s.t_range_us == (events["t"][0], events["t"][-1])
    t = int(events["t"][4000])
    s.seek(t)
    np.testing.assert_array_equal(read_all(s), events[events["t"] >= t])


def test_rpg_default_sensor_is_davis240(tmp_path):
    ev = random_events(100, sensor=(240, 180))
    s = RpgSource(write_rpg(tmp_path, ev, extras=False))
    assert s.sensor_size == (240, 180)
    np.testing.assert_array_equal(read_all(s), ev)


def test_dsec_layout(tmp_path, events):
    t_offset = 50_000_000
    rel = events["t"] - t_offset + 60_000_000  # DSEC stores t relative to t_offset
    with h5py.File(tmp_path / "dsec.h5", "w") as f:
        g = f.create_group("events")
        g["t"], g["x"], g["y"], g["p"] = (
            rel.astype(np.uint32),
            events["x"],
            events["y"],
            events["p"].astype(np.uint8),
        )
        f["t_offset"] = np.int64(t_offset)
        ms = np.arange(0, rel[-1] // 1000 + 1) * 1000
        f["ms_to_idx"] = np.searchsorted(rel, ms).astype(np.uint64)
    s = open_source(tmp_path / "dsec.h5", sensor_size=SENSOR)
    assert s.layout == "dsec"
    want = events.copy()
    want["t"] = rel.astype(np.int64) + t_offset
    np.testing.assert_array_equal(read_all(s), want)
    t = int(want["t"][2500])
    s.seek(t)
    np.testing.assert_array_equal(read_all(s), want[want["t"] >= t])
    assert Hdf5Source(tmp_path / "dsec.h5").sensor_size == (640, 480)


def test_plain_hdf5_aliases_and_float_seconds(tmp_path, events):
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f["ts"] = events["t"] / 1e6
        f["xs"], f["ys"], f["polarity"] = events["x"], events["y"], events["p"].astype(bool)
    np.testing.assert_array_equal(
        read_all(Hdf5Source(tmp_path / "p.h5", sensor_size=SENSOR)), events
    )


def test_npy_structured_alias_fields_and_n_by_4(tmp_path, events):
    alt = np.zeros(
        len(events), [("timestamp", "<i8"), ("x", "<i2"), ("y", "<i2"), ("polarity", "i1")]
    )
    alt["timestamp"], alt["x"], alt["y"] = events["t"], events["x"], events["y"]
    alt["polarity"] = np.where(events["p"] == 1, 1, -1)  # ±1 encoding
    np.save(tmp_path / "a.npy", alt)
    np.testing.assert_array_equal(
        read_all(NpySource(tmp_path / "a.npy", sensor_size=SENSOR)), events
    )
    cols = np.column_stack([events["t"] / 1e6, events["x"], events["y"], events["p"]])
    np.save(tmp_path / "b.npy", cols)
    np.testing.assert_array_equal(
        read_all(NpySource(tmp_path / "b.npy", sensor_size=SENSOR)), events
    )
    # no metadata: the sensor size is inferred from the largest pixel
    assert NpySource(tmp_path / "a.npy").sensor_size == (
        events["x"].max() + 1,
        events["y"].max() + 1,
    )


def test_npz_from_numpy_savez(tmp_path, events):
    np.savez(
        tmp_path / "s.npz", t=events["t"], x=events["x"], y=events["y"], p=events["p"].astype(bool)
    )
    np.testing.assert_array_equal(
        read_all(NpzSource(tmp_path / "s.npz", sensor_size=SENSOR)), events
    )


@pytest.mark.parametrize("compression", ["LZ4", "ZSTD", "NONE"])
def test_aedat4_via_dv_processing_writer(tmp_path, events, compression):
    """evtau's own AEDAT4 reader on files dv-processing wrote, with each compression."""
    dv = pytest.importorskip("dv_processing", reason="the files are dv-processing's")
    path = str(tmp_path / "r.aedat4")
    cfg = dv.io.MonoCameraWriter.DAVISConfig("DAVIS346_test", SENSOR)
    cfg.compression = getattr(dv.CompressionType, compression)
    w = dv.io.MonoCameraWriter(path, cfg)
    store = dv.EventStore()
    for e in events:
        store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
    w.writeEvents(store)
    w.writeImu(dv.IMU(int(events["t"][10]), 25.0, 0.0, 0.0, 1.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    w.writeFrame(dv.Frame(int(events["t"][20]), np.full((SENSOR[1], SENSOR[0]), 5, np.uint8)))
    del w
    s = open_source(path, chunk_events=1000)
    assert s.sensor_size == SENSOR
    np.testing.assert_array_equal(read_all(s), events)
    assert s.t_range_us == (events["t"][0], events["t"][-1])
    assert s.imu["acc"][0, 2] == pytest.approx(9.81, abs=0.01)  # g → m/s²
    assert s.imu["gyro"][0, 0] == pytest.approx(np.pi / 2)  # deg/s → rad/s
    assert len(s.frames) == 1 and s.frames[0].image[0, 0] == 5
    t = int(events["t"][2500])
    s.seek(t)
    np.testing.assert_array_equal(read_all(s), events[events["t"] >= t])


def test_aedat4_reader_agrees_with_dv_processing(tmp_path):
    """Events, IMU and frames as dv-processing's own reader gives them, packet for packet."""
    dv = pytest.importorskip("dv_processing", reason="the reference is dv-processing")
    from evtau.events.aedat4 import Aedat4Source

    path = str(tmp_path / "d.aedat4")
    w = dv.io.MonoCameraWriter(path, dv.io.MonoCameraWriter.DAVISConfig("DAVIS346_x", SENSOR))
    rng = np.random.default_rng(2)
    ev = random_events(20_000, seed=8)
    for k, part in enumerate(np.array_split(ev, 7)):
        store = dv.EventStore()
        for e in part:
            store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
        w.writeEvents(store)
        acc, gyro = rng.normal(size=3), rng.normal(size=3) * 50
        w.writeImu(dv.IMU(int(part["t"][0]), 30.0, *acc, *gyro, 0.0, 0.0, 0.0))
        img = rng.integers(0, 256, (SENSOR[1], SENSOR[0])).astype(np.uint8)
        w.writeFrame(dv.Frame(int(part["t"][k % len(part)]), img))
    del w
    rec = dv.io.MonoCameraRecording(path)
    ref = []
    while (b := rec.getNextEventBatch()) is not None:
        ref.append(b.numpy())
    ref = np.concatenate(ref)
    rec = dv.io.MonoCameraRecording(path)
    imu_ref = []
    while (b := rec.getNextImuBatch()) is not None:
        imu_ref += [(m.timestamp, *m.getAccelerations(), *m.getAngularVelocities()) for m in b]
    imu_ref = np.array(imu_ref)
    rec = dv.io.MonoCameraRecording(path)
    frames_ref = []
    while (f := rec.getNextFrame()) is not None:
        frames_ref.append((f.timestamp, np.array(f.image)))
    s = Aedat4Source(path)
    got = read_all(s)
    assert s.camera_name == "DAVIS346_x" and s.sensor_size == SENSOR
    np.testing.assert_array_equal(got["t"], ref["timestamp"])
    np.testing.assert_array_equal(got["x"], ref["x"])
    np.testing.assert_array_equal(got["y"], ref["y"])
    np.testing.assert_array_equal(got["p"], ref["polarity"].astype(np.uint8))
    np.testing.assert_array_equal(s.imu["t"], imu_ref[:, 0].astype(np.int64))
    np.testing.assert_allclose(s.imu["acc"], imu_ref[:, 1:4], rtol=1e-5, atol=1e-5)  # float32
    np.testing.assert_allclose(s.imu["gyro"], imu_ref[:, 4:7], rtol=1e-5, atol=1e-6)
    assert [f.t_us for f in s.frames] == [t for t, _ in frames_ref]
    assert all(np.array_equal(f.image, im) for f, (_, im) in zip(s.frames, frames_ref, strict=True))


@pytest.mark.parametrize("ros2", [False, True], ids=["ros1", "ros2"])
def test_rosbag_via_rosbags_writer(tmp_path, events, ros2):
    pytest.importorskip("rosbags", reason="ROS bags need the optional rosbags package")
    from evtau.events.rosbag import RosbagSource, write_bag
    from evtau.events.source import IMU_DTYPE, Frame

    imu = np.zeros(3, IMU_DTYPE)
    imu["t"] = events["t"][:3]
    imu["acc"][:, 2] = 9.81
    path = tmp_path / ("b" if ros2 else "b.bag")
    frame = Frame(int(events["t"][5]), np.full((SENSOR[1], SENSOR[0]), 3, np.uint8))
    write_bag(path, np.array_split(events, 25), SENSOR, ros2=ros2, imu=imu, frames=[frame])
    s = open_source(path, chunk_events=64)
    assert isinstance(s, RosbagSource) and s.sensor_size == SENSOR
    np.testing.assert_array_equal(read_all(s), events)
    assert s.imu["acc"][:, 2].tolist() == [9.81] * 3
    assert s.frames[0].image[0, 0] == 3
    t = int(events["t"][2600])
    s.seek(t)
    np.testing.assert_array_equal(read_all(s), events[events["t"] >= t])


@pytest.mark.parametrize("ext", ["npy", "npz", "h5", "txt"])
def test_streaming_memory_is_bounded_by_the_chunk(tmp_path, ext):
    ev = random_events(400_000, seed=1)
    path = tmp_path / f"big.{ext}"
    if ext == "txt":
        write_rpg(tmp_path, ev, extras=False)
        path = tmp_path / "events.txt"
    else:
        write_events(path, ev, SENSOR)
    chunk = 4_000
    s = open_source(path, sensor_size=SENSOR, chunk_events=chunk, reorder_window_us=1000)
    n = 0
    tracemalloc.start()
    for pk in s:
        assert len(pk) <= chunk + s.reorder_max_events
        n += len(pk)
        del pk
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert n == len(ev)
    file_bytes = ev.nbytes  # 5.2 MB of events; a chunk is 52 kB
    # a few copies of a chunk (text parsing needs ~300 B per event of a block), never the file
    assert peak < 400 * chunk < file_bytes / 3, f"peak {peak} B for a {file_bytes} B file"


def test_cli_info_and_convert(tmp_path, events, capsys):
    from evtau.cli import main

    src = tmp_path / "a.h5"
    write_events(src, events, SENSOR)
    assert main(["info", str(src), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["count"] == len(events) and (info["width"], info["height"]) == SENSOR
    assert info["on_fraction"] == pytest.approx(events["p"].mean())
    assert info["duration_s"] == pytest.approx((events["t"][-1] - events["t"][0]) * 1e-6)
    assert main(["convert", str(src), str(tmp_path / "b.npz")]) == 0
    np.testing.assert_array_equal(read_all(open_source(tmp_path / "b.npz")), events)
    (tmp_path / "bad.txt").write_text("0.1 2 3\n")
    assert main(["info", str(tmp_path / "bad.txt")]) == 2
    err = capsys.readouterr().err
    assert "bad.txt, line 1" in err and "expected 4 columns" in err and "Traceback" not in err


def test_bench_io_json(capsys):
    from evtau.events.bench import main

    assert main(["--events", "20000", "--formats", "npy,npz,hdf5,rpg", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["throughput_mev_s"]) == {"npy", "npz", "hdf5", "rpg"}
    assert all(v > 0 for v in out["throughput_mev_s"].values()) and out["peak_rss_mb"] > 0


def test_bench_io_reads_aedat4_by_evtau_and_by_dv_processing_alike(capsys):
    """The same file, both decoders, the same checks: the same events, a measured ratio."""
    pytest.importorskip("dv_processing", reason="the comparison is with dv-processing")
    from evtau.events.bench import main

    assert main(["--events", "200000", "--formats", "aedat4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["events_by_format"] == {"aedat4": 200_000, "aedat4_dv": 200_000}
    assert out["aedat4_vs_dv"]["aedat4"] > 0


def test_davis_without_camera_is_one_clear_error():
    from evtau.events import CameraUnavailable

    with pytest.raises(CameraUnavailable) as exc:
        open_source("davis")
    assert "\n" not in str(exc.value) and "DAVIS" in str(exc.value)
    assert isinstance(exc.value, EventFileError)
