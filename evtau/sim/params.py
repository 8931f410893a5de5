"""Configuration of the simulator: scene, lighting, event camera and vehicle.

Every value is documented with its source. Event-camera values follow the public simulators:
v2e (Hu, Liu, Delbruck, CVPR-W 2021, ``v2ecore/emulator.py`` defaults: thresholds 0.2, threshold
mismatch σ 0.03, refractory 0.5 ms, leak 0.1 Hz, shot noise 0.001 Hz; its ``noisy`` preset uses
5 Hz shot noise) and ESIM (Rebecq, Gehrig, Scaramuzza, CoRL 2018: contrast thresholds 0.1–0.5,
linear interpolation of timestamps between renders, adaptive render rate bounded by image motion).
Vehicle values are PX4 v1.15 parameters with their stock defaults, named after them, plus lumped
drag terms fitted to the PX4 SITL measurements of shared/DESIGN.md ("PX4 facts worth modelling").
"""

from __future__ import annotations

from dataclasses import dataclass, field

from evtau._configbase import ConfigError, Section, param

__all__ = [
    "EstimateConfig",
    "EventCameraConfig",
    "LightingConfig",
    "LightingPresets",
    "SimConfig",
    "VehicleConfig",
    "WindConfig",
]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class EventCameraConfig(Section):
    """DVS pixel model (per-pixel log-intensity memory, ON/OFF thresholds), APS frames and IMU."""

    threshold_on: float = param(0.2, "Nominal ON contrast threshold (v2e default)", gt=0.0, le=2.0)
    threshold_off: float = param(
        0.2, "Nominal OFF contrast threshold (v2e default)", gt=0.0, le=2.0
    )
    threshold_sigma: float = param(
        0.03, "Per-pixel threshold mismatch σ (v2e default sigma_thres)", ge=0.0, le=0.5
    )
    threshold_min: float = param(
        0.01, "Smallest threshold any pixel gets after mismatch", gt=0.0, le=1.0
    )
    refractory_s: float = param(
        0.0005, "Refractory period of a pixel (v2e default)", unit="s", ge=0.0, le=0.1
    )
    max_motion_px: float = param(
        0.5,
        "Largest image motion of any scene point between two renders (ESIM's adaptive rate)",
        unit="px",
        gt=0.01,
        le=5.0,
    )
    max_render_interval_s: float = param(
        0.02, "Longest time between two renders, even without motion", unit="s", gt=0.0, le=1.0
    )
    hot_pixels: int = param(4, "Number of hot pixels (fire at hot_pixel_rate_hz)", ge=0, le=10000)
    hot_pixel_rate_hz: float = param(
        20.0, "Event rate of each hot pixel, random polarity", unit="Hz", ge=0.0, le=1e5
    )
    aps_rate_hz: float = param(
        30.0, "APS grayscale frame rate (0 disables frames)", unit="Hz", ge=0.0, le=1000.0
    )
    aps_exposure: float = param(
        1.0, "APS gain: 8-bit value 255 at linear intensity 1/aps_exposure", gt=0.0
    )
    imu_gyro_noise_rad_s: float = param(
        0.002, "IMU gyroscope white noise σ per sample", unit="rad/s", ge=0.0
    )
    imu_accel_noise_m_s2: float = param(
        0.02, "IMU accelerometer white noise σ per sample", unit="m/s²", ge=0.0
    )

    def check(self) -> None:
        for name in ("threshold_on", "threshold_off"):
            if getattr(self, name) < self.threshold_min:
                raise ConfigError(
                    f"{name} = {getattr(self, name)} is out of range; allowed ≥ threshold_min "
                    f"({self.threshold_min})"
                )


@dataclass(frozen=True)
class LightingConfig(Section):
    """One lighting condition: scene illuminance, contrast and background activity."""

    illuminance: float = param(
        1.0, "Linear scale of the scene radiance (APS brightness; log offset for the DVS)", gt=0.0
    )
    contrast_scale: float = param(
        1.0, "Factor on every pattern contrast (glare and low light flatten edges)", gt=0.0, le=5.0
    )
    leak_rate_hz: float = param(
        0.1,
        "Leak events per pixel (ON; the memory drifts by threshold·rate per second; v2e 0.1 Hz)",
        unit="Hz",
        ge=0.0,
        le=1e4,
    )
    shot_noise_rate_hz: float = param(
        0.001,
        "Shot-noise events per pixel, random polarity (v2e 0.001 Hz; 'noisy' preset 5 Hz)",
        unit="Hz",
        ge=0.0,
        le=1e4,
    )
    aps_noise: float = param(2.0, "APS read noise σ in 8-bit levels", unit="DN", ge=0.0, le=255.0)


