"""HDF5 event files: DSEC's layout and the plain ``t, x, y, p`` datasets others use.

Layouts read (found by looking, not by name):
- DSEC: group ``events`` with ``t`` (µs, relative), ``x``, ``y``, ``p``; root ``t_offset`` (µs,
  added to ``t``) and ``ms_to_idx`` (index of the first event of each millisecond, used for seeking).
  The DSEC sensor is 640 × 480 unless the file says otherwise.
- plain: datasets ``t, x, y, p`` (or the aliases ts/timestamps, xs, ys, ps/polarity) at the root or in
  a group ``events``; ``width``/``height`` (or ``sensor_size``) attributes if present, as
  :class:`~evtau.events.writers.Hdf5Writer` writes.

Integer timestamps are µs, floating-point ones seconds. Datasets are read in chunks by slicing.
"""

from __future__ import annotations

import os

import numpy as np

from evtau.events._columnar import DECODE_ERRORS, ColumnSource, pick_columns
from evtau.events.errors import EventFileError
from evtau.events.source import Calibration

__all__ = ["DSEC_SENSOR_SIZE", "Hdf5Source"]

#: DSEC's Prophesee Gen3.1 sensor, (width, height).
DSEC_SENSOR_SIZE = (640, 480)


class Hdf5Source(ColumnSource):
    """An HDF5 events file (DSEC or plain layout).

    Args:
        path: the file.
        sensor_size: (width, height); None → attributes, DSEC's 640 × 480, or largest x, y + 1.
        group: the group holding the columns; None → ``events`` if present, else the root.
        **kwargs: ``chunk_events``, ``reorder_window_us``, ``reorder_max_events``.
    """

    def __init__(self, path, *, sensor_size=None, group: str | None = None, **kwargs) -> None:
        import h5py

        path = os.fspath(path)
        try:
            self._h5 = h5py.File(path, "r")
        except DECODE_ERRORS as exc:
            raise EventFileError(path, "", f"not a readable HDF5 file: {exc}") from exc
        try:
            self._open(path, sensor_size, group, kwargs)
        except EventFileError:
            self._h5.close()
            raise
        except DECODE_ERRORS as exc:
            self._h5.close()
            raise EventFileError(path, "", f"corrupt HDF5 file: {exc}") from exc

    def _open(self, path, sensor_size, group, kwargs) -> None:
        import h5py

        f = self._h5
        if group is None:
            group = "events" if isinstance(f.get("events"), h5py.Group) else "/"
        g = f.get(group)
        if not isinstance(g, h5py.Group):
            raise EventFileError(path, group, "no such group")
        datasets = [k for k, v in g.items() if isinstance(v, h5py.Dataset)]
        names = pick_columns(datasets, path, f"group {g.name}")
        cols = {k: g[v] for k, v in names.items()}
        for ds in cols.values():
            if ds.ndim != 1 or ds.dtype.kind not in "iufb":
                raise EventFileError(
                    path,
                    f"dataset {ds.name}",
                    f"expected shape (N,) numbers, got {ds.dtype} {ds.shape}",
                )
        self._ms_to_idx = f["ms_to_idx"] if isinstance(f.get("ms_to_idx"), h5py.Dataset) else None
        t_offset = 0
        if isinstance(f.get("t_offset"), h5py.Dataset):
            t_offset = int(np.asarray(f["t_offset"][()]).ravel()[0])
        attrs = dict(f.attrs) | dict(g.attrs) if g.name != "/" else dict(f.attrs)
        meta_size = None
        if "width" in attrs and "height" in attrs:
            meta_size = (int(attrs["width"]), int(attrs["height"]))
        elif "sensor_size" in attrs:
            meta_size = tuple(int(v) for v in np.ravel(attrs["sensor_size"])[:2])
        elif self._ms_to_idx is not None:
            meta_size = DSEC_SENSOR_SIZE
        self.calibration = None
        if "calibration" in attrs:
            c = [float(v) for v in np.ravel(attrs["calibration"])]
            if len(c) >= 4:
                self.calibration = Calibration(*c[:4], distortion=tuple(c[4:]))
        self.layout = "dsec" if self._ms_to_idx is not None else "plain"
        index = self._dsec_index if self._ms_to_idx is not None else None
        super().__init__(
            path,
            cols,
            t_offset_us=t_offset,
            sensor_size=sensor_size or meta_size,
            position=lambda i, n=cols["t"].name: f"{n}[{i}]",
            index_of_time=index,
            **kwargs,
        )

    def _dsec_index(self, t_us: int) -> int:
        """First index at or before ``t_us`` from ms_to_idx (DSEC's own seek table)."""
        ms = (t_us - self.t_offset_us) // 1000
        n_ms = len(self._ms_to_idx)
        if ms <= 0 or n_ms == 0:
            return 0
        if ms >= n_ms:
            return int(self._ms_to_idx[n_ms - 1])
        try:
            i = int(self._ms_to_idx[ms])
        except DECODE_ERRORS as exc:
            raise EventFileError(self.path, f"ms_to_idx[{ms}]", f"cannot read: {exc}") from exc
        return min(max(i, 0), self._n)

    def close(self) -> None:
        try:
            self._h5.close()
        except DECODE_ERRORS:
            pass
