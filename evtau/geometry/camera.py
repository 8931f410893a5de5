"""Pinhole camera with radial-tangential distortion; projection of 3-D points and segments.

Pixels: u right, v down, origin at the centre of the top-left pixel. Normalized coordinates
x = (u − cx)/fx, y = (v − cy)/fy. Distortion is OpenCV's (k1, k2, p1, p2, k3) model applied in
normalized coordinates; undistortion inverts it by fixed-point iteration.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evtau._configbase import ConfigError, load_toml

__all__ = ["Camera", "read_calibration"]


def _check_points(p: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2), got {p.shape}")
    return p


@dataclass(frozen=True)
class Camera:
    """Intrinsics of one camera. Build with :meth:`from_config` or directly."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def from_config(cls, cfg: Any) -> Camera:
        """From a :class:`evtau.config.CameraConfig`."""
        return cls(cfg.width, cfg.height, cfg.fx, cfg.fy, cfg.cx, cfg.cy, tuple(cfg.distortion))

    @property
    def K(self) -> np.ndarray:
        """The 3×3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.distortion)

    # --- pixel ↔ normalized -------------------------------------------------------------------
    def normalized_from_pixel(self, uv: np.ndarray, *, undistort: bool = True) -> np.ndarray:
        """Pixels (..., 2) → undistorted normalized coordinates (..., 2)."""
        uv = _check_points(uv, "normalized_from_pixel")
        xy = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], -1)
        return self.undistort_normalized(xy) if undistort and self.has_distortion else xy

    def pixel_from_normalized(self, xy: np.ndarray, *, distort: bool = True) -> np.ndarray:
        """Undistorted normalized coordinates (..., 2) → pixels (..., 2)."""
        xy = _check_points(xy, "pixel_from_normalized")
        if distort and self.has_distortion:
            xy = self.distort_normalized(xy)
        return np.stack([xy[..., 0] * self.fx + self.cx, xy[..., 1] * self.fy + self.cy], -1)

    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Apply (k1, k2, p1, p2, k3) to normalized points (..., 2)."""
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], -1)

    def undistort_normalized(self, xyd: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Invert :meth:`distort_normalized` (fixed-point iteration, as OpenCV's undistortPoints)."""
        k1, k2, p1, p2, k3 = self.distortion
        xd, yd = xyd[..., 0], xyd[..., 1]
        x, y = xd.copy(), yd.copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x = (xd - dx) / radial
            y = (yd - dy) / radial
        return np.stack([x, y], -1)

    def in_view(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of *undistorted* pixels (..., 2) that the lens puts on the sensor.

        The same as :meth:`in_image` without distortion; with it, the point is distorted first
        (a barrel lens sees undistorted pixels beyond the sensor's rectangle, e.g. at its corners).
        """
        uv = _check_points(uv, "in_view")
        if not self.has_distortion:
            return self.in_image(uv, margin)
        xy = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], -1)
        return self.in_image(self.pixel_from_normalized(xy), margin)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of pixels (..., 2) inside the sensor (pixel centres −0.5 … W−0.5)."""
        uv = _check_points(uv, "in_image")
        return (
            (uv[..., 0] >= -0.5 + margin)
            & (uv[..., 0] <= self.width - 0.5 - margin)
            & (uv[..., 1] >= -0.5 + margin)
            & (uv[..., 1] <= self.height - 0.5 - margin)
        )

    # --- projection ---------------------------------------------------------------------------
    @staticmethod
    def normalized_from_camera_points(p_cam: np.ndarray) -> np.ndarray:
        """3-D points in the camera frame (N, 3) → normalized coordinates (N, 2); z must be > 0."""
        p_cam = np.asarray(p_cam, dtype=float)
        if p_cam.ndim == 0 or p_cam.shape[-1] != 3:
            raise ValueError(f"expected points of shape (..., 3), got {p_cam.shape}")
        return p_cam[..., :2] / p_cam[..., 2:3]

    def project(
        self, p_world: np.ndarray, T_world_cam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (N, 3) seen from pose ``T_world_cam`` (4, 4).

        Returns pixels (N, 2) and a mask (N,) of points in front of the camera.
        """
        p_world = np.atleast_2d(np.asarray(p_world, dtype=float))
        if p_world.shape[-1] != 3:
            raise ValueError(f"project: expected points of shape (N, 3), got {p_world.shape}")
        R_wc, t_wc = T_world_cam[:3, :3], T_world_cam[:3, 3]
        p_cam = (p_world - t_wc) @ R_wc  # R_cam_world @ (p − t), row-wise
        front = p_cam[:, 2] > 1e-9
        z = np.where(front, p_cam[:, 2], 1.0)
        xy = p_cam[:, :2] / z[:, None]
        return self.pixel_from_normalized(xy), front

    def project_segments(
        self, segments_world: np.ndarray, T_world_cam: np.ndarray, near: float = 1e-3
    ) -> tuple[np.ndarray, np.ndarray]:
        """Project world segments (N, 2, 3), clipped to the part in front of the camera.

        Returns the undistorted normalized endpoints (N, 2, 2) and a mask (N,) of segments with a
        visible part (z > ``near``). The line through a segment is straight in normalized
        coordinates; distortion bends it in pixels.
        """
        seg = np.asarray(segments_world, dtype=float)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3):
            raise ValueError(f"project_segments: expected shape (N, 2, 3), got {seg.shape}")
        R_wc, t_wc = T_world_cam[:3, :3], T_world_cam[:3, 3]
        p = (seg - t_wc) @ R_wc
        a, b = p[:, 0].copy(), p[:, 1].copy()
        za, zb = a[:, 2], b[:, 2]
        visible = (za > near) | (zb > near)
        # clip the end behind the near plane onto it
        for end, other in ((a, b), (b, a)):
            behind = (end[:, 2] <= near) & visible
            if np.any(behind):
                s = (near - end[behind, 2]) / (other[behind, 2] - end[behind, 2])
                end[behind] = end[behind] + s[:, None] * (other[behind] - end[behind])
        za = np.where(visible, a[:, 2], 1.0)
        zb = np.where(visible, b[:, 2], 1.0)
        xy = np.stack([a[:, :2] / za[:, None], b[:, :2] / zb[:, None]], axis=1)
        return xy, visible


def read_calibration(path: str | Path) -> dict[str, Any]:
    """Read intrinsics from a calibration file, as ``camera`` config keys.

    Accepts a TOML file with a ``[camera]`` table (width, height, fx, fy, cx, cy, distortion) or an
    RPG Event Camera Dataset ``calib.txt`` (one line: fx fy cx cy k1 k2 p1 p2 k3).
    """
    p = Path(path)
    if p.suffix == ".toml":
        data = load_toml(p)
        cam = data.get("camera")
        if not isinstance(cam, dict):
            raise ConfigError(f"{p}: expected a [camera] table")
        allowed = {"width", "height", "fx", "fy", "cx", "cy", "distortion", "model"}
        unknown = sorted(set(cam) - allowed)
        if unknown:
            raise ConfigError(
                f"{p}: unknown key camera.{unknown[0]}; known keys: {sorted(allowed)}"
            )
        return dict(cam)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read calibration file: {exc}") from None
    words = text.split()
    try:
        values = [float(w) for w in words]
    except ValueError:
        raise ConfigError(
            f"{p}: expected numbers 'fx fy cx cy k1 k2 p1 p2 k3', got {text[:60]!r}"
        ) from None
    if len(values) not in (4, 8, 9):
        raise ConfigError(
            f"{p}: expected 4, 8 or 9 numbers (fx fy cx cy k1 k2 p1 p2 k3), got {len(values)}"
        )
    dist = [*values[4:], 0.0, 0.0, 0.0, 0.0, 0.0][:5]
    return {"fx": values[0], "fy": values[1], "cx": values[2], "cy": values[3], "distortion": dist}
