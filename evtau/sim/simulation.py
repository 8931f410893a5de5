"""Simulated flight: the PX4-like quadrotor and the event camera stepped together in lockstep.

:class:`Simulation` advances the vehicle at its fixed step and renders the scene whenever the image
has moved by ``event_camera.max_motion_px`` since the last render (subdividing a step when it moved
more, ESIM's adaptive rate), at every APS frame time and at the end of each call. Between two
renders the DVS pixels interpolate linearly (:mod:`evtau.sim.event_camera`).

It runs as fast as the CPU allows; a caller that wants wall-clock pacing (the dashboard) sleeps
between calls of :meth:`Simulation.advance`. Everything random comes from ``sim.seed``: the same
seed and the same commands give identical events.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.camera import Camera
from evtau.geometry.frames import matrix_from_axis_angle, transform_from
from evtau.geometry.lines import hough_from_normalized, line_from_points
from evtau.sim.event_camera import EventCamera
from evtau.sim.patterns import Pattern, load_pattern
from evtau.sim.render import Renderer, project_segments_px
from evtau.sim.vehicle import (
    GRAVITY_M_S2,
    Quadrotor,
    VehicleState,
    VelocityBodyYawspeed,
    quaternion_from_matrix,
)

__all__ = ["IMU_DTYPE", "ApsFrame", "LineTruth", "SimPacket", "Simulation"]

#: IMU samples (body FRD): ``t`` µs, ``gyro`` rad/s, ``accel`` specific force m/s², ``q`` the
#: attitude R_world_body as a quaternion (w, x, y, z).
IMU_DTYPE = np.dtype(
    [("t", "<i8"), ("gyro", "<f8", (3,)), ("accel", "<f8", (3,)), ("q", "<f8", (4,))]
)

_NEAR_M = 0.02


@dataclass(frozen=True)
class ApsFrame:
    """One APS grayscale frame (H, W) uint8, exposed at ``t_us``."""

    t_us: int
    image: np.ndarray


@dataclass(frozen=True)
class SimPacket:
    """What the simulation produced over (t0_us, t1_us]."""

    t0_us: int
    t1_us: int
    events: np.ndarray  #: EVENT_DTYPE, time ordered
    frames: tuple[ApsFrame, ...]
    imu: np.ndarray  #: IMU_DTYPE
    state: VehicleState  #: at t1_us
    renders: int  #: number of renders in the interval


@dataclass(frozen=True)
class LineTruth:
    """Analytic image lines of the pattern's static segments seen from one camera pose.

    ``hough_px`` is [θ, ρ] in pixels about the principal point (the tracker's Hough space),
    ``normalized`` the same lines in normalized coordinates (guidance), both canonical. A stroke's
    two edges lie ``half_width_px`` either side of its line.
    """

    t_s: float
    hough_px: np.ndarray  #: (N, 2)
    normalized: np.ndarray  #: (N, 2)
    endpoints_px: np.ndarray  #: (N, 2, 2), clipped to the front of the camera
    half_width_px: np.ndarray  #: (N,), at the segment's middle
    visible: np.ndarray  #: (N,) bool: in front of the camera and crossing the image
    tracked: np.ndarray  #: (N,) bool
    labels: tuple[str, ...]


def _log_so3(R: np.ndarray) -> np.ndarray:
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    a = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-9:
        return 0.5 * w
    return w * (a / (2.0 * math.sin(a)))


class Simulation:
    """A quadrotor carrying an event camera over a pattern (``config.sim``, ``camera``, ``mounting``).

    ``advance(dt_s)`` / ``step_until(t_s)`` return a :class:`SimPacket`; commands are held between
    calls (as PX4 holds the last offboard setpoint).
    """

    def __init__(self, config=None, *, pattern: Pattern | None = None, aps: bool = True) -> None:
        if config is None:
            from evtau.config import load_config

            config = load_config()
        self.config = config
        sim = config.sim
        self.camera = Camera.from_config(config.camera)
        self.pattern = pattern if pattern is not None else load_pattern(sim.scene)
        light = sim.light
        seq = np.random.SeedSequence(sim.seed)
        rng_cam, rng_wind, rng_imu = (np.random.default_rng(s) for s in seq.spawn(3))
        self._rng_imu = rng_imu
        self.T_body_cam = transform_from(
            np.asarray(config.mounting.R_body_cam, dtype=float),
            np.asarray(config.mounting.t_body_cam_m, dtype=float),
        )
        self.vehicle = Quadrotor(
            sim.vehicle,
            sim.wind,
            rng_wind,
            position_ned_m=sim.start_position_m,
            yaw_rad=math.radians(sim.start_yaw_deg),
        )
        self.renderer = Renderer(
            self.pattern,
            self.camera,
            illuminance=light.illuminance,
            contrast_scale=light.contrast_scale,
        )
        self.dvs = EventCamera(
            self.camera.width, self.camera.height, sim.event_camera, light, rng_cam
        )
        ec = sim.event_camera
        self._dt_us = max(1, int(round(sim.vehicle.dt_s * 1e6)))
        self._max_motion = ec.max_motion_px
        self._max_interval_us = max(1, int(round(ec.max_render_interval_s * 1e6)))
        self._frame_us = int(round(1e6 / ec.aps_rate_hz)) if ec.aps_rate_hz > 0 else 0
        self._next_frame_us = self._frame_us if self._frame_us and aps else None
        self._aps_gain = ec.aps_exposure
        self._aps_noise = light.aps_noise
        self.t_us = 0
        self._L = np.empty((self.camera.height, self.camera.width), np.float32)
        self._grid_xy: np.ndarray | None = None
        T0 = self.T_world_cam()
        self.renderer.render(T0, 0.0, self._L)
        self.dvs.reset(self._L)
        self._last = (0, T0)
        self._feat = self._features(T0, 0.0)
        self._history: deque[tuple[int, np.ndarray]] = deque(maxlen=4096)
        self._history.append((0, T0))
        self.renders = 1
        self.render_events = True
        """False: the vehicle flies and the truth moves, but no pixel is rendered (no events, no
        frames): a light world for what does not look at events (groundstation bench link)."""

    # --- state and commands -----------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.t_us * 1e-6

    def state(self) -> VehicleState:
        return self.vehicle.state()

    def set_command(self, cmd: VelocityBodyYawspeed) -> None:
        self.vehicle.set_command(cmd)

    def set_velocity_body(
        self, forward_m_s: float, right_m_s: float, down_m_s: float, yawspeed_deg_s: float
    ) -> None:
        """Same arguments as MAVSDK ``VelocityBodyYawspeed``."""
        self.vehicle.set_command(
            VelocityBodyYawspeed(forward_m_s, right_m_s, down_m_s, yawspeed_deg_s)
        )

    def T_world_cam(self) -> np.ndarray:
        """Current camera pose, 4×4: T_world_cam = T_world_body @ T_body_cam."""
        v = self.vehicle
        return transform_from(v.R, v.p) @ self.T_body_cam

    def pose_at(self, t_s: float) -> np.ndarray:
        """Camera pose at ``t_s`` within the last ~4096 vehicle steps (interpolated)."""
        t_us = t_s * 1e6
        hist = list(self._history)  # one C-level copy: safe while the sim thread appends
        if not hist or t_us < hist[0][0] - 1e-6 or t_us > hist[-1][0] + 1e-6:
            lo = hist[0][0] * 1e-6 if hist else float("nan")
            raise ValueError(
                f"pose_at: expected t_s in [{lo:.6f}, {self.t_s:.6f}] (recent history), got {t_s}"
            )
        times = np.fromiter((h[0] for h in hist), dtype=float, count=len(hist))
        i = int(np.searchsorted(times, t_us))
        if i == 0:
            return hist[0][1]
        (ta, Ta), (tb, Tb) = hist[i - 1], hist[min(i, len(hist) - 1)]
        f = 0.0 if tb == ta else (t_us - ta) / (tb - ta)
        return self._interpolate(Ta, Tb, f)

    @property
    def noise_rate_hz(self) -> float:
        """Expected background events per second (leak + shot noise + hot pixels)."""
        return self.dvs.noise_rate_hz

    # --- ground truth ------------------------------------------------------------------------
    def ground_truth(self, t_s: float | None = None) -> LineTruth:
        """Analytic image lines of every static segment at ``t_s`` (default: now)."""
        T = self.T_world_cam() if t_s is None else self.pose_at(t_s)
        return self.lines_from_pose(T, self.t_s if t_s is None else t_s)

    def lines_from_pose(self, T_world_cam: np.ndarray, t_s: float = 0.0) -> LineTruth:
        """Analytic image lines of every static segment seen from ``T_world_cam`` (4, 4)."""
        cam = self.camera
        p = self.pattern
        uv, iz, front = project_segments_px(p.segments_m, cam, T_world_cam, _NEAR_M)
        xy = np.stack([(uv[..., 0] - cam.cx) / cam.fx, (uv[..., 1] - cam.cy) / cam.fy], -1)
        d = xy[:, 1] - xy[:, 0]
        ok = front & (np.hypot(d[:, 0], d[:, 1]) > 1e-12)
        norm = np.zeros((len(xy), 2))
        if np.any(ok):
            norm[ok] = line_from_points(xy[ok, 0], xy[ok, 1])
        hough = np.zeros_like(norm)
        if np.any(ok):
            hough[ok] = hough_from_normalized(norm[ok], cam.fx, cam.fy)
        s = np.linspace(0.0, 1.0, 65)[None, :, None]
        pts = uv[:, :1] + s * (uv[:, 1:] - uv[:, :1])
        inside = cam.in_view(pts).any(axis=1)
        hw = self.renderer.static_hw_scale * 0.5 * (iz[:, 0] + iz[:, 1])
        return LineTruth(
            t_s=t_s,
            hough_px=hough,
            normalized=norm,
            endpoints_px=uv,
            half_width_px=np.where(front, hw, 0.0),
            visible=ok & inside,
            tracked=p.tracked.copy(),
            labels=p.labels,
        )

    # --- stepping ----------------------------------------------------------------------------
    def advance(self, dt_s: float) -> SimPacket:
        """Simulate ``dt_s`` more seconds."""
        return self.step_until(self.t_s + dt_s)

    def step_until(self, t_s: float, *, render_at_end: bool = True) -> SimPacket:
        """Simulate up to ``t_s`` (µs resolution); returns everything produced on the way.

        Renders happen when the image has moved ``max_motion_px`` since the last one, when
        ``max_render_interval_s`` has passed, when an APS frame is due and, with
        ``render_at_end``, at ``t_s``. A control loop stepping in 1–2 ms packets passes
        ``render_at_end=False`` so small steps cost no extra renders: the events between the last
        render and ``t_s`` then arrive with the next render (timestamps stay in order).
        """
        target = int(round(t_s * 1e6))
        t_start = self.t_us
        chunks: list[np.ndarray] = []
        frames: list[ApsFrame] = []
        imu = np.empty(max(0, (target - self.t_us) // self._dt_us + 2), IMU_DTYPE)
        n_imu = 0
        renders0 = self.renders
        veh = self.vehicle
        while self.t_us < target:
            h = min(self._dt_us, target - self.t_us)
            veh.step(h * 1e-6)
            self.t_us += h
            T_now = self.T_world_cam()
            self._history.append((self.t_us, T_now))
            if n_imu == len(imu):
                imu = np.concatenate([imu, np.empty(len(imu) + 1, IMU_DTYPE)])
            self._imu_sample(imu[n_imu])
            n_imu += 1
            if not self.render_events:
                continue  # no render to decide on: the motion measure would be wasted
            t_last, T_last = self._last
            D = self._motion_px(T_last, t_last, T_now, self.t_us)
            frame_due = self._next_frame_us is not None and self._next_frame_us <= self.t_us
            if (
                D >= self._max_motion
                or self.t_us - t_last >= self._max_interval_us
                or (render_at_end and self.t_us == target)
                or frame_due
            ):
                self._render_interval(T_last, t_last, T_now, self.t_us, D, chunks, frames)
        if chunks:
            ev = np.concatenate(chunks)
            ev = ev[np.argsort(ev["t"], kind="stable")]
        else:
            ev = np.empty(0, EVENT_DTYPE)
        return SimPacket(
            t0_us=t_start,
            t1_us=self.t_us,
            events=ev,
            frames=tuple(frames),
            imu=imu[:n_imu].copy(),
            state=veh.state(),
            renders=self.renders - renders0,
        )

    def camera_events_to(
        self, T_world_cam: np.ndarray, t_s: float, *, max_renders: int | None = None
    ) -> SimPacket:
        """Move the camera to an externally given pose at ``t_s`` and return its events.

        For a camera riding another vehicle (PX4 SITL through MAVSDK): the pose comes from that
        vehicle's telemetry instead of the built-in quadrotor, whose dynamics are not stepped. The
        motion from the previous pose is interpolated and rendered as densely as
        ``max_motion_px`` requires, in at most ``max_renders`` renders (a camera that must keep
        the wall clock: larger steps then time the events more coarsely).
        """
        T = np.asarray(T_world_cam, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T_world_cam: expected shape (4, 4), got {T.shape}")
        tb = int(round(t_s * 1e6))
        ta, Ta = self._last
        if tb <= ta:
            return SimPacket(
                self.t_us,
                self.t_us,
                np.empty(0, EVENT_DTYPE),
                (),
                np.empty(0, IMU_DTYPE),
                self.vehicle.state(),
                0,
            )
        chunks: list[np.ndarray] = []
        frames: list[ApsFrame] = []
        renders0 = self.renders
        D = self._motion_px(Ta, ta, T, tb)
        if max_renders is not None:
            D = min(D, max(1, max_renders) * self._max_motion)
        self._render_interval(Ta, ta, T, tb, D, chunks, frames)
        t0, self.t_us = self.t_us, tb
        self._history.append((tb, T))
        ev = np.concatenate(chunks) if chunks else np.empty(0, EVENT_DTYPE)
        ev = ev[np.argsort(ev["t"], kind="stable")]
        return SimPacket(
            t0,
            tb,
            ev,
            tuple(frames),
            np.empty(0, IMU_DTYPE),
            self.vehicle.state(),
            self.renders - renders0,
        )

    def place_camera(self, T_world_cam: np.ndarray, t_s: float) -> None:
        """Put the camera at a pose at ``t_s`` without rendering the way there: the event pixels
        take that view as their reference, as a camera switched on there would.

        For a camera riding another vehicle: at the first pose, or after a gap in its poses,
        rendering the whole jump would be a burst of events no camera sees.
        """
        T = np.asarray(T_world_cam, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T_world_cam: expected shape (4, 4), got {T.shape}")
        tb = int(round(t_s * 1e6))
        self.renderer.render(T, t_s, self._L)
        self.dvs.reset(self._L)
        self.renders += 1
        self.t_us = tb
        self._last = (tb, T)
        self._feat = self._features(T, t_s)
        self._history.append((tb, T))

    # --- internals ---------------------------------------------------------------------------
    def _imu_sample(self, rec: np.void) -> None:
        v = self.vehicle
        ec = self.config.sim.event_camera
        st_R = v.R
        g = np.array([0.0, 0.0, GRAVITY_M_S2])
        rec["t"] = self.t_us
        rec["gyro"] = v.omega_body + ec.imu_gyro_noise_rad_s * self._rng_imu.standard_normal(3)
        rec["accel"] = st_R.T @ (v.a - g) + ec.imu_accel_noise_m_s2 * self._rng_imu.standard_normal(
            3
        )
        rec["q"] = quaternion_from_matrix(st_R)

    @staticmethod
    def _interpolate(Ta: np.ndarray, Tb: np.ndarray, f: float) -> np.ndarray:
        Ra, Rb = Ta[:3, :3], Tb[:3, :3]
        R = Ra @ matrix_from_axis_angle(f * _log_so3(Ra.T @ Rb))
        return transform_from(R, (1.0 - f) * Ta[:3, 3] + f * Tb[:3, 3])

    def _features(self, T: np.ndarray, t_s: float) -> np.ndarray:
        """World points whose image motion bounds the scene's: background under a 5×5 pixel grid,
        each segment's point nearest the camera and its ends (and the objects' at ``t_s``)."""
        cam = self.camera
        r = self.renderer
        R, C = T[:3, :3], T[:3, 3]
        if self._grid_xy is None:  # the grid's rays through the lens, once
            u, v = np.meshgrid(np.linspace(0, cam.width - 1, 5), np.linspace(0, cam.height - 1, 5))
            self._grid_xy = cam.normalized_from_pixel(np.stack([u.ravel(), v.ravel()], 1))
        xy = self._grid_xy
        rays = np.column_stack([xy, np.ones(len(xy))]) @ R.T
        den = rays @ r.normal
        s = np.divide((r.p0 - C) @ r.normal, den, out=np.full_like(den, -1.0), where=den != 0)
        grid = C + s[s > 0][:, None] * rays[s > 0]
        return np.concatenate([grid, self._segment_points(C, self.pattern.segments_m)])

    @staticmethod
    def _segment_points(C: np.ndarray, segs: np.ndarray) -> np.ndarray:
        if len(segs) == 0:
            return np.empty((0, 3))
        a, b = segs[:, 0], segs[:, 1]
        d = b - a
        dd = np.einsum("ij,ij->i", d, d)
        t = np.clip(np.einsum("ij,ij->i", C - a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        return np.concatenate([a + t[:, None] * d, a, b])

    def _project(self, T: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor pixels of world points (through the lens) and a mask of those in front."""
        p = (P - T[:3, 3]) @ T[:3, :3]
        z = p[:, 2]
        ok = z > _NEAR_M
        zs = np.where(ok, z, 1.0)
        return self.camera.pixel_from_normalized(p[:, :2] / zs[:, None]), ok

    def _motion_px(self, Ta: np.ndarray, ta_us: int, Tb: np.ndarray, tb_us: int) -> float:
        """Largest image displacement of the feature points between two poses (and times)."""
        ua, oka = self._project(Ta, self._feat)
        ub, okb = self._project(Tb, self._feat)
        cam = self.camera
        margin = 20.0
        inside = oka & okb & (cam.in_image(ua, -margin) | cam.in_image(ub, -margin))
        D = float(np.max(np.hypot(*(ub - ua)[inside].T))) if np.any(inside) else 0.0
        p = self.pattern
        if len(p.objects_m):
            # the same material points (ends and middle) of each moving object at both times
            sa = p.object_segments_at(ta_us * 1e-6)
            sb = p.object_segments_at(tb_us * 1e-6)
            oa = np.concatenate([sa[:, 0], sa[:, 1], sa.mean(axis=1)])
            ob = np.concatenate([sb[:, 0], sb[:, 1], sb.mean(axis=1)])
            ua, oka = self._project(Ta, oa)
            ub, okb = self._project(Tb, ob)
            inside = oka & okb & (cam.in_image(ua, -margin) | cam.in_image(ub, -margin))
            if np.any(inside):
                D = max(D, float(np.max(np.hypot(*(ub - ua)[inside].T))))
        return D

    def _render_interval(self, Ta, ta_us, Tb, tb_us, D, chunks, frames) -> None:
        n = max(1, int(math.ceil(D / self._max_motion)))
        times = {ta_us + int(round((tb_us - ta_us) * k / n)) for k in range(1, n + 1)}
        frame_times = []
        while self._next_frame_us is not None and self._next_frame_us <= tb_us:
            if self._next_frame_us > ta_us:
                frame_times.append(self._next_frame_us)
                times.add(self._next_frame_us)
            self._next_frame_us += self._frame_us
        t_prev = ta_us
        L = self._L
        for t in sorted(times):
            if t <= t_prev:
                continue
            f = (t - ta_us) / (tb_us - ta_us)
            T = Tb if t == tb_us else self._interpolate(Ta, Tb, f)
            self.renderer.render(T, t * 1e-6, L)
            chunks.append(self.dvs.integrate(L, t_prev, t))
            self.renders += 1
            if t in frame_times:
                frames.append(ApsFrame(t, self._aps(L)))
            t_prev = t
        self._last = (tb_us, Tb)
        self._feat = self._features(Tb, tb_us * 1e-6)

    def _aps(self, L: np.ndarray) -> np.ndarray:
        """8-bit frame: gamma 1/2.2 of the linear radiance times the exposure, plus read noise."""
        # 255 (I·gain)^(1/2.2) with I = exp(L): one exponential
        img = np.exp((L + np.float32(math.log(self._aps_gain))) * np.float32(1.0 / 2.2))
        np.minimum(img, 1.0, out=img)
        img *= 255.0
        if self._aps_noise > 0:
            noise = self.dvs.rng.standard_normal(img.shape, dtype=np.float32)
            img += np.float32(self._aps_noise) * noise
        return np.clip(np.round(img), 0, 255).astype(np.uint8)
