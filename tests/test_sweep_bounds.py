"""Bounds on what an option makes hapticd allocate or loop over (issue 22, class 4): a
Z-width map's points, the estimator bench's rates and samples; each a one-line refusal,
exit status 2, before anything is made. And the axis validation that replaced a config
per value: the same values and the same words as ``--set``."""

from __future__ import annotations

import random

import pytest

from hapticd.config import ConfigError, config_from_dict, load_config
from hapticd.sweep.grid import Grid, parse_axis
from hapticd.sweep.validate import MAX_POINTS
from hapticd.runs.estimators import MAX_SAMPLES

from conftest import run_cli


def _refused(p, *words):
    assert p.returncode == 2, (p.returncode, p.stderr[-500:])
    assert "Traceback" not in p.stderr
    error = [line for line in p.stderr.splitlines() if line.startswith("hapticd: error:")]
    assert len(error) == 1, p.stderr
    for w in words:
        assert w in error[0], p.stderr


def test_an_axis_of_ten_million_values_is_refused_at_once(tmp_path):
    # main: minutes of validation at 900 MB, silent (a timeout here)
    p = run_cli("zwidth", "--out", str(tmp_path / "map"), "--axis=wall.stiffness=0:1:10000000",
                timeout=60)
    _refused(p, "N is 10000000", f"at most {MAX_POINTS} points")
    assert not (tmp_path / "map").exists()


def test_a_map_of_too_many_points_is_refused_before_validation(tmp_path):
    p = run_cli("zwidth", "--out", str(tmp_path / "map"), "--axis=wall.stiffness=0:40000:2000",
                "--axis=wall.damping=0:22:2000", "--rerun", "0", timeout=60)
    _refused(p, "2000 (wall.stiffness) × 2000 (wall.damping) = 4000000 points",
             f"at most {MAX_POINTS}")


def test_the_checks_across_keys_see_the_corners_of_the_map(tmp_path):
    # each axis alone is a valid --set; the longest run at the highest rate is not
    p = run_cli("zwidth", "--out", str(tmp_path / "map"), "--axis=protocol.duration=1:100000:3",
                "--axis=loop.rate_hz=1000,100000", "--rerun", "0", timeout=60)
    _refused(p, "a corner of the map", "1e+10 ticks")


def test_a_long_axis_validates_fast_and_prints_its_rerun_line(tmp_path):
    # main: 11 s (a config per value); the timing itself is in benchmarks/bench_zwidth.py
    p = run_cli("zwidth", "--axis=wall.stiffness=0:40000:2001", "--axis=wall.damping=0:22:23",
                "--rerun", "46022", timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["hapticd", "run", "--pc", "on", "--set",
                                "wall.stiffness=40000.0", "--set", "wall.damping=22.0"]


def test_values_validated_one_by_one_show_progress(tmp_path):
    # hex numbers are not plain decimals: each is validated as --set would (a config each)
    values = ",".join(hex(k) for k in range(1000, 4000))
    p = run_cli("zwidth", f"--axis=wall.stiffness={values}", "--rerun", "2999", timeout=120)
    assert p.returncode == 0, p.stderr
    assert "hapticd: validating axis values:" in p.stderr and "/3000" in p.stderr
    assert p.stdout.split()[-1] == "wall.stiffness=3999.0"


AXES = ["wall.stiffness=-10:1e7:7", "wall.damping=0,2.5,1e5,-1,12", "loop.rate_hz=0.5:2e5:5",
        "device.counts_per_m=1e5,1e6,0,1e13", "passivity.dv=0.01:1:4",
        "estimator.alpha=1,inf,nan,2", "protocol.duration=0.1,1,10,1e6",
        "estimator.kind=levant,fdm,kalman", "passivity.enabled=true,false,maybe",
        "wall.stiffness=0x10,010,1_000,1e3,5", "safety.velocity_limit=1,2"]


@pytest.mark.parametrize("axis", AXES)
def test_an_axis_takes_exactly_what_set_takes_with_its_words(axis):
    base = load_config()
    key, texts = parse_axis(axis)
    want, words = [], []
    for text in texts:  # the reference: a whole config per value, as --set
        try:
            cfg = config_from_dict(base.to_dict(), base.source, [f"{key}={text}"])
        except ConfigError as exc:
            words += str(exc).splitlines()
            continue
        section, name = key.split(".")
        want.append(getattr(getattr(cfg, section), {"lambda": "lam"}.get(name, name)))
    try:
        grid = Grid(base, None, (), [(key, texts)])
    except ConfigError as exc:
        got = str(exc).splitlines()
        assert words and set(got) <= set(words) and got, (got, words)
        return
    assert not words
    (a,) = grid.axes
    assert list(a.values) == want and [type(v) for v in a.values] == [type(v) for v in want]


def test_random_ranges_validate_as_set_does():
    base = load_config()
    rng = random.Random(3)
    for _ in range(20):
        lo, hi = sorted(rng.uniform(-1e3, 5e4) for _ in range(2))
        axis = f"wall.stiffness={lo!r}:{hi!r}:{rng.randint(1, 40)}"
        key, texts = parse_axis(axis)
        ok = [t for t in texts if float(t) >= 0]
        try:
            grid = Grid(base, None, (), [(key, texts)])
        except ConfigError:
            assert len(ok) < len(texts)
            continue
        assert len(ok) == len(texts) and list(grid.axes[0].values) == [float(t) for t in texts]


@pytest.mark.parametrize("rates, words", [
    ("1e9", "loop.rate_hz: must be a number >= 1 and <= 100000 (Hz)"),  # main: hangs
    ("inf", "not a finite number"),  # main: a traceback
    ("1000,0.5", "loop.rate_hz: must be a number >= 1"),
])
def test_estimator_bench_rates_are_the_loops(rates, words, tmp_path):
    p = run_cli("estimators", "--rates", rates, "-o", str(tmp_path / "e.png"), timeout=60)
    _refused(p, f"--rates {rates}", words)
    assert not (tmp_path / "e.png").exists()


def test_estimator_bench_samples_are_bounded(tmp_path):
    p = run_cli("estimators", "--rates", "100000,90000", "--set", "protocol.duration=100",
                "--no-figure", timeout=60)
    _refused(p, "samples to simulate", f"at most {MAX_SAMPLES}")


def test_estimator_bench_encoders_are_the_devices(tmp_path):
    p = run_cli("estimators", "--encoders", "inf", "--no-figure", timeout=60)
    _refused(p, "--encoders inf", "device.counts_per_m: must be a number > 0")
