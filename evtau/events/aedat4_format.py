"""The AEDAT4 container (iniVation DV), parsed with every length checked before it is used.

A file is::

    "#!AER-DAT4.0\\r\\n"
    u32 n, then n bytes: the IOHeader flatbuffer (compression, the data table's byte offset,
                         an XML description of the streams: id, type EVTS/FRME/IMUS/TRIG, size)
    packets:  i32 stream id, u32 size, then size bytes: one size-prefixed flatbuffer carrying
              its type's 4-letter identifier, compressed as a whole (LZ4 frame or Zstandard)
              when the header says so
    the data table (a packet index) at the header's offset, or nothing (-1)

Nothing read from the file sizes an allocation or a loop before it is checked: a packet's size
against the bytes left in the file, a decompressed packet against ``max_packet_bytes``, a
flatbuffer offset or vector length against the buffer it points into. A corrupt file therefore
ends in :class:`Corrupt` (the caller names the file) in time proportional to its size, never in a
hang or an allocation larger than the file allows — issue 22 found dv-processing's decoder hanging
forever on 5 changed bytes.

The schemas read here (events, IMU, frames) are the ones iniVation's dv-processing writes; the
data table is not needed (packets are found by walking their headers) and is not trusted.
"""

from __future__ import annotations

import re
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from evtau.events.inflate import Inflated, inflate

__all__ = [
    "MAGIC",
    "Corrupt",
    "Header",
    "PacketRef",
    "decode_events",
    "decode_frame",
    "decode_imu",
    "read_header",
    "read_packet",
    "walk_packets",
]

MAGIC = b"#!AER-DAT4.0\r\n"

_COMPRESSION = {0: None, 1: "lz4", 2: "lz4", 3: "zstd", 4: "zstd"}
"""IOHeader's compression enum: NONE, LZ4, LZ4_HIGH, ZSTD, ZSTD_HIGH."""

MAX_HEADER_BYTES = 16 << 20
"""An IOHeader (XML of a few streams) is a few kB; a larger one is corrupt."""

MAX_PACKET_BYTES = 256 << 20
"""No packet, decompressed, is larger (a DV packet is kB to a few MB: one frame of a 1280×720
colour sensor is 3.7 MB). Bounds the memory a corrupt length or a decompression bomb can ask."""

MAX_RATIO = 4096
"""Nor does a packet above 4 MiB decompress to more than this many times its size (LZ4 cannot
pass 255; Zstandard compresses a uniform grey frame about 1000-fold)."""

EVENT_RECORD = np.dtype(
    {"names": ["t", "x", "y", "p"], "formats": ["<i8", "<i2", "<i2", "u1"], "itemsize": 16}
)
"""The ``Event`` struct of an EVTS packet: int64 µs, int16 x, int16 y, bool polarity, padded."""

_G = 9.81  # dv-processing's conversion of the stored g to m/s²

_FRAME_FORMATS = {0: (np.uint8, 1), 2: (np.uint16, 1), 16: (np.uint8, 3), 24: (np.uint8, 4)}
"""Frame ``format`` (OpenCV type codes): 8-bit grey, 16-bit grey, BGR, BGRA."""


class Corrupt(ValueError):
    """The bytes do not hold what the format says; ``where`` says where (a packet, a byte)."""

    def __init__(self, where: str, reason: str) -> None:
        self.where, self.reason = where, reason
        super().__init__(f"{where}: {reason}" if where else reason)


@dataclass(frozen=True)
class Stream:
    id: int
    type: str
    """EVTS, FRME, IMUS, TRIG, or another identifier (its packets are skipped)."""
    size: tuple[int, int] | None
    """(width, height) for events and frames, if the description gives it."""
    source: str


@dataclass(frozen=True)
class Header:
    compression: str | None
    """None, "lz4" or "zstd"."""
    data_table_at: int
    """Byte offset where the packets end (the data table), or -1."""
    streams: dict[int, Stream]
    packets_at: int
    """Byte offset of the first packet."""
    file_size: int


@dataclass(frozen=True)
class PacketRef:
    index: int
    offset: int
    """Byte offset of the packet's 8-byte header."""
    stream: int
    size: int
    """Bytes of payload (compressed) after the header."""

    @property
    def where(self) -> str:
        return f"packet {self.index} (byte {self.offset})"


