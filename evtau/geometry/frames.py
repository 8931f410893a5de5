"""Rotations and rigid transforms between the frames of shared/DESIGN.md.

World NED, body FRD, camera (x right, y down, z optical axis). Euler angles are PX4's ZYX
(yaw ψ about down, pitch θ about right, roll φ about forward): ``R_world_body = Rz(ψ) Ry(θ) Rx(φ)``.
Names follow ``R_<to>_<from>``: ``p_world = R_world_body @ p_body``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "euler_from_matrix",
    "matrix_from_axis_angle",
    "matrix_from_euler",
    "matrix_from_quaternion",
    "rot_x",
    "rot_y",
    "rot_z",
    "skew",
    "transform_from",
    "virtual_from_camera_rotation",
]


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about x, shape (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about y, shape (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about z, shape (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matrix_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R_world_body`` from PX4 ZYX Euler angles (rad)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def euler_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of ``R_world_body`` (inverse of :func:`matrix_from_euler`)."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def matrix_from_quaternion(q) -> np.ndarray:
    """``R_world_body`` from a unit quaternion (w, x, y, z), MAVLink's order (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=float) / float(np.linalg.norm(q))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def skew(w: np.ndarray) -> np.ndarray:
    """The cross-product matrix [w]×, shape (3, 3)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def matrix_from_axis_angle(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation of angle |w| about w/|w| (the exponential map of so(3))."""
    w = np.asarray(w, dtype=float)
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3) + skew(w)
    K = skew(w / a)
    return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)


def transform_from(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4×4 homogeneous transform from a rotation (3, 3) and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def virtual_from_camera_rotation(roll: float, pitch: float, R_body_cam: np.ndarray) -> np.ndarray:
    """``R_virtual_cam``: rotation taking camera rays onto the virtual image plane (Eq. 6–7).

    The virtual camera is the real camera as it would be on a level vehicle with the same yaw
    (gravity-aligned). With ``R_world_body = Rz(ψ) Ry(θ) Rx(φ)`` and ``R_world_virtual =
    Rz(ψ) R_body_cam``: ``R_virtual_cam = R_body_cam^T Ry(θ) Rx(φ) R_body_cam``. Points map as
    ``[uϑ, vϑ, f] = β R [u, v, f]`` (Eq. 6) with β normalising the third coordinate (Eq. 7).
    """
    R_bc = np.asarray(R_body_cam, dtype=float)
    return R_bc.T @ rot_y(pitch) @ rot_x(roll) @ R_bc
