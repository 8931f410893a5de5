"""Picking on the event view: click ray → sensor pixel, pixel line → ground segment.

The event view is an image node of the 3-D scene (viser draws images in the node's local x-y
plane, x right, y down as in OpenCV, facing −z). A click gives a world ray; intersecting it with
the node's plane gives the sensor pixel under the cursor, independent of how the viewer moved
its camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evtau.geometry.lines import homogeneous_from_line, point_line_distance

__all__ = ["PICK_RADIUS_PX", "Screen", "ground_segment_from_line", "nearest_line", "pick_line"]

PICK_RADIUS_PX = 8.0
"""A click picks a line only if the line passes this close to it."""


@dataclass(frozen=True)
class Screen:
    """Placement of the event view in the world: centre, axes and size (m) for a W×H sensor."""

    center: np.ndarray
    """(3,) world position of the image centre."""
    R_world_screen: np.ndarray
    """(3, 3) columns: image right, image down, normal (away from the viewer)."""
    width_m: float
    height_m: float
    width_px: int
    height_px: int

    def pixel_from_ray(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """Sensor pixel (u, v) where the ray meets the image, or None if it misses."""
        o = np.asarray(origin, dtype=float)
        r = np.asarray(direction, dtype=float)
        n = self.R_world_screen[:, 2]
        denom = float(r @ n)
        if abs(denom) < 1e-12:
            return None
        s = float((self.center - o) @ n) / denom
        if s <= 0:
            return None
        local = self.R_world_screen.T @ (o + s * r - self.center)
        u = (local[0] + self.width_m / 2) * self.width_px / self.width_m - 0.5
        v = (local[1] + self.height_m / 2) * self.height_px / self.height_m - 0.5
        if not (-0.5 <= u <= self.width_px - 0.5 and -0.5 <= v <= self.height_px - 0.5):
            return None
        return np.array([u, v])

    def world_from_pixel(self, uv: np.ndarray) -> np.ndarray:
        """World point of a sensor pixel on the image (inverse of :meth:`pixel_from_ray`)."""
        u, v = np.asarray(uv, dtype=float)
        x = (u + 0.5) * self.width_m / self.width_px - self.width_m / 2
        y = (v + 0.5) * self.height_m / self.height_px - self.height_m / 2
        return self.center + self.R_world_screen @ np.array([x, y, 0.0])

    def viewer_pose(
        self, fov_rad: float, fill: float = 0.85
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, look_at, up) of a viewer camera that sees the image square and whole."""
        d = (self.height_m / 2) / np.tan(fov_rad / 2) / fill
        n = self.R_world_screen[:, 2]
        return self.center - d * n, self.center.copy(), -self.R_world_screen[:, 1]


def nearest_line(
    lines_px: np.ndarray, uv: np.ndarray, cx: float, cy: float, max_px: float
) -> int | None:
    """Index of the pixel-centred Hough line nearest to pixel ``uv`` within ``max_px``, or None."""
    L = np.atleast_2d(np.asarray(lines_px, dtype=float))
    if L.size == 0:
        return None
    d = np.abs(point_line_distance(np.array([uv[0] - cx, uv[1] - cy]), L))
    i = int(np.argmin(d))
    return i if d[i] <= max_px else None


def pick_line(
    events: np.ndarray,
    candidates_px: np.ndarray,
    uv: np.ndarray,
    camera,
    *,
    max_px: float = PICK_RADIUS_PX,
) -> np.ndarray | None:
    """The line under a click at pixel ``uv`` (pixel-centred Hough [θ, ρ]), or None.

    The events around the click give the line under the cursor (:func:`detect_near`); failing
    that, the nearest detected candidate within ``max_px`` is snapped onto the events along it.
    The answer must pass within ``max_px`` of the click.
    """
    from evtau.tracking.detector import detect_near, refine_line

    line = detect_near(events, uv, camera)
    if line is None:
        i = nearest_line(candidates_px, uv, camera.cx, camera.cy, max_px=max_px)
        if i is not None:
            line = refine_line(
                events, candidates_px[i], camera, band_px=6.0, iterations=4, newest=3000
            )
    if line is None or nearest_line(line, uv, camera.cx, camera.cy, max_px=max_px) is None:
        return None
    return line


def ground_segment_from_line(
    line_virtual: np.ndarray, T_world_virtual: np.ndarray, half_length_m: float = 2.0
) -> np.ndarray:
    """Back-project a virtual-plane normalized line onto the ground z = 0 (NED): a (2, 3) segment.

    The line and the camera centre span a plane; its intersection with the ground is the 3-D line.
    The segment is centred on the point nearest to the camera's nadir.
    """
    T = np.asarray(T_world_virtual, dtype=float)
    R, c = T[:3, :3], T[:3, 3]
    if c[2] >= 0:
        raise ValueError(f"the camera must be above the ground (z < 0 NED), got z = {c[2]:.3f} m")
    n_world = R @ homogeneous_from_line(line_virtual)  # normal of the plane through c and the line
    # the plane: n·(X − c) = 0; the ground: z = 0. Direction of the intersection:
    d = np.cross(n_world, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(d) < 1e-9:
        raise ValueError("the line is parallel to the ground's horizon; cannot back-project")
    d /= np.linalg.norm(d)
    # a point on both planes nearest to the nadir (c_x, c_y, 0)
    nadir = np.array([c[0], c[1], 0.0])
    nxy = np.array([n_world[0], n_world[1], 0.0])
    # solve n·(nadir + a·nxy − c) = 0 for a
    a = -float(n_world @ (nadir - c)) / float(n_world @ nxy)
    p = nadir + a * nxy
    return np.stack([p - half_length_m * d, p + half_length_m * d])
