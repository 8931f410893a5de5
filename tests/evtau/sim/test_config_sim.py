"""The [sim] configuration: defaults in config/default.toml, bad values refused with where and why."""

import pytest

from evtau.config import ConfigError, load_config
from evtau.sim.params import SimConfig


def test_default_toml_matches_the_documented_defaults():
    c = load_config().sim
    assert c == SimConfig()
    ec = c.event_camera
    assert (ec.threshold_on, ec.threshold_off, ec.threshold_sigma, ec.refractory_s) == (
        0.2,
        0.2,
        0.03,
        0.0005,
    )
    v = c.vehicle
    assert (v.MPC_XY_VEL_P_ACC, v.MPC_Z_VEL_P_ACC, v.MPC_ACC_HOR, v.MPC_TILTMAX_AIR) == (
        1.8,
        4.0,
        3.0,
        45.0,
    )
    assert (v.MPC_XY_VEL_MAX, v.MPC_Z_VEL_MAX_DN, v.MPC_Z_VEL_MAX_UP) == (12.0, 1.5, 3.0)
    assert c.presets.dark.shot_noise_rate_hz > 100 * c.presets.good.shot_noise_rate_hz
    assert c.presets.dark.contrast_scale < c.presets.good.contrast_scale


@pytest.mark.parametrize(
    "override, key",
    [
        ("sim.event_camera.threshold_on=-0.1", "sim.event_camera.threshold_on"),
        ("sim.event_camera.refractory_s=-1", "sim.event_camera.refractory_s"),
        ("sim.event_camera.threshold_sigma=2", "sim.event_camera.threshold_sigma"),
        ("sim.event_camera.treshold_on=0.3", "sim.event_camera.treshold_on"),
        ("sim.event_camera.hot_pixels=1.5", "sim.event_camera.hot_pixels"),
        ("sim.lighting=dusk", "sim.lighting"),
        ("sim.presets.dark.shot_noise_rate_hz=-2", "sim.presets.dark.shot_noise_rate_hz"),
        ("sim.vehicle.MPC_TILTMAX_AIR=95", "sim.vehicle.MPC_TILTMAX_AIR"),
        ("sim.vehicle.MPC_XY_VEL_MAX=0", "sim.vehicle.MPC_XY_VEL_MAX"),
        ("sim.start_position_m=[0.0, 0.0, 1.0]", "sim.start_position_m"),
        ("camera.width=0", "camera.width"),
    ],
)
def test_invalid_sim_values_name_source_and_key(override, key):
    with pytest.raises(ConfigError) as info:
        load_config(overrides=[override])
    msg = str(info.value)
    assert key in msg and "--set" in msg


def test_invalid_value_in_a_user_file_names_the_file(tmp_path):
    p = tmp_path / "user.toml"
    p.write_text("[sim.event_camera]\nthreshold_off = 0.0\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    assert str(p) in str(info.value) and "sim.event_camera.threshold_off" in str(info.value)
