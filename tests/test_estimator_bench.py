"""The estimator bench: its error figures on known signals, its two signals, the command."""

import numpy as np
import pytest

from hapticd.config import load_config
from hapticd.runs.estimators import (ESTIMATOR_SET, chirp_trace, estimator_error,
                                     wall_hit_trace)


def test_error_figures_of_a_delayed_copy():
    T = 1e-3
    t = np.arange(4000) * T
    true = np.sin(2 * np.pi * 3 * t)
    est = np.concatenate((np.zeros(3), true[:-3]))  # 3 samples late
    rms, worst, lag, noise = estimator_error(est, true, T)
    assert lag == pytest.approx(3 * T, rel=1e-4)
    assert noise < 1e-12
    assert rms > 0.02 and worst >= np.abs(est - true).max() - 1e-15
    lead = np.concatenate((true[1:], true[-1:]))  # one sample early: a negative lag
    assert estimator_error(lead, true, T)[2] == pytest.approx(-T, rel=1e-4)


def test_half_a_sample_is_found_between_samples():
    T = 1e-4
    t = np.arange(20000) * T
    x = 0.01 * np.sin(2 * np.pi * 5 * t)
    fdm = np.diff(x, prepend=x[0]) / T  # the derivative half a sample ago
    lag = estimator_error(fdm, 0.01 * 2 * np.pi * 5 * np.cos(2 * np.pi * 5 * t), T)[2]
    assert lag == pytest.approx(T / 2, rel=0.05)


def test_the_signals():
    cfg = load_config()
    hit = wall_hit_trace(cfg, 10000, 1e-6)
    assert len(hit.x) == 10000
    assert hit.x.max() > cfg.protocol.start_distance  # it reaches the wall
    np.testing.assert_array_equal(hit.x, np.round(hit.x * 1e6) * 1e-6)  # encoder counts
    chirp = chirp_trace(cfg, 10000, 1e-5)
    swing = chirp.v - np.convolve(chirp.v, np.ones(2001) / 2001, mode="same")
    assert 0.03 < np.abs(swing[3000:-3000]).max() < 0.08  # about V0 = 0.05 m/s
    assert len(np.unique(chirp.x)) < len(chirp.x) / 3  # 10 µm: the steps show


def test_estimators_command_prints_every_estimator_and_draws(cli, tmp_path):
    fig = tmp_path / "bench.png"
    res = cli("estimators", "--rates", "1000,2000", "--encoders", "10", "-o", str(fig))
    assert res.returncode == 0, res.stderr
    for label in ESTIMATOR_SET:
        assert res.stdout.count(label) >= 4  # 2 rates x 2 signals
    assert "RMS mm/s" in res.stdout and "lag ms" in res.stdout
    assert fig.stat().st_size > 10_000
    bad = cli("estimators", "--rates", "fast")
    assert bad.returncode == 2 and "--rates" in bad.stderr
