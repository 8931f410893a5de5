"""Tau-guided line servoing: gaps → references (Eq. 1–2) → IBVS (Eq. 3) → body velocity command.

:class:`TauServo` is built once when a maneuver is launched (goal lines, the lines at t = 0) and then
called at every new line estimate. Lines are normalized and on the virtual image plane (Eq. 6–7:
the caller reprojects them with the IMU roll and pitch); planes are in that virtual camera frame.
The command is a body velocity in the yaw-aligned level frame (forward, right, down) plus a yaw
rate — what MAVSDK ``set_velocity_body`` carries — saturated keeping its direction. The
per-command math runs in :mod:`evtau.guidance.kernels` (equal to the readable functions of
:mod:`evtau.guidance.ibvs` and :mod:`evtau.guidance.gaps`, which tests hold it to).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evtau.config import GuidanceConfig, LimitsConfig
from evtau.geometry.lines import as_lines
from evtau.guidance.gaps import gap_vector
from evtau.guidance.ibvs import (
    check_servo_lines,
    refuse_unservoable,
    saturate,
    yaw_axis_in_camera,
)
from evtau.guidance.kernels import servo_solve
from evtau.guidance.tau import CoupledGaps, TauProfile

__all__ = ["ServoCommand", "TauServo", "feedforward_lead", "ibvs_gain"]


@dataclass(frozen=True)
class ServoCommand:
    """One velocity command and the gaps that produced it (stacked [θ₁, ρ₁, θ₂, ρ₂, …])."""

    t: float
    """Seconds since the maneuver started."""
    v_body: np.ndarray
    """Body forward, right, down velocity in the yaw-aligned level frame, m/s, shape (3,)."""
    yaw_rate: float
    """Yaw rate, rad/s (positive: clockwise seen from above, NED)."""
    scale: float
    """Saturation factor applied (1: none)."""
    gaps: np.ndarray
    """Actual gaps, tracked − goal, shape (2N,)."""
    ref_gaps: np.ndarray
    """Reference gaps of Eq. (1)–(2) at t, shape (2N,)."""
    ref_rates: np.ndarray
    """Reference gap closure velocities at t, 1/s, shape (2N,) (the feedforward law commands
    them ``guidance.velocity_lead_s`` ahead)."""
    condition: float
    """Condition number of the 4-column J."""

    @property
    def error(self) -> np.ndarray:
        """e = s − s*(t), shape (2N,)."""
        return self.gaps - self.ref_gaps

    @property
    def yawspeed_deg_s(self) -> float:
        return float(np.degrees(self.yaw_rate))


_I_CLAMP = 0.2
"""Largest magnitude of each Ki ∫e term (normalized image units per second)."""


def feedforward_lead(guidance: GuidanceConfig) -> float:
    """How far ahead (s) Eq. 3 takes the reference rates: ``velocity_lead_s`` for the feedforward
    law, 0 for the derivative law (its rate term is the measured gap rate)."""
    return guidance.velocity_lead_s if guidance.law == "feedforward" else 0.0


def ibvs_gain(t: float, guidance: GuidanceConfig, profile: TauProfile) -> float:
    """The IBVS gain K at ``t`` s (Eq. 3): ``settle_K`` after Tg; before, ``K``, or with
    ``K_schedule = "tau"`` max(K, min(1/τ(t), settle_K)), τ the gaps' tau (Eq. 1–2).

    The error is then removed at least as fast as the gaps close: a lag of the vehicle (or a
    gust) near Tg is not left to the constant K's 1/K = 5 s, and the gain is continuous into
    settling."""
    g = guidance
    if t > g.Tg_s:
        return g.settle_K
    if g.K_schedule == "constant":
        return g.K
    # coupled gaps close at 1/(κτ) (Eq. 2): the slower of the two rates
    rate = float(profile.closure_rate(t)) / max(1.0, g.kappa)
    return max(g.K, min(rate, g.settle_K))


class TauServo:
    """Closes every line gap along its tau reference by IBVS (paper Section IV)."""

    def __init__(
        self,
        goal_lines: np.ndarray,
        lines0: np.ndarray,
        guidance: GuidanceConfig,
        limits: LimitsConfig,
        R_body_cam: np.ndarray,
    ) -> None:
        self.goal = np.atleast_2d(as_lines(goal_lines, "goal_lines")).copy()
        lines0 = np.atleast_2d(as_lines(lines0, "lines0"))
        check_servo_lines(self.goal)
        self.guidance = guidance
        self.limits = limits
        self.R_body_cam = np.asarray(R_body_cam, dtype=float)
        self._yaw_axis = yaw_axis_in_camera(self.R_body_cam)
        gaps0 = gap_vector(lines0, self.goal)
        # the main gap: the largest ρ gap at t = 0 (the paper's Fig. 4a "main ρ gap")
        main = 1 + 2 * int(np.argmax(np.abs(gaps0[1::2])))
        self.references = CoupledGaps(
            gaps0, TauProfile(guidance.Tg_s, guidance.k), guidance.kappa, main
        )
        self._integral = np.zeros(2 * len(self.goal))  # ∫e dt of the gap error (visual_ki)
        self._t_last: float | None = None

    @property
    def main_gap(self) -> int:
        """Index of the main gap in the stacked gap vector."""
        return self.references.main

    def gain(self, t: float) -> float:
        """The IBVS gain K at ``t`` s (:func:`ibvs_gain`)."""
        return ibvs_gain(t, self.guidance, self.references.profile)

    def command(
        self,
        t: float,
        lines: np.ndarray,
        planes: np.ndarray,
        *,
        check: bool = True,
        gap_rates: np.ndarray | None = None,
        weights: np.ndarray | None = None,
    ) -> ServoCommand:
        """The command at ``t`` s for tracked ``lines`` (N, 2) on planes (N, 4) or (4,).

        The ``feedforward`` law feeds forward the reference rates ``guidance.velocity_lead_s``
        ahead of ``t``: a vehicle whose velocity lags its command by about that much then flies the
        reference (with lead 0 it arrives late, overshooting by 2–4 cm at Tg = 3–4 s on the
        SITL-fitted model; the lead rates are 0 after Tg − lead, so the command ends at rest; it
        starts with the rate at ``lead``, 0.07 m/s for the 1.5 m descent in 3 s).
        ``gap_rates`` (2N,), the measured gap velocities, is needed by the ``derivative`` law only.
        With ``guidance.visual_ki`` > 0 the servo integrates the gap error (the PI form of Eq. 3):
        call it once per control step, in time order.
        ``weights`` (N,) in [0, 1]: how much each line steers (weighted least squares of Eq. 3;
        a lost line's held estimate fades out); all 1 when None. Lines of weight 0 only report
        their gaps; at least three must steer.
        Raises :class:`evtau.guidance.ibvs.ServoError` if fewer than three lines steer and, with
        ``check``, if they are degenerate or J is ill-conditioned.
        """
        lines = np.atleast_2d(lines)
        n = lines.shape[0]
        ref, rate = self.references.reference(t)
        w = np.ones(n) if weights is None else weights
        if self.guidance.law == "feedforward":  # Eq. 3: ν = J⁺(ṡ*(t + lead) − K e)
            lead = feedforward_lead(self.guidance)
            rate_term = self.references.reference(t + lead)[1] if lead > 0.0 else rate
        elif gap_rates is None:
            raise ValueError("law 'derivative' needs gap_rates")
        else:  # the paper's printed form: ν = −K J⁺ e + J⁺ ė
            rate_term = np.asarray(gap_rates, dtype=float) - rate
        ki = self.guidance.visual_ki
        if self.guidance.visual_ki_settling_only and t <= self.guidance.Tg_s:
            ki = 0.0  # the approach is the tau reference's; the integral holds the goal after
        if ki > 0.0:  # the PI form of Eq. 3: −Ki ∫e joins the rate term (clamped: anti-windup)
            rate_term = rate_term - np.clip(ki * self._integral, -_I_CLAMP, _I_CLAMP)
        s, gaps, nu, sv_lines, sv_J = servo_solve(
            lines, self.goal, planes, self._yaw_axis, w, ref, rate_term, self.gain(t)
        )
        if ki > 0.0:
            dt = 0.0 if self._t_last is None else min(max(t - self._t_last, 0.0), 0.05)
            e = np.where(np.repeat(w, 2) > 0, gaps - ref, 0.0)
            self._integral = np.clip(self._integral + e * dt, -_I_CLAMP / ki, _I_CLAMP / ki)
        self._t_last = float(t)
        n_on = int(np.count_nonzero(w))  # w is checked by servo_solve
        cond = np.nan
        if check or n_on < 3:  # fewer than three steering lines are refused either way
            cond = refuse_unservoable(n_on, sv_lines, sv_J, self.guidance.max_condition)
        v_body = self.R_body_cam @ nu[:3]
        sat = saturate(
            v_body, nu[3], self.limits.max_speed_m_s, np.radians(self.limits.max_yaw_rate_deg_s)
        )
        return ServoCommand(
            t=float(t),
            v_body=sat.v_body,
            yaw_rate=sat.yaw_rate,
            scale=sat.scale,
            gaps=gaps,
            ref_gaps=ref,
            ref_rates=rate,
            condition=cond,
        )
