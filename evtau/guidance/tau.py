"""Intrinsic-tau gap trajectories (paper Eq. 1) and tau coupling (Eq. 2).

Forms verified in shared/DESIGN.md ("The equations"). A gap χ(t) starts at rest at χ(0) and closes
to 0 at Tg:

    χ(t)   = χ(0) (Tg² − t²)^(1/k) / Tg^(2/k)
    χ'(t)  = −2t χ(0) / (k Tg^(2/k)) · (Tg² − t²)^(1/k − 1)
    χ''(t) = −2 χ(0) / (k Tg^(2/k)) · (Tg² − ((2 − k)/k) t²) · (Tg² − t²)^((1 − 2k)/k)

Everything is written with the shape r(t) = χ(t)/χ(0) ∈ [0, 1], which never takes fractional powers
of negative numbers, so the sign of χ(0) is free (the paper's "χ < 0" is a choice of sign: here a
gap is ``tracked − goal``, of either sign). After Tg the gap stays closed: r = r' = r'' = 0.

Coupled gaps (Eq. 2): ζ(t) = ζ(0) r(t)^(1/κ), so τ_ζ = ζ/ζ' = κ τ_χ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CoupledGaps", "TauProfile", "peak_speed", "shortest_tg"]


def _where(cond, a, b):
    """np.where, or a plain choice when ``cond`` is a Python bool (a scalar t)."""
    return (a if cond else b) if isinstance(cond, bool) else np.where(cond, a, b)


def _check_k(k: float) -> None:
    if not 0.0 < k <= 0.5:
        raise ValueError(f"k must be in (0, 0.5], got {k}")


@dataclass(frozen=True)
class TauProfile:
    """The normalised intrinsic-tau shape r(t) = χ(t)/χ(0) of Eq. (1) for one Tg and k."""

    Tg: float
    k: float = 0.5

    def __post_init__(self) -> None:
        if not (np.isfinite(self.Tg) and self.Tg > 0.0):
            raise ValueError(f"Tg must be > 0 s, got {self.Tg}")
        _check_k(self.k)

    def _base(self, t: np.ndarray | float) -> tuple[np.ndarray | float, np.ndarray | float]:
        """t clipped at 0 and q = (Tg² − t²)/Tg² in [0, 1] (zero from Tg on). A plain float stays
        a float: the servo asks at every command, and the array path costs ~20 numpy calls."""
        if isinstance(t, (int, float)):
            t = max(float(t), 0.0)
            return t, (1.0 - (t / self.Tg) ** 2 if t < self.Tg else 0.0)
        t = np.clip(np.asarray(t, dtype=float), 0.0, None)
        q = np.where(t < self.Tg, 1.0 - (t / self.Tg) ** 2, 0.0)
        return t, q

    def r(self, t: np.ndarray | float) -> np.ndarray | float:
        """χ(t)/χ(0): 1 at t ≤ 0, 0 at t ≥ Tg (Eq. 1)."""
        _, q = self._base(t)
        return q ** (1.0 / self.k)

    def dr(self, t: np.ndarray | float) -> np.ndarray | float:
        """χ'(t)/χ(0) in 1/s (Eq. 1)."""
        t, q = self._base(t)
        k, Tg = self.k, self.Tg
        return _where(q > 0.0, -2.0 * t / (k * Tg**2) * q ** (1.0 / k - 1.0), 0.0)

    def ddr(self, t: np.ndarray | float) -> np.ndarray:
        """χ''(t)/χ(0) in 1/s² (Eq. 1). For k = 0.5 it is 2/Tg² at Tg⁻, not 0 (DESIGN.md)."""
        t, q = self._base(t)
        k, Tg = self.k, self.Tg
        lead = -2.0 / (k * Tg**2) * (1.0 - (2.0 - k) / k * (t / Tg) ** 2)
        tail = q ** ((1.0 - 2.0 * k) / k) if k < 0.5 else np.ones_like(q)
        return np.where(q > 0.0, lead * tail, 0.0)

    def closure_rate(self, t: np.ndarray | float) -> np.ndarray | float:
        """1/τ(t) = −χ'(t)/χ(t) = 2t / (k (Tg² − t²)), 1/s: how fast the gap closes relative to
        its size (Eq. 1); 0 at t = 0, growing without bound towards Tg (inf from Tg on)."""
        t, _ = self._base(t)
        left = self.Tg**2 - t**2
        safe = _where(left > 0.0, left, 1.0)
        return _where(left > 0.0, 2.0 * t / (self.k * safe), np.inf)

    def t_peak(self) -> float:
        """Time of the largest |χ'|, where χ'' = 0: t = Tg √(k / (2 − k)) (Tg/√3 for k = 0.5)."""
        return self.Tg * float(np.sqrt(self.k / (2.0 - self.k)))

    def peak_rate(self) -> float:
        """max |χ'(t)| / |χ(0)| in 1/s (8 / (3√3 Tg) for k = 0.5)."""
        return float(abs(self.dr(self.t_peak())))


def peak_speed(distance: float, Tg: float, k: float = 0.5) -> float:
    """Peak speed of a tau-guided closure of ``distance`` in ``Tg`` (≈ 1.54 d/Tg for k = 0.5)."""
    return abs(distance) * TauProfile(Tg, k).peak_rate()


def shortest_tg(distance: float, max_speed: float, k: float = 0.5) -> float:
    """The shortest Tg whose peak speed for ``distance`` stays within ``max_speed``."""
    if max_speed <= 0.0:
        raise ValueError(f"max_speed must be > 0, got {max_speed}")
    return abs(distance) * TauProfile(1.0, k).peak_rate() / max_speed


@dataclass(frozen=True)
class CoupledGaps:
    """Reference trajectories of a set of gaps: one main gap (Eq. 1), the rest coupled (Eq. 2).

    ``gaps0`` (M,) are the gaps at t = 0; ``main`` the index of the main gap (by default the
    largest |gap|). Every coupled gap follows ζ(t) = ζ(0) r(t)^(1/κ).
    """

    gaps0: np.ndarray
    profile: TauProfile
    kappa: float = 1.0
    main: int = -1

    def __post_init__(self) -> None:
        g = np.asarray(self.gaps0, dtype=float)
        if g.ndim != 1 or g.size == 0:
            raise ValueError(f"gaps0: expected shape (M,) with M ≥ 1, got {g.shape}")
        if not np.all(np.isfinite(g)):
            raise ValueError("gaps0 must be finite")
        if not (np.isfinite(self.kappa) and self.kappa > 0.0):
            raise ValueError(f"kappa must be > 0, got {self.kappa}")
        object.__setattr__(self, "gaps0", g)
        if self.main < 0:
            object.__setattr__(self, "main", int(np.argmax(np.abs(g))))
        elif self.main >= g.size:
            raise ValueError(f"main = {self.main} is not a gap index (M = {g.size})")

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference gaps (M,) and their rates (M,) at time ``t`` s since the start."""
        r = float(self.profile.r(t))
        dr = float(self.profile.dr(t))
        e = 1.0 / self.kappa
        if self.kappa == 1.0:
            s, ds = r, dr
        elif r > 0.0:
            s = r**e
            ds = e * r ** (e - 1.0) * dr
        else:
            s, ds = 0.0, 0.0
        ref = self.gaps0 * s
        rate = self.gaps0 * ds
        # the main gap follows Eq. (1) itself
        ref[self.main] = self.gaps0[self.main] * r
        rate[self.main] = self.gaps0[self.main] * dr
        return ref, rate
