"""Live DAVIS cameras through dv-processing (optional extra ``davis``).

:class:`DavisSource` opens the first DAVIS (or the one with a given serial) and yields event
packets as the camera delivers them, checked like any file (polarity, pixels, time order), with the
DAVIS IMU collected alongside (:meth:`DavisSource.read_imu`). No package, no camera, or a busy
camera raise :class:`~evtau.events.errors.CameraUnavailable` with a one-line reason, not a
traceback. The source is live: :attr:`seekable` is False and iteration ends when the camera stops.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np

from evtau.events.errors import CameraUnavailable
from evtau.events.source import Chunk, EventSource, imu_from_rows

__all__ = ["DavisSource", "list_cameras"]

_INSTALL = 'live DAVIS cameras need dv-processing: pip install "evtau[davis]"'
_POLL_S = 0.001  # pause between empty reads of the camera's queue


def _dv(device: str):
    try:
        import dv_processing
    except ImportError:
        raise CameraUnavailable(device, _INSTALL) from None
    return dv_processing


def list_cameras() -> list[str]:
    """Serial numbers of the iniVation cameras attached (empty without dv-processing)."""
    try:
        dv = _dv("DAVIS")
        return [str(d.serialNumber) for d in dv.io.camera.discover()]
    except CameraUnavailable:
        return []
    except RuntimeError:
        return []


class DavisSource(EventSource):
    """A live DAVIS camera.

    Args:
        serial: the camera's serial number; None → the first camera found.
        **kwargs: ``reorder_window_us`` (default 0: a camera delivers in order), ``reorder_max_events``.
    """

    def __init__(self, serial: str | None = None, **kwargs) -> None:
        device = f"DAVIS {serial}" if serial else "DAVIS"
        kwargs.setdefault("reorder_window_us", 0)
        super().__init__(device, **kwargs)
        dv = _dv(device)
        try:
            found = dv.io.camera.discover()
        except RuntimeError as exc:
            raise CameraUnavailable(
                device, f"cannot list USB cameras: {str(exc).splitlines()[0]}"
            ) from None
        if not found:
            raise CameraUnavailable(
                device, "no camera attached (dv-processing found no iniVation device)"
            )
        try:
            self._cam = dv.io.camera.open(serial) if serial else dv.io.camera.open()
        except RuntimeError as exc:
            raise CameraUnavailable(
                device, f"cannot open the camera: {str(exc).splitlines()[0]}"
            ) from None
        res = self._cam.getEventResolution()
        if res is None:
            raise CameraUnavailable(device, "the camera has no event stream")
        self.sensor_size = (int(res[0]), int(res[1]))
        self._imu_rows: list[tuple] = []

    @property
    def seekable(self) -> bool:
        return False

    @property
    def t_range_us(self) -> tuple[int, int]:
        raise CameraUnavailable(self.path, "a live camera has no time range")

    def _chunks(self, start_t_us: int | None) -> Iterator[Chunk]:
        n = 0
        while self._cam.isRunning():
            self._poll_imu()
            batch = self._cam.getNextEventBatch()
            if batch is None or batch.size() == 0:
                time.sleep(_POLL_S)
                continue
            arr = batch.numpy()
            yield Chunk(
                arr["timestamp"].astype(np.int64), arr["x"], arr["y"], arr["polarity"],
                lambda k, n=n: f"event {n + k}",
            )  # fmt: skip
            n += len(arr)

    def _poll_imu(self) -> None:
        batch = self._cam.getNextImuBatch() if self._cam.isImuStreamAvailable() else None
        for m in batch or ():
            self._imu_rows.append((m.timestamp, *m.getAccelerations(), *m.getAngularVelocities()))

    def read_imu(self) -> np.ndarray:
        """IMU samples received since the last call, in :data:`~evtau.events.source.IMU_DTYPE`."""
        self._poll_imu()
        rows, self._imu_rows = self._imu_rows, []
        return imu_from_rows(rows)
