"""Synthetic event recordings of moving line segments, with analytic ground truth.

A stand-in for the simulator when testing and benchmarking the tracker: segments of a pattern
rotate and translate smoothly over the sensor; each segment emits events at a fixed rate, spread
along the segment with a Gaussian edge profile across it, plus uniform background noise.
Everything is seeded and vectorised (no per-event Python).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.camera import Camera
from evtau.geometry.lines import line_from_points

__all__ = ["MovingSegments", "grid_pattern", "line_error_px", "square_pattern"]

DAVIS346 = Camera(346, 260, 220.0, 220.0, 172.5, 129.5)


def square_pattern(half_size: float = 60.0) -> np.ndarray:
    """Four segments of a square centred on the image, shape (4, 2, 2) (centred px)."""
    h = half_size
    c = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)


def grid_pattern(n_lines: int, width: float = 300.0, height: float = 220.0) -> np.ndarray:
    """``n_lines`` segments: half near-vertical, half near-horizontal, evenly spaced (n, 2, 2)."""
    nv = n_lines // 2 + n_lines % 2
    nh = n_lines // 2
    segs = []
    for i in range(nv):
        x = -width / 2 + width * (i + 0.5) / nv
        segs.append([[x - 4.0, -height / 2], [x + 4.0, height / 2]])
    for i in range(nh):
        y = -height / 2 + height * (i + 0.5) / nh
        segs.append([[-width / 2, y + 3.0], [width / 2, y - 3.0]])
    return np.asarray(segs, dtype=float)


@dataclass(frozen=True)
class MovingSegments:
    """Segments (N, 2, 2) in centred px moving by rotation ω t and translation A sin(2π f t + φ).

    Centred px are undistorted: with a camera that has lens distortion, the events land where
    the lens puts the segments' points on the sensor.

    ``pose(t)`` = (angle, shift): segment points p move to R(ω t) p + shift(t).
    """

    segments: np.ndarray
    camera: Camera = DAVIS346
    omega_rad_s: float = 0.3
    amplitude_px: tuple[float, float] = (15.0, 10.0)
    frequency_hz: float = 0.5
    center_px: tuple[float, float] = (0.0, 0.0)

    def pose(self, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_us, dtype=float) * 1e-6
        angle = self.omega_rad_s * t
        ph = 2.0 * np.pi * self.frequency_hz * t
        shift = np.stack(
            [self.amplitude_px[0] * np.sin(ph), self.amplitude_px[1] * np.sin(ph + 1.0)], axis=-1
        )
        return angle, shift

    def segments_at(self, t_us: float) -> np.ndarray:
        """Segment endpoints (N, 2, 2) in centred px at time ``t_us``."""
        angle, shift = self.pose(np.asarray(t_us, dtype=float))
        c, s = np.cos(angle), np.sin(angle)
        R = np.array([[c, -s], [s, c]])
        return self.segments @ R.T + shift + np.asarray(self.center_px)

    def lines_at(self, t_us: float) -> np.ndarray:
        """Ground-truth lines (N, 2), canonical [θ, ρ] in centred px."""
        seg = self.segments_at(t_us)
        return line_from_points(seg[:, 0], seg[:, 1])

    def events(
        self,
        duration_s: float,
        rate_per_line_hz: float = 100_000.0,
        noise_rate_hz: float = 20_000.0,
        edge_sigma_px: float = 0.5,
        seed: int = 0,
        t0_us: int = 0,
    ) -> np.ndarray:
        """A time-ordered recording (EVENT_DTYPE) of ``duration_s`` seconds."""
        rng = np.random.default_rng(seed)
        cam = self.camera
        n_seg = len(self.segments)
        counts = rng.poisson(rate_per_line_hz * duration_s, size=n_seg)
        n_noise = rng.poisson(noise_rate_hz * duration_s)
        total = int(counts.sum()) + int(n_noise)
        t = np.sort(rng.integers(0, round(duration_s * 1e6), size=total)) + t0_us
        # assign events to segments (or noise) at random, keeping time order
        owner = np.repeat(np.arange(n_seg + 1), np.append(counts, n_noise))
        rng.shuffle(owner)
        uv = np.empty((total, 2))
        line_ev = owner < n_seg
        idx = owner[line_ev]
        angle, shift = self.pose(t[line_ev])
        s = rng.random(idx.size)
        p0 = self.segments[idx, 0]
        p1 = self.segments[idx, 1]
        p = p0 + s[:, None] * (p1 - p0)
        d = p1 - p0
        nrm = np.stack([-d[:, 1], d[:, 0]], axis=-1) / np.hypot(d[:, 0], d[:, 1])[:, None]
        p = p + nrm * rng.normal(0.0, edge_sigma_px, size=idx.size)[:, None]
        c, sn = np.cos(angle), np.sin(angle)
        q = np.stack([c * p[:, 0] - sn * p[:, 1], sn * p[:, 0] + c * p[:, 1]], axis=-1) + shift
        q += np.asarray(self.center_px)
        uv[line_ev] = q + [cam.cx, cam.cy]
        if cam.has_distortion:  # the segments are straight in undistorted px: bend them
            uv[line_ev] = cam.pixel_from_normalized(
                cam.normalized_from_pixel(q + [cam.cx, cam.cy], undistort=False)
            )
        uv[~line_ev, 0] = rng.uniform(-0.5, cam.width - 0.5, size=int((~line_ev).sum()))
        uv[~line_ev, 1] = rng.uniform(-0.5, cam.height - 0.5, size=int((~line_ev).sum()))
        uv = np.rint(uv)
        keep = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        ev = np.empty(int(keep.sum()), dtype=EVENT_DTYPE)
        ev["t"] = t[keep]
        ev["x"] = uv[keep, 0]
        ev["y"] = uv[keep, 1]
        ev["p"] = rng.integers(0, 2, size=ev.size)
        return ev

    def render_aps(self, t_us: float, seed: int = 0) -> np.ndarray:
        """An APS-like grey image (H, W) uint8 of the segments at ``t_us`` (dark lines, noise)."""
        import cv2

        cam = self.camera
        img = np.full((cam.height, cam.width), 170, dtype=np.uint8)
        for a, b in self.segments_at(t_us):
            pa = tuple(int(round(v * 16)) for v in (a[0] + cam.cx, a[1] + cam.cy))
            pb = tuple(int(round(v * 16)) for v in (b[0] + cam.cx, b[1] + cam.cy))
            cv2.line(img, pa, pb, 40, thickness=3, lineType=cv2.LINE_AA, shift=4)
        noise = np.random.default_rng(seed).normal(0.0, 6.0, img.shape)
        return np.clip(img + noise, 0, 255).astype(np.uint8)


def line_error_px(
    lines_px: np.ndarray, segments_px: np.ndarray, camera: Camera | None = None
) -> np.ndarray:
    """Mean distance (N,) from points along each true segment (N, 2, 2) to its tracked line.

    Only the part of a segment inside the sensor counts (when ``camera`` is given), as the paper's
    Canny-pixel-to-line distance does.
    """
    lines = np.asarray(lines_px, dtype=float)
    seg = np.asarray(segments_px, dtype=float)
    s = np.linspace(0.0, 1.0, 64)
    pts = seg[:, None, 0] + s[None, :, None] * (seg[:, None, 1] - seg[:, None, 0])  # (N, 64, 2)
    d = np.abs(
        pts[..., 0] * np.cos(lines[:, None, 0])
        + pts[..., 1] * np.sin(lines[:, None, 0])
        - lines[:, None, 1]
    )
    if camera is not None:
        inside = (np.abs(pts[..., 0]) <= camera.width / 2) & (
            np.abs(pts[..., 1]) <= camera.height / 2
        )
        d = np.where(inside, d, np.nan)
        return np.nanmean(d, axis=1)
    return d.mean(axis=1)
