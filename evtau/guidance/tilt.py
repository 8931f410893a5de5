"""The tilt of the vehicle's attitude estimate, seen in the tracked lines of a level ground pattern.

Eq. 6–7 put the tracked lines on the virtual (gravity-aligned) image plane with the vehicle's
roll and pitch. PX4 reports EKF2's estimate of them, and on PX4 v1.15.4 SITL it was off from SIH's
truth by 1–3.4° for whole flights (2026-12-23: pitch +2.5 … +3.4° from takeoff to done). A tilt
error δ tilts the virtual plane: the IBVS law then lays the lines on the goal lines with the camera
h·tan δ from the goal, 5 cm at 1 m for 3°, whatever the tracker's accuracy. The image itself says
where the ground is:

- A level camera over level ground sees it through a similarity; a tilted one through a
  homography H whose third row is not (0, 0, 1). From ≥ 4 lines of the known pattern, the dual
  DLT (a plane line L and its image l satisfy L ∝ Hᵀ l) gives H from the pattern's plane to the
  virtual image; its columns are λ [r₁ r₂ t], and r₁ × r₂ is the ground's normal in the virtual
  camera's frame (:func:`ground_normal_from_lines`). It does not depend on where the camera is,
  only on how it is turned.
- The smallest rotation taking that normal onto the normal a truly level virtual camera would see
  is the estimate's tilt error; :func:`corrected_roll_pitch` applies it to roll and pitch.
- :class:`TiltBias` low-passes the difference (corrected − estimated roll and pitch): the bias
  drifts over seconds, a single frame's lines are noisy (0.2° at 1 m, 0.5° at 2.5 m for the
  pad's 1 m square with 0.3 px / 0.15° line noise). Samples taken while the vehicle turns
  quickly are skipped: its attitude and the lines are not sampled at the same instant.
- Four lines fix H exactly, so one wrong line is not seen in its sample: on PX4 SITL a healthy,
  fresh line 2–3.4° off its stroke for 100 ms gave samples 5–11° off the truth (2026-12-25, 22
  flights: the samples' error p50 0.35°, p90 1.2°; from the true lines 0.02° / 0.07°, so the
  lines, not the timing). Once the bias has been measured for ``tau_s``, a sample moves it by at
  most its gain × ``step_rad`` (a Huber mean): at the gain 0.04 of a 20 ms period, five samples
  7° off shift it by 0.2°, not 1.4°.

This is not in the paper, which trusts the IMU's attitude. Rotation about the ground's normal
(yaw) is not observable this way and is left alone: the θ gaps servo it.
"""

from __future__ import annotations

import math

import numpy as np

from evtau.geometry.frames import matrix_from_axis_angle, skew, virtual_from_camera_rotation
from evtau.geometry.lines import homogeneous_from_line, line_from_points
from evtau.guidance.visual_velocity import MEASURE_GAP_S

__all__ = [
    "TiltBias",
    "corrected_roll_pitch",
    "ground_normal_from_lines",
    "level_plane_coordinates",
]

_LEVEL_TOL_M = 0.01
"""Segments whose heights differ by more than this are not a level pattern: no tilt is read."""


def level_plane_coordinates(segments_world: np.ndarray) -> np.ndarray | None:
    """The (N, 2, 2) north/east coordinates of level world segments (N, 2, 3), about their
    centroid, or None when they are not all at one height (not a level pattern)."""
    seg = np.asarray(segments_world, dtype=float)
    if seg.ndim != 3 or seg.shape[1:] != (2, 3):
        raise ValueError(f"segments_world: expected shape (N, 2, 3), got {seg.shape}")
    z = seg[..., 2]
    if not np.all(np.isfinite(seg)) or np.ptp(z) > _LEVEL_TOL_M:
        return None
    xy = seg[..., :2]
    return xy - xy.reshape(-1, 2).mean(axis=0)


def ground_normal_from_lines(
    lines: np.ndarray, segments_xy: np.ndarray
) -> tuple[np.ndarray, float] | None:
    """The plane's normal (3,) in the camera frame, from its lines seen by the camera.

    ``lines`` (N, 2) are normalized image lines [θ, ρ] (x cos θ + y sin θ = ρ), ``segments_xy``
    (N, 2, 2) the same lines' segments in the plane's own coordinates (m), N ≥ 4 with no three
    through one point. Returns (n, conditioning): n = r₁ × r₂ of H = λ [r₁ r₂ t] (the plane's
    third axis, right-handed with its coordinates), and the ratio of the two smallest singular
    values of the DLT system over the largest (small: the lines barely fix H). None when the
    lines do not determine H.
    """
    lines = np.asarray(lines, dtype=float)
    segments_xy = np.asarray(segments_xy, dtype=float)
    if lines.ndim != 2 or lines.shape[1] != 2 or segments_xy.shape != (len(lines), 2, 2):
        raise ValueError(
            f"expected lines (N, 2) and segments_xy (N, 2, 2), got {lines.shape} and "
            f"{segments_xy.shape}"
        )
    if len(lines) < 4:
        return None
    L = homogeneous_from_line(line_from_points(segments_xy[:, 0], segments_xy[:, 1]))
    ell = homogeneous_from_line(lines)
    # L × (M ℓ) = 0 with M = Hᵀ: [L]× M ℓ, and M ℓ = kron(I, ℓᵀ) vec(M)
    rows = [skew(Li) @ np.kron(np.eye(3), li[None, :]) for Li, li in zip(L, ell, strict=True)]
    _, s, Vt = np.linalg.svd(np.vstack(rows))
    H = Vt[-1].reshape(3, 3).T
    n = np.cross(H[:, 0], H[:, 1])  # λ² r₁ × r₂: the sign of λ cancels
    norm = float(np.linalg.norm(n))
    if not (norm > 0.0 and np.isfinite(norm)):
        return None
    return n / norm, float(s[-2] / s[0])


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector ``a`` onto unit vector ``b``."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c <= -1.0 + 1e-12:
        raise ValueError("the normals are opposite: no smallest rotation")
    s = float(np.linalg.norm(v))
    return matrix_from_axis_angle(v * (math.atan2(s, c) / s) if s > 0.0 else v)


