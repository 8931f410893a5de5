"""The camera's velocity seen in the tracked lines, and the bias of the vehicle's own velocity.

An autopilot flies its velocity *estimate*: PX4's EKF2 is off from the truth by 0.1–0.2 m/s
horizontally for seconds (measured on PX4 SITL against SIH's truth; ``sim.estimate``). Eq. 3
commands a velocity; the vehicle then truly flies that command minus the estimate's error, and
the IBVS law sees the difference only as a gap error growing until K e balances it: 0.75 m of
drift at the paper's K = 0.2 for 0.15 m/s. The image sees the true motion, so the bias can be
measured instead of endured:

- :class:`VisualVelocity`: over a window of Δ seconds, the change of the tracked virtual-plane
  lines gives ṡ; Eq. 4–5's interaction matrix relates it to the camera's twist, ṡ = J ν, so the
  camera's translational velocity is the least-squares solution of J_v v = ṡ − J_ω ω_z, with the
  yaw rate ω_z from the gyro (level frame: forward, right, down).
- :class:`VelocityBias`: b̂ = low-pass(v_estimate − v_visual). The vertical axis is measured only
  while the camera's vertical speed is small (``vertical_max_m_s``): J's depth comes from the
  estimate's altitude (off by 0.3–0.6 m on PX4), which scales v_visual, and at a 0.8 m/s descent
  that would put 0.1–0.2 m/s into a vertical bias; hovering or settling, the scale error times a
  small speed is small. Left out, PX4 SITL's vertical bias (the estimate descending at 0.15 m/s
  while the truth held its height, 2026-12-23) held the vehicle 3.5–5.4 cm above the goal
  through the whole settling. The horizontal velocities of a descent are small, so their scale
  error is too: they are measured throughout.

The runtime flies ``v + b̂`` (or closes its outer velocity loop on ``v_estimate − b̂``), so the
vehicle truly flies the IBVS velocity.
"""

from __future__ import annotations

import math

import numpy as np

from evtau.geometry.lines import closest_representation
from evtau.guidance.ibvs import interaction_matrix, reduced_interaction_matrix

__all__ = ["VelocityBias", "VisualVelocity"]


class VisualVelocity:
    """Level-frame camera velocity (3,) from the tracked lines every ``window_s``."""

    def __init__(self, R_body_cam: np.ndarray, window_s: float = 0.05) -> None:
        self.R_body_cam = np.asarray(R_body_cam, dtype=float)
        self.window_s = float(window_s)
        self._t0 = math.nan
        self._lines0: np.ndarray | None = None
        self._mask0: np.ndarray | None = None
        self._v_sum = np.zeros(3)
        self._n = 0

    def reset(self) -> None:
        self._t0, self._lines0, self._mask0 = math.nan, None, None
        self._v_sum[:] = 0.0
        self._n = 0

    def due(self, t: float) -> bool:
        """Whether the step at ``t`` ends a window (or starts the first): then call
        :meth:`update`, else :meth:`add` (lines and planes are needed only at a window's end)."""
        return self._lines0 is None or not (self._t0 <= t < self._t0 + self.window_s)

    def add(self, v_estimate_level: np.ndarray) -> None:
        """One step inside a window: the estimate's level-frame velocity (3,)."""
        self._v_sum += v_estimate_level
        self._n += 1

    def update(
        self,
        t: float,
        lines: np.ndarray,
        tracked: np.ndarray,
        planes: np.ndarray,
        yaw_rate: float,
        v_estimate_level: np.ndarray,
        next_lines: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The step that ends a window: virtual-plane ``lines`` (N, 2) with their ``tracked``
        mask, their ``planes`` (N, 4) (or one for all) in the virtual camera frame, the gyro's yaw rate (rad/s)
        and the estimate's level-frame velocity. Returns (v_visual, the estimate's mean velocity
        over the window), both level frame (3,), or None (the first window, a clock going back,
        fewer than 3 lines tracked throughout); a new window starts, from ``next_lines`` when
        given: the same lines levelled as the next window's end will be (the window's two ends
        must be levelled alike, or a change of levelling between them reads as motion)."""
        tracked = np.asarray(tracked, dtype=bool)
        out = None
        dt = t - self._t0
        if self._lines0 is not None and self._mask0 is not None and dt > 0.0:
            self.add(v_estimate_level)
            same = tracked & self._mask0
            if np.count_nonzero(same) >= 3:
                s0 = self._lines0[same]
                s1 = closest_representation(np.asarray(lines, dtype=float)[same], s0)
                P = np.broadcast_to(np.atleast_2d(np.asarray(planes, dtype=float)), (len(same), 4))
                J4 = reduced_interaction_matrix(
                    interaction_matrix(0.5 * (s0 + s1), P[same]), self.R_body_cam
                )
                s_dot = ((s1 - s0) / dt).reshape(-1)
                v_cam, *_ = np.linalg.lstsq(J4[:, :3], s_dot - J4[:, 3] * yaw_rate, rcond=None)
                out = (self.R_body_cam @ v_cam, self._v_sum / self._n)
        self._start(t, lines if next_lines is None else next_lines, tracked)
        return out

    def _start(self, t: float, lines: np.ndarray, tracked: np.ndarray) -> None:
        self._t0 = t
        self._lines0 = np.array(lines, dtype=float, copy=True)
        self._mask0 = tracked.copy()
        self._v_sum[:] = 0.0
        self._n = 0


MEASURE_GAP_S = 0.1
"""The most one measurement adds to a bias's ``measured_s``: a sample after a gap (lines lost,
turns skipped) is one sample, not the gap's worth of them."""


