"""Configuration: defaults of the paper, and every invalid value refused with where and why."""

import dataclasses
import subprocess
import sys
import tomllib

import pytest

from evtau.config import Config, ConfigError, config_dir, load_config


def test_defaults_are_the_papers():
    c = load_config()
    assert (c.tracker.algorithm1.n_prototypes, c.tracker.algorithm1.buffer_size) == (6, 20)
    assert (c.tracker.gamma_e, c.tracker.gamma_i, c.tracker.frame_events) == (0.6, 0.4, 2000)
    assert c.ekf.observation_reliability == 2.0
    assert (c.guidance.K, c.guidance.kappa, c.guidance.k) == (0.2, 1.0, 0.5)
    assert c.limits.max_speed_m_s == 2.0 and c.limits.max_goal_rotation_deg == 45.0
    assert (c.camera.width, c.camera.height, c.camera.fx) == (346, 260, 220.0)


@pytest.mark.parametrize(
    "override, key, allowed",
    [
        ("guidance.k=0.7", "guidance.k = 0.7", "(0.0, 0.5]"),
        ("guidance.k=0", "guidance.k = 0", "(0.0, 0.5]"),
        ("guidance.kappa=0", "guidance.kappa = 0", "(0.0"),
        ("guidance.kappa=-1", "guidance.kappa = -1", "(0.0"),
        ("guidance.Tg_s=0", "guidance.Tg_s = 0", "(0.0"),
        ("guidance.Tg_s=-2.5", "guidance.Tg_s = -2.5", "(0.0"),
        ("guidance.K=-0.2", "guidance.K = -0.2", "(0.0"),
        ("tracker.gamma_e=0.8", "tracker.gamma_e + gamma_i = 1.2", "at most 1"),
        ("limits.max_speed_m_s=0", "limits.max_speed_m_s = 0", "(0.0"),
        ("tracker.algorithm1.n_prototypes=1", "tracker.algorithm1.n_prototypes = 1", "[2"),
        ("ekf.observation_reliability=-1", "ekf.observation_reliability = -1", "(0.0"),
        ("camera.fx=-220", "camera.fx = -220", "(0"),
    ],
)
def test_out_of_range_values_name_source_key_value_and_range(override, key, allowed):
    with pytest.raises(ConfigError) as info:
        load_config(overrides=[override])
    msg = str(info.value)
    assert msg.startswith(f"--set {override}"), msg
    assert key.replace(" = ", " = ").split(" = ")[0] in msg
    assert allowed in msg, msg


