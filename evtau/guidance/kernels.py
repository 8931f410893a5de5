"""Compiled per-command kernels of the servo: the numpy functions they equal, fused.

A velocity command is computed for every line estimate (500 Hz and more), from four lines. Written
with the numpy functions of :mod:`evtau.geometry.lines`, :mod:`evtau.guidance.gaps` and
:mod:`evtau.guidance.ibvs` — the readable forms, which the rest of the code and the tests use — one
command costs a few hundred small-array numpy calls, most of the event-to-command latency. These
kernels compute the same numbers in one call each (``tests/evtau/test_guidance_kernels.py`` holds
them equal to those functions); ``evtau bench servo`` prints both side by side.

- :func:`virtual_lines`: pixel-centred Hough lines of the camera → normalized lines on the virtual
  image plane (Eq. 6–7), as ``line_through_rotation(normalized_from_hough(l, fx, fy), R)``.
- :func:`servo_terms`: features, gaps and the four-column interaction matrix (Eq. 3–5) of lines
  against their goal lines, as ``features_near_goal``, ``gap_vector`` and
  ``reduced_interaction_matrix(interaction_matrix(…))``.
- :func:`servo_solve`: all of one command — :func:`servo_terms`, the singular values that
  :func:`evtau.guidance.ibvs.check_servo_lines` judges, and the (weighted) least squares of
  :func:`evtau.guidance.ibvs.servo_velocity` — in one call.
- :func:`svd` and :func:`pinv`: the singular value decomposition of the small matrices of Eq. 3
  (J is 2N × 4) by one-sided Jacobi rotations, as accurate as LAPACK's and ~10× cheaper at this
  size than ``np.linalg.svd`` / ``np.linalg.pinv``, which they equal.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["pinv", "servo_solve", "servo_terms", "svd", "virtual_lines"]


@njit(cache=True, nogil=True)
def _virtual_lines(lines_px, fx, fy, R):  # pragma: no cover - compiled
    n = lines_px.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        th, rho = lines_px[i, 0], lines_px[i, 1]
        # normalized line (fx cos θ) x + (fy sin θ) y = ρ, homogeneous; lines map as l' ∝ R l
        h0, h1, h2 = fx * math.cos(th), fy * math.sin(th), -rho
        g0 = R[0, 0] * h0 + R[0, 1] * h1 + R[0, 2] * h2
        g1 = R[1, 0] * h0 + R[1, 1] * h1 + R[1, 2] * h2
        g2 = R[2, 0] * h0 + R[2, 1] * h1 + R[2, 2] * h2
        norm = math.hypot(g0, g1)
        if norm < 1e-12:  # the line at infinity: reported by the caller
            out[i, 0] = np.nan
            out[i, 1] = np.nan
            continue
        t = math.atan2(g1, g0) % (2.0 * math.pi)
        r = -g2 / norm
        if t >= math.pi:  # canonical: θ in [0, π)
            t -= math.pi
            r = -r
        if t >= math.pi:  # floating point: θ − π rounded to π
            t = 0.0
            r = -r
        out[i, 0] = t
        out[i, 1] = r
    return out


@njit(cache=True, nogil=True)
def _servo_terms(lines, goal, planes, yaw_axis):  # pragma: no cover - compiled
    n = lines.shape[0]
    s = np.empty((n, 2))
    gaps = np.empty(2 * n)
    J4 = np.empty((2 * n, 4))
    ax, ay, az = yaw_axis[0], yaw_axis[1], yaw_axis[2]
    for i in range(n):
        # the representation closest to the goal line: θ within π/2 of the goal's
        k = math.floor((lines[i, 0] - goal[i, 0] + 0.5 * math.pi) / math.pi)
        th = lines[i, 0] - k * math.pi
        rho = lines[i, 1] if k % 2.0 == 0.0 else -lines[i, 1]
        s[i, 0] = th
        s[i, 1] = rho
        gaps[2 * i] = th - goal[i, 0]
        gaps[2 * i + 1] = rho - goal[i, 1]
        # Eq. 4–5 (DESIGN.md form), then the yaw column: the angular block times the yaw axis
        c, sn = math.cos(th), math.sin(th)
        pl = planes[i] if planes.shape[0] > 1 else planes[0]
        A, B, C, D = pl[0], pl[1], pl[2], pl[3]
        lam_t = (A * sn - B * c) / D
        lam_r = (A * rho * c + B * rho * sn + C) / D
        r2 = 1.0 + rho * rho
        J4[2 * i, 0] = lam_t * c
        J4[2 * i, 1] = lam_t * sn
        J4[2 * i, 2] = -lam_t * rho
        J4[2 * i, 3] = -rho * c * ax - rho * sn * ay - az
        J4[2 * i + 1, 0] = lam_r * c
        J4[2 * i + 1, 1] = lam_r * sn
        J4[2 * i + 1, 2] = -lam_r * rho
        J4[2 * i + 1, 3] = r2 * sn * ax - r2 * c * ay
    return s, gaps, J4


def virtual_lines(
    lines_px: np.ndarray, fx: float, fy: float, R_virtual_cam: np.ndarray
) -> np.ndarray:
    """Pixel-centred Hough lines (N, 2) → canonical normalized lines on the virtual plane (N, 2).

    ``R_virtual_cam`` from :func:`evtau.geometry.frames.virtual_from_camera_rotation` (Eq. 6–7).
    Raises ValueError for non-finite input or a line mapped to infinity.
    """
    L = np.ascontiguousarray(lines_px, dtype=float)
    R = np.ascontiguousarray(R_virtual_cam, dtype=float)
    if L.ndim != 2 or L.shape[1] != 2 or R.shape != (3, 3):
        raise ValueError(
            f"virtual_lines: expected lines (N, 2) and R (3, 3), got {L.shape}, {R.shape}"
        )
    if not (np.isfinite(L).all() and np.isfinite(R).all() and fx > 0.0 and fy > 0.0):
        raise ValueError("virtual_lines: lines, R and the focal lengths must be finite (f > 0)")
    out = _virtual_lines(L, float(fx), float(fy), R)
    if not np.isfinite(out).all():
        raise ValueError("virtual_lines: a line maps to the line at infinity")
    return out


def servo_terms(
    lines: np.ndarray, goal: np.ndarray, planes: np.ndarray, yaw_axis: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features s (N, 2), gaps (2N,) = s − goal and J4 (2N, 4) of normalized ``lines`` (N, 2).

    ``goal`` (N, 2); ``planes`` (N, 4) or (4,) [A, B, C, D] in the camera frame, D ≠ 0;
    ``yaw_axis`` (3,) the body yaw axis in the camera frame
    (:func:`evtau.guidance.ibvs.yaw_axis_in_camera`). Raises ValueError on bad shapes or values.
    """
    L, G, P, a = _checked(lines, goal, planes, yaw_axis)
    _raise_for(_input_status(L, G, P, a, _NONE, _NONE, _NONE))
    return _servo_terms(L, G, P, a)


