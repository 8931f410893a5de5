"""One EKF per line over the state (θ, ρ) (paper Section III).

Prediction (per accepted event of Algorithm 1): the event-by-event tracker's line moves by
Δ = (Δθ, Δρ) between two of its estimates; the EKF state moves by the same Δ and its covariance
grows by the process noise Q. The state is therefore the event-by-event line plus a correction
that only the event-frame observations change: fast response from the events, drift-free
position from the frames.

Update (per event-frame association): the observation is a line z = (θ, ρ), so the observation
model is the identity; what makes the filter "extended" is the line manifold: θ is circular and
(θ, ρ) ≡ (θ + π, −ρ), so the innovation is taken between z in its representation closest to the
state and the state (θ difference in [−π/2, π/2)).

"Observations twice as reliable as predictions" (paper Section III): the observation covariance
is the prediction covariance accumulated since the previous observation divided by
``observation_reliability`` (2 by default), floored at a minimum observation noise. The filter
works in any representation of the line (the state's θ is left continuous so that the
event-by-event increments always add in the same representation); :func:`canonical_state` gives
θ in [0, π) with the covariance transformed consistently (the flip (θ, ρ) → (θ − π, −ρ) has
Jacobian diag(1, −1), which negates the cross term).
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["canonical_state", "ekf_predict", "ekf_update", "innovation"]


@njit(cache=True, nogil=True)
def ekf_predict(x, P, Qacc, dtheta, drho, q_theta, q_rho):
    """Prediction: x ← x + (Δθ, Δρ); P ← P + diag(q_θ, q_ρ); Qacc accumulates the same Q.

    ``x`` (2,), ``P`` (2, 2) and ``Qacc`` (2,) of one line are updated in place; q are variances.
    """
    x[0] += dtheta
    x[1] += drho
    P[0, 0] += q_theta
    P[1, 1] += q_rho
    Qacc[0] += q_theta
    Qacc[1] += q_rho


@njit(cache=True, nogil=True)
def innovation(x_theta, x_rho, z_theta, z_rho):
    """z − x with z in its representation closest to x: (Δθ in [−π/2, π/2), Δρ)."""
    d = z_theta - x_theta
    n = math.floor((d + 0.5 * math.pi) / math.pi)
    zt = z_theta - n * math.pi
    zr = z_rho if (int(n) % 2) == 0 else -z_rho
    return zt - x_theta, zr - x_rho


@njit(cache=True, nogil=True)
def innovation_distance2(x, P, Qacc, z_theta, z_rho, reliability, r_min_theta, r_min_rho):
    """Squared Mahalanobis distance νᵀ S⁻¹ ν of the observation z that :func:`ekf_update` would
    see (S = P + R, same R), without updating: the innovation gate of the event-frame tracker.
    """
    r0 = max(Qacc[0] / reliability, r_min_theta)
    r1 = max(Qacc[1] / reliability, r_min_rho)
    v0, v1 = innovation(x[0], x[1], z_theta, z_rho)
    s00 = P[0, 0] + r0
    s01 = 0.5 * (P[0, 1] + P[1, 0])
    s11 = P[1, 1] + r1
    det = s00 * s11 - s01 * s01
    return (s11 * v0 * v0 - 2.0 * s01 * v0 * v1 + s00 * v1 * v1) / det


@njit(cache=True, nogil=True)
def ekf_update(x, P, Qacc, z_theta, z_rho, reliability, r_min_theta, r_min_rho):
    """Update with the observed line z (identity observation model, circular θ innovation).

    R = max(Qacc / reliability, r_min) (diagonal); Joseph form keeps P symmetric positive
    definite. Resets Qacc. Returns the squared Mahalanobis distance of the innovation.
    """
    r0 = max(Qacc[0] / reliability, r_min_theta)
    r1 = max(Qacc[1] / reliability, r_min_rho)
    v0, v1 = innovation(x[0], x[1], z_theta, z_rho)
    p00, p01, p11 = P[0, 0], 0.5 * (P[0, 1] + P[1, 0]), P[1, 1]
    s00, s01, s11 = p00 + r0, p01, p11 + r1
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    # K = P S^-1
    k00 = p00 * i00 + p01 * i01
    k01 = p00 * i01 + p01 * i11
    k10 = p01 * i00 + p11 * i01
    k11 = p01 * i01 + p11 * i11
    x[0] += k00 * v0 + k01 * v1
    x[1] += k10 * v0 + k11 * v1
    # Joseph form: (I − K) P (I − K)^T + K R K^T
    a00, a01, a10, a11 = 1.0 - k00, -k01, -k10, 1.0 - k11
    m00 = a00 * p00 + a01 * p01
    m01 = a00 * p01 + a01 * p11
    m10 = a10 * p00 + a11 * p01
    m11 = a10 * p01 + a11 * p11
    n00 = m00 * a00 + m01 * a01 + k00 * k00 * r0 + k01 * k01 * r1
    n01 = m00 * a10 + m01 * a11 + k00 * k10 * r0 + k01 * k11 * r1
    n11 = m10 * a10 + m11 * a11 + k10 * k10 * r0 + k11 * k11 * r1
    P[0, 0] = n00
    P[0, 1] = n01
    P[1, 0] = n01
    P[1, 1] = n11
    Qacc[0] = 0.0
    Qacc[1] = 0.0
    return v0 * (i00 * v0 + i01 * v1) + v1 * (i01 * v0 + i11 * v1)


@njit(cache=True, nogil=True)
def canonical_state(x, P):
    """Lines (N, 2) and covariances (N, 2, 2) in canonical form θ ∈ [0, π), P transformed.

    Returns new arrays; the flip (θ, ρ) → (θ − π, −ρ) negates ρ and the cross covariance.
    """
    xo = x.copy()
    Po = P.copy()
    for l in range(x.shape[0]):
        n = math.floor(x[l, 0] / math.pi)
        th = x[l, 0] - n * math.pi
        flip = (int(n) % 2) != 0
        if th >= math.pi:  # rounding
            th = 0.0
            flip = not flip
        xo[l, 0] = th
        if flip:
            xo[l, 1] = -x[l, 1]
            Po[l, 0, 1] = -P[l, 0, 1]
            Po[l, 1, 0] = -P[l, 1, 0]
    return xo, Po