def corrected_roll_pitch(
    roll: float, pitch: float, R_body_cam: np.ndarray, normal_virtual: np.ndarray
) -> tuple[float, float]:
    """Roll and pitch (rad) that make ``normal_virtual``, the ground's normal (world down) seen
    on the virtual plane of (``roll``, ``pitch``), point straight down as seen from a level
    camera: the estimate corrected by the smallest rotation that levels the seen ground."""
    R_bc = np.asarray(R_body_cam, dtype=float)
    expected = R_bc.T @ np.array([0.0, 0.0, 1.0])  # world down in a level camera's frame
    R_fix = _rotation_between(np.asarray(normal_virtual, dtype=float), expected)
    # Ry(θ') Rx(φ') = R_bc R_fix R_virtual_cam R_bcᵀ (Eq. 6–7's rotation, corrected)
    M = R_bc @ R_fix @ virtual_from_camera_rotation(roll, pitch, R_bc) @ R_bc.T
    return float(math.atan2(M[2, 1], M[2, 2])), float(math.asin(-np.clip(M[2, 0], -1.0, 1.0)))


class TiltBias:
    """The estimate's roll and pitch bias (2,) rad, seen in the lines: low-passed with
    ``tau_s``, one sample per ``period_s`` at most, never larger than ``limit_rad``. A sample
    further than ``limit_rad`` from the bias so far, from lines that barely fix the plane, or
    taken while the body turns faster than ``max_rate_rad_s`` is skipped; once measured for
    ``tau_s``, a sample's pull on the bias is limited to ``step_rad`` (0: unlimited). The
    corrected attitude is (roll, pitch) + :attr:`value`."""

    def __init__(
        self,
        tau_s: float = 0.5,
        limit_rad: float = math.radians(6.0),
        max_rate_rad_s: float = math.radians(15.0),
        period_s: float = 0.02,
        min_conditioning: float = 1e-3,
        step_rad: float = math.radians(1.0),
    ) -> None:
        self.tau_s = float(tau_s)
        self.step_rad = float(step_rad)
        self.limit_rad = float(limit_rad)
        self.max_rate_rad_s = float(max_rate_rad_s)
        self.period_s = float(period_s)
        self.min_conditioning = float(min_conditioning)
        self.value = np.zeros(2)
        self.samples = 0
        self.measured_s = 0.0
        """Seconds spanned by the accepted samples since the last reset."""
        self._t_try = math.nan  # the last update's time
        self._t = math.nan  # the last accepted sample's

    def reset(self) -> None:
        self.value = np.zeros(2)
        self.samples = 0
        self.measured_s = 0.0
        self._t_try = self._t = math.nan

    def due(self, t: float) -> bool:
        """Whether a sample is due at ``t`` (one per ``period_s``)."""
        return not (np.isfinite(self._t_try) and self._t_try <= t < self._t_try + self.period_s)

    def update(
        self,
        t: float,
        lines_virtual: np.ndarray,
        segments_xy: np.ndarray,
        roll: float,
        pitch: float,
        body_rate_rad_s: float,
        R_body_cam: np.ndarray,
    ) -> np.ndarray:
        """One sample: the tracked ``lines_virtual`` (N, 2) on the virtual plane of the
        *uncorrected* (``roll``, ``pitch``), their pattern segments ``segments_xy`` (N, 2, 2),
        the body's roll/pitch rate magnitude. Returns the bias (2,) rad."""
        self._t_try = t
        if not (abs(body_rate_rad_s) <= self.max_rate_rad_s and math.isfinite(roll + pitch)):
            return self.value
        seen = ground_normal_from_lines(lines_virtual, segments_xy)
        if seen is None or not seen[1] >= self.min_conditioning:
            return self.value
        try:
            r, p = corrected_roll_pitch(roll, pitch, R_body_cam, seen[0])
        except ValueError:
            return self.value
        sample = np.array([r - roll, p - pitch])
        # an outlier is judged against the bias so far, not against zero: a gate about zero
        # would keep the small side of a large bias's noisy samples and bias the mean
        if not (np.all(np.isfinite(sample)) and np.hypot(*(sample - self.value)) <= self.limit_rad):
            return self.value
        dt = t - self._t if np.isfinite(self._t) and t > self._t else 0.0
        self._t = t
        self.samples += 1
        self.measured_s += min(dt, MEASURE_GAP_S)
        # the mean of the first samples, then a low-pass: no slow climb from zero
        a = max(1.0 / self.samples, 1.0 - math.exp(-dt / self.tau_s))
        pull = sample - self.value
        size = float(np.hypot(*pull))
        if self.step_rad > 0.0 and self.measured_s >= self.tau_s and size > self.step_rad:
            pull *= self.step_rad / size  # measured: one wrong line's samples barely move it
        value = self.value + a * pull
        size = float(np.hypot(*value))
        self.value = value if size <= self.limit_rad else value * (self.limit_rad / size)
        return self.value
