"""Bad input: one exception type (EventFileError) naming the file and the position; a fuzz test."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import SENSOR, random_events, write_rpg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evtau.events import EventFileError, open_source, write_events
from evtau.events.rpg import RpgSource


def lines_file(tmp_path, lines: list[str]) -> str:
    p = tmp_path / "events.txt"
    p.write_text("".join(line + "\n" for line in lines))
    return str(p)


GOOD = [f"1.{i:06d} {i % 300} {i % 200} {i % 2}" for i in range(50)]


@pytest.mark.parametrize(
    "line,where,reason",
    [
        ("1.000010 5 6", "line 11 (byte", "expected 4 columns, got 3"),
        ("1.000010 5 6 1 9", "line 11 (byte", "expected 4 columns, got 5"),
        ("1.000010 5 six 1", "line 11 (byte", "'six' is not a number"),
        ("1.000010 5 6 2", "line 11 (byte", "polarity 2.0 is not 0/1"),
        ("1.000010 400 6 1", "line 11 (byte", "pixel x=400.0 is outside the 346x260 sensor"),
        ("1.000010 -1 6 1", "line 11 (byte", "pixel x=-1.0 is outside"),
        ("1.000010 5.5 6 1", "line 11 (byte", "pixel x=5.5 is not an integer"),
        ("nan 5 6 1", "line 11 (byte", "is not a time"),
        ("1.000010 5 6 -1", "line 11 (byte", "polarity mixes 0 and -1"),
    ],
)
def test_bad_line_is_named(tmp_path, line, where, reason):
    lines = list(GOOD)
    lines[10] = line
    with pytest.raises(EventFileError) as exc:
        list(RpgSource(lines_file(tmp_path, lines), sensor_size=SENSOR, chunk_events=4))
    msg = str(exc.value)
    assert "events.txt" in msg and where in msg and reason in msg, msg


@pytest.mark.parametrize("encoding", ["01", "pm1", "bool"])
def test_polarity_encodings_are_normalised(tmp_path, encoding, events):
    p = {
        "01": events["p"],
        "pm1": np.where(events["p"] == 1, 1, -1),
        "bool": events["p"].astype(bool),
    }[encoding]
    np.savez(tmp_path / "e.npz", t=events["t"], x=events["x"], y=events["y"], p=p)
    got = np.concatenate(
        list(open_source(tmp_path / "e.npz", sensor_size=SENSOR, chunk_events=100))
    )
    np.testing.assert_array_equal(got["p"], events["p"])


def test_small_disorder_is_sorted_large_is_rejected(tmp_path, events):
    shuffled = events.copy()
    shuffled[100], shuffled[101] = events[101], events[100]  # a few µs out of order
    np.savez(tmp_path / "s.npz", **{k: shuffled[k] for k in "txyp"})
    got = np.concatenate(list(open_source(tmp_path / "s.npz", sensor_size=SENSOR, chunk_events=64)))
    np.testing.assert_array_equal(got["t"], events["t"])
    with pytest.raises(EventFileError, match=r"s\.npz, event 101: timestamp .* goes back"):
        list(open_source(tmp_path / "s.npz", sensor_size=SENSOR, reorder_window_us=0))
    far = events.copy()
    far["t"][3000] = far["t"][0]  # far back: beyond the 10 ms window
    np.savez(tmp_path / "f.npz", **{k: far[k] for k in "txyp"})
    with pytest.raises(
        EventFileError, match=r"f\.npz, event 3000: .* more than the 10000 µs reorder window"
    ):
        list(open_source(tmp_path / "f.npz", sensor_size=SENSOR, chunk_events=512))


def test_empty_and_truncated_files(tmp_path, events):
    for name in ("e.txt", "e.npy", "e.npz", "e.h5", "e.aedat4", "e.bag"):
        (tmp_path / name).write_bytes(b"")
        with pytest.raises(EventFileError, match=name.replace(".", r"\.")):
            open_source(tmp_path / name)
    write_events(tmp_path / "t.npy", events, SENSOR)
    data = (tmp_path / "t.npy").read_bytes()
    (tmp_path / "t.npy").write_bytes(data[: len(data) - 100])
    with pytest.raises(EventFileError, match=r"t\.npy, byte \d+: file is truncated"):
        open_source(tmp_path / "t.npy")
    with pytest.raises(EventFileError, match="missing p"):
        np.savez(tmp_path / "w.npz", t=events["t"], x=events["x"], y=events["y"])
        open_source(tmp_path / "w.npz")


def test_npz_claiming_an_unknown_zip_version_is_an_event_file_error(tmp_path, events):
    """Found by the fuzz test: zipfile raises NotImplementedError for a "version needed to
    extract" it does not know (here a corrupt byte of the central directory)."""
    write_events(tmp_path / "v.npz", events, SENSOR)
    data = bytearray((tmp_path / "v.npz").read_bytes())
    central = data.find(b"PK\x01\x02")
    data[central + 6 : central + 8] = (250).to_bytes(2, "little")  # version 25.0
    (tmp_path / "v.npz").write_bytes(bytes(data))
    with pytest.raises(EventFileError, match=r"v\.npz.*not a readable \.npz.*zip file version"):
        open_source(tmp_path / "v.npz")