@dataclass(frozen=True)
class LightingPresets(Section):
    """The presets ``sim.lighting`` picks from (paper Section V-B: good light and pitch dark)."""

    good: LightingConfig = field(default_factory=LightingConfig)
    dark: LightingConfig = field(
        default_factory=lambda: LightingConfig(
            illuminance=0.03,
            contrast_scale=0.5,
            leak_rate_hz=0.1,
            shot_noise_rate_hz=1.0,
            aps_noise=6.0,
        )
    )


@dataclass(frozen=True)
class WindConfig(Section):
    """Mean wind (none by default) plus Ornstein–Uhlenbeck gusts (light by default: a hovering
    vehicle drifts a little, so the camera sees its lines)."""

    mean_ned_m_s: Vec3 = param((0.0, 0.0, 0.0), "Mean wind velocity, NED", unit="m/s")
    gust_sigma_m_s: float = param(0.1, "Gust standard deviation per axis", unit="m/s", ge=0.0)
    gust_tau_s: float = param(1.0, "Gust correlation time", unit="s", gt=0.0)


@dataclass(frozen=True)
class EstimateConfig(Section):
    """The state estimate the simulated vehicle reports and flies, as PX4's EKF2 does: the truth
    plus slowly varying errors (first-order Gauss–Markov per axis) and a little white noise.
    Fitted to PX4 v1.15.4 SITL (SIH quadrotor, EKF2 estimate against SIH's truth, 80 s of hover
    and 0.5 m/s velocity steps, 2026-12-18): velocity off by 0.10 / 0.23 / 0.09 m/s rms (N / E /
    D) with a correlation time of 2–4 s, position by 0.08 / 0.13 / 0.27 m (up to 0.7 m down),
    roll and pitch by 1.1–1.4°, yaw by 2.8° (5–10 s). The vehicle's own controllers track the
    estimate (PX4 flies what it believes), the ground station hears it, the camera sees the
    truth. ``enabled = false``: the perfect state."""

    enabled: bool = param(True, "Report and fly an estimate (false: the true state)")
    velocity_xy_std_m_s: float = param(
        0.15, "Horizontal velocity error, per axis", unit="m/s", ge=0.0
    )
    velocity_z_std_m_s: float = param(0.09, "Vertical velocity error", unit="m/s", ge=0.0)
    velocity_tau_s: float = param(3.0, "Correlation time of the velocity error", unit="s", gt=0.0)
    position_xy_std_m: float = param(0.10, "Horizontal position error, per axis", unit="m", ge=0.0)
    position_z_std_m: float = param(
        0.25, "Altitude error (slow drift of the estimate's down)", unit="m", ge=0.0
    )
    position_tau_s: float = param(
        6.0, "Correlation time of the horizontal position error", unit="s", gt=0.0
    )
    position_z_tau_s: float = param(
        30.0,
        "Correlation time of the altitude error: PX4's changes 0.025 / 0.047 m in 0.5 / 1 s "
        "(a first-order process of 0.25 m at 6 s would change twice as fast)",
        unit="s",
        gt=0.0,
    )
    attitude_std_deg: float = param(1.0, "Roll and pitch error", unit="deg", ge=0.0)
    yaw_std_deg: float = param(2.0, "Yaw error (slow drift)", unit="deg", ge=0.0)
    attitude_tau_s: float = param(
        6.0, "Correlation time of the attitude error (yaw: twice this)", unit="s", gt=0.0
    )
    velocity_noise_m_s: float = param(
        0.01, "White noise on each velocity sample", unit="m/s", ge=0.0
    )
    attitude_noise_deg: float = param(
        0.05, "White noise on each attitude sample", unit="deg", ge=0.0
    )


