"""Per-pixel undistortion table: the stage between the sensor's pixels and the tracker.

The tracker, the line detector, the goal lines and every metric work in *undistorted pixels*:
u = fx·x + cx, v = fy·y + cy with (x, y) the undistorted normalized coordinates of
:class:`~evtau.geometry.camera.Camera`. There a straight edge in the world is a straight line, as
the tracker's Hough space (θ, ρ) needs. A real lens bends it in the sensor's pixels: a DAVIS346
behind a 4 mm lens (``config/cameras/davis346_example.toml``, k1 = −0.345) bows an edge 88 px from
the centre by about 12 px across the image.

An event arrives at an integer sensor pixel, so its undistorted position is a function of that
pixel alone. :class:`UndistortMap` computes it once per pixel (OpenCV's model inverted by
:meth:`Camera.undistort_normalized`) and each event then costs one table lookup.

Entries are rounded to 1/64 px (an error of at most 0.008 px). The tracker keeps the moment sums
of its event buffers (Σu, Σu², Σuv, …) by adding and removing entries; over such dyadic values the
float64 sums stay exact for any number of updates, as the integer sums of an undistorted camera do.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from evtau.geometry.camera import Camera

__all__ = ["QUANTUM_PX", "UndistortMap", "kernel_table", "undistort_map"]

#: Resolution of the table's undistorted coordinates (a power of two: exact sums, see above).
QUANTUM_PX = 1.0 / 64.0


class UndistortMap:
    """Undistorted pixel of every sensor pixel of ``camera``.

    ``exact`` (H, W, 2) float32 holds (u, v) unrounded (for image resampling); ``table``
    (H·W, 2) float32 the same rounded to :data:`QUANTUM_PX`, indexed by ``y·W + x``.
    For a camera without distortion both are the identity.
    """

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        ys, xs = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
        if camera.has_distortion:
            xy = np.stack([(xs - camera.cx) / camera.fx, (ys - camera.cy) / camera.fy], -1)
            uv = camera.pixel_from_normalized(camera.undistort_normalized(xy, 50), distort=False)
        else:
            uv = np.stack([xs, ys], -1)
        self.exact = uv.astype(np.float32)
        q = np.round(uv / QUANTUM_PX) * QUANTUM_PX
        self.table = np.ascontiguousarray(q.reshape(-1, 2).astype(np.float32))

    @property
    def bounds_px(self) -> tuple[float, float, float, float]:
        """(u_min, v_min, u_max, v_max) of the sensor's undistorted pixel centres."""
        u, v = self.exact[..., 0], self.exact[..., 1]
        return float(u.min()), float(v.min()), float(u.max()), float(v.max())

    def apply(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Undistorted pixels (M, 2) float64 of sensor pixels ``x``, ``y`` (integers, inside)."""
        x = np.asarray(x)
        y = np.asarray(y)
        idx = y.astype(np.int64) * self.camera.width + x
        return self.table[idx].astype(np.float64)


@lru_cache(maxsize=8)
def undistort_map(camera: Camera) -> UndistortMap:
    """The :class:`UndistortMap` of ``camera``, computed once per camera (a few 10 ms)."""
    return UndistortMap(camera)


def kernel_table(camera: Camera) -> np.ndarray:
    """The table a tracker kernel takes: :attr:`UndistortMap.table`, or an empty (0, 2) table
    for a camera without distortion (the kernel then uses the sensor pixel as it is)."""
    if not camera.has_distortion:
        return np.zeros((0, 2), dtype=np.float32)
    return undistort_map(camera).table
