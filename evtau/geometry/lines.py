"""Image lines in normal form ρ = x cos θ + y sin θ.

A line is an array ``[θ, ρ]``; a set of lines has shape (N, 2). (θ, ρ) and (θ + π, −ρ) are the same
line: the canonical form has θ in [0, π). Differences of θ are circular, differences of ρ
Euclidean; two lines are compared in the representation that makes them closest.

Two coordinate systems use this form (shared/DESIGN.md): the tracker's Hough space, in pixels
centred on the principal point (u − cx, v − cy), and guidance, in normalized coordinates.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "as_lines",
    "canonical",
    "closest_representation",
    "homogeneous_from_line",
    "hough_from_normalized",
    "line_from_homogeneous",
    "line_from_points",
    "line_through_homography",
    "line_through_rotation",
    "normalized_from_hough",
    "point_line_distance",
    "theta_difference",
    "wrap_angle",
]


def as_lines(lines: np.ndarray, name: str = "lines") -> np.ndarray:
    """Check and return lines as float array of shape (N, 2) or (2,)."""
    a = np.asarray(lines, dtype=float)
    if a.shape[-1:] != (2,) or a.ndim > 2:
        raise ValueError(f"{name}: expected shape (N, 2) or (2,) of [theta, rho], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: lines must be finite, got {a[~np.isfinite(a)][:3]}")
    return a


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap an angle to [−π, π)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def canonical(lines: np.ndarray) -> np.ndarray:
    """The canonical representation: θ in [0, π), ρ flipped where θ was moved by π."""
    a = as_lines(lines).copy()
    th = a[..., 0] % (2.0 * np.pi)
    flip = th >= np.pi
    a[..., 0] = np.where(flip, th - np.pi, th)
    a[..., 1] = np.where(flip, -a[..., 1], a[..., 1])
    # floating point: th − π may round to π
    edge = a[..., 0] >= np.pi
    a[..., 0] = np.where(edge, 0.0, a[..., 0])
    a[..., 1] = np.where(edge, -a[..., 1], a[..., 1])
    return a


def closest_representation(lines: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Represent ``lines`` as (θ', ρ') with θ' within π/2 of ``ref``'s θ (same line, closest form).

    Shapes broadcast: lines (N, 2) or (2,), ref likewise. The result's θ' − θ_ref lies in [−π/2, π/2).
    """
    a = as_lines(lines, "lines")
    r = as_lines(ref, "ref")
    d = a[..., 0] - r[..., 0]
    # θ is defined modulo π together with a sign flip of ρ: bring d into [−π/2, π/2)
    n = np.floor((d + np.pi / 2.0) / np.pi)
    th = a[..., 0] - n * np.pi
    sign = np.where(np.mod(n, 2.0) == 0.0, 1.0, -1.0)
    return np.stack(np.broadcast_arrays(th, sign * a[..., 1]), axis=-1)


def theta_difference(lines: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Circular θ difference of ``lines`` from ``ref``, in [−π/2, π/2) (closest representation)."""
    c = closest_representation(lines, ref)
    return c[..., 0] - as_lines(ref, "ref")[..., 0]


def line_from_points(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Canonical line through two points (..., 2); raises if they coincide."""
    p1 = np.asarray(p1, dtype=float)
    p2 = np.asarray(p2, dtype=float)
    d = p2 - p1
    length = np.hypot(d[..., 0], d[..., 1])
    if np.any(length < 1e-12):
        raise ValueError("line_from_points: the two points coincide")
    theta = np.arctan2(d[..., 0], -d[..., 1])  # normal (cos θ, sin θ) ⟂ d
    rho = p1[..., 0] * np.cos(theta) + p1[..., 1] * np.sin(theta)
    return canonical(np.stack([theta, rho], axis=-1))


def homogeneous_from_line(lines: np.ndarray) -> np.ndarray:
    """[θ, ρ] (..., 2) → homogeneous line l = (cos θ, sin θ, −ρ), with l · (x, y, 1) = 0."""
    a = as_lines(lines)
    return np.stack([np.cos(a[..., 0]), np.sin(a[..., 0]), -a[..., 1]], axis=-1)


def line_from_homogeneous(h: np.ndarray) -> np.ndarray:
    """Homogeneous line (..., 3) → canonical [θ, ρ]; raises for the line at infinity."""
    h = np.asarray(h, dtype=float)
    n = np.hypot(h[..., 0], h[..., 1])
    if np.any(n < 1e-12):
        raise ValueError("line_from_homogeneous: the line is at infinity")
    theta = np.arctan2(h[..., 1], h[..., 0])
    rho = -h[..., 2] / n
    return canonical(np.stack([theta, rho], axis=-1))


def line_through_homography(lines: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Map lines by the homography ``H`` of points (x' ∝ H x): l' ∝ H^-T l. Canonical result."""
    h = homogeneous_from_line(lines)
    Hinv_T = np.linalg.inv(np.asarray(H, dtype=float)).T
    return line_from_homogeneous(h @ Hinv_T.T)


def line_through_rotation(lines: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Map normalized lines by a camera rotation: points x' ∝ R x (Eq. 6–7), lines l' ∝ R l.

    With ``R = R_virtual_cam`` this gives the lines on the virtual (gravity-aligned) image plane.
    """
    h = homogeneous_from_line(lines)
    return line_from_homogeneous(h @ np.asarray(R, dtype=float).T)


def point_line_distance(points: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Signed distance x cos θ + y sin θ − ρ of points (..., 2) from lines (..., 2) (broadcast)."""
    p = np.asarray(points, dtype=float)
    a = as_lines(lines)
    return p[..., 0] * np.cos(a[..., 0]) + p[..., 1] * np.sin(a[..., 0]) - a[..., 1]


def normalized_from_hough(lines_px: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Pixel-centred Hough lines (ρ in px, origin at the principal point) → normalized lines.

    With u' = fx x and v' = fy y: cos θ u' + sin θ v' = ρ becomes (fx cos θ) x + (fy sin θ) y = ρ.
    Distortion is not handled here (lines are straight only in undistorted coordinates).
    """
    a = as_lines(lines_px)
    h = np.stack([fx * np.cos(a[..., 0]), fy * np.sin(a[..., 0]), -a[..., 1]], axis=-1)
    return line_from_homogeneous(h)


def hough_from_normalized(lines: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Normalized lines → pixel-centred Hough lines (inverse of :func:`normalized_from_hough`)."""
    a = as_lines(lines)
    h = np.stack([np.cos(a[..., 0]) / fx, np.sin(a[..., 0]) / fy, -a[..., 1]], axis=-1)
    return line_from_homogeneous(h)
