"""Goal lines: a known pattern projected as if the camera were at the goal pose (Section IV).

Computed once before the maneuver starts. Lines come out in normalized coordinates of the camera
at ``T_world_cam`` (for guidance: the virtual, gravity-aligned camera at the goal).
"""

from __future__ import annotations

import numpy as np

from evtau.geometry.lines import line_from_homogeneous

__all__ = ["lines_from_segments", "planes_in_camera"]


def lines_from_segments(segments_world: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Image lines (N, 2) of world segments (N, 2, 3) seen from ``T_world_cam`` (4, 4).

    The image line of a 3-D line through camera-frame points p₁, p₂ is l = p₁ × p₂ (the normal of
    the plane through the camera centre), valid even when an endpoint is behind the camera.
    """
    seg = np.asarray(segments_world, dtype=float)
    if seg.ndim != 3 or seg.shape[1:] != (2, 3):
        raise ValueError(f"segments_world: expected shape (N, 2, 3), got {seg.shape}")
    T = np.asarray(T_world_cam, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_cam: expected shape (4, 4), got {T.shape}")
    R_wc, t_wc = T[:3, :3], T[:3, 3]
    p = (seg - t_wc) @ R_wc
    h = np.cross(p[:, 0], p[:, 1])
    return line_from_homogeneous(h)


def planes_in_camera(planes_world: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """World planes n·X + d = 0, rows [nx, ny, nz, d] (N, 4), expressed in the camera frame.

    With X_w = R X_c + t: (Rᵀ n)·X_c + (n·t + d) = 0. A level ground z = 0 (NED) seen from
    height h by a downward camera gives [0, 0, ±1, ∓h], the DESIGN.md form A = B = 0, C = 1, D = −h.
    """
    P = np.atleast_2d(np.asarray(planes_world, dtype=float))
    if P.shape[-1] != 4:
        raise ValueError(f"planes_world: expected shape (N, 4), got {P.shape}")
    T = np.asarray(T_world_cam, dtype=float)
    R_wc, t_wc = T[:3, :3], T[:3, 3]
    n_c = P[:, :3] @ R_wc
    d_c = P[:, :3] @ t_wc + P[:, 3]
    return np.column_stack([n_c, d_c])