# ---------------------------------------------------------------- bounded flatbuffer access
class _Flat:
    """Read-only access to one flatbuffer; every offset is checked against its length."""

    __slots__ = ("buf", "n", "where")

    def __init__(self, buf: bytes | memoryview, where: str) -> None:
        self.buf, self.n, self.where = buf, len(buf), where

    def _need(self, pos: int, size: int, what: str) -> None:
        if pos < 0 or size < 0 or pos + size > self.n:
            raise Corrupt(self.where, f"{what} at {pos} (+{size}) lies outside the {self.n} bytes")

    def u32(self, pos: int) -> int:
        self._need(pos, 4, "an offset")
        return struct.unpack_from("<I", self.buf, pos)[0]

    def root(self, identifier: bytes | None) -> int:
        """The root table's position (the buffer is not size-prefixed here)."""
        if identifier is not None:
            self._need(4, 4, "the identifier")
            if bytes(self.buf[4:8]) != identifier:
                found = bytes(self.buf[4:8]).decode("latin-1")
                raise Corrupt(self.where, f"expected a {identifier.decode()} buffer, got {found!r}")
        return self.u32(0)

    def fields(self, table: int) -> tuple[int, list[int]]:
        """(table, the field offsets in its vtable; 0 = absent)."""
        self._need(table, 4, "a table")
        vtable = table - struct.unpack_from("<i", self.buf, table)[0]
        self._need(vtable, 4, "a vtable")
        vt_size, table_size = struct.unpack_from("<HH", self.buf, vtable)
        if vt_size < 4 or vt_size % 2:
            raise Corrupt(self.where, f"a vtable of {vt_size} bytes")
        self._need(vtable, vt_size, "a vtable")
        self._need(table, table_size, "a table")
        offs = list(struct.unpack_from(f"<{(vt_size - 4) // 2}H", self.buf, vtable + 4))
        for o in offs:
            if o and o >= table_size:
                raise Corrupt(self.where, f"a field at +{o} beyond its table's {table_size} bytes")
        return table, offs

    def scalar(self, table: tuple[int, list[int]], i: int, fmt: str, default):
        pos, offs = table
        if i >= len(offs) or not offs[i]:
            return default
        return struct.unpack_from(fmt, self.buf, pos + offs[i])[0]

    def vector(self, table: tuple[int, list[int]], i: int, item_size: int) -> tuple[int, int]:
        """(start, length) of vector field ``i`` ((0, 0) if absent), checked to fit."""
        pos, offs = table
        if i >= len(offs) or not offs[i]:
            return 0, 0
        at = pos + offs[i]
        vec = at + self.u32(at)
        n = self.u32(vec)
        if n > (self.n - vec - 4) // max(item_size, 1):
            raise Corrupt(self.where, f"a vector of {n} items of {item_size} B at {vec} overruns")
        return vec + 4, n

    def string(self, table: tuple[int, list[int]], i: int) -> str:
        start, n = self.vector(table, i, 1)
        return bytes(self.buf[start : start + n]).decode("utf-8", errors="replace")


# ---------------------------------------------------------------- the file's structure
def read_header(f, file_size: int) -> Header:
    """The magic, the IOHeader and its stream description; ``f`` is positioned at 0."""
    magic = f.read(len(MAGIC))
    if magic != MAGIC:
        raise Corrupt("", "not an AEDAT4 file (no #!AER-DAT4.0 header)")
    raw = f.read(4)
    if len(raw) < 4:
        raise Corrupt("the header", "the file ends inside the header")
    n = struct.unpack("<I", raw)[0]
    left = file_size - len(MAGIC) - 4
    if n > min(left, MAX_HEADER_BYTES):
        raise Corrupt("the header", f"a header of {n} bytes (the file has {left} after its start)")
    fb = _Flat(f.read(n), "the header")
    table = fb.fields(fb.root(b"IOHE"))
    code = fb.scalar(table, 0, "<i", 0)
    if code not in _COMPRESSION:
        raise Corrupt("the header", f"unknown compression {code}")
    data_table_at = int(fb.scalar(table, 1, "<q", -1))
    packets_at = len(MAGIC) + 4 + n
    if not (data_table_at == -1 or packets_at <= data_table_at <= file_size):
        raise Corrupt("the header", f"the data table's offset {data_table_at} is outside the file")
    return Header(
        _COMPRESSION[code],
        data_table_at,
        _streams(fb.string(table, 2)),
        packets_at,
        file_size,
    )


def _streams(xml: str) -> dict[int, Stream]:
    """The streams of the description (``<node name="outInfo">``, one child node per id)."""
    try:
        root = ET.fromstring(xml.strip().rstrip("\x00"))
    except ET.ParseError as exc:
        raise Corrupt("the header's description", f"not XML: {exc}") from None
    out_info = next((n for n in root.iter("node") if n.get("name") == "outInfo"), None)
    if out_info is None:
        raise Corrupt("the header's description", "no outInfo node (no streams)")
    streams: dict[int, Stream] = {}
    for node in out_info.findall("node"):
        if not re.fullmatch(r"\d{1,9}", node.get("name", "")):
            raise Corrupt("the header's description", f"stream id {node.get('name')!r}")
        attrs = {a.get("key"): (a.text or "").strip() for a in node.iter("attr")}
        size = None
        w, h = attrs.get("sizeX", ""), attrs.get("sizeY", "")
        if w.isdigit() and h.isdigit() and 0 < int(w) <= 65535 and 0 < int(h) <= 65535:
            size = (int(w), int(h))
        sid = int(node.get("name"))
        streams[sid] = Stream(sid, attrs.get("typeIdentifier", ""), size, attrs.get("source", ""))
    if not streams:
        raise Corrupt("the header's description", "no streams")
    return streams


