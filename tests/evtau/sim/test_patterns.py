"""Scene patterns: every shipped file loads; every mistake is refused naming the file and key."""

from pathlib import Path

import numpy as np
import pytest

from evtau.config import ConfigError, load_config
from evtau.sim.patterns import available_patterns, load_pattern
from evtau.sim.simulation import Simulation

PAD = """
name = "t"
[[segment]]
a_m = [0.5, -0.5, 0.0]
b_m = [0.5, 0.5, 0.0]
tracked = true
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_shipped_patterns_load_with_their_tracked_lines():
    names = set(available_patterns())
    required = {"landing_pad", "window", "power_cables", "flying_object", "office", "safety_net"}
    assert required <= names
    tracked = {n: int(load_pattern(n).tracked.sum()) for n in required}
    assert tracked == {
        "landing_pad": 4,
        "window": 4,
        "power_cables": 3,
        "flying_object": 4,
        "office": 4,
        "safety_net": 4,
    }
    # clutter scenes carry their clutter
    assert len(load_pattern("office").segments_m) > 100
    assert len(load_pattern("safety_net").segments_m) > 50
    assert len(load_pattern("flying_object").objects_m) >= 1
    # the window is vertical (a wall), the cables are in the air
    assert np.ptp(load_pattern("window").segments_m[..., 2]) > 0.5
    assert np.all(load_pattern("power_cables").segments_m[..., 2] < -0.5)


def test_moving_object_moves_and_repeats():
    p = load_pattern("flying_object")
    a0 = p.object_segments_at(0.0)
    a1 = p.object_segments_at(1.0)
    np.testing.assert_allclose(a1[0] - a0[0], [[0.0, 1.5, 0.0]] * 2)
    np.testing.assert_allclose(p.object_segments_at(4.0)[0], a0[0])  # period 4 s


@pytest.mark.parametrize(
    "text, key",
    [
        (PAD + "widht = 0.04\n", "segment[0].widht"),
        (PAD + "width_m = -0.04\n", "segment[0].width_m"),
        (PAD + 'contrast = "high"\n', "segment[0].contrast"),
        (PAD + "[[segment]]\na_m = [0.5, 0.5]\n", "segment[1].a_m"),
        (PAD + "[[segment]]\na_m = [1.0, 1.0, 0.0]\nb_m = [1.0, 1.0, 0.0]\n", "segment[1].b_m"),
        (PAD + "[background]\ntexture_sigmaa = 0.1\n", "background.texture_sigmaa"),
        (PAD + "[background]\nnormal = [0.0, 0.0, 0.0]\n", "background.normal"),
        ("segmnet = 1\n" + PAD, "segmnet"),
        (PAD + "[[grid]]\nspacing_m = 0.0\n", "grid[0].spacing_m"),
        (PAD + "[[scatter]]\nlength_m = [0.3, 0.1]\n", "scatter[0].length_m"),
        (PAD + "[[object]]\nperiod_s = -1.0\n", "object[0].period_s"),
        ("segment = 3\n", "segment"),
        ('name = "empty"\n', "at least one"),
    ],
)
def test_invalid_patterns_name_file_and_key(tmp_path, text, key):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_pattern(path)
    msg = str(info.value)
    assert str(path) in msg and key in msg


def test_syntax_error_names_the_file(tmp_path):
    path = write(tmp_path, "[[segment]\n")
    with pytest.raises(ConfigError, match="not valid TOML") as info:
        load_pattern(path)
    assert str(path) in str(info.value)


def test_unknown_scene_lists_the_available_ones():
    cfg = load_config(overrides=["sim.scene=landing_padd"])
    with pytest.raises(ConfigError) as info:
        Simulation(cfg)
    assert "landing_padd" in str(info.value) and "landing_pad" in str(info.value).split(":")[-1]
