"""Hostile configs and --set: every class refused cleanly (exit 2, file/flag and key named,
no traceback, nothing written), in well under a second; and fuzzing of the loader."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import time
import typing

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hapticd.config import (_SECTIONS, MAX_PROBLEMS, Config, ConfigError, bundled_config,
                            config_from_dict, load_config)
from hapticd.drivers.base import load_driver
from hapticd.yamlsafe import MAX_BYTES, YamlRefused, load_yaml

DRIVERS = ("sim", "can", "can_sim", "quanser", "nidaqmx")

_BOMB = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [" + ",".join([f"*{chr(97 + i)}"] * 9) + "]\n"
    for i in range(8))

# name -> (file bytes or a callable making the path, what the message must say)
HOSTILE_FILES = {
    "latin-1": ("wall:\n  stiffness: 1\n# caf\xe9\n".encode("latin-1"), "not UTF-8"),
    "utf-16": ("wall:\n  stiffness: 1\n".encode("utf-16"), "UTF-16"),
    "5000 digits": (f"wall:\n  stiffness: {'9' * 5000}\n".encode(), "5000 digits"),
    "3000 deep": (("a: " + "{a: " * 3000 + "1" + "}" * 3000).encode(), "nested deeper"),
    "deep block": ("".join(" " * i + "a:\n" for i in range(0, 200, 1)).encode(),
                   "nested deeper"),
    "alias bomb": (_BOMB.encode(), "alias"),
    "recursive alias": (b"wall: &w\n  x: *w\n", "alias inside its own anchor"),
    "many keys": ("".join(f"k{i}: 1\n" for i in range(200_000)).encode()[:MAX_BYTES],
                  "more than"),
    "too big": (b"# " + b"x" * MAX_BYTES + b"\n", "at most"),
    "duplicate": (b"wall:\n  stiffness: 1\n  stiffness: 2\n", "duplicate key 'stiffness'"),
    "dup section": (b"wall: {}\nloop: {}\nwall: {}\n", "line 3: duplicate key 'wall' (first "
                                                       "at line 1)"),
    "counts 1e308": (b"device:\n  counts_per_m: 1.0e+308\n", "device.counts_per_m"),
    "duration 1e308": (b"protocol:\n  duration: 1.0e+308\n", "protocol.duration"),
    "rate 1e308": (b"loop:\n  rate_hz: 1.0e+308\n", "loop.rate_hz"),
    "rate 1e9": (b"loop:\n  rate_hz: 1.0e+9\n", "loop.rate_hz"),
    "alpha 1e308": (b"estimator:\n  alpha: 1.0e+308\n", "estimator.alpha"),
    "stiffness inf": (b"wall:\n  stiffness: .inf\n", "wall.stiffness"),
    "escape name": (b"device:\n  name: ../../escape\n", "device.name"),
    "slash name": (b"device:\n  name: a/b\n", "device.name"),
    "no such user": (b"daemon:\n  allowed_users: [nosuchuser]\n", "no user 'nosuchuser'"),
    "no such group": (b"daemon:\n  socket_group: nosuchgroup\n", "no group 'nosuchgroup'"),
    "tick budget": (b"loop:\n  rate_hz: 100000\nprotocol:\n  duration: 100000\n", "ticks"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_FILES))
def test_a_hostile_config_file_is_refused_fast_with_exit_2_and_nothing_written(
        cli, tmp_path, name):
    data, says = HOSTILE_FILES[name]
    path = tmp_path / "hostile.yaml"
    path.write_bytes(data)
    t0 = time.monotonic()
    p = cli("run", str(path), "--out", str(tmp_path / "logs"), cwd=tmp_path, timeout=30)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith(f"hapticd: error: {path}: ")
    assert says in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.splitlines()) <= MAX_PROBLEMS + 3
    assert sorted(os.listdir(tmp_path)) == ["hostile.yaml"]  # no log dir, no log
    assert time.monotonic() - t0 < 10  # the process; the loading itself: see below


@pytest.mark.parametrize("name", sorted(HOSTILE_FILES))
def test_hostile_configs_are_refused_in_well_under_a_second(tmp_path, name):
    path = tmp_path / "hostile.yaml"
    path.write_bytes(HOSTILE_FILES[name][0])
    t0 = time.perf_counter()
    with pytest.raises(ConfigError):
        load_config(path)
    assert time.perf_counter() - t0 < 1.0  # ~0.1 s at most on a quiet machine


@pytest.mark.parametrize("special", ["/dev/zero", "/dev/null", "fifo", "dir"])
def test_only_regular_files_are_read(tmp_path, special):
    if special == "fifo":
        special = tmp_path / "fifo.yaml"
        os.mkfifo(special)
    elif special == "dir":
        special = tmp_path
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match="a config is a regular YAML file"):
        load_config(special)
    assert time.monotonic() - t0 < 1  # a FIFO is never waited on


@pytest.mark.parametrize("override, says", [
    (f"estimator.alpha={'9' * 4000}", "4000 digits"),
    (f"estimator.alpha={'9' * 5000}", "longer than"),
    ("protocol.duration=1e308", "protocol.duration"),
    ("wall.stiffness=1e308", "wall.stiffness"),
    ("daemon.allowed_users=[nosuchuser]", "no user"),
    ("daemon.socket_group=nosuchgroup", "no group"),
    ("device.name=../x", "device.name"),
    ("wall.stiffness={a: {b: {c: 1}}}", "wall.stiffness"),
    ("wall.stiffness=" + "[" * 100, "wall.stiffness"),
])
def test_hostile_overrides_are_refused_naming_the_flag(cli, tmp_path, override, says):
    p = cli("run", "--set", override, cwd=tmp_path, timeout=30)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.startswith("hapticd: error: --set ") and says in p.stderr
    assert os.listdir(tmp_path) == []


def test_serve_with_an_unknown_socket_group_exits_2_before_opening_anything(cli, tmp_path):
    p = cli("serve", "--socket", str(tmp_path / "d.sock"), "--set",
            "daemon.socket_group=nosuchgroup", cwd=tmp_path, timeout=30)
    assert p.returncode == 2 and "no group 'nosuchgroup'" in p.stderr
    assert os.listdir(tmp_path) == []  # no lock, no socket, no log dir


def test_at_most_twenty_problems_are_shown_then_how_many_more():
    raw = {f"s{i}": {} for i in range(50)}
    with pytest.raises(ConfigError) as info:
        config_from_dict(raw, "many.yaml")
    lines = str(info.value).splitlines()
    assert len(lines) == MAX_PROBLEMS + 1 and lines[-1] == "and 30 more"
    assert len(info.value.problems) == 50


# -- every numeric key has a finite range --------------------------------------------
def _sections():
    for name, cls in _SECTIONS.items():
        if name != "driver":
            yield name, cls
    for kind in DRIVERS:
        yield f"driver ({kind})", load_driver(kind).Params


@pytest.mark.parametrize("section, cls", list(_sections()))
def test_every_numeric_key_has_a_finite_range_that_holds_its_default(section, cls):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if hints[f.name] not in (int, float) or f.metadata.get("choices"):
            continue
        m = f.metadata
        low = m["gt"] if m.get("gt") is not None else m.get("ge")
        assert low is not None and m.get("le") is not None, f"{section}.{f.name}"
        assert math.isfinite(low) and math.isfinite(m["le"]), f"{section}.{f.name}"
        assert low <= f.default <= m["le"], f"{section}.{f.name}"


def test_the_longest_run_allowed_fits_the_tick_budget():
    c = load_config(None, ["loop.rate_hz=10000", "protocol.duration=100000"])
    assert c.protocol.duration * c.loop.rate_hz == 1e9
    with pytest.raises(ConfigError, match="at most 1e\\+09 ticks"):
        load_config(None, ["loop.rate_hz=10000", "protocol.duration=100001"])


# -- the defaults the code has and the ones sim.yaml documents agree -------------------
def test_sim_yaml_documents_the_built_in_defaults():
    """A key in sim.yaml has the built-in default's value, or its comment says
    "default: X" with X the built-in default (and a different value on purpose)."""
    defaults = Config.__dataclass_fields__  # noqa: F841 (the sections come from _SECTIONS)
    built_in = config_from_dict({}, "defaults").to_dict()
    section = None
    checked = 0
    for line in bundled_config("sim").read_text().splitlines():
        m = re.match(r"^(\w+):", line)
        if m:
            section = m.group(1)
            continue
        m = re.match(r"^  (\w+): ([^#]*?)\s*(#.*)?$", line)
        if not m or section is None:
            continue
        key, value, comment = m.group(1), load_yaml(m.group(2)), m.group(3) or ""
        documented = re.search(r"default: (\S+)", comment)
        want = built_in[section][key]
        if documented:
            assert load_yaml(documented.group(1)) == want, f"{section}.{key}"
            assert value != want, f"{section}.{key}: says a default it has"
        else:
            value = list(value) if isinstance(value, list) else value
            assert value == want or float(value) == want, f"{section}.{key}"
        checked += 1
    assert checked >= 50


# -- fuzzing ---------------------------------------------------------------------------
_keys = st.sampled_from(["device", "driver", "safety", "loop", "estimator", "wall",
                         "passivity", "protocol", "log", "realtime", "daemon", "kind",
                         "name", "rate_hz", "alpha", "lambda", "stiffness", "duration",
                         "counts_per_m", "allowed_users", "socket_group", "x"])
_scalars = (st.none() | st.booleans() | st.integers() | st.floats()
            | st.text(max_size=20) | st.integers(min_value=10 ** 300, max_value=10 ** 400))
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=4)
                       | st.dictionaries(_keys | st.text(max_size=5), inner, max_size=4),
                       max_leaves=30)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(raw=st.dictionaries(_keys, st.dictionaries(_keys, _values, max_size=5) | _values,
                           max_size=6),
       overrides=st.lists(st.text(max_size=30) | st.builds(
           lambda s, k, v: f"{s}.{k}={v}", _keys, _keys, st.text(max_size=20)), max_size=3))
def test_fuzz_config_data_is_a_config_or_a_config_error(raw, overrides):
    try:
        c = config_from_dict(raw, "fuzz", overrides)
    except ConfigError as exc:
        assert len(str(exc).splitlines()) <= MAX_PROBLEMS + 1
        assert all(len(line) < 10_000 for line in str(exc).splitlines())
    else:
        assert c.protocol.duration * c.loop.rate_hz <= 1e9


@settings(max_examples=300, deadline=None)
@given(text=st.text(alphabet=st.sampled_from(list("ab:-[]{}&*!|>'\"\n #,?0123456789e.")),
                    max_size=200))
def test_fuzz_yaml_text_loads_or_is_refused(text):
    try:
        load_yaml(text)
    except YamlRefused:
        pass


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=300))
def test_fuzz_config_bytes_are_a_config_or_a_config_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "c.yaml"
    path.write_bytes(data)
    try:
        load_config(path)
    except ConfigError:
        pass


@pytest.mark.parametrize("command", [["config"], ["run"], ["info"], ["export", "--format",
                                                                     "csv"], ["recover"]])
def test_a_path_too_long_is_an_error_line(cli, tmp_path, command):
    p = cli(*command, "a" * 5000, cwd=tmp_path, timeout=30)
    assert p.returncode == 2 and p.stderr.startswith("hapticd: error: aaaa")
    assert "Traceback" not in p.stderr and os.listdir(tmp_path) == []
