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
    ("loop.rate_hz=\u0661\u0660\u0660\u0660", "got '\u0661\u0660\u0660\u0660'"),  # Arabic-Indic 1000
])
def test_bad_overrides_name_the_override(override, message):
    assert message in refusal(None, override)


def test_the_flat_form_reads_back_to_the_same_config():
    c = load_config(None, ["estimator.alpha=13000", "device.name=x.y_z"])
    again = config_from_dict({}, "flat", [f"{k}={v}" for k, v in c.flat().items()])
    assert again.to_dict() == c.to_dict()


RATE = "--set loop.rate_hz={}: loop.rate_hz: must be a number >= 1 and <= 100000 (Hz), got "
BATCH = "--set log.batch={}: log.batch: must be an integer >= 1 and <= 100000 (samples), got "


@pytest.mark.parametrize("text", ["1e6", "1E6", "1e+6", "1.0e6", "1_000_000", "1000000",
                                  "1000000.0", "0xF4240", "0o3641100", " 1e6 "])
def test_an_out_of_range_number_shows_as_the_same_number_in_any_notation(text):
    assert refusal(None, f"loop.rate_hz={text}") == \
        RATE.format(text) + "1000000"
    assert refusal(None, f"log.batch={text}") == BATCH.format(text) + "1000000"


@pytest.mark.parametrize("text, rate, batch", [
    ("1e4", 10000.0, None), ("1_0e3", 10000.0, None), ("10_000", 10000.0, 10000),
    ("0x10", 16.0, 16), ("0o17", 15.0, 15), ("0b11", 3.0, 3), (".5e1", 5.0, 5),
    ("5.", 5.0, 5), ("+1e3", 1000.0, 1000), ("2e3", 2000.0, 2000), ("'50'", 50.0, 50)])
def test_numbers_in_any_notation_are_taken_as_meant(text, rate, batch):
    c = load_config(None, [f"loop.rate_hz={text}", f"log.batch={text}"]) \
        if batch is not None else load_config(None, [f"loop.rate_hz={text}"])
    assert c.loop.rate_hz == rate and isinstance(c.loop.rate_hz, float)
    if batch is not None:
        assert c.log.batch == batch and type(c.log.batch) is int


@pytest.mark.parametrize("text, shown", [
    ("inf", "inf"), (".inf", "inf"), ("-.inf", "-inf"), ("Infinity", "Infinity"),
    ("nan", "nan"), (".nan", "nan"), ("NaN", "NaN"), ("1e400", "1e400")])
def test_infinities_and_nan_are_refused_as_not_finite(text, shown):
    assert refusal(None, f"loop.rate_hz={text}") == \
        RATE.format(text) + f"{shown} (not a finite number)"
    assert refusal(None, f"log.batch={text}") == \
        BATCH.format(text) + f"{shown} (not a finite number)"


@pytest.mark.parametrize("text, shown", [(".5", "0.5"), ("2.5e-1", "0.25"), ("1e-3", "0.001")])
def test_a_fraction_for_an_integer_key_is_refused_as_not_whole(text, shown):
    assert refusal(None, f"log.batch={text}") == BATCH.format(text) + \
        f"{shown} (not a whole number)"
    assert refusal(None, f"loop.rate_hz={text}") == RATE.format(text) + shown


@pytest.mark.parametrize("text, message", [
    ("1:30", "1:30 is a base-60 number in YAML 1.1 (= 90)"),
    ("010", "010 is an octal number in YAML 1.1 (= 8, not 10)")])
def test_yaml_1_1_base_60_and_leading_zero_octal_are_refused_not_misread(tmp_path, text,
                                                                         message):
    assert message in refusal(None, f"log.batch={text}")
    assert message in refusal(write(tmp_path, f"log:\n  batch: {text}\n"))
    assert load_config(None, ["log.batch=07", "device.name='010'"]).device.name == "010"
