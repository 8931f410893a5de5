"""Find a known ground pattern in the events before tracking starts.

The tracker starts from the pattern's projection through the vehicle's estimated pose. On PX4 that
estimate is off — SIH's EKF2 read 9° off in yaw, 0.2 m off in position and up to 0.6 m off in
height (../shared/px4-sitl/README.md) — and the projection then misses the strokes the camera sees
by tens of pixels and degrees: the tracker never locks on (issue 17). A real operator's pad is not
where the estimate thinks either.

So the events are back-projected onto the ground through the estimated pose, and the pattern is
fitted to them: with the estimate's errors, the pattern the camera sees lands on the ground
rotated by ψ, shifted by t and scaled by k = h_est / h_true about the camera's nadir n (a height
error scales the back-projection):

    g = n + k (R(ψ) q + t − n)          q: a nominal pattern point, g: where its events land

(ψ, k, t) maximise the events' density, blurred by the stroke half width, summed over points
sampled along the pattern's strokes: a grid over (ψ, k), the shift by FFT correlation, coarse on
4 cm cells then fine on 1 cm cells around the best. The pattern in the estimate's frame is then
R(ψ) q + t on the plane z = c_z + h_est / k, which the tracker, the goal and the servo use; the
estimate's own frame is kept for everything else.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from evtau.geometry.camera import Camera

__all__ = ["GroundFit", "locate_ground_pattern"]


@dataclass(frozen=True)
class GroundFit:
    """Where a ground pattern is in the estimate's frame (see the module docstring)."""

    yaw_rad: float
    """ψ: the pattern's rotation about the vertical from its nominal place."""
    shift_m: np.ndarray
    """t (2,): its north/east shift."""
    scale: float
    """k = h_est / h_true: how much higher the estimate puts the camera than it is."""
    plane_down_m: float
    """The pattern's plane, z (NED down) in the estimate's frame."""
    support: float
    """Fraction of the events within 1.5 stroke half widths of the fitted strokes."""
    support_nominal: float
    """The same fraction at the nominal place (ψ = 0, t = 0, k = 1)."""

    def pattern_from_world(
        self, position_m: np.ndarray, yaw_rad: float
    ) -> tuple[np.ndarray, float]:
        """A pose in the estimate's frame (position (3,), yaw) → the same pose relative to the
        pattern, in the frame where its segments are the nominal ones on z = 0."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        p = np.asarray(position_m, dtype=float)
        d = p[:2] - self.shift_m
        xy = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        return np.array([xy[0], xy[1], p[2] - self.plane_down_m]), float(yaw_rad - self.yaw_rad)

    def apply(self, segments_m: np.ndarray) -> np.ndarray:
        """The nominal segments (N, 2, 3) where the fit puts them: rotated, shifted, on the plane."""
        seg = np.asarray(segments_m, dtype=float)
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        R = np.array([[c, -s], [s, c]])
        out = seg.copy()
        out[..., :2] = seg[..., :2] @ R.T + self.shift_m
        out[..., 2] = self.plane_down_m
        return out


def _ground_points(events, camera: Camera, R_world_cam, c_world) -> np.ndarray:
    """Each event's ray met with the ground z = 0 (M, 2), rays that miss it dropped."""
    uv = np.stack([events["x"], events["y"]], axis=1).astype(float)
    xy = camera.normalized_from_pixel(uv)
    d = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(R_world_cam, float).T
    ok = d[:, 2] > 1e-6
    s = -c_world[2] / d[ok, 2]
    return c_world[:2] + s[:, None] * d[ok, :2]


