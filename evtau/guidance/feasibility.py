"""Will the vehicle keep up? The tau profile flown on the vehicle model, before launch.

The preflight's speed check (the profile's peak, Eq. 1, against ``limits.max_speed_m_s``) says
whether a maneuver is *commandable*; it cannot say whether the vehicle follows. PX4's velocity
controller lags and clamps (MPC_Z_VEL_MAX_DN, the slow vertical integral: shared/DESIGN.md "PX4
facts"): on the SITL-fitted model a 1.5 m descent in Tg = 2 s, whose profile peaks at 1.15 m/s,
is commanded at the 2 m/s bound for a second (the outer loop making up for the lag), PX4 clamps
the descent at MPC_Z_VEL_MAX_DN = 1.5 m/s, the vehicle reaches 0.9 m/s and arrives 18 cm short.

:func:`predict_approach` flies the maneuver on :class:`evtau.sim.vehicle.Quadrotor` in still air,
commanded as the runtime commands it — the reference velocity of the profile (led by
``guidance.velocity_lead_s``), the IBVS feedback
with the same gain schedule (:func:`evtau.guidance.servo.ibvs_gain`, on the position error: for a
translation the gaps are locally linear in it), the outer velocity loop
(:class:`evtau.guidance.compensation.VelocityCompensator`) and the speed bound — and returns the
distance from the goal at Tg, and the largest distance while it settles in the ``SETTLE_S``
after Tg (an overshoot: a vehicle that passes the goal height at speed, arriving "on time" by
crossing it, is not arriving). :func:`shortest_reaching_tg` bisects for the shortest Tg within a
tolerance. A model, not the vehicle: gusts, the tracker, the telemetry delay and the yaw are left
out (the yaw turns the body frame, not the path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from evtau.config import GuidanceConfig
from evtau.guidance.compensation import VelocityCompensator
from evtau.guidance.ibvs import saturate
from evtau.guidance.servo import feedforward_lead, ibvs_gain
from evtau.guidance.tau import TauProfile, shortest_tg
from evtau.sim.params import VehicleConfig, WindConfig
from evtau.sim.vehicle import Quadrotor, VelocityBodyYawspeed

__all__ = [
    "SETTLE_S",
    "TG_SEARCH_MAX_S",
    "ApproachPrediction",
    "predict_approach",
    "shortest_reaching_tg",
]

TG_SEARCH_MAX_S = 60.0
"""The longest Tg :func:`shortest_reaching_tg` tries (or the maneuver's own, if longer)."""

STEP_S = 0.02
"""Integration and command step of the prediction: the model's largest (the shortfall stays
within 1 cm of a 2 ms integration on the default vehicles where they arrive, 10 % where they
fall far short; a prediction of Tg = 2 s with its 1 s of settling takes ~50 ms on a slow
core, one of 10 s ~190 ms)."""


SETTLE_S = 1.0
"""How long after Tg the model keeps flying (the settle gain, no feedforward) to see whether the
vehicle stays at the goal: the F450 at Tg = 1.6 s is 1 cm from it at Tg and 13 cm past it 0.3 s
later (flown in the simulator: 0.9 and 14 cm)."""

_ALTITUDE_M = 1000.0


@dataclass(frozen=True)
class ApproachPrediction:
    """The maneuver as the vehicle model flies it."""

    shortfall_m: float
    """Distance from the goal at Tg."""
    settle_miss_m: float
    """Largest distance from the goal in the ``settle_s`` after Tg (an overshoot, or the rest of
    a shortfall); 0 without a settle window."""
    peak_command_m_s: float
    """Largest speed commanded up to Tg (after the outer velocity loop and the bound)."""
    saturated_s: float
    """Time spent with the command at the speed bound up to Tg."""

    @property
    def miss_m(self) -> float:
        """The larger of the two: how far from the goal the vehicle is at Tg or while settling."""
        return max(self.shortfall_m, self.settle_miss_m)


def predict_approach(
    vehicle: VehicleConfig,
    displacement_m: np.ndarray,
    guidance: GuidanceConfig,
    max_speed_m_s: float,
    *,
    step_s: float = STEP_S,
    settle_s: float | None = None,
) -> ApproachPrediction:
    """Fly ``displacement_m`` (forward, right, down in the yaw-aligned level frame, m) along the
    tau profile of ``guidance`` (Tg, k, K, schedule, outer loop) on the model ``vehicle``, then
    ``settle_s`` on at the goal (default: ``SETTLE_S``, or ``guidance.settle_s`` if shorter)."""
    d = np.asarray(displacement_m, dtype=float).reshape(3)
    if not np.all(np.isfinite(d)):
        raise ValueError(f"displacement must be finite, got {d}")
    prof = TauProfile(guidance.Tg_s, guidance.k)
    p0 = np.array([0.0, 0.0, -_ALTITUDE_M])  # far above the ground: heights do not matter here
    quad = Quadrotor(vehicle, WindConfig(gust_sigma_m_s=0.0), position_ned_m=tuple(p0))
    comp = VelocityCompensator(guidance.velocity_kp, guidance.velocity_ki)
    outer = guidance.velocity_kp > 0 or guidance.velocity_ki > 0
    n = int(math.ceil(guidance.Tg_s / step_s))
    if settle_s is None:  # the runtime settles for guidance.settle_s (0: it stops at Tg)
        settle_s = min(SETTLE_S, guidance.settle_s)
    m = int(math.ceil(max(settle_s, 0.0) / step_s))
    lead = feedforward_lead(guidance)  # as TauServo leads the reference rates
    peak, saturated = 0.0, 0
    shortfall, settle_miss = math.nan, 0.0
    for i in range(n + m + 1):
        miss = float(np.linalg.norm(d - (quad.p - p0)))
        if i == n:
            shortfall = miss
        elif i > n:  # settling: the reference is the goal
            settle_miss = max(settle_miss, miss)
        if i == n + m:
            break
        t = i * step_s
        p_ref = d * (1.0 - prof.r(t))  # (r = 0 and ṙ = 0 from Tg on)
        v_ref = -d * prof.dr(t + lead)
        v = v_ref + ibvs_gain(t, guidance, prof) * (p_ref - (quad.p - p0))
        v = saturate(v, 0.0, max_speed_m_s, 1.0).v_body  # as TauServo bounds its command
        if outer:
            v = comp.update(t, v, quad.v)
        sat = saturate(v, 0.0, max_speed_m_s, 1.0)
        v = sat.v_body
        if i < n:  # (the profile's commands: settling does not count)
            saturated += sat.scale < 1.0
            peak = max(peak, float(np.linalg.norm(v)))
        quad.set_command(VelocityBodyYawspeed(float(v[0]), float(v[1]), float(v[2])))
        quad.step(step_s)
    return ApproachPrediction(
        shortfall_m=shortfall,
        settle_miss_m=settle_miss,
        peak_command_m_s=peak,
        saturated_s=saturated * step_s,
    )


def shortest_reaching_tg(
    vehicle: VehicleConfig,
    displacement_m: np.ndarray,
    guidance: GuidanceConfig,
    max_speed_m_s: float,
    tolerance_m: float,
    *,
    tg_max_s: float = TG_SEARCH_MAX_S,
    resolution_s: float = 0.1,
) -> float:
    """A Tg on the ``resolution_s`` grid whose predicted miss (at Tg or settling) is within
    ``tolerance_m``, found by bisection between the speed bound's shortest Tg (below it the
    profile is refused anyway) and the first reaching one of Tg, 1.5 Tg, …; inf if not even
    ``max(tg_max_s, Tg)`` reaches. The shortest such Tg when the miss falls with Tg; it need not
    (just past where the speed bound stops binding, or where a vehicle that crosses the goal at
    Tg overshoots): the answer is then one that reaches, checked, not necessarily the shortest."""

    def reaches(i: int) -> bool:
        g = replace(guidance, Tg_s=i * resolution_s)
        p = predict_approach(vehicle, displacement_m, g, max_speed_m_s)
        return p.miss_m <= tolerance_m

    d = float(np.linalg.norm(displacement_m))
    lo = int(math.floor(shortest_tg(d, max_speed_m_s, guidance.k) / resolution_s)) if d else 0
    top = int(math.ceil(max(tg_max_s, guidance.Tg_s) / resolution_s))
    hi = max(int(math.ceil(guidance.Tg_s / resolution_s)), lo + 1)
    while not reaches(hi):  # lo: refused or not reaching; hi: reaching
        if hi >= top:
            return math.inf
        lo, hi = hi, min(int(math.ceil(1.5 * hi)), top)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if reaches(mid):
            hi = mid
        else:
            lo = mid
    return round(hi * resolution_s, 9)
