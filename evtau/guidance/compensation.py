"""An outer velocity loop that makes a sluggish velocity controller follow the IBVS velocity.

The IBVS law (Eq. 3) assumes the vehicle flies the commanded velocity. PX4's velocity controller
follows offboard velocity steps only at 65–90 % for seconds (shared/DESIGN.md "PX4 facts"): the
paper notes the resulting error at small Tg ("the limitations in the responsiveness to the velocity
commands of the controller"). This loop closes that gap with the vehicle's measured velocity:

    u = v_ref + Kp (v_ref − v) + Ki ∫ (v_ref − v) dt

in the yaw-aligned level frame, per axis (forward, right, down), with the integral clamped.
Kp = Ki = 0 passes v_ref through. The runtime uses it only while a maneuver runs: an abort or a
hold sends a plain zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["VelocityCompensator"]


@dataclass
class VelocityCompensator:
    """Per-axis PI on the velocity error; :meth:`update` returns the command to send."""

    kp: float = 0.0
    ki: float = 0.0
    integral_limit_m_s: float = 0.5
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _t: float | None = None

    def reset(self) -> None:
        self._integral[:] = 0.0
        self._t = None

    def update(self, t: float, v_ref: np.ndarray, v_meas: np.ndarray) -> np.ndarray:
        """Command (3,) for reference ``v_ref`` (3,) given the measured velocity ``v_meas`` (3,)."""
        v_ref = np.asarray(v_ref, dtype=float)
        err = v_ref - np.asarray(v_meas, dtype=float)
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        if self.ki > 0.0:
            self._integral = np.clip(
                self._integral + self.ki * err * dt,
                -self.integral_limit_m_s,
                self.integral_limit_m_s,
            )
        return v_ref + self.kp * err + self._integral
