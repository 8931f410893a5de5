"""numpy files: ``.npy`` with a structured events array, ``.npz`` with ``t, x, y, p`` arrays.

Layouts read:
- ``.npy`` structured with fields t/x/y/p (aliases: ts, timestamp, polarity, …), or shape (N, 4)
  with columns t, x, y, p.
- ``.npz`` with one array per column (``t.npy``, ``x.npy``, …; the aliases above), optionally
  ``sensor_size`` (width, height) and ``calibration`` (fx, fy, cx, cy, distortion…), as
  :class:`~evtau.events.writers.NpzWriter` writes; or one structured ``events`` array.

Time: integer timestamps are µs, floating-point ones seconds. ``.npy`` files and uncompressed
``.npz`` members are read in place by offset; deflated members are decompressed front to back.
Either way memory stays bounded by the chunk size.
"""

from __future__ import annotations

import io
import math
import os
import struct
import zipfile

import numpy as np

from evtau.events._columnar import (
    DECODE_ERRORS,
    ColumnSource,
    FileColumn,
    StreamedColumn,
    pick_columns,
)
from evtau.events.errors import EventFileError
from evtau.events.source import Calibration

__all__ = ["NpySource", "NpzSource"]


_MAX_NPY_HEADER = 1 << 16
"""A .npy header is a short dict literal (numpy itself refuses more than 10 000 bytes)."""


