"""Image-based visual servoing on lines (paper Eq. 3–5, in the verified form of shared/DESIGN.md).

The camera twist ν = (v, ω) is expressed in the camera frame, the scene is static, and the line
(θ, ρ) in normalized coordinates lies in the plane A X + B Y + C Z + D = 0 (camera frame, D ≠ 0):

    λθ = (A sin θ − B cos θ)/D,   λρ = (A ρ cos θ + B ρ sin θ + C)/D
    Lθ = [λθ cos θ,  λθ sin θ,  −λθ ρ,  −ρ cos θ,  −ρ sin θ,  −1]
    Lρ = [λρ cos θ,  λρ sin θ,  −λρ ρ,  (1 + ρ²) sin θ,  −(1 + ρ²) cos θ,  0]

(the paper's Eq. 4–5 is this matrix in another θ convention, with OCR damage). The law (Eq. 3) is
ν = J⁺(ṡ* − K e): the reference closure velocity ṡ* is fed forward and K pulls the error
e = s − s* to zero. A multirotor cannot command ωx, ωy, so on the virtual (level) image plane the
law uses four columns: the linear velocity and the rate about the vehicle's vertical axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evtau.geometry.lines import as_lines, homogeneous_from_line
from evtau.guidance.kernels import pinv, svd

__all__ = [
    "ServoError",
    "check_servo_lines",
    "interaction_matrix",
    "reduced_interaction_matrix",
    "refuse_unservoable",
    "saturate",
    "servo_velocity",
    "yaw_axis_in_camera",
]


class ServoError(ValueError):
    """The lines cannot drive the servo: too few, degenerate, or J ill-conditioned."""


def _check_planes(planes: np.ndarray, n: int) -> np.ndarray:
    P = np.asarray(planes, dtype=float)
    if P.shape == (4,):
        P = np.broadcast_to(P, (n, 4))
    if P.shape != (n, 4):
        raise ValueError(f"planes: expected shape ({n}, 4) or (4,) of [A, B, C, D], got {P.shape}")
    if np.any(np.abs(P[:, 3]) < 1e-9):
        raise ValueError("planes: D must be non-zero (the plane cannot contain the camera centre)")
    return P


def interaction_matrix(lines: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Stacked line interaction matrix J (2N, 6): rows 2i = Lθ, 2i + 1 = Lρ of line i.

    ``lines`` (N, 2) normalized [θ, ρ]; ``planes`` (N, 4) or (4,) [A, B, C, D] in the camera frame.
    ṡ = J ν with ν = (vx, vy, vz, ωx, ωy, ωz) the camera twist in its own frame.
    """
    L = np.atleast_2d(as_lines(lines))
    P = _check_planes(planes, L.shape[0])
    th, rho = L[:, 0], L[:, 1]
    c, s = np.cos(th), np.sin(th)
    A, B, C, D = P.T
    lam_t = (A * s - B * c) / D
    lam_r = (A * rho * c + B * rho * s + C) / D
    J = np.empty((2 * L.shape[0], 6))
    J[0::2] = np.stack(
        [lam_t * c, lam_t * s, -lam_t * rho, -rho * c, -rho * s, -np.ones_like(th)], 1
    )
    r2 = 1.0 + rho * rho
    J[1::2] = np.stack([lam_r * c, lam_r * s, -lam_r * rho, r2 * s, -r2 * c, np.zeros_like(th)], 1)
    return J


def yaw_axis_in_camera(R_body_cam: np.ndarray) -> np.ndarray:
    """The body down axis (yaw rotation axis) expressed in the camera frame, shape (3,)."""
    return np.asarray(R_body_cam, dtype=float).T @ np.array([0.0, 0.0, 1.0])


