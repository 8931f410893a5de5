"""The simulated vehicle's state estimate: the truth plus the errors of an autopilot's estimator.

PX4 reports, and flies, its EKF2 estimate, not the truth. :class:`EstimateErrors` draws the
difference as first-order Gauss–Markov processes, one per axis (position, velocity, roll, pitch,
yaw), each stationary from the start (an estimator that has been running), plus white noise on
velocity and attitude samples. The parameters and their PX4 SITL fit are in
:class:`evtau.sim.params.EstimateConfig`.

Exact discretisation over a step dt: x ← a x + σ √(1 − a²) n, a = exp(−dt / τ), n ~ N(0, 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evtau.sim.params import EstimateConfig

__all__ = ["EstimateError", "EstimateErrors"]


@dataclass(frozen=True)
class EstimateError:
    """Estimate − truth at one instant: position (3,), velocity (3,) NED, and roll, pitch, yaw."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    attitude_rad: np.ndarray  # roll, pitch, yaw

    @classmethod
    def zero(cls) -> EstimateError:
        return cls(np.zeros(3), np.zeros(3), np.zeros(3))


class EstimateErrors:
    """The error processes of one vehicle's estimate; :meth:`step` advances them."""

    def __init__(self, config: EstimateConfig, seed: int) -> None:
        self.config = config
        c = config
        self._rng = np.random.default_rng([seed, 0xE57])
        on = 1.0 if c.enabled else 0.0
        deg = math.radians(1.0)
        # state: position (3), velocity (3), attitude (3)
        self._sigma = on * np.array(
            [
                c.position_xy_std_m,
                c.position_xy_std_m,
                c.position_z_std_m,
                c.velocity_xy_std_m_s,
                c.velocity_xy_std_m_s,
                c.velocity_z_std_m_s,
                c.attitude_std_deg * deg,
                c.attitude_std_deg * deg,
                c.yaw_std_deg * deg,
            ]
        )
        self._tau = np.array(
            [c.position_tau_s] * 2
            + [c.position_z_tau_s]
            + [c.velocity_tau_s] * 3
            + [c.attitude_tau_s] * 2
            + [2.0 * c.attitude_tau_s]
        )
        self._white = on * np.array(
            [0.0] * 3 + [c.velocity_noise_m_s] * 3 + [c.attitude_noise_deg * deg] * 3
        )
        self._x = self._sigma * self._rng.standard_normal(9)
        self.current = self._error(np.zeros(9))

    def _error(self, white: np.ndarray) -> EstimateError:
        x = self._x + white
        return EstimateError(x[0:3].copy(), x[3:6].copy(), x[6:9].copy())

    def step(self, dt_s: float) -> EstimateError:
        """Advance the slow errors by ``dt_s`` and draw one sample's white noise; the new
        error is also :attr:`current`."""
        if dt_s > 0.0:
            a = np.exp(-dt_s / self._tau)
            self._x = a * self._x + self._sigma * np.sqrt(1.0 - a * a) * self._rng.standard_normal(
                9
            )
        self.current = self._error(self._white * self._rng.standard_normal(9))
        return self.current