_NONE = np.zeros(0)
_STATUS = {
    1: "lines, goal lines, planes, references and weights must be finite",
    2: "planes: D must be non-zero (the plane cannot contain the camera centre)",
    3: "weights must be in [0, 1]",
}


@njit(cache=True, nogil=True)
def _input_status(lines, goal, planes, yaw_axis, w, ref, rate):  # pragma: no cover - compiled
    """0: fine; else the key of the complaint in ``_STATUS`` (checks in one compiled pass)."""
    for arr in (lines.ravel(), goal.ravel(), planes.ravel(), yaw_axis, ref, rate, w):
        for x in arr:
            if not math.isfinite(x):
                return 1
    for i in range(planes.shape[0]):
        if abs(planes[i, 3]) < 1e-9:
            return 2
    for x in w:
        if not 0.0 <= x <= 1.0:
            return 3
    return 0


def _raise_for(status: int) -> None:
    if status:
        raise ValueError(_STATUS[status])


def _checked(
    lines: np.ndarray, goal: np.ndarray, planes: np.ndarray, yaw_axis: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Contiguous float arrays of the right shapes (values are checked by _input_status)."""
    L = np.ascontiguousarray(lines, dtype=float)
    G = np.ascontiguousarray(goal, dtype=float)
    P = np.ascontiguousarray(planes, dtype=float)
    if L.ndim != 2 or L.shape[1] != 2 or G.shape != L.shape:
        raise ValueError(f"servo_terms: expected lines and goal (N, 2), got {L.shape}, {G.shape}")
    if P.shape == (4,):
        P = P[None, :]
    elif P.shape != (L.shape[0], 4):
        raise ValueError(f"planes: expected shape ({L.shape[0]}, 4) or (4,), got {P.shape}")
    a = np.ascontiguousarray(yaw_axis, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"yaw_axis: expected shape (3,), got {a.shape}")
    return L, G, P, a


@njit(cache=True, nogil=True)
def _svd_jacobi(M):  # pragma: no cover - compiled
    """Thin SVD M = U diag(sv) Vᵀ of M (n, m), n ≥ m, by one-sided (Hestenes) Jacobi rotations:
    rotate column pairs of U = M V until all are orthogonal; sv = column norms, descending."""
    n, m = M.shape
    U = M.copy()
    V = np.eye(m)
    for _sweep in range(60):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for k in range(n):
                    alpha += U[k, p] * U[k, p]
                    beta += U[k, q] * U[k, q]
                    gamma += U[k, p] * U[k, q]
                if abs(gamma) <= 1e-15 * math.sqrt(alpha * beta) or gamma == 0.0:
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for k in range(n):
                    up, uq = U[k, p], U[k, q]
                    U[k, p] = c * up - s * uq
                    U[k, q] = s * up + c * uq
                for k in range(m):
                    vp, vq = V[k, p], V[k, q]
                    V[k, p] = c * vp - s * vq
                    V[k, q] = s * vp + c * vq
        if not rotated:
            break
    sv = np.empty(m)
    for j in range(m):
        acc = 0.0
        for k in range(n):
            acc += U[k, j] * U[k, j]
        sv[j] = math.sqrt(acc)
    order = np.argsort(-sv)
    U, sv, V = U[:, order], sv[order], V[:, order]
    for j in range(m):
        if sv[j] > 0.0:
            for k in range(n):
                U[k, j] /= sv[j]
    return U, sv, V


def svd(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD of a finite (n, m) matrix: U (n, k), singular values (k,) descending, V (m, k)
    with M = U diag(s) Vᵀ and k = min(n, m) (``np.linalg.svd(M, full_matrices=False)`` with V
    transposed). Columns of U for a zero singular value are zero."""
    A = np.ascontiguousarray(M, dtype=float)
    if A.ndim != 2 or A.size == 0:
        raise ValueError(f"svd: expected a non-empty 2-D matrix, got shape {A.shape}")
    if not np.isfinite(A).all():
        raise ValueError("svd: the matrix must be finite")
    if A.shape[0] >= A.shape[1]:
        return _svd_jacobi(A)
    V, s, U = _svd_jacobi(np.ascontiguousarray(A.T))
    return U, s, V


def pinv(M: np.ndarray, rcond: float = 1e-15) -> np.ndarray:
    """Moore–Penrose pseudo-inverse (m, n) of (n, m) ``M``, singular values below rcond · σ_max
    dropped (``np.linalg.pinv``)."""
    U, s, V = svd(M)
    keep = s > rcond * (s[0] if s.size else 0.0)
    inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    return (V * inv) @ U.T


@njit(cache=True, nogil=True)
def _servo_solve(lines, goal, planes, yaw_axis, w, ref, rate_term, K):  # pragma: no cover
    s, gaps, J4 = _servo_terms(lines, goal, planes, yaw_axis)
    n = lines.shape[0]
    on = np.flatnonzero(w > 0.0)
    m = on.size
    sv_lines = np.full(3, np.nan)
    sv_J = np.full(4, np.nan)
    nu = np.full(4, np.nan)
    if m < 3:
        return s, gaps, nu, sv_lines, sv_J
    H = np.empty((m, 3))
    Jon = np.empty((2 * m, 4))
    for j in range(m):
        i = on[j]
        H[j, 0] = math.cos(s[i, 0])
        H[j, 1] = math.sin(s[i, 0])
        H[j, 2] = -s[i, 1]
        Jon[2 * j] = J4[2 * i]
        Jon[2 * j + 1] = J4[2 * i + 1]
    sv_lines = _svd_jacobi(H)[1]
    U, sv, V = _svd_jacobi(Jon)
    sv_J = sv.copy()
    all_one = True
    for i in range(n):
        if w[i] != 1.0:
            all_one = False
    # Eq. 3: ν = J⁺(rate − K e) with rows weighted; lines of weight 0 drop out of the sum
    b = np.empty(2 * m)
    for j in range(m):
        i = on[j]
        for r in (2 * i, 2 * i + 1):
            b[2 * j + r - 2 * i] = w[i] * (rate_term[r] - K * (gaps[r] - ref[r]))
    if not all_one:
        Jw = np.empty((2 * m, 4))
        for j in range(m):
            wi = w[on[j]]
            for c in range(4):
                Jw[2 * j, c] = wi * Jon[2 * j, c]
                Jw[2 * j + 1, c] = wi * Jon[2 * j + 1, c]
        U, sv, V = _svd_jacobi(Jw)
    # pseudo-inverse applied, singular values below 1e-15 σ_max dropped (np.linalg.pinv)
    coef = np.zeros(4)
    for c in range(4):
        if sv[c] > 1e-15 * sv[0]:
            acc = 0.0
            for r in range(2 * m):
                acc += U[r, c] * b[r]
            coef[c] = acc / sv[c]
    for k in range(4):
        acc = 0.0
        for c in range(4):
            acc += V[k, c] * coef[c]
        nu[k] = acc
    return s, gaps, nu, sv_lines, sv_J


def servo_solve(
    lines: np.ndarray,
    goal: np.ndarray,
    planes: np.ndarray,
    yaw_axis: np.ndarray,
    weights: np.ndarray,
    ref: np.ndarray,
    rate_term: np.ndarray,
    K: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One command of Eq. 3: s (N, 2), gaps (2N,), ν (4,) = J4⁺ (rate_term − K (gaps − ref))
    by least squares with each line's two rows weighted by ``weights`` (N,) in [0, 1], and the
    singular values of the steering lines (weight > 0): of their homogeneous vectors (3,) and of
    their unweighted J4 rows (4,), for :func:`evtau.guidance.ibvs.refuse_unservoable`.

    ``rate_term`` is ṡ* for the feedforward law, ė for the derivative law. With fewer than three
    steering lines ν and the singular values are NaN. Input checks as :func:`servo_terms`.
    """
    L, G, P, a = _checked(lines, goal, planes, yaw_axis)
    n = L.shape[0]
    w = np.ascontiguousarray(weights, dtype=float)
    ref = np.ascontiguousarray(ref, dtype=float)
    rate_term = np.ascontiguousarray(rate_term, dtype=float)
    if w.shape != (n,) or ref.shape != (2 * n,) or rate_term.shape != (2 * n,):
        raise ValueError(
            f"servo_solve: expected weights ({n},), ref and rate_term ({2 * n},), got "
            f"{w.shape}, {ref.shape}, {rate_term.shape}"
        )
    _raise_for(_input_status(L, G, P, a, w, ref, rate_term))
    return _servo_solve(L, G, P, a, w, ref, rate_term, float(K))