def reduced_interaction_matrix(J: np.ndarray, R_body_cam: np.ndarray) -> np.ndarray:
    """The 4 columns a multirotor commands on the virtual plane: (vx, vy, vz, yaw rate), (2N, 4).

    The yaw column is J's angular block times the body yaw axis in the camera frame (for the
    default downward camera that is exactly the ωz column).
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[1] != 6:
        raise ValueError(f"J: expected shape (2N, 6), got {J.shape}")
    return np.column_stack([J[:, :3], J[:, 3:] @ yaw_axis_in_camera(R_body_cam)])


def check_servo_lines(
    lines: np.ndarray, J4: np.ndarray | None = None, max_condition: float = 200.0
) -> float:
    """Refuse line sets that cannot servo 4 DOF; returns cond(J4) when J4 is given.

    Raises :class:`ServoError` when there are fewer than three lines, when the lines are
    degenerate for translation (all concurrent or all parallel: their homogeneous vectors do not
    span 3-D, so the ρ rows cannot fix the three translations), or when J4 is ill-conditioned.
    """
    L = np.atleast_2d(as_lines(lines))
    if L.shape[0] < 3:
        raise ServoError(f"need at least 3 lines to servo, got {L.shape[0]}")
    sj = None if J4 is None else svd(J4)[1]
    return refuse_unservoable(L.shape[0], svd(homogeneous_from_line(L))[1], sj, max_condition)


def refuse_unservoable(
    n_lines: int,
    sv_lines: np.ndarray,
    sv_J4: np.ndarray | None = None,
    max_condition: float = 200.0,
) -> float:
    """:func:`check_servo_lines` from singular values already at hand: those of the lines'
    homogeneous vectors (N, 3) and of J4 (or None). Returns cond(J4) (nan without it)."""
    if n_lines < 3:
        raise ServoError(f"need at least 3 lines to servo, got {n_lines}")
    sv = np.asarray(sv_lines, dtype=float)
    if not sv[2] >= 1e-3 * sv[0]:
        raise ServoError(
            "the lines are degenerate: all parallel or all through one point "
            f"(singular values of the line set {np.array2string(sv, precision=3)}); "
            "J is rank deficient"
        )
    if sv_J4 is None:
        return float("nan")
    sj = np.asarray(sv_J4, dtype=float)
    cond = float(sj[0] / sj[-1]) if sj[-1] > 0 else float("inf")
    if not cond <= max_condition:
        raise ServoError(
            f"J is ill-conditioned: condition number {cond:.3g} > {max_condition:g} "
            "(lines nearly degenerate, or too far from the image centre)"
        )
    return cond


def servo_velocity(
    J: np.ndarray,
    error: np.ndarray,
    ref_rate: np.ndarray,
    K: float | np.ndarray,
    *,
    law: str = "feedforward",
    error_rate: np.ndarray | None = None,
) -> np.ndarray:
    """The IBVS law (Eq. 3) for any number of columns of J.

    ``feedforward``: ν = J⁺(ṡ* − K e), with ṡ* the reference closure velocity ``ref_rate``.
    ``derivative``: the paper's printed form ν = −K J⁺ e + J⁺ ė, with ė = ṡ − ṡ* the error of the
    gap closure velocities (``error_rate``; measured, hence noisy — kept to compare).
    """
    J = np.asarray(J, dtype=float)
    e = np.asarray(error, dtype=float)
    sd = np.asarray(ref_rate, dtype=float)
    if e.shape != (J.shape[0],) or sd.shape != (J.shape[0],):
        raise ValueError(
            f"error and ref_rate: expected shape ({J.shape[0]},), got {e.shape}, {sd.shape}"
        )
    Kd = np.broadcast_to(np.asarray(K, dtype=float), e.shape)
    Jp = pinv(J)
    if law == "feedforward":
        return Jp @ (sd - Kd * e)
    if law == "derivative":
        if error_rate is None:
            raise ValueError("law 'derivative' needs error_rate")
        return -Jp @ (Kd * e) + Jp @ np.asarray(error_rate, dtype=float)
    raise ValueError(f"law must be 'feedforward' or 'derivative', got {law!r}")


@dataclass(frozen=True)
class Saturated:
    """A command after saturation: body velocity (3,) m/s, yaw rate rad/s, scale applied (≤ 1)."""

    v_body: np.ndarray
    yaw_rate: float
    scale: float


def saturate(
    v_body: np.ndarray, yaw_rate: float, max_speed: float, max_yaw_rate: float
) -> Saturated:
    """Scale the whole command so |v| ≤ max_speed and |yaw rate| ≤ max_yaw_rate, keeping direction.

    A non-finite command becomes zero (scale 0)."""
    v = np.asarray(v_body, dtype=float)
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    yaw_rate = float(yaw_rate)
    speed = math.hypot(x, y, z)
    if not (math.isfinite(speed) and math.isfinite(yaw_rate)):
        return Saturated(np.zeros(3), 0.0, 0.0)
    scale = 1.0
    if speed > max_speed:
        scale = max_speed / speed
    if abs(yaw_rate) * scale > max_yaw_rate:
        scale = max_yaw_rate / abs(yaw_rate)
    return Saturated(v * scale, yaw_rate * scale, scale)
