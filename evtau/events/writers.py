"""Chunked writers: events go to disk packet by packet, so memory stays bounded.

- :class:`NpzWriter`: ``.npz`` with ``t`` (int64 µs), ``x``, ``y`` (uint16), ``p`` (int8),
  ``sensor_size`` (width, height) and, if given, ``calibration`` (fx, fy, cx, cy, distortion…).
  Uncompressed by default so readers can memory-map it; ``compress=True`` deflates.
- :class:`Hdf5Writer`: HDF5 with datasets ``t, x, y, p`` at the root (chunked, resizable), attributes
  ``width``, ``height`` and ``calibration``; ``compression="gzip"``/``"lzf"`` optional.
- :class:`NpyWriter`: ``.npy`` holding one EVENT_DTYPE array (no metadata).

:func:`write_events` writes an array or a whole source to a path chosen by its extension.
"""

from __future__ import annotations

import abc
import ast
import os
import shutil
import zipfile

import numpy as np

from evtau.events.dtype import EVENT_DTYPE
from evtau.events.source import Calibration, EventSource

__all__ = ["EventWriter", "Hdf5Writer", "NpyWriter", "NpzWriter", "write_events", "writer_for"]


class EventWriter(abc.ABC):
    """Write EVENT_DTYPE packets in time order; use as a context manager or call :meth:`close`."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        sensor_size: tuple[int, int],
        calibration: Calibration | None = None,
    ) -> None:
        if len(sensor_size) != 2 or min(sensor_size) < 1:
            raise ValueError(f"expected sensor_size (width, height) ≥ 1, got {sensor_size}")
        self.path = os.fspath(path)
        self.sensor_size = (int(sensor_size[0]), int(sensor_size[1]))
        self.calibration = calibration
        self.count = 0
        self._last_t: int | None = None
        self._closed = False

    def write(self, events: np.ndarray) -> None:
        """Append one packet, shape (N,) in EVENT_DTYPE, time-ordered after the previous one."""
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        if not isinstance(events, np.ndarray) or events.dtype != EVENT_DTYPE or events.ndim != 1:
            got = getattr(events, "dtype", type(events).__name__)
            raise TypeError(f"expected a 1-D EVENT_DTYPE array, got {got}")
        if len(events) == 0:
            return
        t = events["t"]
        if (self._last_t is not None and t[0] < self._last_t) or bool((t[1:] < t[:-1]).any()):
            raise ValueError(
                f"{self.path}: events must be written in time order (event {self.count})"
            )
        self._write(events)
        self._last_t = int(t[-1])
        self.count += len(events)

    @abc.abstractmethod
    def _write(self, events: np.ndarray) -> None: ...

    @abc.abstractmethod
    def _finish(self) -> None: ...

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._finish()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _calibration_array(self) -> np.ndarray:
        c = self.calibration
        return np.array([c.fx, c.fy, c.cx, c.cy, *c.distortion], dtype=np.float64)


class NpzWriter(EventWriter):
    """``.npz`` written column by column through temporary files beside it."""

    _COLUMNS = (("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1"))

    def __init__(self, path, sensor_size, calibration=None, *, compress: bool = False) -> None:
        super().__init__(path, sensor_size, calibration)
        self.compress = compress
        self._tmp = {name: open(f"{self.path}.{name}.part", "wb") for name, _ in self._COLUMNS}

    def _write(self, events: np.ndarray) -> None:
        for name, dt in self._COLUMNS:
            np.ascontiguousarray(events[name], dtype=dt).tofile(self._tmp[name])

    def _finish(self) -> None:
        method = zipfile.ZIP_DEFLATED if self.compress else zipfile.ZIP_STORED
        try:
            with zipfile.ZipFile(self.path, "w", compression=method, allowZip64=True) as zf:
                for name, dt in self._COLUMNS:
                    self._tmp[name].close()
                    with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                        header = {
                            "descr": np.dtype(dt).str,
                            "fortran_order": False,
                            "shape": (self.count,),
                        }
                        np.lib.format.write_array_header_1_0(member, header)
                        with open(self._tmp[name].name, "rb") as src:
                            shutil.copyfileobj(src, member, 1 << 22)
                meta = {"sensor_size": np.array(self.sensor_size, dtype=np.int64)}
                if self.calibration is not None:
                    meta["calibration"] = self._calibration_array()
                for name, arr in meta.items():
                    with zf.open(f"{name}.npy", "w") as member:
                        np.lib.format.write_array(member, arr, allow_pickle=False)
        finally:
            for f in self._tmp.values():
                f.close()
                if os.path.exists(f.name):
                    os.remove(f.name)


class NpyWriter(EventWriter):
    """``.npy`` with one EVENT_DTYPE array; the header is rewritten with the count at close."""

    _HEADER_BYTES = 128

    def __init__(self, path, sensor_size, calibration=None) -> None:
        super().__init__(path, sensor_size, calibration)
        self._f = open(self.path, "wb")
        self._f.write(self._header(0))

    def _header(self, n: int) -> bytes:
        d = {
            "descr": np.lib.format.dtype_to_descr(EVENT_DTYPE),
            "fortran_order": False,
            "shape": (n,),
        }
        text = repr(d).encode("latin1")
        body_len = self._HEADER_BYTES - 10
        assert len(text) < body_len, "npy header does not fit"
        ast.literal_eval(text.decode("latin1"))  # what numpy will parse
        body = text + b" " * (body_len - len(text) - 1) + b"\n"
        return b"\x93NUMPY\x01\x00" + body_len.to_bytes(2, "little") + body

    def _write(self, events: np.ndarray) -> None:
        events.tofile(self._f)

    def _finish(self) -> None:
        self._f.seek(0)
        self._f.write(self._header(self.count))
        self._f.close()


class Hdf5Writer(EventWriter):
    """HDF5 with resizable datasets ``t, x, y, p`` grown chunk by chunk."""

    def __init__(
        self,
        path,
        sensor_size,
        calibration=None,
        *,
        chunk_events: int = 1 << 18,
        compression: str | None = None,
    ) -> None:
        import h5py

        super().__init__(path, sensor_size, calibration)
        self._f = h5py.File(self.path, "w")
        self._ds = {
            name: self._f.create_dataset(
                name,
                shape=(0,),
                maxshape=(None,),
                dtype=dt,
                chunks=(chunk_events,),
                compression=compression,
            )
            for name, dt in NpzWriter._COLUMNS
        }
        self._f.attrs["width"], self._f.attrs["height"] = self.sensor_size
        if calibration is not None:
            self._f.attrs["calibration"] = self._calibration_array()

    def _write(self, events: np.ndarray) -> None:
        n0, n1 = self.count, self.count + len(events)
        for name, ds in self._ds.items():
            ds.resize((n1,))
            ds[n0:n1] = events[name]

    def _finish(self) -> None:
        self._f.close()


def writer_for(path, sensor_size, calibration=None, **kwargs) -> EventWriter:
    """The writer for ``path``'s extension (.npz, .h5/.hdf5, .npy)."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext == ".npz":
        return NpzWriter(path, sensor_size, calibration, **kwargs)
    if ext in (".h5", ".hdf5", ".hdf"):
        return Hdf5Writer(path, sensor_size, calibration, **kwargs)
    if ext == ".npy":
        return NpyWriter(path, sensor_size, calibration)
    raise ValueError(
        f"expected an output path ending .npz, .h5, .hdf5 or .npy, got {os.fspath(path)!r}"
    )


def write_events(
    path,
    events: np.ndarray | EventSource,
    sensor_size: tuple[int, int] | None = None,
    calibration: Calibration | None = None,
    **kwargs,
) -> int:
    """Write an events array or every packet of a source to ``path``; returns the event count."""
    if isinstance(events, EventSource):
        sensor_size = sensor_size or events.sensor_size
        calibration = calibration or events.calibration
        packets = iter(events)
    else:
        if sensor_size is None:
            raise ValueError("expected sensor_size (width, height) when writing an array, got None")
        packets = iter([events])
    w = writer_for(path, sensor_size, calibration, **kwargs)
    try:
        for packet in packets:
            w.write(packet)
    except BaseException:
        w.close()  # leave no half-written file that looks complete
        os.remove(w.path)
        raise
    w.close()
    return w.count