def walk_packets(f, header: Header):
    """Yield a :class:`PacketRef` per packet, reading only their 8-byte headers; a header
    whose size runs past the end (or the data table) raises :class:`Corrupt` when reached."""
    end = header.data_table_at if header.data_table_at >= 0 else header.file_size
    pos, index = header.packets_at, 0
    while pos < end:
        f.seek(pos)
        raw = f.read(8)
        ref = PacketRef(index, pos, -1, 0)
        if len(raw) < 8 or pos + 8 > end:
            raise Corrupt(ref.where, "the file ends inside a packet's header")
        stream, size = struct.unpack("<iI", raw)
        ref = PacketRef(index, pos, stream, size)
        if stream not in header.streams:
            raise Corrupt(ref.where, f"stream id {stream} is not in the header's description")
        if size > end - pos - 8:
            raise Corrupt(ref.where, f"its size {size} runs past the end ({end - pos - 8} left)")
        yield ref
        pos += 8 + size
        index += 1


def read_packet(f, header: Header, ref: PacketRef, identifier: bytes) -> _Flat:
    """The packet's flatbuffer, decompressed (bounded) and checked to carry ``identifier``."""
    f.seek(ref.offset + 8)
    data = f.read(ref.size)
    if len(data) != ref.size:
        raise Corrupt(ref.where, "the file ends inside the packet")
    data = _decompress(data, header.compression, ref.where)
    if len(data) < 12:
        raise Corrupt(ref.where, f"a packet of {len(data)} bytes")
    size = struct.unpack_from("<I", data, 0)[0]
    if size > len(data) - 4:
        raise Corrupt(ref.where, f"its flatbuffer says {size} bytes, {len(data) - 4} are there")
    fb = _Flat(memoryview(data)[4 : 4 + size], ref.where)
    fb.root(identifier)  # checks the identifier
    return fb


def _decompress(data: bytes, compression: str | None, where: str) -> bytes:
    """The packet's bytes, inflated up to the bound (``MAX_PACKET_BYTES``, ``MAX_RATIO``)."""
    if compression is None:
        return data
    limit = min(MAX_PACKET_BYTES, max(4 << 20, MAX_RATIO * len(data)))
    try:
        return inflate(data, compression, limit)
    except Inflated as exc:
        raise Corrupt(where, exc.reason) from None


# ---------------------------------------------------------------- payloads
def decode_events(fb: _Flat) -> np.ndarray:
    """The EVTS packet's events as EVENT_RECORD (a view of the packet's bytes)."""
    table = fb.fields(fb.root(None))
    start, n = fb.vector(table, 0, EVENT_RECORD.itemsize)
    return np.frombuffer(fb.buf, EVENT_RECORD, count=n, offset=start)


def decode_imu(fb: _Flat) -> list[tuple[float, ...]]:
    """Rows (t µs, acc m/s² ×3, gyro rad/s ×3) of an IMUS packet (stored in g and °/s)."""
    packet = fb.fields(fb.root(None))
    start, n = fb.vector(packet, 0, 4)
    rows = []
    for k in range(n):
        at = start + 4 * k
        t = fb.fields(at + fb.u32(at))
        acc = [fb.scalar(t, i, "<f", 0.0) * _G for i in (2, 3, 4)]
        gyro = [np.radians(fb.scalar(t, i, "<f", 0.0)) for i in (5, 6, 7)]
        rows.append((fb.scalar(t, 0, "<q", 0), *acc, *gyro))
    return rows


def decode_frame(fb: _Flat) -> tuple[int, np.ndarray]:
    """(t µs, image) of a FRME packet: (H, W) grey or (H, W, C) BGR(A), uint8 or uint16; t is
    the start of the exposure."""
    table = fb.fields(fb.root(None))
    fmt = fb.scalar(table, 5, "<b", 0)
    if fmt not in _FRAME_FORMATS:
        raise Corrupt(fb.where, f"unknown frame format {fmt}")
    dtype, channels = _FRAME_FORMATS[fmt]
    w, h = fb.scalar(table, 6, "<h", 0), fb.scalar(table, 7, "<h", 0)
    if w <= 0 or h <= 0:
        raise Corrupt(fb.where, f"a frame of {w}×{h} pixels")
    start, n = fb.vector(table, 10, 1)
    need = w * h * channels * np.dtype(dtype).itemsize
    if n != need:
        raise Corrupt(fb.where, f"a {w}×{h} frame with {n} bytes of pixels (needs {need})")
    img = np.frombuffer(fb.buf, dtype, count=need // np.dtype(dtype).itemsize, offset=start)
    shape = (h, w) if channels == 1 else (h, w, channels)
    # the start of the exposure, as dv-processing's Frame.timestamp gives it (else the packet's)
    t = fb.scalar(table, 3, "<q", 0) or fb.scalar(table, 0, "<q", 0)
    return int(t), img.reshape(shape).copy()
