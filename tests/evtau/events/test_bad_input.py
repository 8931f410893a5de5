"""Bad input: one exception type (EventFileError) naming the file and the position (the fuzzing
of every reader is in test_fuzz_readers.py)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from conftest import SENSOR, random_events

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


# -- AEDAT4: evtau's own parser, every length checked (issue 22) ----------------------------------
def _aedat4(path, n=4000, packets=4, compression="LZ4"):
    dv = pytest.importorskip("dv_processing", reason="the files are dv-processing's")
    cfg = dv.io.MonoCameraWriter.EventOnlyConfig("DAVIS346_t", SENSOR)
    cfg.compression = getattr(dv.CompressionType, compression)
    w = dv.io.MonoCameraWriter(str(path), cfg)
    ev = random_events(n, seed=12)
    for part in np.array_split(ev, packets):
        store = dv.EventStore()
        for e in part:
            store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
        w.writeEvents(store)
    del w
    return ev


def _packet_offsets(data: bytes) -> list[int]:
    from evtau.events import aedat4_format as fmt

    n = int.from_bytes(data[len(fmt.MAGIC) : len(fmt.MAGIC) + 4], "little")
    pos, out = len(fmt.MAGIC) + 4 + n, []
    for _ in range(4):  # the four event packets (the data table follows)
        out.append(pos)
        pos += 8 + int.from_bytes(data[pos + 4 : pos + 8], "little")
    return out


def _without_data_table(data: bytes) -> bytes:
    """The file with its header's data table offset set to -1 (packets run to the end)."""
    import struct

    from evtau.events import aedat4_format as fmt

    at = len(fmt.MAGIC) + 4
    n = int.from_bytes(data[at - 4 : at], "little")
    fb = fmt._Flat(data[at : at + n], "header")
    pos, offs = fb.fields(fb.root(b"IOHE"))
    out = bytearray(data)
    out[at + pos + offs[1] : at + pos + offs[1] + 8] = struct.pack("<q", -1)
    return bytes(out)


def test_aedat4_packet_size_past_the_end_is_named_and_what_came_before_is_read(tmp_path):
    ev = _aedat4(tmp_path / "a.aedat4")
    data = bytearray((tmp_path / "a.aedat4").read_bytes())
    third = _packet_offsets(bytes(data))[2]
    data[third + 4 : third + 8] = (0xFFFFFFF0).to_bytes(4, "little")  # a corrupt size
    (tmp_path / "a.aedat4").write_bytes(bytes(data))
    got = []
    with pytest.raises(EventFileError, match=rf"a\.aedat4, packet 2 \(byte {third}\): its size"):
        for pk in open_source(tmp_path / "a.aedat4"):
            got.append(pk)
    np.testing.assert_array_equal(np.concatenate(got), ev[: 2 * len(ev) // 4])  # none lost


@pytest.mark.parametrize("compression", ["LZ4", "ZSTD"])
def test_aedat4_damaged_compressed_packet_is_refused(tmp_path, compression):
    _aedat4(tmp_path / "c.aedat4", compression=compression)
    data = bytearray((tmp_path / "c.aedat4").read_bytes())
    first = _packet_offsets(bytes(data))[0]
    for k in range(40, 60):  # garble the middle of the compressed stream
        data[first + 8 + k] ^= 0x5A
    (tmp_path / "c.aedat4").write_bytes(bytes(data))
    with pytest.raises(EventFileError, match=rf"c\.aedat4, (packet 0 \(byte {first}\)|event)"):
        list(open_source(tmp_path / "c.aedat4"))


def test_aedat4_decompression_bomb_is_refused_within_its_bound(tmp_path):
    """A packet whose few kB inflate to gigabytes stops at the bound, having allocated no more."""
    import lz4.frame

    from evtau.events import aedat4_format as fmt

    _aedat4(tmp_path / "b.aedat4", packets=1)
    data = _without_data_table((tmp_path / "b.aedat4").read_bytes())
    first = _packet_offsets(data)[0]
    bomb = lz4.frame.compress(b"\0" * (1 << 30))  # 1 GiB of zeros in ~4 MB
    out = data[: first + 4] + len(bomb).to_bytes(4, "little") + bomb  # the last packet
    (tmp_path / "b.aedat4").write_bytes(out)
    tracemalloc.start()
    with pytest.raises(EventFileError, match=r"b\.aedat4, packet 0 .* inflates to more than"):
        list(open_source(tmp_path / "b.aedat4"))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 2 * fmt.MAX_PACKET_BYTES, peak


def test_aedat4_header_lengths_are_checked(tmp_path):
    _aedat4(tmp_path / "h.aedat4")
    data = bytearray((tmp_path / "h.aedat4").read_bytes())
    data[14:18] = (2**31).to_bytes(4, "little")
    (tmp_path / "h.aedat4").write_bytes(bytes(data))
    with pytest.raises(EventFileError, match=r"h\.aedat4, the header: a header of 2147483648"):
        open_source(tmp_path / "h.aedat4")
    (tmp_path / "n.aedat4").write_bytes(b"#!AER-DAT4.0\r\n")
    with pytest.raises(EventFileError, match=r"n\.aedat4, the header: the file ends inside"):
        open_source(tmp_path / "n.aedat4")
