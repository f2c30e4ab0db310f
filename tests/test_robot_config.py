"""Robot config precedence and errors."""

import pytest

from robot.config import RobotConfig, load_config
from robot.errors import ConfigError


def test_defaults_run_the_simulation():
    cfg = load_config(env={})
    assert cfg == RobotConfig()
    assert cfg.camera.startswith("sim://") and cfg.link == "pty://"


def test_precedence_args_over_env_over_file(tmp_path):
    f = tmp_path / "robot.toml"
    f.write_text('[stereotrav]\nspacing = 3.0\nlegs = 8\ncamera = "replay:///data"\n')
    env = {"STEREOTRAV_SPACING": "2.5", "STEREOTRAV_LEGS": "5"}
    cfg = load_config(args={"legs": 4, "speed": None}, env=env, file=f)
    assert cfg.legs == 4            # argument wins
    assert cfg.spacing == 2.5       # environment beats file
    assert cfg.camera == "replay:///data"  # file beats default
    assert cfg.speed == RobotConfig().speed


def test_config_file_from_environment(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text('mission = "sector"\n')
    assert load_config(env={"STEREOTRAV_CONFIG": str(f)}).mission == "sector"


@pytest.mark.parametrize("content, match", [
    ("spaceing = 2.0\n", "unknown config key 'spaceing'"),
    ('legs = "many"\n', "'legs'"),
    ("legs = 2.5\n", "'legs'"),
    ('mission = "zigzag"\n', "'mission'"),
    ("speed = -1\n", "'speed'"),
    ("[stereotrav\n", "not valid TOML"),
])
def test_bad_file_keys_are_named(tmp_path, content, match):
    f = tmp_path / "bad.toml"
    f.write_text(content)
    with pytest.raises(ConfigError, match=match):
        load_config(env={}, file=f)


def test_bad_environment_is_named():
    with pytest.raises(ConfigError, match="STEREOTRAV_SPED"):
        load_config(env={"STEREOTRAV_SPED": "1"})
    with pytest.raises(ConfigError, match="'realtime'"):
        load_config(env={"STEREOTRAV_REALTIME": "maybe"})


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(env={}, file=tmp_path / "nope.toml")
