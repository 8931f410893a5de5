"""A PX4-like quadrotor in offboard velocity mode: the cascade the real vehicle runs.

Input is what MAVSDK's ``set_velocity_body`` carries: forward/right/down velocity in m/s in the
yaw-aligned level frame plus a yaw rate in deg/s. The model follows PX4 v1.15
(``PositionControl::_velocityControl`` and ``_accelerationControl``):

- the commanded velocity is rotated by the current yaw into NED, clamped to MPC_XY_VEL_MAX,
  MPC_Z_VEL_MAX_UP/DN and slewed by MPC_ACC_HOR / MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX (a modelling
  choice standing for PX4's setpoint smoothing);
- ``acc_sp = P e + ∫ I e − D v̇`` per axis (MPC_*_VEL_{P,I,D}_ACC), integrator clamped (anti-windup);
- the thrust direction is ``body_z ∝ (−acc_x, −acc_y, g)`` limited to MPC_TILTMAX_AIR, the specific
  thrust ``(g − acc_z) / cos(tilt)``;
- the attitude follows its setpoint to first order with τ = 1/MC_ROLL_P (rates bounded by
  MC_ROLLRATE_MAX) and the yaw rate follows the command with ``yaw_rate_tau_s``.

Roll and pitch therefore come from the dynamics: a translating vehicle tilts, and the camera
with it. Lumped drag (``drag_xy_per_s``, ``drag_z_per_s``) is fitted so that steps are followed as
PX4 SITL follows them (shared/DESIGN.md: 2 m/s → 1.75 m/s after 7 s, 0.5 m/s descent ≈ 0.34 m/s):
a simulated vehicle that follows commands faster than PX4 would flatter guidance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evtau.geometry.frames import euler_from_matrix, matrix_from_axis_angle, rot_z
from evtau.sim.params import VehicleConfig, WindConfig

__all__ = [
    "GRAVITY_M_S2",
    "Quadrotor",
    "VehicleState",
    "VelocityBodyYawspeed",
    "quaternion_from_matrix",
]

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class VelocityBodyYawspeed:
    """A velocity command as MAVSDK ``VelocityBodyYawspeed``: yaw-aligned level frame."""

    forward_m_s: float = 0.0
    right_m_s: float = 0.0
    down_m_s: float = 0.0
    yawspeed_deg_s: float = 0.0


@dataclass(frozen=True)
class VehicleState:
    """The simulated vehicle at one instant (world NED, body FRD)."""

    t_s: float
    position_ned_m: np.ndarray  #: shape (3,)
    velocity_ned_m_s: np.ndarray  #: shape (3,)
    acceleration_ned_m_s2: np.ndarray  #: shape (3,), kinematic (not specific force)
    R_world_body: np.ndarray  #: shape (3, 3)
    quaternion_wxyz: np.ndarray  #: shape (4,), R_world_body
    euler_rad: np.ndarray  #: (roll, pitch, yaw), PX4 ZYX
    body_rates_rad_s: np.ndarray  #: shape (3,), body FRD
    height_m: float  #: above the ground plane z = 0

    @property
    def specific_force_body_m_s2(self) -> np.ndarray:
        """What an accelerometer reads (body FRD): R^T (a − g)."""
        g = np.array([0.0, 0.0, GRAVITY_M_S2])
        return self.R_world_body.T @ (self.acceleration_ned_m_s2 - g)


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    qa = np.array(q)
    qa /= np.linalg.norm(qa)
    return qa if qa[0] >= 0.0 else -qa


def _limit_norm(v: np.ndarray, bound: float) -> np.ndarray:
    n = float(np.hypot(v[0], v[1])) if v.shape == (2,) else float(np.linalg.norm(v))
    return v * (bound / n) if n > bound else v


class Quadrotor:
    """The PX4-like velocity cascade and rigid-body translation (see the module docstring).

    Deterministic given ``rng`` (used only by the wind gusts).
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        wind: WindConfig | None = None,
        rng: np.random.Generator | None = None,
        *,
        position_ned_m: tuple[float, float, float] = (0.0, 0.0, -2.5),
        yaw_rad: float = 0.0,
    ) -> None:
        self.cfg = cfg
        self.wind_cfg = wind or WindConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.t_s = 0.0
        self.p = np.asarray(position_ned_m, dtype=float).copy()
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.R = rot_z(yaw_rad)
        self.omega_body = np.zeros(3)
        self.yaw_rate = 0.0
        self.v_ref = np.zeros(3)  # slewed velocity setpoint, NED
        self.vel_int = np.zeros(3)  # velocity integral (already times I gain), m/s²
        self.gust = np.zeros(3)
        self.command = VelocityBodyYawspeed()
        self.tilt_setpoint_rad = 0.0
        self.acc_setpoint = np.zeros(3)
        self._steps = 0

    # --- interface ------------------------------------------------------------------------
    def set_command(self, cmd: VelocityBodyYawspeed) -> None:
        """Hold ``cmd`` until the next command (as PX4 holds the last offboard setpoint)."""
        self.command = cmd

    def state(self) -> VehicleState:
        return VehicleState(
            t_s=self.t_s,
            position_ned_m=self.p.copy(),
            velocity_ned_m_s=self.v.copy(),
            acceleration_ned_m_s2=self.a.copy(),
            R_world_body=self.R.copy(),
            quaternion_wxyz=quaternion_from_matrix(self.R),
            euler_rad=np.array(euler_from_matrix(self.R)),
            body_rates_rad_s=self.omega_body.copy(),
            height_m=float(-self.p[2]),
        )

    # --- dynamics -------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance the controller and the rigid body by ``dt`` seconds."""
        c = self.cfg
        g = GRAVITY_M_S2
        cmd = self.command
        yaw = math.atan2(self.R[1, 0], self.R[0, 0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        # velocity setpoint: yaw-aligned level frame → NED, clamped (MPC_*_VEL_MAX)
        vsp = np.array(
            [
                cy * cmd.forward_m_s - sy * cmd.right_m_s,
                sy * cmd.forward_m_s + cy * cmd.right_m_s,
                min(max(cmd.down_m_s, -c.MPC_Z_VEL_MAX_UP), c.MPC_Z_VEL_MAX_DN),
            ]
        )
        vsp[:2] = _limit_norm(vsp[:2], c.MPC_XY_VEL_MAX)
        # setpoint slew (MPC_ACC_HOR, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX)
        dxy = _limit_norm(vsp[:2] - self.v_ref[:2], c.MPC_ACC_HOR * dt)
        self.v_ref[:2] += dxy
        dz = vsp[2] - self.v_ref[2]
        self.v_ref[2] += min(max(dz, -c.MPC_ACC_UP_MAX * dt), c.MPC_ACC_DOWN_MAX * dt)
        # velocity PID (PositionControl::_velocityControl)
        e = self.v_ref - self.v
        P = np.array([c.MPC_XY_VEL_P_ACC, c.MPC_XY_VEL_P_ACC, c.MPC_Z_VEL_P_ACC])
        I = np.array([c.MPC_XY_VEL_I_ACC, c.MPC_XY_VEL_I_ACC, c.MPC_Z_VEL_I_ACC])
        D = np.array([c.MPC_XY_VEL_D_ACC, c.MPC_XY_VEL_D_ACC, c.MPC_Z_VEL_D_ACC])
        acc_sp = P * e + self.vel_int - D * self.a
        # thrust direction and tilt limit (_accelerationControl, ControlMath::limitTilt)
        tilt_max = math.radians(c.MPC_TILTMAX_AIR)
        h = math.hypot(acc_sp[0], acc_sp[1])
        tilt = math.atan2(h, g)
        if tilt > tilt_max:
            tilt = tilt_max
            acc_sp[:2] *= g * math.tan(tilt_max) / h
        self.acc_setpoint = acc_sp
        self.tilt_setpoint_rad = tilt
        zb_des = np.array([-acc_sp[0], -acc_sp[1], g])
        zb_des /= np.linalg.norm(zb_des)
        thrust = max(g - acc_sp[2], 0.0) / max(zb_des[2], 1e-3)  # specific thrust, m/s²
        # integrator with anti-windup: clamp to what the tilt/thrust can deliver
        self.vel_int += I * e * dt
        lim_xy = g * math.tan(tilt_max)
        self.vel_int[:2] = _limit_norm(self.vel_int[:2], lim_xy)
        self.vel_int[2] = min(max(self.vel_int[2], -g), g)
        # attitude: first-order tilt response τ = 1/MC_ROLL_P, yaw-rate loop τ = yaw_rate_tau_s
        zb = self.R[:, 2]
        axis = np.array(
            [
                zb[1] * zb_des[2] - zb[2] * zb_des[1],
                zb[2] * zb_des[0] - zb[0] * zb_des[2],
                zb[0] * zb_des[1] - zb[1] * zb_des[0],
            ]
        )
        s = float(np.linalg.norm(axis))
        angle = math.atan2(s, float(zb @ zb_des))
        rate = min(c.MC_ROLL_P * angle, math.radians(c.MC_ROLLRATE_MAX))
        w_tilt = axis * (rate / s) if s > 1e-12 else np.zeros(3)
        r_cmd = math.radians(min(max(cmd.yawspeed_deg_s, -c.MC_YAWRATE_MAX), c.MC_YAWRATE_MAX))
        self.yaw_rate += (r_cmd - self.yaw_rate) * (1.0 - math.exp(-dt / c.yaw_rate_tau_s))
        # yaw about the world down axis (heading rate), as PX4's yaw-rate setpoint
        w_world = w_tilt + np.array([0.0, 0.0, self.yaw_rate])
        # translation: gravity, thrust along −body z, drag relative to the air
        wind = np.asarray(self.wind_cfg.mean_ned_m_s, dtype=float) + self._gust(dt)
        drag = np.array([c.drag_xy_per_s, c.drag_xy_per_s, c.drag_z_per_s])
        a = np.array([0.0, 0.0, g]) - thrust * zb - drag * (self.v - wind)
        self.R = matrix_from_axis_angle(w_world * dt) @ self.R
        self._steps += 1
        if self._steps % 256 == 0:  # re-orthonormalise against numerical drift
            u, _, vt = np.linalg.svd(self.R)
            self.R = u @ vt
        self.omega_body = self.R.T @ w_world
        self.v = self.v + a * dt
        self.p = self.p + self.v * dt
        if self.p[2] > 0.0:  # on the ground: no penetration, friction stops the vehicle
            self.p[2] = 0.0
            self.v[:] = 0.0
        self.a = a
        self.t_s += dt

    def _gust(self, dt: float) -> np.ndarray:
        w = self.wind_cfg
        if w.gust_sigma_m_s <= 0.0:
            return self.gust
        # Ornstein–Uhlenbeck, exact discretisation
        phi = math.exp(-dt / w.gust_tau_s)
        self.gust = phi * self.gust + w.gust_sigma_m_s * math.sqrt(1 - phi * phi) * (
            self.rng.standard_normal(3)
        )
        return self.gust
