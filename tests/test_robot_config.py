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


def test_bad_environment_value_is_named():
    with pytest.raises(ConfigError, match="'legs'.*STEREOTRAV_LEGS"):
        load_config(env={"STEREOTRAV_LEGS": "many"})


def test_other_project_variables_never_block_a_run(caplog):
    env = {"STEREOTRAV_CACHE": "/tmp/cache", "STEREOTRAV_EXTRAS": "test",
           "STEREOTRAV_SPED": "1", "STEREOTRAV_REALTIME": "maybe", "STEREOTRAV_SPEED": "0.5"}
    with caplog.at_level("WARNING", logger="robot.config"):
        cfg = load_config(env=env)
    assert cfg.speed == 0.5  # a real key still counts
    text = caplog.text
    assert "STEREOTRAV_SPED" in text and "STEREOTRAV_SPEED?" in text  # a typo is pointed out
    assert "STEREOTRAV_REALTIME" in text and "STEREOTRAV_CACHE" not in text


def test_keys_that_did_nothing_are_refused_with_the_reason(tmp_path):
    f = tmp_path / "old.toml"
    f.write_text("ground_timeout = 1.0\n")
    with pytest.raises(ConfigError, match="'ground_timeout'.*removed"):
        load_config(env={}, file=f)


def test_rearm_policy_is_explicit():
    assert RobotConfig().rearm == "never"  # PROTOCOL.md section 6: the host does not re-arm
    assert load_config(env={"STEREOTRAV_REARM": "healthy"}).rearm == "healthy"
    with pytest.raises(ConfigError, match="'rearm'"):
        RobotConfig(rearm="always")


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(env={}, file=tmp_path / "nope.toml")