def _stroke_points(segments_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points along each segment every ``spacing_m`` (P, 2), north/east."""
    pts = []
    for a, b in np.asarray(segments_m, float)[..., :2]:
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing_m)) + 1)
        pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    return np.concatenate(pts)


class _Density:
    """The events' ground density on a square grid of ``cell_m`` cells centred on ``center``
    and ``size_m`` wide at least (a power of two of cells), blurred by ``blur_m``."""

    def __init__(self, ground: np.ndarray, center: np.ndarray, size_m: float, cell_m, blur_m):
        self.cell = cell_m
        self.n = int(2 ** np.ceil(np.log2(size_m / cell_m)))
        self.origin = center - self.n * cell_m / 2
        idx = np.floor((ground - self.origin) / cell_m).astype(int)
        ok = np.all((idx >= 0) & (idx < self.n), axis=1)
        img = np.zeros((self.n, self.n), np.float32)
        np.add.at(img, (idx[ok, 0], idx[ok, 1]), 1.0)
        sigma = max(blur_m / cell_m, 0.5)
        self.image = cv2.GaussianBlur(img, (0, 0), sigma)
        self.spectrum = np.fft.rfft2(self.image)

    def best_shift(self, points: np.ndarray, max_shift_m: float) -> tuple[float, np.ndarray]:
        """The shift (2,) within ±max_shift_m maximising Σ density(points + shift), and the sum."""
        idx = np.floor((points - self.origin) / self.cell).astype(int)
        ok = np.all((idx >= 0) & (idx < self.n), axis=1)
        tmpl = np.zeros((self.n, self.n), np.float32)
        np.add.at(tmpl, (idx[ok, 0], idx[ok, 1]), 1.0)
        corr = np.fft.irfft2(self.spectrum * np.conj(np.fft.rfft2(tmpl)), s=tmpl.shape)
        r = int(max_shift_m / self.cell)
        window = np.roll(np.roll(corr, r, axis=0), r, axis=1)[: 2 * r + 1, : 2 * r + 1]
        i, j = np.unravel_index(int(np.argmax(window)), window.shape)
        return float(window[i, j]), np.array([i - r, j - r], float) * self.cell


_SCALE_STEP = 1.06
"""The coarse search's ratio between neighbouring scales."""


def locate_ground_pattern(
    events: np.ndarray,
    camera: Camera,
    R_world_cam: np.ndarray,
    c_world: np.ndarray,
    segments_m: np.ndarray,
    stroke_width_m: float,
    *,
    max_yaw_deg: float = 25.0,
    scale_range: tuple[float, float] = (0.6, 1.6),
    max_shift_m: float = 0.6,
) -> GroundFit | None:
    """Fit a ground pattern (nominal segments (N, 2, 3) on z = 0) to the events seen from an
    estimated camera pose (``R_world_cam`` (3, 3), centre ``c_world`` (3,), NED, above the
    ground); None when too few events meet the ground (fewer than 200).

    ``scale_range`` bounds the estimate's height over the true one: PX4 SITL's EKF2 put the
    camera 2.44 m up where SIH's truth had 1.69 m (k = 1.44) after a climb from the last
    maneuver's goal, where (0.8, 1.25) found only 20 % of the events on the strokes and the
    station tracked lines beside the pad."""
    c = np.asarray(c_world, dtype=float)
    if c.shape != (3,) or not c[2] < 0:
        raise ValueError(f"c_world: expected a camera centre above the ground (z < 0), got {c}")
    ground = _ground_points(events, camera, R_world_cam, c)
    if len(ground) < 200:
        return None
    nadir = c[:2]
    h = -c[2]
    extent = h * max(camera.width / camera.fx, camera.height / camera.fy) / 2 + 2 * max_shift_m
    q = _stroke_points(segments_m, 0.01)
    half_w = stroke_width_m / 2

    def template(psi: float, k: float) -> np.ndarray:
        cs, sn = np.cos(psi), np.sin(psi)
        return nadir + k * (q @ np.array([[cs, sn], [-sn, cs]]) - nadir)

    def search(density: _Density, psis, ks, max_shift: float, offset=(0.0, 0.0)):
        """The best (ψ, k, shift) of a grid, the shift within ±max_shift of ``offset``."""
        best = (-1.0, 0.0, 1.0, np.zeros(2))
        for psi in psis:
            for k in ks:
                score, shift = density.best_shift(template(psi, k) + offset, max_shift)
                if score > best[0]:
                    best = (score, psi, k, np.asarray(offset) + shift)
        return best[1:]

    # coarse: 4 cm cells over the whole view, 3° steps (1.3 cm at the pad's 0.5 m radius, a
    # third of a cell) and 6 % steps of scale (geometric: a height error is a ratio)
    coarse = _Density(ground, nadir, 2 * extent, 0.04, max(half_w, 0.04))
    n_k = int(np.ceil(np.log(scale_range[1] / scale_range[0]) / np.log(_SCALE_STEP))) + 1
    psi, k, shift = search(
        coarse,
        np.radians(np.arange(-max_yaw_deg, max_yaw_deg + 1e-9, 3.0)),
        scale_range[0] * _SCALE_STEP ** np.arange(n_k),
        max_shift_m,
    )
    # fine: 1 cm cells over the pattern's neighbourhood, 0.25° and 0.5 % steps about the coarse
    # grid's point (half its steps either side)
    pts = template(psi, k) + shift
    center = (pts.min(axis=0) + pts.max(axis=0)) / 2
    size = float(np.max(pts.max(axis=0) - pts.min(axis=0))) + 0.4
    fine = _Density(ground, center, size, 0.01, max(half_w, 0.01))
    psis = psi + np.radians(np.arange(-1.5, 1.5 + 1e-9, 0.25))
    ks = k * (1.0 + np.arange(-0.035, 0.035 + 1e-9, 0.005))
    psi, k, shift = search(fine, psis, ks, 0.1, shift)

    def support(pts: np.ndarray, k: float) -> float:
        # the strokes' width scales with the pattern (a height error widens them on the ground)
        near = _near_strokes(ground, pts, 1.5 * k * max(half_w, 0.01))
        return float(np.count_nonzero(near)) / len(ground)

    return GroundFit(
        yaw_rad=float(psi),
        shift_m=shift / k,
        scale=float(k),
        plane_down_m=float(c[2] + h / k),
        support=support(template(psi, k) + shift, k),
        support_nominal=support(q, 1.0),
    )


def _near_strokes(points: np.ndarray, stroke_points: np.ndarray, radius_m: float) -> np.ndarray:
    """Which ``points`` lie within ``radius_m`` of a stroke point (a 1 cm grid lookup)."""
    cell = radius_m
    lo = stroke_points.min(axis=0) - 2 * cell
    shape = np.ceil((stroke_points.max(axis=0) + 2 * cell - lo) / cell).astype(int) + 1
    occupied = np.zeros(tuple(shape), bool)
    idx = np.floor((stroke_points - lo) / cell).astype(int)
    occupied[idx[:, 0], idx[:, 1]] = True
    occupied = cv2.dilate(occupied.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    pi = np.floor((points - lo) / cell).astype(int)
    ok = np.all((pi >= 0) & (pi < shape), axis=1)
    out = np.zeros(len(points), bool)
    out[ok] = occupied[pi[ok, 0], pi[ok, 1]]
    return out