# -- fuzz: mutate small valid files; only EventFileError (or success) may come out ------------------
def _valid_files(root):
    ev = random_events(300, seed=3)
    files = {
        "npz": root / "a.npz", "npzc": root / "c.npz", "h5": root / "a.h5", "npy": root / "a.npy",
    }  # fmt: skip
    write_events(files["npz"], ev, SENSOR)
    write_events(files["npzc"], ev, SENSOR, compress=True)
    write_events(files["h5"], ev, SENSOR)
    write_events(files["npy"], ev, SENSOR)
    files["txt"] = root / "rpg" / "events.txt"
    write_rpg(root / "rpg", ev, extras=False)
    try:
        import dv_processing as dv

        files["aedat4"] = root / "a.aedat4"
        w = dv.io.MonoCameraWriter(
            str(files["aedat4"]), dv.io.MonoCameraWriter.EventOnlyConfig("t", SENSOR)
        )
        store = dv.EventStore()
        for e in ev:
            store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
        w.writeEvents(store)
        del w
    except ImportError:
        pass
    try:
        from evtau.events.rosbag import write_bag

        files["bag"] = root / "a.bag"
        write_bag(files["bag"], np.array_split(ev, 3), SENSOR)
    except ImportError:
        pass
    return {k: v.read_bytes() for k, v in files.items()}, {k: v.suffix for k, v in files.items()}


@pytest.fixture(scope="module")
def valid_files(tmp_path_factory):
    return _valid_files(tmp_path_factory.mktemp("valid"))


def _mutate(data: bytes, draw, kinds=("flip", "truncate", "garble", "splice")) -> bytes:
    kind = draw(st.sampled_from(kinds))
    if kind == "truncate":
        return data[: draw(st.integers(0, len(data)))]
    b = bytearray(data)
    if kind == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(b)
    if kind == "garble":  # replace a stretch (a line, in text) with junk
        i = draw(st.integers(0, len(b) - 1))
        junk = draw(
            st.binary(min_size=1, max_size=40)
            | st.sampled_from([b"1 2 3", b"x y z w", b"-1 -1 -1 -1", b"\n\n", b"1e999 0 0 0"])
        )
        return bytes(b[:i] + junk + b[i + len(junk) :])
    i, j = sorted(draw(st.lists(st.integers(0, len(b)), min_size=2, max_size=2)))
    return bytes(b[:i] + b[j:] + b[i:j])  # move a block


@pytest.mark.parametrize("fmt", ["npz", "npzc", "h5", "npy", "txt", "aedat4", "bag"])
def test_fuzz_only_event_file_error_escapes(tmp_path, valid_files, fmt):
    originals, suffixes = valid_files
    if fmt not in originals:
        pytest.skip(f"{fmt}: decoder package not installed")

    @settings(
        max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), database=None
    )
    @given(st.data())
    def run(data):
        # dv-processing can hang on some flipped bytes inside a compressed packet (a decoder bug
        # we cannot interrupt in-process), so AEDAT4 is fuzzed with truncation only
        kinds = ("truncate",) if fmt == "aedat4" else ("flip", "truncate", "garble", "splice")
        mutated = _mutate(originals[fmt], data.draw, kinds)
        folder = tmp_path / "m"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        path = folder / ("events.txt" if fmt == "txt" else f"m{suffixes[fmt]}")
        path.write_bytes(mutated)
        try:
            with open_source(path, sensor_size=SENSOR, chunk_events=50) as s:
                for pk in s:
                    assert pk["x"].max() < SENSOR[0] and pk["y"].max() < SENSOR[1]
                    assert set(np.unique(pk["p"])) <= {0, 1}
                _ = s.t_range_us
        except EventFileError as exc:
            assert str(path) in str(exc)

    run()