@dataclass(frozen=True)
class VehicleConfig(Section):
    """PX4-like multicopter in offboard velocity mode (PX4 v1.15 names and stock defaults)."""

    MPC_XY_VEL_P_ACC: float = param(1.8, "Horizontal velocity P gain", unit="1/s", ge=0.0)
    MPC_XY_VEL_I_ACC: float = param(0.4, "Horizontal velocity I gain", unit="1/s²", ge=0.0)
    MPC_XY_VEL_D_ACC: float = param(0.2, "Horizontal velocity D gain", unit="", ge=0.0)
    MPC_Z_VEL_P_ACC: float = param(4.0, "Vertical velocity P gain", unit="1/s", ge=0.0)
    MPC_Z_VEL_I_ACC: float = param(2.0, "Vertical velocity I gain", unit="1/s²", ge=0.0)
    MPC_Z_VEL_D_ACC: float = param(0.0, "Vertical velocity D gain", unit="", ge=0.0)
    MPC_ACC_HOR: float = param(
        3.0, "Horizontal slew of the velocity setpoint", unit="m/s²", gt=0.0, le=30.0
    )
    MPC_ACC_UP_MAX: float = param(4.0, "Upward slew of the velocity setpoint", unit="m/s²", gt=0.0)
    MPC_ACC_DOWN_MAX: float = param(
        3.0, "Downward slew of the velocity setpoint", unit="m/s²", gt=0.0
    )
    MPC_TILTMAX_AIR: float = param(45.0, "Largest tilt in flight", unit="deg", gt=0.0, le=89.0)
    MPC_XY_VEL_MAX: float = param(12.0, "Largest horizontal speed", unit="m/s", gt=0.0)
    MPC_Z_VEL_MAX_UP: float = param(3.0, "Largest climb rate", unit="m/s", gt=0.0)
    MPC_Z_VEL_MAX_DN: float = param(1.5, "Largest descent rate", unit="m/s", gt=0.0)
    MC_ROLL_P: float = param(
        6.5,
        "Roll/pitch angle P gain: the tilt follows its setpoint with τ = 1/MC_ROLL_P",
        unit="1/s",
        gt=0.0,
    )
    MC_ROLLRATE_MAX: float = param(220.0, "Largest roll/pitch rate", unit="deg/s", gt=0.0)
    MC_YAWRATE_MAX: float = param(200.0, "Largest yaw rate", unit="deg/s", gt=0.0)
    yaw_rate_tau_s: float = param(
        0.08, "Time constant of the yaw-rate loop (sim, not a PX4 parameter)", unit="s", gt=0.0
    )
    drag_xy_per_s: float = param(
        1.0,
        "Lumped horizontal drag (sim), fitted: 2 m/s step → 1.76 m/s after 7 s, 1.97 after 20 s "
        "(PX4 SITL: 1.75, 1.93)",
        unit="1/s",
        ge=0.0,
    )
    drag_z_per_s: float = param(
        0.5,
        "Lumped vertical damping (sim), fitted to what PX4 SITL's controller tracks, its "
        "estimate: 0.5 m/s descent → 0.38 / 0.45 / 0.49 m/s after 0.4 / 0.6 / 1 s (SITL 0.38 / "
        "0.45 / 0.48). The truth lags further by the estimate's bias (sim.estimate); 5.0 fitted "
        "the truth before that was modelled",
        unit="1/s",
        ge=0.0,
    )
    dt_s: float = param(0.002, "Integration step of the vehicle model", unit="s", gt=0.0, le=0.02)


@dataclass(frozen=True)
class SimConfig(Section):
    """Simulated flight: a PX4-like quadrotor carrying a DAVIS346 over a line pattern."""

    seed: int = param(0, "Seed of every random process of the simulation", ge=0)
    scene: str = param(
        "landing_pad",
        "Pattern: a name in config/patterns/ (without .toml) or a path to a pattern file",
    )
    lighting: str = param("good", "Lighting preset", choices=("good", "dark"))
    start_position_m: Vec3 = param(
        (0.0, 0.0, -2.5), "Start position, world NED (ground is z = 0)", unit="m"
    )
    start_yaw_deg: float = param(0.0, "Start heading (0 = north)", unit="deg", ge=-360, le=360)
    telemetry_rate_hz: float = param(
        50.0,
        "The simulated vehicle's state reaches the ground station as MAVLink telemetry does: "
        "sampled at this rate (position/velocity, attitude; the outer velocity loop and the "
        "virtual image plane see the samples, not the truth)",
        unit="Hz",
        gt=0.0,
        le=1000.0,
    )
    telemetry_latency_ms: float = param(
        10.0, "… and this late (serial link, MAVSDK)", unit="ms", ge=0.0, le=1000.0
    )
    event_camera: EventCameraConfig = field(default_factory=EventCameraConfig)
    presets: LightingPresets = field(default_factory=LightingPresets)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    estimate: EstimateConfig = field(default_factory=EstimateConfig)

    @property
    def light(self) -> LightingConfig:
        """The lighting preset in use."""
        return getattr(self.presets, self.lighting)

    def check(self) -> None:
        if not self.scene:
            raise ConfigError("scene = '' is not allowed; allowed a pattern name or file")
        if self.start_position_m[2] > 0.0:
            raise ConfigError(
                f"start_position_m = {self.start_position_m} is out of range; allowed z ≤ 0 "
                "(NED: above the ground)"
            )
