"""The paper's two baseline line extractors (Section V-A, Table II), for side-by-side benchmarks.

- **Method 1**: OpenCV Canny + Hough on the APS (grey) frames.
- **Method 2**: OpenCV Hough on binary images of the last N events (N = ``frame_events``, 2000).

Both keep the same line set current as the tracker does: each frame's Hough peaks are associated
with the tracked lines by the tracker's own rule (:mod:`evtau.tracking.frame_tracker`): the peak
at minimum Manhattan Hough distance |Δθ|·s + |Δρ| within the association gates, one peak per
line (the nearer line keeps a peak two lines claim). A line with no peak keeps its estimate. The
Hough resolution is the tracker's (``tracker.frames.hough_theta_deg``, ``hough_rho_px``). Lines are canonical
[θ, ρ] in centred pixels, as everywhere in evtau; OpenCV's ρ is taken from the image corner.
"""

from __future__ import annotations

import math

import numpy as np

from evtau.geometry.camera import Camera
from evtau.tracking.params import TrackerConfig

__all__ = ["HoughBaseline", "associate_peaks", "event_image"]


def associate_peaks(
    lines: np.ndarray,
    peaks: np.ndarray,
    gate_theta: float,
    gate_rho: float,
    theta_scale: float,
) -> np.ndarray:
    """Lines (N, 2) moved onto their associated peaks (M, 2); the rule in the module docstring."""
    out = np.array(lines, dtype=float, copy=True)
    if len(peaks) == 0 or len(out) == 0:
        return out
    d = peaks[None, :, 0] - out[:, None, 0]
    n = np.floor((d + 0.5 * math.pi) / math.pi)  # the peak's representation nearest each line
    dt = d - n * math.pi
    rho = np.where(n % 2 == 0, 1.0, -1.0) * peaks[None, :, 1]
    dr = rho - out[:, None, 1]
    cost = np.abs(dt) * theta_scale + np.abs(dr)
    cost[(np.abs(dt) > gate_theta) | (np.abs(dr) > gate_rho)] = np.inf
    best = np.argmin(cost, axis=1)
    best_cost = cost[np.arange(len(out)), best]
    for line in np.argsort(best_cost):  # nearer lines claim their peak first
        if not np.isfinite(best_cost[line]):
            break
        peak = best[line]
        if np.isinf(cost[:, peak]).all():  # already taken
            continue
        out[line] = (out[line, 0] + dt[line, peak], rho[line, peak])
        cost[:, peak] = np.inf
    return out


def event_image(events: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Binary image (H, W) uint8 of the pixels with at least one event; ``image`` is reused."""
    image[:] = 0
    image[events["y"], events["x"]] = 255
    return image


class HoughBaseline:
    """One of the paper's baselines keeping ``lines`` current, one frame at a time."""

    def __init__(
        self, config: TrackerConfig, camera: Camera, lines: np.ndarray, min_votes: int
    ) -> None:
        self.lines = np.array(lines, dtype=float, copy=True)
        self._camera = camera
        self._theta_res = math.radians(config.frames.hough_theta_deg)
        self._rho_res = float(config.frames.hough_rho_px)
        self._min_votes = int(min_votes)
        self._gates = (
            math.radians(config.frames.assoc_gate_theta_deg),
            float(config.frames.assoc_gate_rho_px),
            float(config.frames.theta_scale_px),
        )
        self._image = np.zeros((camera.height, camera.width), dtype=np.uint8)

    def peaks(self, binary: np.ndarray) -> np.ndarray:
        """Hough peaks (M, 2) of a binary image, [θ, ρ] in centred pixels."""
        import cv2

        found = cv2.HoughLines(binary, self._rho_res, self._theta_res, self._min_votes)
        if found is None:
            return np.empty((0, 2))
        rho, theta = found[:, 0, 0].astype(float), found[:, 0, 1].astype(float)
        cam = self._camera
        return np.stack([theta, rho - (cam.cx * np.cos(theta) + cam.cy * np.sin(theta))], axis=1)

    def update(self, binary: np.ndarray) -> np.ndarray:
        """Associate one frame's peaks; returns the line set (N, 2)."""
        self.lines = associate_peaks(self.lines, self.peaks(binary), *self._gates)
        return self.lines

    def aps_frame(self, grey: np.ndarray) -> np.ndarray:
        """Method 1: Canny edges of an APS frame, then :meth:`update`."""
        import cv2

        return self.update(cv2.Canny(grey, 50, 150))

    def event_frame(self, events: np.ndarray) -> np.ndarray:
        """Method 2: the binary image of ``events``, then :meth:`update`."""
        return self.update(event_image(events, self._image))
