"""The sustained oscillation in contact, down to one encoder count: found where the paper's
hardware model has it (a ±1-count 832 Hz oscillation the crossings of x_eq cannot see),
not found where an oscillation dies out or the handle leaves the wall; a sustained one is
not "settled"; the batch and per-sample forms agree bit for bit; every output shows it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hapticd.config import bundled_config, load_config
from hapticd.control.metrics import WallHitMeter
from hapticd.control.oscillation import MIN_TURNS, ContactOscillation
from hapticd.control.record import CONTACT
from hapticd.runs.offline import run_wall_hit

from conftest import run_cli

COUNT, T = 1e-6, 1e-4
X_EQ, BAND = 2.2e-3, 2e-5


def _meter(counts, contact=None):
    """A wall-hit meter fed readings in whole counts (every tick in contact by default)."""
    n = len(counts)
    contact = np.ones(n, bool) if contact is None else np.asarray(contact, bool)
    meter = WallHitMeter(n, T, X_EQ, BAND, COUNT)
    t_ns = np.arange(n, dtype=np.int64) * 100_000
    meter.update({"tick": np.arange(n, dtype=np.int64), "t_ns": t_ns,
                  "x": np.asarray(counts, float) * COUNT,
                  "flags": np.where(contact, CONTACT, 0).astype(np.uint32),
                  "E": np.zeros(n), "f_e": np.zeros(n), "v_m": np.zeros(n),
                  "v_c": np.zeros(n)})
    return meter.result()


def _pattern(n):
    """The paper-hardware model's PC-off contact: 2199, 2200 ×5, 2201, 2200 ×5, ..."""
    cycle = [2199] + [2200] * 5 + [2201] + [2200] * 5
    return [cycle[k % 12] for k in range(n)]


def test_a_one_count_oscillation_is_sustained_and_not_settled():
    m = _meter(_pattern(5000))
    assert m.sustained_hz == pytest.approx(1e4 / 12, rel=1e-3)
    assert m.sustained_counts == pytest.approx(1.0)
    assert m.sustained_amplitude == pytest.approx(COUNT)
    assert m.sustained_share > 0.99
    assert m.settling_time is None  # every reading is within the settle band
    assert m.oscillation_hz is None  # what the crossings of x_eq saw: nothing


def test_an_oscillation_that_dies_out_settles():
    m = _meter(_pattern(1200) + [2200] * 3000)
    assert m.sustained_hz is None and m.settling_time is not None


def test_leaving_the_wall_ends_it():
    counts = _pattern(3000)
    m = _meter(counts, [True] * 2990 + [False] * 10)
    assert m.sustained_hz is None


def test_too_few_turns_are_not_an_oscillation():
    turns_ticks = 6 * (MIN_TURNS - 1)  # MIN_TURNS - 1 turning points, then rest
    m = _meter(_pattern(turns_ticks) + [2200] * 10)
    assert m.sustained_hz is None


def test_a_slow_drift_is_no_oscillation():
    m = _meter([2200 + k // 50 for k in range(3000)])
    assert m.sustained_hz is None


def test_a_slow_approach_then_a_fast_oscillation_measures_the_fast_one():
    approach = [int(2400 - 200 * math.sin(math.pi * k / 400)) for k in range(400)]
    m = _meter([2400] * 100 + approach + _pattern(4000))
    assert m.sustained_hz == pytest.approx(1e4 / 12, rel=1e-3)
    assert 0.85 < m.sustained_share < 0.9


# runs of whole counts (held a few ticks), contact mostly on, NaN now and then
run = st.tuples(st.one_of(st.integers(-3, 3), st.just(None)), st.integers(1, 8),
                st.sampled_from([True, True, True, True, False]))


@settings(max_examples=150, deadline=None)
@given(runs=st.lists(run, max_size=80), data=st.data())
def test_update_is_n_samples(runs, data):
    x, contact = [], []
    for c, length, on in runs:
        x += [math.nan if c is None else (2200 + c) * COUNT] * length
        contact += [on] * length
    n = len(x)
    x, contact = np.array(x, float), np.array(contact, bool)
    t_ns = np.arange(n, dtype=np.int64) * 100_000
    one = ContactOscillation(COUNT, T)
    for k in range(n):
        one.sample(k * 100_000 * 1e-9, float(x[k]), bool(contact[k]))
    blocks = ContactOscillation(COUNT, T)
    i = 0
    while i < n:
        j = data.draw(st.integers(i + 1, n))
        blocks.update(t_ns[i:j], x[i:j], contact[i:j])
        i = j
    assert {k: repr(v) for k, v in vars(blocks).items()} == \
        {k: repr(v) for k, v in vars(one).items()}
    last = (n - 1) * 100_000 * 1e-9
    assert repr(blocks.result(last)) == repr(one.result(last))


def test_paper_hardware_model_run_info_and_json_show_it(tmp_path):
    """The issue's case: `hapticd run paper-hardware-sim` said "oscillation: none" and
    "settled 69.8 ms" for a sustained ±1-count oscillation."""
    cfg = load_config(bundled_config("paper-hardware-sim"))
    report = run_wall_hit(cfg, False, tmp_path)
    m = report.metrics
    assert m.settling_time is None
    assert 700 < m.sustained_hz < 900 and 0.8 < m.sustained_counts <= 1.0
    assert m.sustained_share > 0.5
    p = run_cli("info", str(report.log_path))
    assert p.returncode == 0, p.stderr
    assert "sustained   oscillation 8" in p.stdout and "counts" in p.stdout
    p = run_cli("run", "paper-hardware-sim", "--pc", "off", "--json", "--out",
                str(tmp_path / "j"))
    assert p.returncode == 0, p.stderr
    run = json.loads(p.stdout)["runs"][0]
    assert "sustained" in p.stdout and run["metrics"]["sustained_hz"] == m.sustained_hz
    p = run_cli("run", "paper-hardware-sim", "--pc", "off", "--out", str(tmp_path / "t"))
    assert "sustained oscillation        8" in p.stdout and "not settled" in p.stdout
    p = run_cli("resim", str(report.log_path), "--out", str(tmp_path / "r.mcap"))
    assert p.returncode == 0, p.stderr
    row = next(line for line in p.stdout.splitlines() if line.startswith("sustained"))
    assert row.count(" Hz, ±") == 2  # the logged run's and the re-simulation's


def test_a_toggle_between_two_adjacent_counts_is_no_oscillation():
    """It can be motion of far less than a count about the counts' boundary."""
    m = _meter([2200 + (k // 3) % 2 for k in range(5000)])
    assert m.sustained_hz is None and m.settling_time is not None
