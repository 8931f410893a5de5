"""The record chain of a ROS 1 bag, checked before rosbags reads it (issue 22).

rosbags reads a record's length and then that many bytes: a corrupt length in a 19 kB bag had it
allocate 540 MB before failing, and a compressed chunk is inflated whole. This walk reads only the
records' headers (ROS bag format 2.0)::

    "#ROSBAG V2.0\\n", then records: u32 header length, header fields (u32 length, "name=value"),
    u32 data length, data

and checks, before rosbags is let near the file: every length fits in the file; the bag header's
``index_pos`` and every chunk info's ``chunk_pos`` point at a record of the chain; a compressed
chunk inflates (streamed, bounded) to exactly the ``size`` its header gives, at most
:data:`MAX_CHUNK_BYTES` and :data:`MAX_RATIO` times its stored size. Records inside a chunk are read
by rosbags from memory, where a length cannot allocate more than the chunk holds.

Cost: one seek per record and, for compressed bags, one extra inflation of each chunk.
"""

from __future__ import annotations

import struct

from evtau.events.errors import EventFileError
from evtau.events.inflate import Inflated, inflate

__all__ = ["MAX_CHUNK_BYTES", "MAX_RATIO", "check_ros1_bag"]

MAGIC = b"#ROSBAG V2.0\n"
MAX_CHUNK_BYTES = 512 << 20
"""No chunk inflates to more (rosbag's default chunk is 768 kB)."""
MAX_RATIO = 4096
"""Nor, above 4 MiB, to more than this many times its stored size."""
_BAG_HEADER, _CHUNK, _CHUNK_INFO = 0x03, 0x05, 0x06


def _fields(header: bytes, path: str, where: str) -> dict[bytes, bytes]:
    out, pos = {}, 0
    while pos < len(header):
        if pos + 4 > len(header):
            raise EventFileError(path, where, "a header field's length is cut off")
        n = struct.unpack_from("<I", header, pos)[0]
        pos += 4
        if n > len(header) - pos:
            raise EventFileError(path, where, f"a header field of {n} bytes overruns its header")
        name, _, value = header[pos : pos + n].partition(b"=")
        out[name] = value
        pos += n
    return out


def _uint(fields: dict[bytes, bytes], name: bytes, size: int, path: str, where: str) -> int:
    value = fields.get(name)
    if value is None or len(value) != size:
        raise EventFileError(path, where, f"field {name.decode()} is missing or not {size} bytes")
    return int.from_bytes(value, "little")


def _inflated_size(data: bytes, compression: bytes, limit: int, path: str, where: str) -> int:
    """The chunk's inflated size, inflated a MiB at a time up to ``limit`` (then refused)."""
    try:
        return len(inflate(data, compression.decode("latin-1"), limit))
    except Inflated as exc:
        raise EventFileError(path, where, f"a chunk: {exc.reason}") from None


def check_ros1_bag(path: str, file_size: int) -> None:
    """Walk the record chain of the ROS 1 bag at ``path``; EventFileError at the first record
    whose lengths or offsets do not fit. A file without the V2.0 magic is left to rosbags."""
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            return
        pos, starts, index_pos, chunk_refs = len(MAGIC), set(), None, []
        while pos < file_size:
            where = f"record at byte {pos}"
            f.seek(pos)
            raw = f.read(4)
            left = file_size - pos - 4
            n = struct.unpack("<I", raw)[0] if len(raw) == 4 else -1
            if not 0 <= n <= left - 4:
                raise EventFileError(
                    path, where, f"a header of {n} bytes ({left} left in the file)"
                )
            fields = _fields(f.read(n), path, where)
            d = struct.unpack("<I", f.read(4))[0]
            if d > left - 4 - n:
                raise EventFileError(path, where, f"data of {d} bytes ({left - 4 - n} left)")
            op = fields.get(b"op", b"\0")[0]
            if op == _BAG_HEADER:
                index_pos = _uint(fields, b"index_pos", 8, path, where)
            elif op == _CHUNK_INFO:
                chunk_refs.append(_uint(fields, b"chunk_pos", 8, path, where))
            elif op == _CHUNK:
                size = _uint(fields, b"size", 4, path, where)
                compression = fields.get(b"compression", b"none")
                if compression == b"none":
                    if size != d:
                        raise EventFileError(path, where, f"a chunk of {d} bytes says {size}")
                else:
                    limit = min(MAX_CHUNK_BYTES, max(4 << 20, MAX_RATIO * d))
                    if (
                        size > limit
                        or _inflated_size(f.read(d), compression, limit, path, where) != size
                    ):
                        raise EventFileError(
                            path, where, f"a {compression.decode()} chunk that is not {size} bytes"
                        )
            starts.add(pos)
            pos += 8 + n + d
        if index_pos is not None and index_pos not in starts and index_pos != 0:
            raise EventFileError(path, "bag header", f"index_pos {index_pos} is not a record")
        for cp in chunk_refs:
            if cp not in starts:
                raise EventFileError(path, "chunk info", f"chunk_pos {cp} is not a record")