class VelocityBias:
    """b̂ (3,): the low-passed difference between the estimate's and the visual velocity,
    clamped to ``limit_m_s``; the vertical axis only from measurements whose visual and
    estimated vertical speeds are both within ``vertical_max_m_s`` (0: horizontal only).

    A measurement further than ``gate_m_s`` from b̂ on any axis is refused: lines leaving their
    strokes give a visual velocity far from any bias (PX4 SITL: the pad half out of view in a
    descent at 1.1 m/s, a visual vertical speed near 0, and b̂ at its 0.5 m/s clamp within
    0.15 s; the command then descended 0.5 m/s faster and the tracker lost the pad). A bias
    that truly moved is taken again after ``restart_after`` refusals in a row."""

    def __init__(
        self,
        tau_s: float = 0.5,
        limit_m_s: float = 0.5,
        vertical_max_m_s: float = 0.0,
        gate_m_s: float = 0.3,
        restart_after: int = 20,
    ) -> None:
        self.tau_s = float(tau_s)
        self.limit_m_s = float(limit_m_s)
        self.vertical_max_m_s = float(vertical_max_m_s)
        self.gate_m_s = float(gate_m_s)
        self.restart_after = int(restart_after)
        self.value = np.zeros(3)
        self.samples = 0
        self.refused = 0
        """Measurements refused by the gate in a row."""
        self.measured_s = 0.0
        """Seconds of measurements since the last reset (from one time constant on, b̂ is as
        settled as the low-pass keeps it)."""
        self._t = math.nan

    def reset(self) -> None:
        self.value[:] = 0.0
        self.samples = self.refused = 0
        self.measured_s = 0.0
        self._t = math.nan

    def update(self, t: float, v_estimate: np.ndarray, v_visual: np.ndarray) -> np.ndarray:
        """One measurement (level frame, m/s); a non-finite one is ignored. Returns b̂."""
        v_estimate = np.asarray(v_estimate, dtype=float)
        diff = v_estimate - np.asarray(v_visual, dtype=float)
        if not np.all(np.isfinite(diff)):  # a missing stream never reaches the command
            return self.value
        dt = t - self._t if np.isfinite(self._t) and t > self._t else 0.0
        self._t = t
        if dt <= 0.0:
            return self.value
        vmax = self.vertical_max_m_s
        if not (abs(float(v_visual[2])) < vmax and abs(float(v_estimate[2])) < vmax):
            diff[2] = self.value[2]  # moving vertically: the vertical bias is held (docstring)
        if self.samples and np.max(np.abs(diff - self.value)) > self.gate_m_s:
            self.refused += 1
            if self.refused < self.restart_after:
                return self.value
            self.samples = 0  # refused for long: the bias moved; measured afresh
        self.refused = 0
        self.measured_s += min(dt, MEASURE_GAP_S)
        self.samples += 1
        # the mean of the first samples, then a low-pass: no slow climb from zero (a maneuver
        # launched one time constant after the lines were found flies a measured bias)
        a = max(1.0 / self.samples, 1.0 - math.exp(-dt / self.tau_s))
        self.value = np.clip(self.value + a * (diff - self.value), -self.limit_m_s, self.limit_m_s)
        return self.value
