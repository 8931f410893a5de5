"""The configuration of evtau and the ground station: frozen, typed, documented sections.

``config/default.toml`` holds every default of the paper (shared/DESIGN.md "Paper defaults");
:func:`load_config` reads it, then an optional user file, then ``--set section.key=VALUE``
overrides, and validates the result. Any unknown key, wrong type or out-of-range value raises
:class:`ConfigError` naming the file (or flag), the key, the value and the allowed range.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evtau._configbase import ConfigError, Section, build, load_toml, merge, param, parse_override
from evtau.sim.params import SimConfig
from evtau.tracking.params import EkfConfig, TrackerConfig

__all__ = [
    "CameraConfig",
    "Config",
    "ConfigError",
    "GuidanceConfig",
    "LimitsConfig",
    "LoopConfig",
    "MountingConfig",
    "config_dir",
    "load_config",
]


def config_dir() -> Path:
    """The repository's ``config/`` folder (override with the ``EVTAU_CONFIG_DIR`` variable)."""
    env = os.environ.get("EVTAU_CONFIG_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "config"


@dataclass(frozen=True)
class CameraConfig(Section):
    """Pinhole camera with radial-tangential distortion (OpenCV's k1, k2, p1, p2, k3)."""

    model: str = param("DAVIS346", "Camera model name, informational")
    width: int = param(346, "Sensor width", unit="px", gt=0, le=8192)
    height: int = param(260, "Sensor height", unit="px", gt=0, le=8192)
    fx: float = param(220.0, "Focal length along u", unit="px", gt=0)
    fy: float = param(220.0, "Focal length along v", unit="px", gt=0)
    cx: float = param(172.5, "Principal point u (origin: centre of the top-left pixel)", unit="px")
    cy: float = param(129.5, "Principal point v", unit="px")
    distortion: tuple[float, float, float, float, float] = param(
        (0.0, 0.0, 0.0, 0.0, 0.0), "Distortion k1, k2, p1, p2, k3 (OpenCV order)"
    )
    calibration: str = param(
        "",
        "Calibration file overriding the intrinsics: a TOML file with a [camera] table, or an "
        "RPG-dataset calib.txt (fx fy cx cy k1 k2 p1 p2 k3); relative to config/",
    )

    def check(self) -> None:
        if not -self.width <= self.cx <= 2 * self.width:
            raise ConfigError(f"cx = {self.cx} is out of range; allowed [-width, 2 width]")
        if not -self.height <= self.cy <= 2 * self.height:
            raise ConfigError(f"cy = {self.cy} is out of range; allowed [-height, 2 height]")


_R_DOWN = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class MountingConfig(Section):
    """Where the camera sits on the vehicle (body FRD frame)."""

    R_body_cam: tuple[Vec3, Vec3, Vec3] = param(
        _R_DOWN,
        "Rotation from camera to body frame, rows; default: looking down, image top = forward",
    )
    t_body_cam_m: Vec3 = param((0.0, 0.0, 0.0), "Camera position in the body frame", unit="m")

    def check(self) -> None:
        import numpy as np

        R = np.asarray(self.R_body_cam, dtype=float)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or not np.isclose(
            np.linalg.det(R), 1.0, atol=1e-6
        ):
            raise ConfigError(
                f"R_body_cam = {self.R_body_cam} is not allowed; allowed a rotation matrix "
                "(orthonormal rows, determinant +1)"
            )


@dataclass(frozen=True)
class GuidanceConfig(Section):
    """Intrinsic-tau guidance and the IBVS law (paper Section IV)."""

    Tg_s: float = param(3.0, "Maneuver duration Tg", unit="s", gt=0.0, le=120.0)
    k: float = param(0.5, "Intrinsic-tau constant k of Eq. (1)", gt=0.0, le=0.5)
    kappa: float = param(1.0, "Tau coupling constant κ of Eq. (2)", gt=0.0, le=10.0)
    K: float = param(0.2, "Diagonal gain of the IBVS law, Eq. (3)", unit="1/s", gt=0.0, le=50.0)
    law: str = param(
        "feedforward",
        "feedforward: ν = J⁺(ṡ* − K e); derivative: the paper's printed form ν = −K J⁺e + J⁺ė",
        choices=("feedforward", "derivative"),
    )
    K_schedule: str = param(
        "tau",
        "constant: K throughout (the paper's form); tau: K(t) = max(K, min(1/τ(t), settle_K)), the "
        "error closing at least as fast as the gaps do (Eq. 1) and reaching the settling gain at Tg",
        choices=("constant", "tau"),
    )
    settle_s: float = param(
        2.0, "IBVS hold after Tg to remove the residual (0 disables settling)", unit="s", ge=0.0
    )
    line_hold_s: float = param(
        30.0,
        "After done, go on holding the tracked lines on the goal lines (IBVS at settle_K) for up "
        "to this long, with every check of the maneuver; Abort, Hold, a new goal or any fault ends "
        "it, and the vehicle then holds (0: Hold at once; PX4's Hold drifts with its estimate)",
        unit="s",
        ge=0.0,
    )
    settle_K: float = param(
        5.0,
        "IBVS gain while settling after Tg (the reference is then the goal)",
        unit="1/s",
        gt=0.0,
        le=50.0,
    )
    lost_line_hold_s: float = param(
        0.2,
        "A line the tracker lost keeps steering at full weight this long (a short dropout does "
        "not jolt the command) …",
        unit="s",
        ge=0.0,
    )
    lost_line_fade_s: float = param(
        0.5,
        "… then its weight fades to 0 over this (its held estimate does not steer for long)",
        unit="s",
        ge=0.0,
    )
    velocity_kp: float = param(
        0.0, "Outer velocity loop P gain on the measured velocity (0: off)", ge=0.0, le=10.0
    )
    velocity_ki: float = param(
        0.0,
        "Outer velocity loop I gain (0: off); the integral is clamped at ±0.5 m/s",
        unit="1/s²",
        ge=0.0,
        le=20.0,
    )
    visual_ki: float = param(
        0.5,
        "Integral gain on the gap error, Eq. 3 made PI: ν = J⁺(ṡ* − K e − Ki ∫e). It removes what "
        "a proportional servo leaves: a vehicle whose velocity estimate is biased (PX4 SITL's "
        "EKF2 drifts 0.1–0.2 m/s while holding) flies its estimate, so with K alone the gaps "
        "settle at bias/(K·depth), 20–30 px at 1 m. Each term is clamped at ±0.2 (normalized/s); "
        "0: off",
        unit="1/s²",
        ge=0.0,
        le=5.0,
    )
    visual_ki_settling_only: bool = param(
        True,
        "Integrate the gap error only after Tg, while settling (false: from launch). Through the "
        "approach the integral of the error while the vehicle lags the reference pushes it past "
        "the goal at Tg: on PX4 SITL the yaw error at Tg was 1.05-1.17° (medians of 6 and 8 "
        "alternating flights) integrated from launch, 0.59-0.62° after Tg or without it",
    )
    velocity_lead_s: float = param(
        0.3,
        "Eq. 3's feedforward takes the reference closure velocity this far ahead, ṡ*(t + lead): "
        "the command leads the vehicle's velocity lag (a per-airframe value, tuned with "
        "velocity_kp/velocity_ki; keep it well below Tg, the arrival check flies it; 0: off)",
        unit="s",
        ge=0.0,
        le=0.5,
    )
    velocity_bias_tau_s: float = param(
        0.25,
        "The vehicle's horizontal velocity bias is measured against the velocity the tracked "
        "lines show (evtau/guidance/visual_velocity.py), low-passed with this time constant, "
        "and flown out: PX4 flies its estimate, off by 0.1–0.2 m/s for seconds; 0: off",
        unit="s",
        ge=0.0,
        le=10.0,
    )
    velocity_bias_vertical_max_m_s: float = param(
        0.2,
        "The vertical bias is measured only while the lines show the camera moving vertically "
        "slower than this (the depth in J comes from the estimate's altitude, and its error "
        "scales a descent's speed into the bias), and held otherwise; 0: horizontal only",
        unit="m/s",
        ge=0.0,
        le=2.0,
    )
    tilt_bias_tau_s: float = param(
        0.5,
        "The roll/pitch bias of the vehicle's attitude estimate is measured against the level "
        "ground pattern the tracked lines show (evtau/guidance/tilt.py), low-passed with this "
        "time constant, and taken out of the attitude the virtual plane (Eq. 6–7), the goal and "
        "the servo use: PX4 SITL's EKF2 was 1–3.4° off for whole flights, 5 cm at 1 m; 0: off",
        unit="s",
        ge=0.0,
        le=30.0,
    )
    tilt_bias_limit_deg: float = param(
        6.0,
        "A tilt seen in the lines further than this from the estimate is not taken (a wrong "
        "line or a pattern that is not level), and the correction never exceeds it",
        unit="deg",
        gt=0.0,
        le=20.0,
    )
    tilt_bias_step_deg: float = param(
        1.0,
        "Once the tilt bias has been measured for tilt_bias_tau_s, one sample pulls it by at most "
        "its gain × this (a Huber mean): four lines fix the plane exactly, and one line 2–3° off "
        "its stroke gives samples 5–11° off (PX4 SITL); 0: unlimited",
        unit="deg",
        ge=0.0,
        le=20.0,
    )
    max_condition: float = param(
        200.0, "Largest condition number of J accepted before launch", gt=1.0
    )


@dataclass(frozen=True)
class LimitsConfig(Section):
    """Safety bounds of the commands sent to the vehicle."""

    max_speed_m_s: float = param(2.0, "Bound on the commanded speed", unit="m/s", gt=0.0, le=20.0)
    max_yaw_rate_deg_s: float = param(
        60.0, "Bound on the commanded yaw rate", unit="deg/s", gt=0.0, le=360.0
    )
    max_goal_rotation_deg: float = param(
        45.0,
        "Largest rotation between start and goal accepted (IBVS camera retreat)",
        unit="deg",
        gt=0.0,
        le=90.0,
    )
    max_arrival_error_m: float = param(
        0.10,
        "Largest distance from the goal at Tg, and in the second after it while settling (an "
        "overshoot), that the vehicle model (sim.vehicle) may predict for a launch: it flies "
        "the profile with the outer loop and the speed bound (evtau/guidance/feasibility.py; "
        "0: no prediction)",
        unit="m",
        ge=0.0,
    )
    watchdog_s: float = param(
        0.2, "Command becomes zero if the loop or the events stall longer", unit="s", gt=0.0
    )
    telemetry_timeout_s: float = param(
        0.3,
        "A telemetry dropout: the vehicle's state (position/velocity and attitude) older than "
        "this refuses a launch and stops a running maneuver, as the outer velocity loop and the "
        "virtual image plane (Eq. 6–7) would act on a stale state. The age is counted from the "
        "sample's arrival: a steady link latency is not seen here (the outer loop tolerates "
        "~0.1 s of it on the vehicle model)",
        unit="s",
        gt=0.0,
        le=5.0,
    )
    launch_line_age_s: float = param(
        0.5,
        "A line counts as healthy for launch if an event supported it this recently",
        unit="s",
        gt=0.0,
        le=5.0,
    )
    tracker_loss_s: float = param(
        0.15,
        "Abort when fewer than 3 lines stay tracked this long (a line the tracker drops and "
        "re-acquires within a few event frames keeps its last estimate meanwhile)",
        unit="s",
        ge=0.0,
        le=1.0,
    )
    ground_link_timeout_s: float = param(
        2.0,
        "Onboard (groundstation onboard): the ground silent this long is a lost ground link; an "
        "idle vehicle in the air then holds, and both sides show it",
        unit="s",
        gt=0.0,
        le=60.0,
    )
    ground_link_lost: str = param(
        "continue",
        "What a maneuver in progress does when the ground link is lost: continue (it lasts "
        "seconds and its own checks stop it) or abort (zero velocity, then Hold)",
        choices=("continue", "abort"),
    )


@dataclass(frozen=True)
class LoopConfig(Section):
    """The ground station's control loop."""

    packet_ms: float = param(
        2.0,
        "The loop reads the events of this much stream time, runs the tracker and computes a "
        "velocity command for each packet that brought a line estimate: 2 ms gives up to 500 "
        "commands/s, 1 ms 1 kHz (about 20 % more CPU)",
        unit="ms",
        ge=0.25,
        le=20.0,
    )
    nice: int = param(
        -10,
        "Scheduling priority (Linux nice) of the control loop's thread, the vehicle link's and "
        "the simulated camera's when a live vehicle is flown, so that other work on the computer "
        "does not make them late; below 0 needs root or CAP_SYS_NICE (refused: normal priority, "
        "and a warning). 0 leaves them alone; a simulated world never needs it",
        ge=-20,
        le=0,
    )


@dataclass(frozen=True)
class Config(Section):
    """Everything evtau and the ground station read from config/."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    mounting: MountingConfig = field(default_factory=MountingConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    ekf: EkfConfig = field(default_factory=EkfConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    sim: SimConfig = field(default_factory=SimConfig)


def load_config(
    path: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    *,
    defaults: str | Path | None = None,
) -> Config:
    """Load ``config/default.toml``, then ``path``, then ``--set`` overrides; validate all.

    Raises :class:`ConfigError` naming the source, key, value and allowed range on any problem.
    """
    default_path = Path(defaults) if defaults is not None else config_dir() / "default.toml"
    sources: dict[str, str] = {"": str(default_path)}
    data: dict[str, Any] = merge({}, load_toml(default_path), sources, str(default_path))
    if path is not None:
        data = merge(data, load_toml(path), sources, str(path))
    for text in overrides:
        keys, value = parse_override(text)
        overlay: dict[str, Any] = {keys[-1]: value}
        for k in reversed(keys[:-1]):
            overlay = {k: overlay}
        data = merge(data, overlay, sources, f"--set {text}")
    cal = (
        data.get("camera", {}).get("calibration", "")
        if isinstance(data.get("camera"), dict)
        else ""
    )
    if cal:
        from evtau.geometry.camera import read_calibration

        cal_path = Path(cal) if Path(cal).is_absolute() else config_dir() / cal
        calibrated = read_calibration(cal_path)
        data["camera"] = {**data["camera"], **calibrated}
        for key in calibrated:
            sources[f"camera.{key}"] = str(cal_path)
    return build(Config, data, sources)
