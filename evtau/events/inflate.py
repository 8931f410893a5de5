"""Bounded decompression for the readers: a compressed block is inflated a MiB at a time and
refused once it passes a limit the caller derives from the file, so a corrupt stream or a
decompression bomb allocates no more than that (issue 22)."""

from __future__ import annotations

import bz2

import lz4.frame
import zstandard

__all__ = ["Inflated", "inflate"]

_PIECE = 1 << 20


class Inflated(ValueError):
    """The block is damaged, truncated or larger than its limit (``reason`` says which)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def inflate(data: bytes, codec: str, limit: int) -> bytes:
    """``data`` (one LZ4 frame, one Zstandard frame or one bzip2 stream) inflated, at most
    ``limit`` bytes; :class:`Inflated` otherwise."""
    out = bytearray()
    try:
        if codec in ("lz4", "bz2"):
            d = lz4.frame.LZ4FrameDecompressor() if codec == "lz4" else bz2.BZ2Decompressor()
            piece = d.decompress(data, max_length=_PIECE)
            while True:
                out += piece
                if d.eof or len(out) > limit or d.needs_input:
                    break
                piece = d.decompress(b"", max_length=_PIECE)
        elif codec == "zstd":  # fed 1 KiB at a time: at most ~32 MB out per KiB in (RLE blocks)
            d = zstandard.ZstdDecompressor().decompressobj()
            for i in range(0, len(data), 1024):
                out += d.decompress(data[i : i + 1024])
                if d.eof or len(out) > limit:
                    break
        else:
            raise Inflated(f"unknown compression {codec!r}")
    except (OSError, RuntimeError, ValueError, EOFError, zstandard.ZstdError) as exc:
        if isinstance(exc, Inflated):
            raise
        raise Inflated(f"not a valid {codec} stream: {exc}") from None
    if len(out) > limit:
        raise Inflated(f"it inflates to more than {limit} bytes ({len(data)} stored)")
    if not d.eof:
        raise Inflated(f"its {codec} stream is truncated")
    return bytes(out)
