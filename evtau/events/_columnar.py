"""Shared machinery for binary layouts that store events as four columns (npy, npz, HDF5).

A column is anything with ``len()`` and ``[i:j]`` slicing: a numpy memmap, an h5py dataset, or a
:class:`StreamedColumn` (a compressed zip member read front to back). :class:`ColumnSource` reads
them in chunks, converts time to int64 µs and leaves the checks to :class:`StreamChecks`.
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib
from collections.abc import Callable, Iterator

import numpy as np

from evtau.events.errors import EventFileError
from evtau.events.source import Chunk, EventSource

__all__ = ["ALIASES", "ColumnSource", "FileColumn", "StreamedColumn", "pick_columns"]

#: Column names used by public datasets and tools, per field (first match wins).
ALIASES = {
    "t": ("t", "ts", "timestamp", "timestamps", "time", "times"),
    "x": ("x", "xs"),
    "y": ("y", "ys"),
    "p": ("p", "ps", "polarity", "polarities", "pol"),
}

# errors third-party decoders raise on corrupt data; turned into EventFileError at the boundary
DECODE_ERRORS = (
    OSError,
    ValueError,
    KeyError,
    RuntimeError,
    TypeError,
    EOFError,
    IndexError,
    zipfile.BadZipFile,
    zlib.error,
    struct.error,
)


def pick_columns(names, path: str, where: str) -> dict[str, str]:
    """Map t/x/y/p to the names present; EventFileError naming what is missing."""
    names = list(names)
    lower = {n.lower(): n for n in names}
    found, missing = {}, []
    for field, options in ALIASES.items():
        hit = next((lower[o] for o in options if o in lower), None)
        if hit is None:
            missing.append(field)
        else:
            found[field] = hit
    if missing:
        raise EventFileError(
            path,
            where,
            f"expected columns t, x, y, p (or {', '.join(ALIASES['t'][1:3])}/polarity), "
            f"got {', '.join(names) or 'none'}; missing {', '.join(missing)}",
        )
    return found


class FileColumn:
    """A 1-D array at a byte offset of a file, read with ``[i:j]`` by seek and read.

    Unlike a memory map, what was read is not kept mapped, so the process's resident memory stays
    at one chunk however large the file is.
    """

    random_access = True
    ndim = 1

    def __init__(self, path: str, dtype: np.dtype, n: int, offset: int) -> None:
        self.path, self.dtype, self._n, self._offset = path, np.dtype(dtype), n, offset
        self._f = None

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, s: slice) -> np.ndarray:
        i, j, _ = s.indices(self._n)
        if self._f is None:
            self._f = open(self.path, "rb")
        self._f.seek(self._offset + i * self.dtype.itemsize)
        out = np.fromfile(self._f, self.dtype, max(j - i, 0))
        if len(out) != max(j - i, 0):
            raise EOFError(f"file ends at element {i + len(out)} of {self._n}")
        return out

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class StreamedColumn:
    """A 1-D array read front to back from a file object (e.g. a deflated zip member).

    ``[i:j]`` is cheap when ``i`` is where the last read ended; going back reopens the stream.
    """

    random_access = False
    ndim = 1

    def __init__(self, opener: Callable, dtype: np.dtype, n: int, data_offset: int) -> None:
        self._opener, self.dtype, self._n, self._offset = opener, np.dtype(dtype), n, data_offset
        self._f = None
        self._pos = 0

    def __len__(self) -> int:
        return self._n

    def _rewind(self) -> None:
        if self._f is not None:
            self._f.close()
        self._f = self._opener()
        self._f.read(self._offset)
        self._pos = 0

    def __getitem__(self, s: slice) -> np.ndarray:
        i, j, _ = s.indices(self._n)
        if self._f is None or i < self._pos:
            self._rewind()
        item = self.dtype.itemsize
        while self._pos < i:  # skip forward in bounded steps
            step = min(i - self._pos, 1 << 22)
            got = self._f.read(step * item)
            if len(got) != step * item:
                raise EOFError(f"stream ends at element {self._pos + len(got) // item}")
            self._pos += step
        want = max(j - i, 0) * item
        raw = self._f.read(want)
        if len(raw) != want:
            raise EOFError(f"stream ends at element {i + len(raw) // item} of {self._n}")
        self._pos = j
        return np.frombuffer(raw, self.dtype)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class ColumnSource(EventSource):
    """Events stored as four equally long columns.

    Args:
        columns: ``{"t": …, "x": …, "y": …, "p": …}`` sliceable columns.
        t_offset_us: added to every timestamp (DSEC's ``t_offset``).
        sensor_size: (width, height); None → from the file's metadata or the largest x, y seen.
        position: names event ``i`` in messages, e.g. ``lambda i: f"event {i}"``.
        index_of_time: optional fast ``t_us -> first index with t >= t_us`` (DSEC's ms_to_idx).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        columns: dict,
        *,
        t_offset_us: int = 0,
        sensor_size: tuple[int, int] | None = None,
        position: Callable[[int], str] = lambda i: f"event {i}",
        index_of_time: Callable[[int], int] | None = None,
        **kwargs,
    ) -> None:
        super().__init__(path, **kwargs)
        self._cols = columns
        self._position = position
        self._index_of_time = index_of_time
        self.t_offset_us = int(t_offset_us)
        lengths = {k: len(v) for k, v in columns.items()}
        if len(set(lengths.values())) != 1:
            raise EventFileError(
                self.path,
                "",
                "columns have different lengths: "
                + ", ".join(f"{k}={n}" for k, n in lengths.items())
                + " (truncated or corrupt)",
            )
        self._n = lengths["t"]
        if self._n == 0:
            raise EventFileError(self.path, "", "the file holds no events")
        tk = np.dtype(columns["t"].dtype).kind
        if tk not in "iuf":
            raise EventFileError(
                self.path,
                "column t",
                f"timestamps have type {columns['t'].dtype}, expected numbers",
            )
        self._t_seconds = tk == "f"
        if sensor_size is None:
            sensor_size = self._scan_sensor_size()
        self.sensor_size = (int(sensor_size[0]), int(sensor_size[1]))

    # -- helpers --------------------------------------------------------------------------
    def _read(self, name: str, i: int, j: int) -> np.ndarray:
        try:
            return np.asarray(self._cols[name][i:j])
        except DECODE_ERRORS as exc:
            raise EventFileError(
                self.path, f"{self._position(i)}..{j - 1}", f"cannot read column {name}: {exc}"
            ) from exc

    def _t_us(self, raw: np.ndarray, i0: int) -> np.ndarray:
        if self._t_seconds:
            bad = ~np.isfinite(raw) | (np.abs(raw) > 9e12)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise EventFileError(
                    self.path, self._position(i0 + k), f"timestamp {raw[k]!r} s is not a time"
                )
            t = np.rint(raw * 1e6).astype(np.int64)
        else:
            if raw.dtype == np.uint64 and len(raw) and raw.max() > np.iinfo(np.int64).max:
                k = int(np.argmax(raw))
                raise EventFileError(
                    self.path, self._position(i0 + k), f"timestamp {raw[k]} µs is out of range"
                )
            t = raw.astype(np.int64, copy=False)
        if self.t_offset_us:
            t = t + self.t_offset_us
        return t

    def _scan_sensor_size(self) -> tuple[int, int]:
        w = h = 0
        for i in range(0, self._n, self.chunk_events):
            j = min(i + self.chunk_events, self._n)
            x, y = self._read("x", i, j), self._read("y", i, j)
            if x.dtype.kind not in "iuf" or y.dtype.kind not in "iuf":
                raise EventFileError(
                    self.path, "", f"pixel columns have types {x.dtype}, {y.dtype}"
                )
            w, h = (
                max(w, int(np.nanmax(x).clip(0, 65535)) + 1),
                max(h, int(np.nanmax(y).clip(0, 65535)) + 1),
            )
        return w, h

    def _block(self, i: int, j: int) -> dict[str, np.ndarray]:
        """Columns t, x, y, p of events i..j (a reader may read them in one go)."""
        return {k: self._read(k, i, j) for k in "txyp"}

    def _t_at(self, i: int) -> int:
        return int(self._t_us(self._read("t", i, i + 1), i)[0])

    def _first_index(self, t_us: int) -> int:
        if self._index_of_time is not None:
            return self._index_of_time(t_us)
        if getattr(self._cols["t"], "random_access", True):
            lo, hi = 0, self._n  # bisect with point reads: log2(N) reads of one element
            while lo < hi:
                mid = (lo + hi) // 2
                if self._t_at(mid) < t_us:
                    lo = mid + 1
                else:
                    hi = mid
            return lo
        for i in range(0, self._n, self.chunk_events):  # streamed: scan forward
            j = min(i + self.chunk_events, self._n)
            t = self._t_us(self._read("t", i, j), i)
            k = int(np.searchsorted(t, t_us))
            if k < len(t):
                return i + k
        return self._n

    # -- EventSource ----------------------------------------------------------------------
    @property
    def count(self) -> int:
        return self._n

    @property
    def t_range_us(self) -> tuple[int, int]:
        return self._t_at(0), self._t_at(self._n - 1)

    def _chunks(self, start_t_us: int | None) -> Iterator[Chunk]:
        i = 0
        if start_t_us is not None:
            # start a reorder window early so events sorted into place are not lost
            i = self._first_index(start_t_us - self.reorder_window_us)
        while i < self._n:
            j = min(i + self.chunk_events, self._n)
            cols = self._block(i, j)
            t = self._t_us(cols["t"], i)
            yield Chunk(t, cols["x"], cols["y"], cols["p"], lambda k, i=i: self._position(i + k))
            i = j

    def close(self) -> None:
        for c in self._cols.values():
            if hasattr(c, "close") and not isinstance(c, np.ndarray):
                try:
                    c.close()
                except Exception:  # noqa: BLE001 - closing a broken file must not mask the real error
                    pass