def _read_npy_header(f, path: str, where: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran order, dtype) from the header at ``f``, left positioned after it.

    The header's length is read and checked here, before numpy reads that many bytes: numpy's
    own reader would first read whatever a corrupt length says (issue 22: 660 MB for a 4 kB
    file)."""
    start = f.tell()
    magic = f.read(8)
    if len(magic) < 8 or magic[:6] != b"\x93NUMPY" or magic[6] not in (1, 2, 3):
        raise EventFileError(path, where, "not a .npy file (no \\x93NUMPY magic of version 1-3)")
    width = 2 if magic[6] == 1 else 4
    raw = f.read(width)
    n = int.from_bytes(raw, "little") if len(raw) == width else -1
    if not 0 < n <= _MAX_NPY_HEADER:
        raise EventFileError(path, where, f"not a valid .npy header: its length is {n} bytes")
    body = f.read(n)
    if len(body) < n:
        raise EventFileError(path, where, "not a valid .npy header: the file ends inside it")
    try:
        header = io.BytesIO(magic + raw + body)
        version = np.lib.format.read_magic(header)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(header)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(header)
    except Exception as exc:  # noqa: BLE001 - numpy's header parser raises tokenize/syntax errors too
        raise EventFileError(path, where, f"not a valid .npy header: {exc}") from exc
    f.seek(start + len(magic) + width + n)
    return shape, fortran, dtype


def _columns_of(arr, path: str, where: str) -> dict:
    """The t/x/y/p columns of a structured or (N, 4) array (views, no copies)."""
    if arr.dtype.names:
        names = pick_columns(arr.dtype.names, path, where)
        return {k: arr[v] for k, v in names.items()}
    if arr.ndim == 2 and arr.shape[1] == 4:
        return {k: arr[:, c] for c, k in enumerate("txyp")}
    raise EventFileError(
        path,
        where,
        f"expected a structured array with t, x, y, p or shape (N, 4), got {arr.dtype} {arr.shape}",
    )


class NpySource(ColumnSource):
    """A ``.npy`` events file, memory-mapped.

    Args:
        path: the file.
        sensor_size: (width, height); a ``.npy`` has no metadata, so None → largest x, y + 1.
        **kwargs: ``chunk_events``, ``reorder_window_us``, ``reorder_max_events``.
    """

    def __init__(self, path, *, sensor_size=None, **kwargs) -> None:
        path = os.fspath(path)
        try:
            with open(path, "rb") as f:
                shape, fortran, dtype = _read_npy_header(f, path, "byte 0")
                offset = f.tell()
            size = os.path.getsize(path)
        except OSError as exc:
            raise EventFileError(path, "", f"cannot open: {exc.strerror or exc}") from exc
        if fortran and len(shape) > 1:
            raise EventFileError(path, "header", "Fortran-ordered 2-D arrays are not supported")
        n_items = math.prod(int(v) for v in shape)  # Python ints: no overflow
        need = offset + n_items * dtype.itemsize
        if size < need:
            raise EventFileError(
                path,
                f"byte {size}",
                f"file is truncated: the header promises {n_items} elements ({need} bytes), it has {size}",
            )
        if dtype.hasobject:
            raise EventFileError(path, "header", "object arrays are not event data")
        if n_items == 0:
            raise EventFileError(path, "", "the file holds no events")
        arr = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape)
        self._mm, self._offset, self._file = arr, offset, None
        self._names = pick_columns(dtype.names, path, "header") if dtype.names else {}
        super().__init__(path, _columns_of(arr, path, "header"), sensor_size=sensor_size, **kwargs)

    def _block(self, i: int, j: int) -> dict[str, np.ndarray]:
        if not self._mm.dtype.names:
            return super()._block(i, j)
        try:  # a sequential read of the records beats page-faulting through the map
            if self._file is None:
                self._file = open(self.path, "rb")
            self._file.seek(self._offset + i * self._mm.dtype.itemsize)
            block = np.fromfile(self._file, self._mm.dtype, j - i)
            if len(block) != j - i:
                raise EOFError(f"file ends at event {i + len(block)}")
        except DECODE_ERRORS as exc:
            raise EventFileError(self.path, f"event {i}..{j - 1}", f"cannot read: {exc}") from exc
        return {k: block[v] for k, v in self._names.items()}

    def close(self) -> None:
        if getattr(self, "_file", None) is not None:
            self._file.close()
            self._file = None
        mm = getattr(self, "_mm", None)
        if mm is not None and getattr(mm, "_mmap", None) is not None:
            mm._mmap.close()  # noqa: SLF001 - numpy offers no public close
        self._mm = None


class NpzSource(ColumnSource):
    """A ``.npz`` events file; stored members are read by offset, deflated ones streamed.

    Args:
        path: the file.
        sensor_size: (width, height); None → the file's ``sensor_size`` or largest x, y + 1.
        **kwargs: ``chunk_events``, ``reorder_window_us``, ``reorder_max_events``.
    """

    def __init__(self, path, *, sensor_size=None, **kwargs) -> None:
        path = os.fspath(path)
        try:
            self._zip = zipfile.ZipFile(path)
            infos = {i.filename.removesuffix(".npy"): i for i in self._zip.infolist()}
        except (
            zipfile.BadZipFile,
            OSError,
            ValueError,
            EOFError,
            struct.error,
            NotImplementedError,  # a (corrupt) "version needed to extract" zipfile cannot read
        ) as exc:
            raise EventFileError(path, "", f"not a readable .npz (zip) file: {exc}") from exc
        self.calibration = None
        meta_size = None
        try:
            if "sensor_size" in infos:
                meta_size = tuple(
                    int(v) for v in self._small(path, infos["sensor_size"]).ravel()[:2]
                )
            if "calibration" in infos:
                c = [float(v) for v in self._small(path, infos["calibration"]).ravel()]
                if len(c) >= 4:
                    self.calibration = Calibration(*c[:4], distortion=tuple(c[4:]))
            if "events" in infos and "t" not in infos:
                arr = self._small(path, infos["events"])  # one structured array: load it
                cols = _columns_of(arr, path, "member events")
            else:
                names = pick_columns(
                    [k for k in infos if k not in ("sensor_size", "calibration")], path, "members"
                )
                cols = {k: self._column(path, infos[v]) for k, v in names.items()}
        except EventFileError:
            self._zip.close()
            raise
        except DECODE_ERRORS as exc:
            self._zip.close()
            raise EventFileError(path, "", f"corrupt .npz: {exc}") from exc
        for name, col in cols.items():
            if col.ndim != 1:
                self._zip.close()
                raise EventFileError(
                    path, f"member {name}", f"expected shape (N,), got {col.shape}"
                )
        super().__init__(path, cols, sensor_size=sensor_size or meta_size, **kwargs)

    def _small(self, path: str, info: zipfile.ZipInfo) -> np.ndarray:
        if info.file_size > 64 << 20:
            raise EventFileError(path, f"member {info.filename}", "metadata member is too large")
        with self._zip.open(info) as f:
            return np.lib.format.read_array(f, allow_pickle=False)

    def _column(self, path: str, info: zipfile.ZipInfo):
        where = f"member {info.filename}"
        with self._zip.open(info) as f:
            shape, fortran, dtype = _read_npy_header(f, path, where)
            header_len = f.tell()
        if dtype.hasobject or len(shape) != 1:
            raise EventFileError(path, where, f"expected a 1-D numeric array, got {dtype} {shape}")
        n = shape[0]
        if info.file_size != header_len + n * dtype.itemsize:
            raise EventFileError(
                path,
                where,
                f"member is truncated or padded: header promises {n} elements, "
                f"member has {info.file_size - header_len} bytes of data",
            )
        if n == 0:
            return np.empty(0, dtype)
        if info.compress_type == zipfile.ZIP_STORED:
            with open(path, "rb") as f:  # data starts after the local file header
                f.seek(info.header_offset)
                local = f.read(30)
            if len(local) != 30 or local[:4] != b"PK\x03\x04":
                raise EventFileError(path, f"byte {info.header_offset}", "bad zip local header")
            name_len, extra_len = struct.unpack("<HH", local[26:30])
            offset = info.header_offset + 30 + name_len + extra_len + header_len
            if offset + n * dtype.itemsize > os.path.getsize(path):
                raise EventFileError(path, where, "member data runs past the end of the file")
            return FileColumn(path, dtype, n, offset)
        return StreamedColumn(lambda: self._zip.open(info), dtype, n, header_len)

    def close(self) -> None:
        super().close()
        self._zip.close()