def test_typo_in_file_is_rejected_not_ignored(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text("[guidance]\nTg = 3.0\n")
    with pytest.raises(
        ConfigError, match=r"mine\.toml: unknown key 'guidance\.Tg'; known keys: .*Tg_s"
    ):
        load_config(f)


def test_unknown_section_is_rejected(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text("[guidanse]\nTg_s = 3.0\n")
    with pytest.raises(ConfigError, match="unknown key 'guidanse'"):
        load_config(f)


@pytest.mark.parametrize(
    "text, match",
    [
        ('[guidance]\nTg_s = "fast"\n', r"guidance\.Tg_s = 'fast': expected a number"),
        (
            "[tracker.algorithm1]\nn_prototypes = 6.5\n",
            r"tracker\.algorithm1\.n_prototypes = 6\.5: expected an integer",
        ),
        ("[guidance]\nK = true\n", r"guidance\.K = True: expected a number"),
        ("[guidance]\nlaw = 'pid'\n", r"guidance\.law = 'pid' is not allowed; allowed one of"),
        (
            "[mounting]\nR_body_cam = [[1,0,0],[0,1,0],[0,0,2]]\n",
            r"mounting\.R_body_cam .* rotation",
        ),
        ("[guidance\nK = 1\n", "not valid TOML"),
    ],
)
def test_wrong_types_in_file(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_config(f)
    assert str(f) in str(info.value)


def test_user_file_layers_over_defaults(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text("[guidance]\nTg_s = 5.0\n")
    c = load_config(f, ["guidance.K=0.5"])
    assert (c.guidance.Tg_s, c.guidance.K, c.guidance.k) == (5.0, 0.5, 0.5)


def test_calibration_file_overrides_intrinsics():
    c = load_config(overrides=['camera.calibration="cameras/davis346_example.toml"'])
    assert c.camera.fx == pytest.approx(219.6) and c.camera.distortion[0] == pytest.approx(-0.345)


def test_rpg_calib_txt(tmp_path):
    f = tmp_path / "calib.txt"
    f.write_text("199.09 198.54 132.19 110.68 -0.368 0.150 -0.0003 -0.0002 0.0\n")
    c = load_config(overrides=[f'camera.calibration="{f}"'])
    assert (c.camera.fx, c.camera.cy) == (199.09, 110.68)
    f.write_text("1 2 x\n")
    with pytest.raises(ConfigError, match=r"calib\.txt: expected numbers"):
        load_config(overrides=[f'camera.calibration="{f}"'])


def test_missing_file():
    with pytest.raises(ConfigError, match="not found"):
        load_config("/nonexistent/x.toml")


def test_config_dir_holds_default():
    assert (config_dir() / "default.toml").is_file()


def test_cli_reports_bad_value_in_one_line():
    r = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "--set", "guidance.k=0.9"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "guidance.k = 0.9" in lines[0] and "(0.0, 0.5]" in lines[0]


def test_evtau_does_not_import_the_app_viser_or_mavsdk():
    code = (
        "import sys, evtau, evtau.config, evtau.guidance, evtau.geometry, evtau.events;"
        "bad = [m for m in ('viser', 'mavsdk', 'groundstation') if m in sys.modules];"
        "print(bad); raise SystemExit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def _plain(value):
    """Tuples (the dataclasses' frozen lists) as lists, to compare with TOML's."""
    return [_plain(v) for v in value] if isinstance(value, (tuple, list)) else value


def test_default_toml_and_the_dataclasses_agree_key_by_key():
    """The defaults live in the dataclasses (evtau/config.py, evtau/tracking/params.py, …);
    config/default.toml shows every one of them to the user with its comment. Neither may drift:
    a key in one and not the other, or a different value, fails here by its dotted name."""
    raw = tomllib.loads((config_dir() / "default.toml").read_text())
    problems = []

    def walk(table: dict, obj, path: str) -> None:
        names = {f.name for f in dataclasses.fields(obj)}
        for key, value in table.items():
            if key not in names:
                problems.append(f"{path}{key}: in default.toml, not in {type(obj).__name__}")
                continue
            default = getattr(obj, key)
            if isinstance(value, dict) and dataclasses.is_dataclass(default):
                walk(value, default, f"{path}{key}.")
            elif _plain(default) != value:
                problems.append(f"{path}{key}: default.toml {value!r}, dataclass {default!r}")
        problems.extend(
            f"{path}{n}: in {type(obj).__name__}, not in default.toml" for n in names - set(table)
        )

    walk(raw, Config(), "")
    assert problems == []


def test_a_tracker_key_from_before_the_nesting_says_where_it_lives_now(tmp_path):
    """The tracker's keys are nested by concern (tracker.algorithm1, .frames, .loss, .pattern,
    .detector; issue 21): a file or flag with an old flat key is refused, naming its new home."""
    with pytest.raises(ConfigError, match=r"it is tracker\.frames\.innovation_gate now"):
        load_config(overrides=["tracker.innovation_gate=2.5"])
    f = tmp_path / "old.toml"
    f.write_text("[tracker]\naging_ms = 40.0\n")
    with pytest.raises(ConfigError, match=r"old\.toml.*tracker\.algorithm1\.aging_ms now"):
        load_config(f)
    assert (
        load_config(overrides=["tracker.frames.innovation_gate=2.5"]).tracker.frames.innovation_gate
        == 2.5
    )
