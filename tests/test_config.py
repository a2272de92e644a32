"""Config loading: the bundled file, validation messages, --set overrides."""

import pytest

from hapticd.config import ConfigError, bundled_configs, config_from_dict, load_config


def write(tmp_path, text, name="dev.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def refusal(path, *overrides):
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    return str(info.value)


def test_the_bundled_config_holds_the_paper_s_simulation_values():
    assert "sim" in bundled_configs()
    c = load_config()
    assert c.driver.kind == "sim"
    assert (c.driver.params.mass, c.driver.params.damping) == (0.1, 0.5)
    assert (c.wall.stiffness, c.wall.damping) == (10000.0, 10.0)
    assert (c.estimator.alpha, c.estimator.lam) == (12.0, 5.0)
    assert c.loop.rate_hz == 10000.0


def test_an_empty_file_gives_the_defaults(tmp_path):
    c = load_config(write(tmp_path, ""))
    assert c.estimator.kind == "levant" and c.protocol.force > 0


@pytest.mark.parametrize("text, where, allowed", [
    ("estimator:\n  alpah: 3\n", "estimator.alpah", "unknown key (known keys: alpha,"),
    ("estimator:\n  alpha: 0\n", "estimator.alpha", "must be a number > 0 and <= 1e6 (m/s²), got 0"),
    ("estimator:\n  alpha: fast\n", "estimator.alpha", "must be a number > 0"),
    ("driver:\n  kind: sim\n  mass: -0.1\n", "driver.mass", "must be a number > 0 and <= 1000 (kg)"),
    ("loop:\n  rate_hz: 0\n", "loop.rate_hz", "must be a number >= 1 and <= 100000 (Hz)"),
    ("loop:\n  rate_hz: .nan\n", "loop.rate_hz", "got nan"),
    ("estimator:\n  kind: kalman\n", "estimator.kind", "one of 'levant', 'fdm'"),
    ("passivity:\n  enabled: 3\n", "passivity.enabled", "must be true or false"),
    ("log:\n  batch: 2.5\n", "log.batch", "must be an integer >= 1"),
    ("log:\n  batch: true\n", "log.batch", "must be an integer"),
    ("wall:\n  damping: -1\n", "wall.damping", "must be a number >= 0 and <= 100000 (N·s/m)"),
    ("wal:\n  damping: 1\n", "wal", "unknown section"),
    ("wall: 3\n", "wall", "must be a mapping"),
    ("driver:\n  kind: warp\n", "driver.kind", "unknown driver 'warp'; available:"),
])
def test_bad_values_are_refused_naming_file_key_and_what_is_allowed(tmp_path, text, where,
                                                                   allowed):
    path = write(tmp_path, text)
    message = refusal(path)
    assert message.startswith(f"{path}: {where}")
    assert allowed in message


def test_every_problem_is_reported_at_once(tmp_path):
    message = refusal(write(tmp_path, "loop:\n  rate_hz: -1\nwall:\n  stiffness: x\n"))
    assert "loop.rate_hz" in message and "wall.stiffness" in message


def test_not_yaml_not_a_mapping_and_missing_files(tmp_path):
    assert "not valid YAML" in refusal(write(tmp_path, "a: [1, 2\n"))
    assert "top level must be a mapping" in refusal(write(tmp_path, "- 1\n- 2\n"))
    assert "cannot read config" in refusal(tmp_path / "missing.yaml")


def test_yaml_1_1_exponents_without_a_dot_are_read_as_numbers(tmp_path):
    c = load_config(write(tmp_path, "wall:\n  stiffness: 1e4\n"))
    assert c.wall.stiffness == 10000.0


def test_set_overrides_are_typed_by_the_schema():
    c = load_config(None, ["estimator.alpha=13", "passivity.enabled=off",
                           "estimator.lambda=50", "log.batch=10", "device.name=bench"])
    assert c.estimator.alpha == 13.0 and isinstance(c.estimator.alpha, float)
    assert c.passivity.enabled is False
    assert c.estimator.lam == 50.0
    assert c.log.batch == 10
    assert c.device.name == "bench"


@pytest.mark.parametrize("override, message", [
    ("estimator.alpah=3", "--set estimator.alpah=3: estimator.alpah: unknown key"),
    ("estimator.alpha=-1", "--set estimator.alpha=-1: estimator.alpha: must be a number > 0"),
    ("nope.x=1", "--set nope.x=1: unknown section 'nope'"),
    ("alpha=1", "--set alpha=1: expected section.key=value"),
    ("estimator.alpha", "expected section.key=value"),
    ("a.b.c=1", "keys are section.key"),
    ("driver.mass=heavy", "--set driver.mass=heavy: driver.mass: must be a number > 0"),
])
def test_bad_overrides_name_the_override(override, message):
    assert message in refusal(None, override)


def test_the_flat_form_reads_back_to_the_same_config():
    c = load_config(None, ["estimator.alpha=13000", "device.name=x.y_z"])
    again = config_from_dict({}, "flat", [f"{k}={v}" for k, v in c.flat().items()])
    assert again.to_dict() == c.to_dict()
